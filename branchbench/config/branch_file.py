"""A branch described apart from the model: the schema of ``configs/branches/*.toml``, reading and writing it.

A branch file holds what the simulation needs to build one real-looking branch, and nothing a planner may
read (issue 19): its stress-free centreline (control points in the robot base frame [m], a cubic spline
through them: :mod:`branchbench.geometry.centreline`), its radius profile r(s), its wood (E, G, density),
stiff sections (knots) and lumped masses (leaves, flowers, fruit) at arc positions. Gravity
(``scene.gravity_m_s2``) acts on the wood and on every mass; the centreline is the shape the branch takes
without it. Arc positions ``s_m`` run from the base (the first control point) along the centreline [m].

The radius is either a taper, ``r(s) = r_tip + (r_base - r_tip) (1 - s / L)^exponent`` (exponent 1: a
cone; 0.5: the pipe model with foliage spread evenly along the shoot, r² proportional to the distal leaf
mass, Shinozaki et al. 1964), or a list of (s [m], r [m]) points, linear between them and constant past the
last. Knots multiply E I and G J over their interval (overlapping knots multiply).

Every error is one :class:`~branchbench.errors.ConfigError` line: ``FILE: field: problem``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from branchbench.config.section_base import Section, Vec3
from branchbench.config.toml_in import read_toml
from branchbench.errors import ConfigError
from branchbench.geometry.centreline import Centreline

MassKind = Literal["leaf", "flower", "fruit", "other"]


class CentrelineSection(Section):
    """The stress-free centreline."""

    points_in_base_m: tuple[Vec3, ...] = Field(
        min_length=2,
        description="Control points, base first, in the robot base frame [m]; a cubic spline passes "
        "through them (2 points: a straight branch; consecutive points at least 1 mm apart).",
    )


class RadiusSection(Section):
    """The radius profile r(s): a taper (base_m, tip_m, exponent) or a list of (s, r) points."""

    base_m: float | None = Field(None, gt=0, le=0.2, description="Radius at the base [m].")
    tip_m: float | None = Field(None, gt=0, le=0.2, description="Radius at the free tip [m].")
    exponent: float = Field(
        1.0, gt=0, le=4, description="Taper exponent p of r_tip + (r_base - r_tip)(1 - s/L)^p [-]."
    )
    points: tuple[tuple[float, float], ...] | None = Field(
        None, description="(s [m], r [m]) points from s = 0, s increasing; linear between them."
    )

    @model_validator(mode="after")
    def _one_form(self) -> RadiusSection:
        if self.points is None:
            if self.base_m is None or self.tip_m is None:
                raise ValueError("give base_m and tip_m (a taper), or points = [[s, r], ...]")
            return self
        if self.base_m is not None or self.tip_m is not None:
            raise ValueError("give either points or base_m/tip_m, not both")
        s = np.array([p[0] for p in self.points])
        r = np.array([p[1] for p in self.points])
        if len(s) < 1 or s[0] != 0.0 or (np.diff(s) <= 0).any():
            raise ValueError("points: s must start at 0 and increase")
        if (r <= 0).any() or (r > 0.2).any():
            raise ValueError("points: every radius must be in (0, 0.2] m")
        return self


class WoodSection(Section):
    """The branch's wood."""

    youngs_modulus_pa: float = Field(gt=1e8, le=1e11, description="Young's modulus E along the grain [Pa].")
    shear_modulus_pa: float = Field(gt=1e6, le=1e10, description="Shear modulus G_LT (twist, G J) [Pa].")
    density_kg_m3: float = Field(gt=50, le=2000, description="Density of the green wood [kg/m^3].")


class Knot(Section):
    """A stiff section: E I and G J times ``stiffness_factor`` over [start_m, end_m]."""

    start_m: float = Field(ge=0, description="Arc position where the knot begins [m].")
    end_m: float = Field(gt=0, description="Arc position where it ends [m].")
    stiffness_factor: float = Field(gt=0, le=100, description="Factor on E I and G J inside it [-].")

    @model_validator(mode="after")
    def _ordered(self) -> Knot:
        if self.end_m <= self.start_m:
            raise ValueError(f"end_m ({self.end_m}) must be beyond start_m ({self.start_m})")
        return self


class LumpedMass(Section):
    """A leaf, flower or fruit: a point mass at an arc position, on a side shoot or on the branch."""

    kind: MassKind = Field("other", description="What it is: leaf, flower, fruit or other.")
    s_m: float = Field(ge=0, description="Arc position of its attachment [m].")
    mass_kg: float = Field(gt=0, le=2, description="Mass, shoot included [kg].")
    shoot_length_m: float = Field(
        0.0,
        ge=0,
        le=0.5,
        description="Length of the rigid side shoot that carries it [m] (0: on the branch).",
    )
    shoot_direction_in_base: Vec3 = Field(
        (0.0, 0.0, -1.0),
        description="Direction of the shoot in the base frame, made perpendicular to the branch there [-].",
    )


class BranchFile(Section):
    """One branch file (``configs/branches/*.toml``)."""

    name: str = Field("", description="A label for tables and figures.")
    species: str = Field("", description="Species, for the record (apple, cherry...).")
    note: str = Field("", description="Free text: where the numbers come from.")
    centreline: CentrelineSection
    radius: RadiusSection
    wood: WoodSection
    knots: tuple[Knot, ...] = ()
    masses: tuple[LumpedMass, ...] = ()

    @model_validator(mode="after")
    def _on_the_branch(self) -> BranchFile:
        """Every arc position is on the branch (control points are checked by the centreline)."""
        try:
            length = self.curve().length_m
        except ConfigError as err:
            raise ValueError(f"centreline.points_in_base_m: {err}") from None
        for i, k in enumerate(self.knots):
            if k.end_m > length:
                raise ValueError(
                    f"knots[{i}].end_m: {k.end_m} m is beyond the branch's length {length:.4g} m"
                )
        for i, m in enumerate(self.masses):
            if m.s_m > length:
                raise ValueError(f"masses[{i}].s_m: {m.s_m} m is beyond the branch's length {length:.4g} m")
        return self

    def curve(self) -> Centreline:
        """The rest centreline (built from the control points at each call: keep the result)."""
        return Centreline.through(np.array(self.centreline.points_in_base_m, dtype=float))

    def radius_at(self, s_m: np.ndarray, length_m: float) -> np.ndarray:
        """r(s) [m] at arc positions ``s_m`` (n,) [m] of a branch ``length_m`` long [m]."""
        s = np.asarray(s_m, dtype=float)
        rad = self.radius
        if rad.points is not None:
            pts = np.array(rad.points, dtype=float)
            return np.interp(s, pts[:, 0], pts[:, 1])
        assert rad.base_m is not None and rad.tip_m is not None  # by _one_form
        x = np.clip(1.0 - s / length_m, 0.0, 1.0)
        return rad.tip_m + (rad.base_m - rad.tip_m) * x**rad.exponent

    def knot_factor_at(self, s_m: np.ndarray) -> np.ndarray:
        """The product of the knots' stiffness factors at ``s_m`` (n,) [m] (1 outside every knot)."""
        s = np.asarray(s_m, dtype=float)
        f = np.ones_like(s)
        for k in self.knots:
            f = np.where((s >= k.start_m) & (s <= k.end_m), f * k.stiffness_factor, f)
        return f

    def bending_stiffness_at(self, s_m: np.ndarray, length_m: float) -> np.ndarray:
        """E I(s) = E π r⁴ / 4, times the knots' factor [N m²]."""
        r = self.radius_at(s_m, length_m)
        return self.wood.youngs_modulus_pa * math.pi * r**4 / 4.0 * self.knot_factor_at(s_m)

    def twist_stiffness_at(self, s_m: np.ndarray, length_m: float) -> np.ndarray:
        """G J(s) = G π r⁴ / 2, times the knots' factor [N m²]."""
        r = self.radius_at(s_m, length_m)
        return self.wood.shear_modulus_pa * math.pi * r**4 / 2.0 * self.knot_factor_at(s_m)

    def arc_breaks_m(self) -> np.ndarray:
        """Arc positions where r(s) or the stiffness has a kink or a jump (knot ends, radius points) [m]."""
        ends = [x for k in self.knots for x in (k.start_m, k.end_m)]
        if self.radius.points is not None:
            ends += [p[0] for p in self.radius.points]
        return np.unique(np.array(ends, dtype=float))


def _one_line(source: str, err: ValidationError) -> str:
    first = err.errors()[0]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"]).lstrip(".")
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "missing (required)"
    return f"{source}: {loc}: {msg}" if loc else f"{source}: {msg}"


def branch_from_dict(data: dict[str, Any], source: str = "branch") -> BranchFile:
    """Validate a dict into a :class:`BranchFile`.

    Raises:
        ConfigError: one line naming ``source``, the field and the problem.
    """
    try:
        return BranchFile.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_one_line(source, err)) from None


def load_branch_file(path: str | Path) -> BranchFile:
    """Read and validate a branch file.

    Raises:
        ConfigError: missing file, TOML syntax error, unknown key, wrong type, value out of range.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: branch file not found")
    return branch_from_dict(read_toml(p, str(p)), str(p))


def branch_toml(branch: BranchFile, header: str = "") -> str:
    """The branch as TOML text that :func:`load_branch_file` reads back to the same values (floats as their
    shortest round-tripping text, so the same branch always gives the same bytes). ``header``: comment
    lines put first (without the ``#``)."""
    from branchbench.config.toml_out import dumps

    data = branch.model_dump(mode="python", exclude_none=True)
    lists = {k: data.pop(k) for k in ("knots", "masses")}
    text = "".join(f"# {line}\n" for line in header.splitlines()) + dumps(data)
    for name, rows in lists.items():
        for row in rows:
            text += f"\n[[{name}]]\n" + dumps(row)
    return text
