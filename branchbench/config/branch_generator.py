"""A family of branch files drawn from published ranges (``branchbench branches generate``).

Each branch is an apple or cherry lateral shoot: a smooth 3D centreline, a pipe-model taper, its wood, a
knot or two, leaves along it, one flower cluster near its tip and, on thicker shoots, fruit. Every random
choice comes from the ``numpy.random.Generator`` passed in, in a fixed order, so a seed gives the same family,
and the same bytes, every time (:func:`generate_family` is pure; :func:`write_family` writes it).

Ranges (:class:`FamilyRanges`) and where they come from; where no source is named, the figure is a
judgement and says so:

* Young's modulus E, green: 6-9 GPa. USDA Forest Products Laboratory, *Wood Handbook: Wood as an
  Engineering Material*, FPL-GTR-282 (2021), Table 5-3a: black cherry (*Prunus serotina*), green, E = 9.0
  GPa. Apple wood is not in the Handbook's tables; the lower end for young fruit-tree shoots is a judgement
  (the paper's calibrated 7.1 GPa lies inside).
* Shear modulus G = (G_LT / E_L) E with G_LT / E_L in 0.062-0.097: Wood Handbook FPL-GTR-282, Table 5-1,
  hardwoods (black cherry 0.097), as branch.shear_modulus_pa already cites.
* Density of the green wood: 750-950 kg/m³, from a basic specific gravity of about 0.47 (black cherry,
  green: Wood Handbook Table 5-3a) times (1 + moisture content) for a moisture content of 60-100 %; the
  moisture content of living shoots is a judgement, not a cited figure.
* Taper: the pipe model, Shinozaki, Yoda, Hozumi and Kira (1964), "A quantitative analysis of plant form -
  the pipe model theory. I. Basic analyses", *Japanese Journal of Ecology* 14(3): 97-105: the cross-section
  area (r²) at a height is proportional to the leaf mass above it (with area kept across forks, Leonardo's
  rule). Foliage spread evenly along a shoot gives r² ∝ (L - s): exponent 0.5 of
  ``r_tip + (r_base - r_tip)(1 - s/L)^p``; p is drawn in 0.35-0.75 about it (leaves crowded toward the
  tip lower it, toward the base raise it); tip radius 1.5-3 mm (a judgement: a shoot's last bud).
* Length 0.3-1.2 m and base diameter 8-25 mm of apple and cherry lateral shoots: orchard practice (the
  laterals that training systems such as the tall spindle keep and renew); figures of the issue's brief,
  not checked here against a measured data set.
* Masses: an apple leaf 0.3-0.6 g fresh, an apple blossom cluster 2-5 g, an apple 0.10-0.25 kg, a cherry
  spur of fruit 0.02-0.08 kg; typical figures, not from a cited measurement.

Shape (a judgement, for a campaign's reach): the shoot leaves its base 10-50° above horizontal, its
elevation turns by -40 to +20° (a droop) and its heading by -30 to +30° (out of any one plane) along its
length; it grows toward the robot, its heading within 30° of the base frame's -x, and its tip lands in a box
in front of the UR5 (:attr:`FamilyRanges.tip_box_in_base_m`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from branchbench.config.branch_file import BranchFile, branch_from_dict, branch_toml
from branchbench.errors import ConfigError

Range = tuple[float, float]
#: The files a family is written as: ``branch-000.toml`` ... and the family's record.
FILE_GLOB = "branch-*.toml"
FAMILY_RECORD = "family.json"


@dataclass(frozen=True)
class FamilyRanges:
    """The ranges a family is drawn from (sources: the module docstring). Units in the names."""

    length_m: Range = (0.3, 1.2)
    base_diameter_m: Range = (0.008, 0.025)
    tip_radius_m: Range = (0.0015, 0.003)
    taper_exponent: Range = (0.35, 0.75)
    youngs_modulus_pa: Range = (6.0e9, 9.0e9)
    shear_ratio: Range = (0.062, 0.097)  # G_LT / E_L [-]
    density_kg_m3: Range = (750.0, 950.0)
    leaf_mass_kg: Range = (0.0003, 0.0006)
    leaves_per_m: Range = (10.0, 25.0)
    flower_mass_kg: Range = (0.002, 0.005)
    apple_mass_kg: Range = (0.10, 0.25)
    cherry_spur_mass_kg: Range = (0.02, 0.08)
    fruit_min_base_diameter_m: float = 0.014  # thinner shoots bear no fruit (a judgement)
    knot_factor: Range = (1.5, 4.0)
    start_elevation_deg: Range = (10.0, 50.0)
    elevation_turn_deg: Range = (-40.0, 20.0)
    heading_turn_deg: Range = (-30.0, 30.0)
    heading_deg: Range = (150.0, 210.0)  # about +z from +x: toward the robot
    tip_box_in_base_m: tuple[Range, Range, Range] = ((0.35, 0.55), (-0.25, 0.25), (0.15, 0.45))
    control_points: int = 6


def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1]))


def _centreline(rng: np.random.Generator, ranges: FamilyRanges, length_m: float) -> list[list[float]]:
    """Control points (K, 3) [m]: a shoot whose elevation and heading turn linearly along it, integrated by
    the midpoint rule, rotated to its heading and moved so that its tip is in the tip box."""
    el0 = math.radians(_u(rng, ranges.start_elevation_deg))
    d_el = math.radians(_u(rng, ranges.elevation_turn_deg))
    d_hd = math.radians(_u(rng, ranges.heading_turn_deg))
    heading = math.radians(_u(rng, ranges.heading_deg))
    tip = np.array([_u(rng, r) for r in ranges.tip_box_in_base_m])
    k = ranges.control_points
    t_mid = (np.arange(k - 1) + 0.5) / (k - 1)
    el, hd = el0 + d_el * t_mid, heading + d_hd * t_mid
    steps = (length_m / (k - 1)) * np.column_stack(
        [np.cos(el) * np.cos(hd), np.cos(el) * np.sin(hd), np.sin(el)]
    )
    pts = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    pts += tip - pts[-1]
    return [[round(float(x), 6) for x in p] for p in pts]  # micrometres: short, exact text


def _masses(
    rng: np.random.Generator, ranges: FamilyRanges, species: str, length_m: float, d_base: float
) -> list[dict[str, float | str]]:
    """Leaves over 20-98 % of the length, a flower cluster at 85-95 %, fruit on thick shoots (25-60 %)."""
    n_leaves = int(round(_u(rng, ranges.leaves_per_m) * length_m))
    rows: list[dict[str, float | str]] = []
    for s in np.sort(rng.uniform(0.2 * length_m, 0.98 * length_m, n_leaves)):
        rows.append(
            {"kind": "leaf", "s_m": round(float(s), 4), "mass_kg": round(_u(rng, ranges.leaf_mass_kg), 6)}
        )
    flower_s = round(_u(rng, (0.85, 0.95)) * length_m, 4)
    rows.append({"kind": "flower", "s_m": flower_s, "mass_kg": round(_u(rng, ranges.flower_mass_kg), 5)})
    if d_base >= ranges.fruit_min_base_diameter_m:
        fruit = ranges.apple_mass_kg if species == "apple" else ranges.cherry_spur_mass_kg
        for _ in range(int(rng.integers(1, 3))):
            rows.append(
                {
                    "kind": "fruit",
                    "s_m": round(_u(rng, (0.25, 0.6)) * length_m, 4),
                    "mass_kg": round(_u(rng, fruit), 4),
                    "shoot_length_m": round(_u(rng, (0.02, 0.05)), 4),
                }
            )
    return sorted(rows, key=lambda m: float(m["s_m"]))


def generate_branch(rng: np.random.Generator, ranges: FamilyRanges, name: str) -> BranchFile:
    """One branch drawn from ``ranges`` (module docstring)."""
    species = "apple" if rng.uniform() < 0.5 else "cherry"
    length = _u(rng, ranges.length_m)
    d_base = _u(rng, ranges.base_diameter_m)
    E = _u(rng, ranges.youngs_modulus_pa)
    wood = {
        "youngs_modulus_pa": round(E, -6),
        "shear_modulus_pa": round(E * _u(rng, ranges.shear_ratio), -5),
        "density_kg_m3": round(_u(rng, ranges.density_kg_m3), 1),
    }
    radius = {
        "base_m": round(d_base / 2.0, 5),
        "tip_m": round(_u(rng, ranges.tip_radius_m), 5),
        "exponent": round(_u(rng, ranges.taper_exponent), 3),
    }
    knots = []
    for _ in range(int(rng.integers(0, 3))):
        start = _u(rng, (0.05, 0.85)) * length
        width = _u(rng, (0.01, 0.03))
        knots.append(
            {
                "start_m": round(start, 4),
                "end_m": round(start + width, 4),
                "stiffness_factor": round(_u(rng, ranges.knot_factor), 3),
            }
        )
    data = {
        "name": name,
        "species": species,
        "note": "generated by branchbench branches generate (sources: branchbench.config.branch_generator)",
        "centreline": {"points_in_base_m": _centreline(rng, ranges, length)},
        "radius": radius,
        "wood": wood,
        "knots": sorted(knots, key=lambda k: k["start_m"]),
        "masses": _masses(rng, ranges, species, length, d_base),
    }
    return branch_from_dict(data, name)


def generate_family(
    n: int, rng: np.random.Generator, ranges: FamilyRanges | None = None
) -> tuple[BranchFile, ...]:
    """``n`` branches named ``branch-000`` ... drawn in order from ``rng``.

    Raises:
        ConfigError: ``n`` is not positive.
    """
    if n < 1:
        raise ConfigError(f"--n: a family has at least 1 branch, got {n}")
    r = FamilyRanges() if ranges is None else ranges
    width = max(3, len(str(n - 1)))
    return tuple(generate_branch(rng, r, f"branch-{i:0{width}d}") for i in range(n))


def family_texts(
    family: tuple[BranchFile, ...], seed: int, ranges: FamilyRanges | None = None
) -> dict[str, str]:
    """File name -> text of each branch file and of the family's record (seed, count, ranges)."""
    r = FamilyRanges() if ranges is None else ranges
    n = len(family)
    texts = {}
    for i, b in enumerate(family):
        header = f"{b.name}: branch {i + 1} of {n}, branchbench branches generate --n {n} --seed {seed}"
        texts[f"{b.name}.toml"] = branch_toml(b, header)
    record = {"seed": seed, "n": n, "files": sorted(texts), "ranges": asdict(r)}
    texts[FAMILY_RECORD] = json.dumps(record, indent=1, sort_keys=True) + "\n"
    return texts


def write_family(texts: dict[str, str], out: Path, force: bool = False) -> list[Path]:
    """Write a family's files into ``out`` (created), each atomically.

    A directory with anything in it is refused unless ``force``; with ``force``, the ``branch-*.toml`` files
    of an earlier family there are removed first (nothing else is touched), so the directory holds one family.

    Raises:
        ConfigError: ``out`` is not empty and ``force`` is not given.
        OutputPathError, DiskFullError: as :func:`branchbench.io.atomic.write_bytes`.
    """
    from branchbench.io.atomic import ensure_dir, write_text

    if out.is_dir() and any(out.iterdir()) and not force:
        raise ConfigError(f"{out}: not empty; pass --force to replace the family there")
    ensure_dir(out)
    if force:
        for old in out.glob(FILE_GLOB):
            if old.is_file() and not old.is_symlink() and old.name not in texts:
                old.unlink()
    return [write_text(out / name, text) for name, text in texts.items()]
