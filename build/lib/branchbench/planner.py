"""Constrained RRT* over the grasp-point position (paper section IV-C/D, Algorithm 1) and its three variants.

The planner grows an RRT* tree in task space: sample, nearest node, steer by ``step_m`` (the paper's dq),
validity check of the new node and its edges (at ``edge_resolution_m``), cheapest parent among the nodes
within ``neighbour_radius_m`` (r), rewire those neighbours through the new node when that is cheaper
(propagating the cost change to their descendants), until a node lies in the goal ball of radius
``goal_radius_m`` (R). With ``refine_iterations = refine_time_s = 0`` (the paper's code and
``configs/paper.toml``) the first path that reaches the goal region is returned unrefined; otherwise the
search goes on for that many iterations / seconds after the first solution and returns the cheapest goal
node's path. The best cost never increases (costs only drop in RRT*); :attr:`Plan.cost_history` records it.

Variants (``planner.variant``):

* ``baseline``: plain RRT* in the workspace box (the paper's Fig. 3a); no branch knowledge.
* ``informed``: samples, nodes and edges must lie in the set the branch can physically reach,
  ``|q - base| <= L`` and ``q_z >= base_z``, intersected with the box, and in the safety map's SAFE zone
  (the paper's Fig. 3b). The paper's Eq. (6) as printed is a sphere of radius h (the grasp height) centred at
  the grasp point; an inextensible branch clamped at its base can only put its grasp point within its arc
  length L of the base and, clamped upright, above it, so that is the constraint implemented here.
  Samples are drawn from that set (box samples are filtered with one vectorized map lookup per batch).
* ``force-aware``: informed, plus :meth:`Planner.replan`: each new node within ``penalty_radius_m`` (r') of
  an earlier failed path zeta gets ``c = 1 / (min dist(q, zeta) + penalty_epsilon_m)`` added to its cost
  (paper Eq. 8), summed over all failed paths, so choose-parent and rewiring route the new path away from
  the old ones. A replan starts at the current grasp position and orientation and may end anywhere in the
  goal region.

Leaving an infeasible start. The start (and a replan's current state, which is often where the force got
high) is accepted whatever its zone. If it is not feasible, the tree may leave it only "downhill": every
point is scored with ``m(p)``, 0 in the feasible set and otherwise its distance to the nearest feasible point
(a grid of feasible points at ``exit_grid_m``, built once per planner when first needed; for ``baseline``,
the exact distance to the box). A node that is not feasible is accepted only if it is not RISKY and
``m(node) < m(parent)`` (strictly nearer the safe zone than its parent); edge samples must have
``m <= m(edge start)`` and may be RISKY only on an edge out of a RISKY node (that is, the start). A tree
grown from a feasible start therefore never leaves the feasible set, and one grown from a caution start
never goes deeper into caution and never enters a risky zone.

Edges and waypoints. Every edge is checked at points no more than ``edge_resolution_m`` apart that include,
bit for bit, the waypoints the edge will carry (``waypoint_spacing_m``; see :func:`edge_check_points`), so
every waypoint of a plan has been checked. Plans keep the tree's vertices (no corner cutting) and get their
orientations by SLERP from the start to the goal quaternion by arc-length fraction.

Speed (no structure is rebuilt per iteration): node positions live in a preallocated numpy array (grown by
doubling when a wall-time budget is used) mirrored in Python lists for scalar access; costs, parents and
children are Python lists. Neighbours come from a spatial hash of cell size r, filled once the tree has
``_SCAN_BELOW`` nodes (exact for radius-r queries: every node within r of a point lies in its 27 cells, so
the nearest node found there is the true nearest as soon as it is within r; otherwise, and for small trees,
a vectorized scan of the live prefix). Scalar 3-vector arithmetic uses Python floats, which beat numpy
calls on tiny arrays. The convex part of the constraints (box, reach ball, half-space) holds on an edge
when it holds at both ends; zone checks are vectorized over all check points of all candidate edges.
Random numbers come in batches of fixed, doubling sizes, so the same config and ``numpy.random.Generator``
seed give the same plan, bit for bit, as long as no wall-time budget (``refine_time_s``, ``max_time_s``)
cuts the search.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

import numpy as np

from branchbench.config import ExperimentConfig, PlannerConfig
from branchbench.errors import NoPlanError
from branchbench.orientation import slerp_along_path

Variant = Literal["baseline", "informed", "force-aware"]
VARIANTS: tuple[str, ...] = ("baseline", "informed", "force-aware")

# Zone codes of branchbench.safety_map.Zone (an IntEnum); repeated here so the planner does not import the
# map (and its CasADi model) just to compare integers.
SAFE, CAUTION, RISKY = 0, 1, 2

#: Largest and first batch of random draws. Part of the random stream's definition: changing them changes
#: every plan.
SAMPLE_BATCH = 256
_FIRST_BATCH = 32

#: Below this many nodes the nearest-node query scans the live prefix directly (cheaper than hashing).
_SCAN_BELOW = 128

#: Points per axis of the goal-ball probe used to decide up front that the goal region is infeasible.
_GOAL_PROBE_POINTS = 9

_OFF = 1 << 10  # grid index offset: keeps cell indices positive for |p| < 1000 cells
_SHIFT = 1 << 11  # cell index range per axis in the packed key
#: Packed-key offsets of a cell's 27 neighbours (itself included).
_EMPTY: list = []  # shared, never mutated: "no neighbours known yet"
_CELL_OFFSETS = tuple(
    (a * _SHIFT + b) * _SHIFT + c for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
)


class ZoneLookup(Protocol):
    """What the planner needs from :class:`branchbench.safety_map.SafetyMap`."""

    def zone_of(self, points_in_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Zones (n,) int8 (0 safe, 1 caution, 2 risky; out of reach is risky) and tip force / EI (n, 3)."""
        ...


class GraspState(Protocol):
    """The current grasp pose a replan starts from (e.g. the simulation's ``FollowResult``)."""

    @property
    def p_grasp_in_base(self) -> np.ndarray:
        """Grasp-point position (3,) [m]."""
        ...

    @property
    def quat_xyzw(self) -> np.ndarray:
        """Gripper orientation, quaternion x, y, z, w (4,)."""
        ...


def _frozen(a: Any, dtype: Any = float) -> np.ndarray:
    out = np.array(a, dtype=dtype)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Plan:
    """A planned path of the grasp point with gripper orientations. Arrays are read-only.

    Attributes:
        variant: Planner variant that produced it.
        p_grasp_in_base: (n, 3) waypoints of the grasp point [m], every tree edge resampled at no more
            than ``waypoint_spacing_m`` (tree vertices kept, so no corner is cut).
        quat_xyzw: (n, 4) gripper orientations, SLERP from the start to the goal orientation by
            arc-length fraction.
        path_nodes_in_base: (k, 3) the tree vertices of the path, start first [m].
        start_in_base: (3,) start of the search [m].
        goal_in_base: (3,) centre of the goal region [m].
        goal_radius_m: Goal region radius R [m].
        cost: Tree cost of the path to the goal-region node: length plus any penalties [m + 1/m]
            (a final segment to the goal centre, ``finish_at_goal_center``, is not a tree edge).
        length_m: Length of the path [m].
        iterations: RRT* iterations run (samples drawn).
        nodes: Tree size at the end.
        first_solution_iteration: Iteration at which the goal region was first reached.
        first_solution_time_s: Wall time to the first solution [s].
        wall_time_s: Wall time of the whole search [s].
        cost_history: (m, 2) rows (iteration, best cost so far), one per improvement; non-increasing.
        tree_in_base: (nodes, 3) all tree nodes [m] (for figures).
        tree_parent: (nodes,) parent index of each node, -1 for the root.
        failed_paths: Number of failed paths whose penalty shaped this plan.
    """

    variant: str
    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray
    path_nodes_in_base: np.ndarray
    start_in_base: np.ndarray
    goal_in_base: np.ndarray
    goal_radius_m: float
    cost: float
    length_m: float
    iterations: int
    nodes: int
    first_solution_iteration: int
    first_solution_time_s: float
    wall_time_s: float
    cost_history: np.ndarray
    tree_in_base: np.ndarray
    tree_parent: np.ndarray
    failed_paths: int = 0

    @property
    def goal_offset_m(self) -> float:
        """Distance from the path's end to the goal centre [m]."""
        return float(np.linalg.norm(self.p_grasp_in_base[-1] - self.goal_in_base))

    def meta(self) -> dict[str, Any]:
        """JSON-ready facts of the search (for a plan file's ``meta``; the caller adds seed and config)."""
        return {
            "variant": self.variant,
            "start": self.start_in_base.tolist(),
            "goal": self.goal_in_base.tolist(),
            "goal_radius": self.goal_radius_m,
            "goal_offset_m": self.goal_offset_m,
            "iterations": self.iterations,
            "nodes": self.nodes,
            "first_solution_iteration": self.first_solution_iteration,
            "path_length_m": self.length_m,
            "path_cost": self.cost,
            "path_vertices": int(self.path_nodes_in_base.shape[0]),
            "waypoints": int(self.p_grasp_in_base.shape[0]),
            "failed_paths": self.failed_paths,
            "planning_wall_time_s": self.wall_time_s,
        }


@dataclass(frozen=True)
class _Search:
    nodes: np.ndarray  # (n, 3) [m]
    parent: np.ndarray  # (n,)
    cost: np.ndarray  # (n,)
    goal_node: int
    iterations: int
    first_iteration: int
    first_time_s: float
    wall_time_s: float
    history: list[tuple[int, float]]


class _Penalty:
    """Eq. 8 summed over failed paths: sum_k 1 / (min_i |q - zeta_k,i| + eps) for zeta_k within r'."""

    def __init__(self, failed_paths: Sequence[np.ndarray], radius_m: float, epsilon_m: float) -> None:
        paths = [np.asarray(z, dtype=float).reshape(-1, 3) for z in failed_paths]
        paths = [z for z in paths if z.shape[0] > 0]
        self.count = len(paths)
        self.radius_m = radius_m
        self.epsilon_m = epsilon_m
        if paths:
            self.points = np.concatenate(paths)  # (M, 3) [m]
            self.starts = np.cumsum([0] + [z.shape[0] for z in paths[:-1]])  # (K,) first index of each path
            self.lo = self.points.min(axis=0) - radius_m
            self.hi = self.points.max(axis=0) + radius_m

    def __call__(self, x: float, y: float, z: float) -> float:
        if self.count == 0:
            return 0.0
        lo, hi = self.lo, self.hi
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
            return 0.0
        d = self.points - (x, y, z)
        d2 = np.einsum("ij,ij->i", d, d)
        dmin = np.sqrt(np.minimum.reduceat(d2, self.starts))  # (K,) [m]
        near = dmin <= self.radius_m
        return float((1.0 / (dmin[near] + self.epsilon_m)).sum()) if near.any() else 0.0


class Planner:
    """RRT* for one goal, built once and reused for plans and replans.

    Args:
        cfg: Planner settings.
        goal_in_base: Centre of the goal region (3,) [m].
        quat_goal_xyzw: Gripper orientation at the goal.
        branch_base_in_base_m: Clamped base of the branch (3,) [m] (reach constraint of informed variants).
        grasp_arc_length_m: Arc length L from the base to the grasp point [m].
        safety_map: Zone lookup; required by ``informed`` and ``force-aware``, unused by ``baseline``.
        variant: Overrides ``cfg.variant``.

    Raises:
        ValueError: an informed variant without a safety map, or malformed vectors.
    """

    def __init__(
        self,
        cfg: PlannerConfig,
        *,
        goal_in_base: Sequence[float] | np.ndarray,
        quat_goal_xyzw: Sequence[float] | np.ndarray,
        branch_base_in_base_m: Sequence[float] | np.ndarray,
        grasp_arc_length_m: float,
        safety_map: ZoneLookup | None = None,
        variant: Variant | None = None,
    ) -> None:
        self.cfg = cfg
        self.variant: str = variant or cfg.variant
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown planner variant {self.variant!r} (valid: {', '.join(VARIANTS)})")
        self.zone_aware = self.variant != "baseline"
        if self.zone_aware and safety_map is None:
            raise ValueError(f"planner variant {self.variant!r} needs a safety map")
        self.safety_map = safety_map
        self.goal_in_base = _vec(goal_in_base, 3, "goal_in_base")
        self.quat_goal_xyzw = _vec(quat_goal_xyzw, 4, "quat_goal_xyzw")
        self.branch_base_in_base_m = _vec(branch_base_in_base_m, 3, "branch_base_in_base_m")
        if not grasp_arc_length_m > 0:
            raise ValueError("grasp_arc_length_m must be positive")
        self.grasp_arc_length_m = float(grasp_arc_length_m)
        self.lo = np.array(cfg.workspace_min_m, dtype=float)
        self.hi = np.array(cfg.workspace_max_m, dtype=float)
        # Plain floats for the per-node scalar tests (numpy scalar access is slower).
        self._box = (*self.lo.tolist(), *self.hi.tolist())
        self._reach = (*self.branch_base_in_base_m.tolist(), self.grasp_arc_length_m**2)
        self._safe_points_tree: Any = None  # scipy cKDTree of feasible grid points, built on first need
        self._goal_problem: str | None = None
        self._goal_checked = False

    @classmethod
    def from_config(
        cls,
        cfg: ExperimentConfig,
        safety_map: ZoneLookup | None = None,
        *,
        goal_in_base: Sequence[float] | np.ndarray | None = None,
        variant: Variant | None = None,
    ) -> Planner:
        """A planner for the experiment's goal (``campaign.goal_m`` unless given) and branch."""
        return cls(
            cfg.planner,
            goal_in_base=cfg.campaign.goal_m if goal_in_base is None else goal_in_base,
            # Per-start goal orientations come with each plan() call (branchbench.task); this is the fallback.
            quat_goal_xyzw=cfg.campaign.goal_quat_xyzw
            or cfg.campaign.start_quat_xyzw
            or (0.0, 0.0, 0.0, 1.0),
            branch_base_in_base_m=cfg.scene.branch_base_in_base_m,
            grasp_arc_length_m=cfg.branch.grasp_arc_length_m,
            safety_map=safety_map,
            variant=variant,
        )

    # ------------------------------------------------------------------ constraints

    def feasible(self, points_in_base: np.ndarray) -> np.ndarray:
        """Whether points lie in the variant's feasible set (box; plus reach, above base and SAFE).

        Args:
            points_in_base: (n, 3) [m].

        Returns:
            (n,) bool.
        """
        p = np.asarray(points_in_base, dtype=float).reshape(-1, 3)
        ok = np.all((p >= self.lo) & (p <= self.hi), axis=1)
        if self.zone_aware:
            rel = p - self.branch_base_in_base_m
            ok &= np.einsum("ij,ij->i", rel, rel) <= self.grasp_arc_length_m**2
            ok &= rel[:, 2] >= 0.0
            if ok.any():
                zones = self._zones(p[ok])
                ok[ok] = zones == SAFE
        return ok

    def _zones(self, p: np.ndarray) -> np.ndarray:
        assert self.safety_map is not None
        zones_only = getattr(self.safety_map, "zones_of", None)  # skips the force interpolation
        if zones_only is not None:
            return np.asarray(zones_only(p))
        zones, _ = self.safety_map.zone_of(p)
        return np.asarray(zones)

    def _convex_ok(self, x: float, y: float, z: float) -> bool:
        x0, y0, z0, x1, y1, z1 = self._box
        if not (x0 <= x <= x1 and y0 <= y <= y1 and z0 <= z <= z1):
            return False
        if self.zone_aware:
            bx, by, bz, l2 = self._reach
            dx, dy, dz = x - bx, y - by, z - bz
            return dz >= 0.0 and dx * dx + dy * dy + dz * dz <= l2
        return True

    def exit_measure(self, points_in_base: np.ndarray) -> np.ndarray:
        """``m(p)``: 0 in the feasible set, else the distance to the nearest feasible point [m].

        For ``baseline`` the exact distance to the box; for informed variants the distance to the nearest
        point of a feasible grid of spacing ``exit_grid_m`` (built once, on first use).
        """
        p = np.asarray(points_in_base, dtype=float).reshape(-1, 3)
        feas = self.feasible(p)
        out = np.zeros(p.shape[0])
        if feas.all():
            return out
        if not self.zone_aware:
            gap = np.maximum(np.maximum(self.lo - p, p - self.hi), 0.0)
            out[~feas] = np.linalg.norm(gap[~feas], axis=1)
            return out
        tree = self._feasible_grid_tree()
        d, _ = tree.query(p[~feas])
        # A point just outside the feasible set is at least a hair away from it, even when a grid point
        # is nearer than the grid spacing: keep m > 0 there so "strictly decreasing" stays meaningful.
        out[~feas] = np.maximum(d, 1e-9)
        return out

    def _feasible_grid_tree(self) -> Any:
        if self._safe_points_tree is None:
            from scipy.spatial import cKDTree

            h = self.cfg.exit_grid_m
            axes = [np.arange(lo, hi + 0.5 * h, h) for lo, hi in zip(self.lo, self.hi, strict=True)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            pts = grid[self.feasible(grid)]
            if pts.shape[0] == 0:
                raise NoPlanError(
                    f"planner: no feasible ({self.variant}) point in the workspace box at {h} m resolution"
                )
            self._safe_points_tree = cKDTree(pts)
        return self._safe_points_tree

    def _check_goal(self) -> None:
        """Raise NoPlanError at once when the goal region cannot contain a feasible node."""
        if not self._goal_checked:
            self._goal_problem = self._goal_region_problem()
            self._goal_checked = True
        if self._goal_problem:
            raise NoPlanError(self._goal_problem)

    def _goal_region_problem(self) -> str | None:
        g, big_r = self.goal_in_base, self.cfg.goal_radius_m
        where = f"goal {np.round(g, 4).tolist()} (R = {big_r} m)"
        gap = float(np.linalg.norm(np.maximum(np.maximum(self.lo - g, g - self.hi), 0.0)))
        if gap > big_r:
            return f"no plan: {where} lies {gap:.3f} m outside the workspace box"
        if self.zone_aware:
            dist = float(np.linalg.norm(g - self.branch_base_in_base_m))
            if dist - self.grasp_arc_length_m > big_r:
                return (
                    f"no plan: {where} is out of the branch's reach: {dist:.3f} m from the branch base, "
                    f"arc length L = {self.grasp_arc_length_m} m"
                )
            if g[2] + big_r < self.branch_base_in_base_m[2]:
                return f"no plan: {where} lies below the branch base"
        # Probe the goal ball on a small grid (plus its centre): no feasible probe point means the goal
        # region is (to that resolution) disjoint from the feasible set.
        t = np.linspace(-big_r, big_r, _GOAL_PROBE_POINTS)
        cube = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
        probe = g + np.vstack([np.zeros(3), cube[np.einsum("ij,ij->i", cube, cube) <= big_r**2]])
        if not self.feasible(probe).any():
            return f"no plan: {where}: no point of the goal region is feasible ({self.variant})"
        return None

    # ------------------------------------------------------------------ sampling

    def _samples(self, rng: np.random.Generator) -> Iterator[tuple[float, float, float]]:
        """Endless stream of samples: the goal with probability goal_bias, else uniform in the feasible set.

        Draws come in batches of 4 uniforms per candidate (3 for the point, 1 for the goal-bias coin), the
        first batch small (most plans need only tens of samples) and doubling up to ``SAMPLE_BATCH``.
        """
        lo, span = self.lo, self.hi - self.lo
        x0, y0, z0 = lo.tolist()
        wx, wy, wz = span.tolist()
        goal = (float(self.goal_in_base[0]), float(self.goal_in_base[1]), float(self.goal_in_base[2]))
        bias = self.cfg.goal_bias
        batch = _FIRST_BATCH
        while True:
            u = rng.random((batch, 4))
            if self.zone_aware:
                pts = lo + u[:, :3] * span  # (B, 3) [m]
                keep = self.feasible(pts)
                for (x, y, z), c in zip(pts[keep].tolist(), u[keep, 3].tolist(), strict=True):
                    yield goal if c < bias else (x, y, z)
            else:
                for a, b, c, g in u.tolist():
                    yield goal if g < bias else (x0 + a * wx, y0 + b * wy, z0 + c * wz)
            batch = min(2 * batch, SAMPLE_BATCH)

    # ------------------------------------------------------------------ public API

    def plan(
        self,
        p_start_in_base: Sequence[float] | np.ndarray,
        quat_start_xyzw: Sequence[float] | np.ndarray,
        rng: np.random.Generator,
        *,
        failed_paths: Sequence[np.ndarray] = (),
        refine_iterations: int | None = None,
        finish_at_goal_center: bool | None = None,
        quat_goal_xyzw: Sequence[float] | np.ndarray | None = None,
    ) -> Plan:
        """Plan from a start to the goal region.

        Args:
            p_start_in_base: Start of the grasp point (3,) [m]; accepted whatever its zone.
            quat_start_xyzw: Gripper orientation at the start.
            rng: The only source of randomness.
            failed_paths: Earlier paths (each (m, 3) [m]) whose neighbourhood is penalised (Eq. 8). Used
                by every variant when given; :meth:`replan` is the force-aware entry point.
            refine_iterations: Overrides ``refine_iterations`` of the config.
            finish_at_goal_center: Overrides ``finish_at_goal_center`` of the config.
            quat_goal_xyzw: Gripper orientation at the goal for this plan (default: the planner's).

        Returns:
            The plan.

        Raises:
            NoPlanError: the goal region is out of reach or infeasible (raised at once), or no node reached
                it within ``max_iterations`` / ``max_time_s``.
        """
        refine = refine_iterations
        start = _vec(p_start_in_base, 3, "p_start_in_base")
        q_start = _vec(quat_start_xyzw, 4, "quat_start_xyzw")
        self._check_goal()
        penalty = _Penalty(failed_paths, self.cfg.penalty_radius_m, self.cfg.penalty_epsilon_m)
        s = self._search(start, rng, penalty, self.cfg.refine_iterations if refine is None else refine)
        path = [s.goal_node]
        while s.parent[path[-1]] >= 0:
            path.append(int(s.parent[path[-1]]))
        nodes = s.nodes[path[::-1]]  # (k, 3) [m]
        finish = self.cfg.finish_at_goal_center if finish_at_goal_center is None else finish_at_goal_center
        if finish and self._can_finish_at_centre(nodes[-1]):
            nodes = np.vstack([nodes, self.goal_in_base])  # not a tree node: the tree cost is unchanged
        wps = _resample(nodes, self.cfg.waypoint_spacing_m)
        q_goal = self.quat_goal_xyzw if quat_goal_xyzw is None else _vec(quat_goal_xyzw, 4, "quat_goal_xyzw")
        quats = slerp_along_path(wps, q_start, q_goal)
        return Plan(
            variant=self.variant,
            p_grasp_in_base=_frozen(wps),
            quat_xyzw=_frozen(quats),
            path_nodes_in_base=_frozen(nodes),
            start_in_base=_frozen(start),
            goal_in_base=_frozen(self.goal_in_base),
            goal_radius_m=self.cfg.goal_radius_m,
            cost=float(s.cost[s.goal_node]),
            length_m=float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum()),
            iterations=s.iterations,
            nodes=int(s.nodes.shape[0]),
            first_solution_iteration=s.first_iteration,
            first_solution_time_s=s.first_time_s,
            wall_time_s=s.wall_time_s,
            cost_history=_frozen(np.array(s.history, dtype=float).reshape(-1, 2)),
            tree_in_base=_frozen(s.nodes),
            tree_parent=_frozen(s.parent, dtype=np.int64),
            failed_paths=penalty.count,
        )

    def _can_finish_at_centre(self, p_end: np.ndarray) -> bool:
        """The segment from a feasible path end inside the goal region to the goal centre is feasible."""
        if np.linalg.norm(p_end - self.goal_in_base) < 1e-9 or not self.feasible(p_end[None])[0]:
            return False
        pts = np.vstack([edge_check_points(p_end, self.goal_in_base, self.cfg), self.goal_in_base])
        return bool(self.feasible(pts).all())

    def replan(
        self,
        state: GraspState,
        failed_paths: Sequence[np.ndarray],
        rng: np.random.Generator,
        *,
        quat_goal_xyzw: Sequence[float] | np.ndarray | None = None,
    ) -> Plan:
        """Force-aware replanning: from the current grasp pose, away from all failed paths, to the goal.

        Args:
            state: Current grasp position (3,) [m] and gripper orientation (``p_grasp_in_base``,
                ``quat_xyzw``); accepted whatever its zone.
            failed_paths: All earlier paths that exceeded the force bound, each (m, 3) [m]; their penalties
                add up.
            rng: The only source of randomness.

        Returns:
            The new plan.

        Raises:
            NoPlanError: as :meth:`plan`.
        """
        return self.plan(
            state.p_grasp_in_base,
            state.quat_xyzw,
            rng,
            failed_paths=failed_paths,
            refine_iterations=self.cfg.replan_refine_iterations,
            # A replan may end anywhere in the goal region (paper IV-D): the centre may be where the
            # force is too high.
            finish_at_goal_center=False,
            quat_goal_xyzw=quat_goal_xyzw,
        )

    # ------------------------------------------------------------------ the search

    def _search(
        self, start: np.ndarray, rng: np.random.Generator, penalty: _Penalty, refine_it: int
    ) -> _Search:
        cfg = self.cfg
        t0 = time.perf_counter()
        step, r = cfg.step_m, cfg.neighbour_radius_m
        r2 = r * r
        gx, gy, gz = (float(v) for v in self.goal_in_base)
        goal_r2 = (cfg.goal_radius_m - cfg.goal_margin_m) ** 2  # margin: the servo's final tolerance
        max_it = cfg.max_iterations
        max_time = cfg.max_time_s
        refine_time = cfg.refine_time_s
        timed = max_time is not None or refine_time > 0.0
        use_penalty = penalty.count > 0

        # Node storage: Python lists for scalar access (cheaper than numpy item access), plus one numpy
        # array of positions for vectorized scans, preallocated and grown by doubling.
        cap = min(max_it + 1, 1 << 16) if timed else max_it + 1
        xyz = np.empty((cap, 3))
        sx, sy, sz = (float(v) for v in start)
        xyz[0] = (sx, sy, sz)
        xs, ys, zs = [sx], [sy], [sz]
        cost = [0.0]
        pen = [0.0]  # each node's own Eq. 8 penalty, included in its cost [1/m]
        parent = [-1]
        children: list[list[int]] = [[]]

        # Start feasibility decides the mode: from a feasible start every node and edge must be feasible;
        # otherwise the "downhill" exit rule of the module docstring applies (slower, rare).
        exiting = not self._node_checker(False)(sx, sy, sz)
        measure = np.zeros(cap if exiting else 1)
        zone_start = SAFE
        if exiting:
            measure[0] = float(self.exit_measure(start[None, :])[0])
            if self.zone_aware:
                zone_start = int(self._zones(start[None, :])[0])
        check_edges = exiting or self.zone_aware
        edge_ok = self._edge_checker(exiting, measure, zone_start)
        node_ok = self._node_checker(exiting)

        inv_h = 1.0 / r
        ox, oy, oz = (float(v) for v in self.lo)
        grid: dict[int, list[int]] = {}
        offsets = _CELL_OFFSETS

        def key(x: float, y: float, z: float) -> int:
            return ((int((x - ox) * inv_h + _OFF) * _SHIFT) + int((y - oy) * inv_h + _OFF)) * _SHIFT + int(
                (z - oz) * inv_h + _OFF
            )

        grid_get = grid.get  # filled once the tree reaches _SCAN_BELOW nodes

        def within(x: float, y: float, z: float) -> tuple[list[int], list[float]]:
            """Nodes within r of (x, y, z) and their squared distances: hashed cells (exact for radius r)."""
            k = key(x, y, z)
            idx: list[int] = []
            dd: list[float] = []
            for o in offsets:
                cell = grid_get(k + o)
                if cell:
                    for j in cell:
                        dx, dy, dz = xs[j] - x, ys[j] - y, zs[j] - z
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 <= r2:
                            idx.append(j)
                            dd.append(d2)
            return idx, dd

        n = 1
        it = 0
        first_it = -1
        first_t = math.nan
        best = math.inf
        best_node = -1
        goal_nodes: list[int] = []
        history: list[tuple[int, float]] = []
        samples = self._samples(rng)
        sqrt = math.sqrt
        q_arr = np.empty(3)
        ones3 = np.ones(3)

        while True:
            if first_it < 0:
                if it >= max_it or (max_time is not None and time.perf_counter() - t0 >= max_time):
                    break
            else:
                if it >= max_it:
                    break
                now = time.perf_counter() if timed else 0.0
                if max_time is not None and now - t0 >= max_time:
                    break
                if it - first_it >= refine_it and (not refine_time or now - first_t - t0 >= refine_time):
                    break
            it += 1
            qx, qy, qz = next(samples)

            # Nearest node: among the hashed neighbours when one is within r (then it is the true nearest),
            # else a vectorized scan of the live prefix.
            if n >= _SCAN_BELOW:
                near_idx, near_d2 = within(qx, qy, qz)
            else:
                near_idx = near_d2 = _EMPTY
            if near_idx:
                m = near_d2.index(min(near_d2))
                i_near, dn2 = near_idx[m], near_d2[m]
            else:
                q_arr[0], q_arr[1], q_arr[2] = qx, qy, qz
                d = xyz[:n] - q_arr
                np.multiply(d, d, out=d)
                d2a = d @ ones3  # row sums; matmul has the lowest fixed cost here
                i_near = int(d2a.argmin())
                dn2 = float(d2a[i_near])
            if dn2 <= 0.0:
                continue
            px, py, pz = xs[i_near], ys[i_near], zs[i_near]
            steered = dn2 > step * step
            if steered:
                dn = sqrt(dn2)
                f = step / dn
                qx, qy, qz = px + (qx - px) * f, py + (qy - py) * f, pz + (qz - pz) * f
                near_idx = _EMPTY  # neighbours were of the sample, not of the new node
            if not node_ok(qx, qy, qz):
                continue

            # Neighbours of the new node within r.
            if not near_idx:
                if n >= _SCAN_BELOW:
                    near_idx, near_d2 = within(qx, qy, qz)
                else:
                    # Small tree: reuse the scan of the sample. A node within r of the new node is within
                    # dn - step + r of the sample (triangle inequality); test those few exactly.
                    lim = dn - step + r if steered else r
                    lim2 = lim * lim
                    near_idx, near_d2 = [], []
                    for j in (d2a <= lim2).nonzero()[0].tolist():
                        dx, dy, dz = xs[j] - qx, ys[j] - qy, zs[j] - qz
                        dj2 = dx * dx + dy * dy + dz * dz
                        if dj2 <= r2:
                            near_idx.append(j)
                            near_d2.append(dj2)
                if not near_idx:  # the nearest node is within step <= r: only by rounding
                    near_idx, near_d2 = [i_near], [dn2]
            near_d = list(map(sqrt, near_d2))

            # Choose parent: the cheapest neighbour whose edge is valid (edges checked in cost order).
            via = [cost[j] + dj for j, dj in zip(near_idx, near_d)]  # noqa: B905 (equal by construction)
            if check_edges:
                order = sorted(range(len(via)), key=via.__getitem__)
                ok = edge_ok(xyz, np.array([near_idx[o] for o in order]), qx, qy, qz, True)
                if not ok.any():
                    continue
                k = order[int(ok.argmax())]
            else:
                k = via.index(min(via))
            i_par = near_idx[k]
            p_new = penalty(qx, qy, qz) if use_penalty else 0.0  # Eq. 8: the node's own, parent-free
            c_new = via[k] + p_new

            if n == cap:
                cap *= 2
                xyz = _grow(xyz, cap)
                measure = _grow(measure, cap)
                edge_ok = self._edge_checker(exiting, measure, zone_start)
            new = n
            xyz[new] = (qx, qy, qz)
            xs.append(qx)
            ys.append(qy)
            zs.append(qz)
            cost.append(c_new)
            pen.append(p_new)
            parent.append(i_par)
            children.append([])
            children[i_par].append(new)
            if exiting:
                measure[new] = float(self.exit_measure(np.array([[qx, qy, qz]]))[0])
            n += 1
            if n > _SCAN_BELOW:
                kk = key(qx, qy, qz)
                cell = grid_get(kk)
                if cell is None:
                    grid[kk] = [new]
                else:
                    cell.append(new)
            elif n == _SCAN_BELOW:  # from now on neighbours come from the hash: fill it once
                for j in range(n):
                    grid.setdefault(key(xs[j], ys[j], zs[j]), []).append(j)

            # Rewire: neighbours that get cheaper through the new node. A node's cost is its path cost plus
            # its own penalty, which does not depend on the parent: it is kept through a rewire.
            cand = [
                (j, c_new + dj + pen[j])
                for j, dj in zip(near_idx, near_d, strict=True)
                if j != i_par and c_new + dj + pen[j] < cost[j] - 1e-12
            ]
            if cand:
                if check_edges:
                    okr = edge_ok(xyz, np.array([j for j, _ in cand]), qx, qy, qz, False).tolist()
                    cand = [c for c, o in zip(cand, okr, strict=True) if o]
                for j, c_j in cand:
                    # Re-read the cost: rewiring an ancestor earlier in this loop may have lowered it.
                    g = cost[j] - c_j
                    if g <= 1e-12:
                        continue
                    children[parent[j]].remove(j)
                    children[new].append(j)
                    parent[j] = new
                    stack = [j]
                    while stack:
                        kd = stack.pop()
                        cost[kd] -= g
                        stack.extend(children[kd])

            dgx, dgy, dgz = qx - gx, qy - gy, qz - gz
            if dgx * dgx + dgy * dgy + dgz * dgz <= goal_r2:
                goal_nodes.append(new)
                if first_it < 0:
                    first_it = it
                    first_t = time.perf_counter() - t0
            if goal_nodes:
                c = min(cost[g] for g in goal_nodes)
                if c < best:
                    best = c
                    best_node = next(g for g in goal_nodes if cost[g] == c)
                    history.append((it, c))

        wall = time.perf_counter() - t0
        if best_node < 0:
            why = "iterations" if it >= max_it else f"iterations ({max_time} s budget)"
            raise NoPlanError(
                f"no plan ({self.variant}): the goal region (R = {cfg.goal_radius_m} m) was not reached in "
                f"{it} {why}; tree of {n} nodes"
            )
        return _Search(
            nodes=xyz[:n].copy(),
            parent=np.array(parent, dtype=np.int64),
            cost=np.array(cost),
            goal_node=best_node,
            iterations=it,
            first_iteration=first_it,
            first_time_s=first_t,
            wall_time_s=wall,
            history=history,
        )

    def _node_checker(self, exiting: bool) -> Callable[[float, float, float], bool]:
        """Node test independent of the parent: feasible (or, when exiting, anything but RISKY)."""
        if not exiting:
            if not self.zone_aware:
                return self._convex_ok

            zone_code = getattr(self.safety_map, "zone_code", None)
            if zone_code is None:  # a lookup without the scalar fast path

                def zone_code(p: tuple[float, float, float]) -> int:
                    return int(self._zones(np.array([p]))[0])

            def ok(x: float, y: float, z: float) -> bool:
                return self._convex_ok(x, y, z) and zone_code((x, y, z)) == SAFE

            return ok
        if not self.zone_aware:
            return lambda x, y, z: True

        def ok_exit(x: float, y: float, z: float) -> bool:
            return int(self._zones(np.array([[x, y, z]]))[0]) != RISKY or bool(
                self.feasible(np.array([[x, y, z]]))[0]
            )

        return ok_exit

    def _edge_checker(
        self, exiting: bool, measure: np.ndarray, zone_start: int
    ) -> Callable[[np.ndarray, np.ndarray, float, float, float, bool], np.ndarray]:
        """Edge test ``(xyz, a, x, y, z, b_is_child) -> (k,) bool`` between tree nodes ``a`` (k,) and point b.

        ``b_is_child`` says the edges run a -> b (choose parent) rather than b -> a (rewire, b being the new
        node). Edges are sampled from parent to child exactly where :func:`edge_check_points` puts them.
        """
        spacing, res = self.cfg.waypoint_spacing_m, self.cfg.edge_resolution_m
        if not exiting:
            if not self.zone_aware:
                # Box: convex, and both end points are in it, so the whole segment is.
                return lambda xyz, a, x, y, z, b_is_child: np.ones(a.shape[0], dtype=bool)

            def ok(
                xyz: np.ndarray, a: np.ndarray, x: float, y: float, z: float, b_is_child: bool
            ) -> np.ndarray:
                # Reach ball, half-space and box are convex and hold at both ends; only zones can change
                # along an edge: check its interior samples.
                b = np.array([[x, y, z]])
                src, dst = (xyz[a], b) if b_is_child else (b, xyz[a])
                pts = _edge_points(src, dst, spacing, res)  # (M, k, 3)
                if pts.shape[0] == 0:
                    return np.ones(a.shape[0], dtype=bool)
                zones = self._zones(pts.reshape(-1, 3)).reshape(pts.shape[:2])
                return np.all(zones == SAFE, axis=0)

            return ok

        def ok_exit(
            xyz: np.ndarray, a: np.ndarray, x: float, y: float, z: float, b_is_child: bool
        ) -> np.ndarray:
            b = np.array([[x, y, z]])
            k = a.shape[0]
            if b_is_child:
                src, dst = xyz[a], np.repeat(b, k, axis=0)
                m_src = measure[a]
                src_risky = (a == 0) & (zone_start == RISKY)
            else:
                src, dst = np.repeat(b, k, axis=0), xyz[a]
                m_src = np.full(k, float(self.exit_measure(b)[0]))
                src_risky = np.zeros(k, dtype=bool)  # the new node is never risky
            inner_pts = _edge_points(src, dst, spacing, res)  # (M, k, 3)
            pts = np.concatenate([inner_pts, dst[None]])  # the child end last
            flat = pts.reshape(-1, 3)
            feas = self.feasible(flat).reshape(pts.shape[:2])
            meas = self.exit_measure(flat).reshape(pts.shape[:2])
            if self.zone_aware:
                risky = (self._zones(flat) == RISKY).reshape(pts.shape[:2])
            else:
                risky = np.zeros(pts.shape[:2], dtype=bool)
            inner = feas[:-1] | ((~risky[:-1] | src_risky) & (meas[:-1] <= m_src))
            end = feas[-1] | (~risky[-1] & (meas[-1] < m_src))
            return np.all(inner, axis=0) & end

        return ok_exit


def _pieces(length_m: np.ndarray | float, spacing_m: float) -> np.ndarray:
    """Waypoint pieces of an edge: the fewest equal pieces no longer than ``spacing_m`` (at least 1)."""
    return np.maximum(1, np.ceil(np.asarray(length_m) / spacing_m - 1e-9)).astype(np.int64)


def _edge_points(src: np.ndarray, dst: np.ndarray, spacing_m: float, resolution_m: float) -> np.ndarray:
    """Interior check points of edges src -> dst, (M, k, 3) (short edges padded with their own points).

    Edge i is cut into ``m_i = pieces_i * ceil(spacing / resolution)`` equal parts, so its check points are
    at most ``resolution_m`` apart and include, bit for bit, the waypoints :func:`_resample` puts on it.
    """
    src = np.broadcast_to(src, np.broadcast_shapes(src.shape, dst.shape))
    dst = np.broadcast_to(dst, src.shape)
    diff = dst - src  # (k, 3)
    sub = max(1, math.ceil(spacing_m / resolution_m - 1e-9))
    m = _pieces(np.sqrt(np.einsum("ij,ij->i", diff, diff)), spacing_m) * sub  # (k,)
    top = int(m.max())
    if top <= 1:
        return np.empty((0, src.shape[0], 3))
    j = np.arange(1, top)[:, None]  # (M, 1)
    t = np.minimum(j, m[None, :] - 1) / m[None, :]  # (M, k); m_i = 1 gives t = 0: the parent itself
    return src[None, :, :] + t[:, :, None] * diff[None, :, :]


def edge_check_points(src_in_base: np.ndarray, dst_in_base: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The points at which the planner checks the edge src -> dst (parent to child), (m - 1, 3) [m].

    Exposed so tests and tools can verify a plan exactly where the planner verified it.
    """
    src = np.asarray(src_in_base, dtype=float).reshape(1, 3)
    dst = np.asarray(dst_in_base, dtype=float).reshape(1, 3)
    # One edge: no padding, exactly its m - 1 interior points.
    return _edge_points(src, dst, cfg.waypoint_spacing_m, cfg.edge_resolution_m)[:, 0, :]


def _grow(a: np.ndarray, cap: int) -> np.ndarray:
    out = np.empty((cap, *a.shape[1:]), dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


def _vec(v: Sequence[float] | np.ndarray, size: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {size} finite numbers, got {np.asarray(v).tolist()}")
    return a


def _resample(nodes: np.ndarray, spacing_m: float) -> np.ndarray:
    """Subdivide every edge into equal pieces of at most ``spacing_m``, keeping the vertices."""
    out = [nodes[:1]]
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        m = int(_pieces(float(np.linalg.norm(b - a)), spacing_m))
        t = np.arange(1, m + 1)[:, None] / m  # (m, 1): the same t = i / m as the edge check's j / (m sub)
        out.append(a[None, :] + t * (b - a)[None, :])
    pts = np.concatenate(out)
    pts[-1] = nodes[-1]
    return pts
