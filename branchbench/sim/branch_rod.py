"""The branch as a chain of rigid segments, with bending and twist at every node.

Why a chain and not MuJoCo's 1D ``flexcomp``: the flexcomp is a discrete elastic rod with twist, but only
its end edges can be clamped in twist (an interior edge cannot be held: its twist joint is the rod's own), so
a gripper closing on the branch near its tip could hold force and bending moment but no torsion (a 30° roll
of the gripper gave 0.04 N m where G J θ / L gives 1.4 N m). A chain of rigid cylinders does all three:

* every node joins two segments by three hinges in the child segment's frame: bending about its x and y axes
  (stiffness E I / Δs) and twist about its z axis, the rod's tangent (G J / Δs), each with Rayleigh damping
  ``branch.damping`` × stiffness;
* the segments are rigid; the branch's axial compliance L / E A is one slide along the first segment at
  the base (``rod_axial``), so that the rod is as stiff along its length as the wood (0.1 mm at 40 N for the
  paper's branch) and not infinitely so: a rigid rod between a position-controlled arm and a fixed base
  would turn the arm's micrometre errors into newtons whenever it is pulled straight;
* a weld between the gripper and the segment at the grasp point holds position, bending and twist, and can
  be switched on and off (a slip).

A node's stiffness is the rod's compliance over the stretch of branch it stands for, integrated
(``1 / k = ∫ ds / E I(s)`` over half a segment either side, the base node over its upper half only, the
last node to the free tip), so the chain's total compliance in bending and in twist is the continuum's:
exact torsion under a clamp at the tip, and the closed forms of README (Simulation) within fractions of a
percent. The segments carry the rod's mass as cylinders of its density; the base node's hinges join the
first segment to the world (the clamped base, elastic as the branch is).

What may vary along the chain is :class:`RodSections`: each segment's radius, each node's stiffness, the
base slide's, and lumped masses (spheres fixed to a segment). The config's uniform rod is
:func:`uniform_sections` (its MJCF is the same, byte for byte, as before sections existed); a branch file's
(taper, knots, leaves and fruit) is :mod:`branchbench.sim.branch_compile`.

The shape a chain is compiled in is its stress-free shape: each segment's frame is placed along the rest
centreline, its z axis along the chord, its x axis transported without twist from the base.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from branchbench.config.world import BranchConfig
from branchbench.errors import SimulationError

ROD_NAME = "rod"
#: Name of the chain's site at the grasp point (the weld's second frame).
ROD_GRASP_SITE = "grasp_point"
#: Name of the site at the free tip of the last segment.
ROD_TIP_SITE = "tip"
#: The slide at the base that carries the branch's axial compliance.
AXIAL_JOINT = f"{ROD_NAME}_axial"


@dataclass(frozen=True)
class BranchGeometry:
    """Discretisation of the branch (node 0 at the base, the last node at the free tip)."""

    ds_m: float  # segment length [m]
    n_vertices: int  # nodes, base to free tip inclusive (segments + 1)
    grasp_vertex: int  # index of the node at the grasp arc length L
    mass_kg: float  # total rod mass [kg]

    @property
    def n_segments(self) -> int:
        return self.n_vertices - 1

    @property
    def arc_length_m(self) -> np.ndarray:
        """Arc length of every node from the base (n_vertices,) [m]."""
        return self.ds_m * np.arange(self.n_vertices)


@dataclass(frozen=True)
class RodMass:
    """A lumped mass on the chain (a leaf, flower or fruit), fixed to one segment."""

    segment: int  # the segment that carries it
    pos_in_segment_m: np.ndarray  # (3,) its centre in that segment's frame [m]
    mass_kg: float
    radius_m: float  # of the sphere drawn for it [m]


@dataclass(frozen=True)
class RodSections:
    """What varies along the chain: each segment's radius and each node's stiffness, and lumped masses.

    A uniform rod's is :func:`uniform_sections`; a branch file's, :mod:`branchbench.sim.branch_compile`.
    """

    radius_m: np.ndarray  # (n_segments,) each segment's cylinder radius [m] (its mass and its look)
    density_kg_m3: float  # of the segments' wood [kg/m^3]
    bending_n_m_rad: np.ndarray  # (n_segments,) each node's bend-x and bend-y hinge stiffness [N m/rad]
    twist_n_m_rad: np.ndarray  # (n_segments,) each node's twist hinge stiffness [N m/rad]
    axial_n_m: float  # the base slide's stiffness, the branch's E A / L to the grasp point [N/m]
    masses: tuple[RodMass, ...] = ()


def uniform_sections(branch: BranchConfig, geometry: BranchGeometry) -> RodSections:
    """The sections of the config's uniform rod (radius ``branch.radius_m`` all along, no masses)."""
    kb, kt = node_stiffness(branch, geometry)
    radius = np.full(geometry.n_segments, branch.radius_m)
    return RodSections(radius, branch.density_kg_m3, kb, kt, axial_stiffness(branch))


def branch_geometry(branch: BranchConfig) -> BranchGeometry:
    """Node layout: ``segments`` segments up to the grasp point, then segments as long to the free tip."""
    ds = branch.grasp_arc_length_m / branch.segments
    n_tip = max(1, round(branch.tip_length_m / ds)) if branch.tip_length_m > 0 else 0
    n = branch.segments + 1 + n_tip
    length = ds * (n - 1)
    mass = branch.density_kg_m3 * math.pi * branch.radius_m**2 * length
    return BranchGeometry(ds, n, branch.segments, mass)


def rod_vertices_on_curve(
    points_in_base: np.ndarray, geometry: BranchGeometry, grasp_arc_length_m: float
) -> np.ndarray:
    """Rod nodes (n_vertices, 3) [m] on a curve from the base to the grasp point (K, 3) [m].

    Nodes up to the grasp arc length L are placed at their arc length along the curve (its polyline length
    is rescaled to L); the grasp node sits exactly on the curve's end; beyond it the free tip continues
    straight along the end tangent.
    """
    pts = np.asarray(points_in_base, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    L = grasp_arc_length_m
    s_curve = np.concatenate([[0.0], np.cumsum(seg)]) * (L / max(float(seg.sum()), 1e-12))
    s_v = geometry.arc_length_m
    inside = s_v <= L
    out = np.empty((len(s_v), 3))
    for k in range(3):
        out[inside, k] = np.interp(s_v[inside], s_curve, pts[:, k])
    out[geometry.grasp_vertex] = pts[-1]
    tangent = pts[-1] - pts[-2]
    tangent /= np.linalg.norm(tangent)
    out[~inside] = pts[-1] + (s_v[~inside] - L)[:, None] * tangent
    return out


def segment_frames(vertices_in_base: np.ndarray) -> np.ndarray:
    """Each segment's frame (n_segments, 3, 3): z along its chord, x transported without twist from the
    base (the first x is the base frame's x made perpendicular to the first chord)."""
    v = np.asarray(vertices_in_base, dtype=float)
    chords = np.diff(v, axis=0)
    frames = np.empty((len(chords), 3, 3))
    x = np.array([1.0, 0.0, 0.0])
    for i, c in enumerate(chords):
        t = c / np.linalg.norm(c)
        x = x - (x @ t) * t
        if np.linalg.norm(x) < 1e-9:  # a first chord along x: start from y instead
            x = np.array([0.0, 1.0, 0.0]) - t[1] * t
        x = x / np.linalg.norm(x)
        frames[i] = np.column_stack([x, np.cross(t, x), t])
    return frames


def node_stiffness(branch: BranchConfig, geometry: BranchGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Bending and twist stiffness of every node's hinges (n_segments,) each [N m/rad].

    ``1 / k = ∫ ds / (E I)`` (or ``G J``) over the node's share of the branch: half a segment either side,
    the base node only above it, the last node up to the free tip; so the chain's total compliance is the
    continuum's (module docstring).
    """
    n, ds = geometry.n_segments, geometry.ds_m
    cover = np.full(n, ds)
    cover[0] = ds / 2.0
    if n > 1:
        cover[-1] = 1.5 * ds
    else:
        cover[0] = ds
    r = branch.radius_m
    EI = branch.youngs_modulus_pa * math.pi * r**4 / 4.0
    GJ = branch.shear_modulus_pa * math.pi * r**4 / 2.0
    return EI / cover, GJ / cover


def axial_stiffness(branch: BranchConfig) -> float:
    """The branch's axial stiffness E A / L between its base and the grasp point [N/m]."""
    return branch.youngs_modulus_pa * math.pi * branch.radius_m**2 / branch.grasp_arc_length_m


def branch_xml(
    branch: BranchConfig, base_in_base_m: np.ndarray, rest_vertices_in_base: np.ndarray | None = None
) -> str:
    """The config's uniform rod as MJCF (:func:`chain_xml`), compiled in ``rest_vertices_in_base``
    (n_vertices, 3) [m] (the stress-free shape; its first chord must start at the base), straight and
    vertical from ``base_in_base_m`` when None.

    Raises:
        SimulationError: the rest shape does not have the chain's nodes, or two nodes coincide.
    """
    geo = branch_geometry(branch)
    base = np.asarray(base_in_base_m, dtype=float)
    if rest_vertices_in_base is None:
        verts = base + np.column_stack([np.zeros((geo.n_vertices, 2)), geo.arc_length_m])
    else:
        verts = np.asarray(rest_vertices_in_base, dtype=float)
    return chain_xml(geo, uniform_sections(branch, geo), verts, branch.damping)


def chain_xml(geo: BranchGeometry, sections: RodSections, verts: np.ndarray, damping: float) -> str:
    """The chain as MJCF: nested segment bodies ``rod_i`` with hinges ``rod_bx_i``, ``rod_by_i``,
    ``rod_tz_i``, a site ``v{i}`` at every node, ``grasp_point`` at the grasp node and ``tip`` at the end,
    compiled stress-free on ``verts`` (n_vertices, 3) [m]; ``damping`` [s] is Rayleigh's (module docstring).

    Raises:
        SimulationError: the rest shape does not have the chain's nodes, or two nodes coincide.
    """
    if verts.shape != (geo.n_vertices, 3):
        raise SimulationError(f"rest shape has {verts.shape} nodes, the rod {geo.n_vertices}")
    if (np.linalg.norm(np.diff(verts, axis=0), axis=1) < 1e-9).any():
        raise SimulationError("rest shape has two coincident nodes")
    frames = segment_frames(verts)
    opened = []
    for i in range(geo.n_segments):
        opened.append(_segment_xml(sections, damping, geo, verts, frames, i))
    return "<mujoco><worldbody>" + "".join(opened) + "</body>" * geo.n_segments + "</worldbody></mujoco>"


def _segment_xml(
    sections: RodSections,
    c: float,
    geo: BranchGeometry,
    verts: np.ndarray,
    frames: np.ndarray,
    i: int,
) -> str:
    """Segment ``i``'s body, opened (its children go inside), placed in its parent's frame; ``c`` is the
    Rayleigh damping [s]."""
    if i == 0:
        pos, rot = verts[0], frames[0]
    else:
        pos, rot = frames[i - 1].T @ (verts[i] - verts[i - 1]), frames[i - 1].T @ frames[i]
    w, x, y, z = _wxyz(rot)
    length = float(np.linalg.norm(verts[i + 1] - verts[i]))
    kb, kt = sections.bending_n_m_rad[i], sections.twist_n_m_rad[i]
    joints = "".join(
        f'<joint name="{name}" type="hinge" axis="{axis}" stiffness="{k:.12g}" damping="{c * k:.12g}"/>'
        for name, axis, k in zip(hinge_names(i), ("1 0 0", "0 1 0", "0 0 1"), (kb, kb, kt), strict=True)
    )
    if i == 0:
        ka = sections.axial_n_m
        joints = (
            f'<joint name="{AXIAL_JOINT}" type="slide" axis="0 0 1" stiffness="{ka:.12g}" '
            f'damping="{c * ka:.12g}"/>' + joints
        )
    sites = f'<site name="v{i}" size="0.004" group="3"/>'
    if i == geo.grasp_vertex:
        sites += f'<site name="{ROD_GRASP_SITE}" size="0.006" group="3"/>'
    if i == geo.n_segments - 1:
        end = f'pos="0 0 {length:.12g}"'
        sites += f'<site name="{ROD_TIP_SITE}" {end} size="0.004" group="3"/>'
        if geo.grasp_vertex == geo.n_segments:
            sites += f'<site name="{ROD_GRASP_SITE}" {end} size="0.006" group="3"/>'
    geom = (
        f'<geom type="cylinder" fromto="0 0 0 0 0 {length:.12g}" size="{sections.radius_m[i]:.12g}" '
        f'density="{sections.density_kg_m3:.12g}" contype="0" conaffinity="0" rgba="0.45 0.3 0.15 1"/>'
    )
    geom += "".join(_mass_xml(m) for m in sections.masses if m.segment == i)
    return (
        f'<body name="{ROD_NAME}_{i}" pos="{pos[0]:.12g} {pos[1]:.12g} {pos[2]:.12g}" '
        f'quat="{w:.12g} {x:.12g} {y:.12g} {z:.12g}">{joints}{geom}{sites}'
    )


def _mass_xml(m: RodMass) -> str:
    """A lumped mass: a sphere of its mass at its place in the segment (inertia of a solid sphere)."""
    p = m.pos_in_segment_m
    return (
        f'<geom type="sphere" pos="{p[0]:.12g} {p[1]:.12g} {p[2]:.12g}" size="{m.radius_m:.12g}" '
        f'mass="{m.mass_kg:.12g}" contype="0" conaffinity="0" rgba="0.8 0.2 0.3 1"/>'
    )


def hinge_names(i: int) -> tuple[str, str, str]:
    """The names of node ``i``'s hinges: bend about x, bend about y, twist about z."""
    return f"{ROD_NAME}_bx_{i}", f"{ROD_NAME}_by_{i}", f"{ROD_NAME}_tz_{i}"


def _wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(w), float(x), float(y), float(z)


def node_positions(data: mujoco.MjData, segment_body: np.ndarray, tip_site: int) -> np.ndarray:
    """The chain's nodes now (n_vertices, 3) [m]: each segment's origin, then the free tip."""
    return np.vstack([data.xpos[segment_body], data.site_xpos[tip_site][None]])


def hinge_angles_on_curve(compiled_frames: np.ndarray, target_vertices_in_base: np.ndarray) -> np.ndarray:
    """Hinge angles (n_segments, 3) [rad] that put a chain compiled with ``compiled_frames`` on the target
    nodes: each node's relative rotation, as intrinsic x-y-z angles (the hinges' order in a body)."""
    target = segment_frames(target_vertices_in_base)
    angles = np.empty((len(target), 3))
    for i in range(len(target)):
        if i == 0:
            rel = compiled_frames[0].T @ target[0]
        else:
            compiled_rel = compiled_frames[i - 1].T @ compiled_frames[i]
            rel = compiled_rel.T @ (target[i - 1].T @ target[i])
        angles[i] = Rotation.from_matrix(rel).as_euler("XYZ")
    return angles
