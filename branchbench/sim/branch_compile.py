"""A branch file compiled into the chain of :mod:`branchbench.sim.branch_rod`.

The chain's nodes are placed at equal arc length along the file's centreline (``segments`` segments from
the base to the grasp arc length, then segments as long to the free tip, as for the uniform rod). What
the file varies along s enters as :class:`~branchbench.sim.branch_rod.RodSections`:

* each node's hinge stiffness is its share of the branch's compliance, integrated, ``1 / k = ∫ ds / E I(s)``
  (``G J(s)`` for twist) over the same stretch as the uniform rod's (half a segment either side; the base
  node above it only; the last node to the free tip), with E I(s) = E π r(s)⁴ / 4 times the knots' factor;
* the base slide's stiffness is ``1 / ∫ ds / E A(s)`` from the base to the grasp point;
* each segment is a cylinder of the wood's density whose radius is the root mean square of r(s) over it,
  so that its mass is ρ π ∫ r² ds;
* each lumped mass is a sphere on the segment at its arc position, offset along its side shoot.

The integrals are adaptive quadrature (QUADPACK, relative 1e-12) on each node's stretch, split where r(s)
or a knot has a kink or a jump, so that a knot's factor is integrated exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import quad

from branchbench.config.branch_file import BranchFile, LumpedMass, load_branch_file
from branchbench.config.world import BranchConfig
from branchbench.errors import ConfigError
from branchbench.geometry.centreline import Centreline
from branchbench.sim.branch_rod import (
    BranchGeometry,
    RodMass,
    RodSections,
    chain_xml,
    segment_frames,
)

#: Density of the spheres drawn for lumped masses [kg/m^3] (the look only: the mass is the file's).
MASS_SPHERE_DENSITY_KG_M3 = 800.0


@dataclass(frozen=True)
class CompiledBranch:
    """A branch file as a chain: its layout, sections and stress-free nodes."""

    geometry: BranchGeometry
    sections: RodSections
    rest_vertices_in_base: np.ndarray  # (n_vertices, 3) [m]
    length_m: float  # the centreline's arc length (r(s) is defined on it) [m]


def chain_layout(length_m: float, grasp_arc_length_m: float, segments: int) -> BranchGeometry:
    """``segments`` equal segments to the grasp arc length, then segments as long to ``length_m`` (the tip
    rounded to whole segments, at least one when the tip is longer than none). Mass is filled in later."""
    ds = grasp_arc_length_m / segments
    tip = length_m - grasp_arc_length_m
    n_tip = max(1, round(tip / ds)) if tip > 1e-9 else 0
    return BranchGeometry(ds, segments + 1 + n_tip, segments, 0.0)


def _integral(f: Callable[[np.ndarray], np.ndarray], a: float, b: float, breaks: np.ndarray) -> float:
    """∫_a^b f(s) ds, adaptive (QUADPACK), split at the ``breaks`` inside (a, b): a knot's jump or a
    radius point's kink is an end of a piece, and the tip of a taper with exponent < 1 (r' infinite there)
    is handled by the adaptive subdivision."""
    inside = breaks[(breaks > a) & (breaks < b)]

    def scalar(s: float) -> float:
        return float(f(np.array([s]))[0])

    value, _ = quad(scalar, a, b, points=inside if len(inside) else None, epsabs=0.0, epsrel=1e-12, limit=200)
    return float(value)


def node_cover_m(geo: BranchGeometry) -> np.ndarray:
    """Each node's stretch of branch (n_segments, 2) [m]: its compliance is integrated over it."""
    n, ds = geo.n_segments, geo.ds_m
    lo = np.maximum(0.0, (np.arange(n) - 0.5) * ds)
    hi = (np.arange(n) + 0.5) * ds
    hi[-1] = n * ds
    if n == 1:
        lo[0] = 0.0
    return np.column_stack([lo, hi])


def file_sections(
    branch: BranchFile, geo: BranchGeometry, curve: Centreline, verts: np.ndarray
) -> RodSections:
    """The chain's sections for ``branch`` laid out as ``geo`` on ``verts`` (module docstring)."""
    L, breaks = curve.length_m, branch.arc_breaks_m()

    def bend_compliance(s: np.ndarray) -> np.ndarray:
        return 1.0 / branch.bending_stiffness_at(s, L)

    def twist_compliance(s: np.ndarray) -> np.ndarray:
        return 1.0 / branch.twist_stiffness_at(s, L)

    def area(s: np.ndarray) -> np.ndarray:
        return math.pi * branch.radius_at(s, L) ** 2

    def axial_compliance(s: np.ndarray) -> np.ndarray:
        return 1.0 / (branch.wood.youngs_modulus_pa * area(s))

    cover = node_cover_m(geo)
    kb = np.array([1.0 / _integral(bend_compliance, a, b, breaks) for a, b in cover])
    kt = np.array([1.0 / _integral(twist_compliance, a, b, breaks) for a, b in cover])
    axial = 1.0 / _integral(axial_compliance, 0.0, geo.ds_m * geo.grasp_vertex, breaks)
    ends = geo.arc_length_m
    radius = np.array(
        [
            math.sqrt(_integral(area, a, b, breaks) / (math.pi * (b - a)))
            for a, b in zip(ends[:-1], ends[1:], strict=True)
        ]
    )
    frames = segment_frames(verts)
    masses = tuple(_rod_mass(m, geo, curve, verts, frames) for m in branch.masses)
    return RodSections(radius, branch.wood.density_kg_m3, kb, kt, axial, masses)


def _rod_mass(
    m: LumpedMass, geo: BranchGeometry, curve: Centreline, verts: np.ndarray, frames: np.ndarray
) -> RodMass:
    """A lumped mass on the segment that holds its arc position, at the end of its side shoot."""
    i = min(int(m.s_m // geo.ds_m), geo.n_segments - 1)
    chord = verts[i + 1] - verts[i]
    on_chord = verts[i] + (m.s_m - i * geo.ds_m) / geo.ds_m * chord  # the chord stands for the arc
    p = on_chord
    if m.shoot_length_m > 0:
        t = chord / np.linalg.norm(chord)
        d = np.asarray(m.shoot_direction_in_base, dtype=float)
        d = d - (d @ t) * t
        if np.linalg.norm(d) < 1e-6:  # a shoot along the branch: any perpendicular will do
            d = frames[i][:, 0]
        p = on_chord + m.shoot_length_m * d / np.linalg.norm(d)
    radius = (3.0 * m.mass_kg / (4.0 * math.pi * MASS_SPHERE_DENSITY_KG_M3)) ** (1.0 / 3.0)
    return RodMass(i, frames[i].T @ (p - verts[i]), m.mass_kg, radius)


def compile_branch(
    branch: BranchFile, segments: int = 30, grasp_arc_length_m: float | None = None
) -> CompiledBranch:
    """The chain of ``branch``: ``segments`` segments to the grasp point (``grasp_arc_length_m`` along the
    centreline [m]; None: the tip), then its free tip.

    Raises:
        ConfigError: the grasp arc length is not on the branch.
    """
    curve = branch.curve()
    grasp = curve.length_m if grasp_arc_length_m is None else grasp_arc_length_m
    if not 0.0 < grasp <= curve.length_m + 1e-12:
        raise ConfigError(f"grasp arc length {grasp} m is not on the branch (0, {curve.length_m:.4g}] m")
    geo = chain_layout(curve.length_m, grasp, segments)
    verts = curve.points_at(geo.arc_length_m)
    sections = file_sections(branch, geo, curve, verts)
    seg_len = np.diff(geo.arc_length_m)
    wood = float(np.sum(branch.wood.density_kg_m3 * math.pi * sections.radius_m**2 * seg_len))
    geo = BranchGeometry(geo.ds_m, geo.n_vertices, geo.grasp_vertex, wood)
    return CompiledBranch(geo, sections, verts, curve.length_m)


def compiled_branch_xml(compiled: CompiledBranch, damping: float) -> str:
    """MJCF of a compiled branch, stress free on its centreline; ``damping`` [s] as ``branch.damping``."""
    return chain_xml(compiled.geometry, compiled.sections, compiled.rest_vertices_in_base, damping)


def compile_config_file(branch: BranchConfig) -> CompiledBranch:
    """The chain of the config's branch file (``branch.file``): ``branch.segments`` segments to the grasp
    point, which is ``branch.tip_length_m`` short of the file's free tip along its centreline.

    The simulation is the one reader of the file (the planners get a scan:
    :mod:`branchbench.experiment.file_branch`).

    Raises:
        ConfigError: no file, a file that does not load, or a branch no longer than its free tip.
    """
    if branch.file is None:
        raise ConfigError("branch.file is not set")
    source = load_branch_file(branch.file)
    length = source.curve().length_m
    grasp = length - branch.tip_length_m
    if grasp <= 0.0:
        raise ConfigError(
            f"branch.file: {branch.file} is {length:.4g} m long, no longer than branch.tip_length_m "
            f"= {branch.tip_length_m} m (the free tip beyond the grasp point)"
        )
    return compile_branch(source, branch.segments, grasp)
