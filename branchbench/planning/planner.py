"""Constrained RRT* over the grasp-point position (paper section IV-C/D, Algorithm 1) and its variants.

:class:`Planner` is built once per goal and branch and reused for plans and replans. It composes the search
from its parts, the way OMPL passes a planner its sampler, validity checker, objective and nearest-neighbour
structure:

* :mod:`~branchbench.planning.rrt_star`: the loop, Algorithm 1 (sample, nearest, steer, node test, choose
  parent, add, rewire, goal), the goal ball and the termination rule;
* :mod:`~branchbench.planning.rrt_tree`: node storage, rewiring and cost propagation;
* :mod:`~branchbench.planning.spatial_index`: exact nearest and radius-r queries (a scan, then a hash);
* :mod:`~branchbench.planning.feasible_sets`: the box, reach + half-space + SAFE zone, their intersection,
  and the growth rules (stay inside; leave an infeasible start downhill);
* :mod:`~branchbench.planning.cost_terms`: path length, the Eq. 8 penalty of failed paths, node and edge
  terms;
* :mod:`~branchbench.planning.sampling`: goal-biased uniform samples of the feasible set, in fixed batches;
* :mod:`~branchbench.planning.edge_points`: where edges are checked and waypoints placed (the same points);
* :mod:`~branchbench.planning.goal_region`: the goal ball the search accepts, the up-front test that the
  goal region has a feasible point, the final segment to a point of it;
* :mod:`~branchbench.planning.search_setup`: one search composed from these parts and run;
* :mod:`~branchbench.planning.plan`: the result, a :class:`~branchbench.planning.plan.Plan` with its
  waypoints and orientations.

A variant is one :mod:`~branchbench.variants` entry with its strategy (its feasible set and objective,
:mod:`~branchbench.planning.strategies`); a set or cost term that changes between plans is passed to
:meth:`Planner.plan` (``feasible_set=``, ``costs=``). Neither touches the loop.

The tree grows in task space: sample, nearest node, steer by ``step_m`` (the paper's dq), validity check of
the new node and its edges (at ``edge_resolution_m``), cheapest parent among the nodes within
``neighbour_radius_m`` (r), rewire those neighbours through the new node when that is cheaper
(propagating the cost change to their descendants), until a node lies in the goal ball of radius
``goal_radius_m`` (R). With ``refine_iterations = refine_time_s = 0`` (the paper's code and
``configs/paper.toml``) the first path that reaches the goal region is returned unrefined; otherwise the
search goes on for that many iterations / seconds after the first solution and returns the cheapest goal
node's path. The best cost never increases (costs only drop in RRT*); :attr:`Plan.cost_history` records it.

Variants (``planner.variant``; :mod:`~branchbench.variants` holds what each changes):

* ``baseline``: plain RRT* in the workspace box (the paper's Fig. 3a); no branch knowledge.
* ``informed``: samples, nodes and edges must lie in the set the branch can physically reach,
  ``|q - base| <= L`` and ``q_z >= base_z``, intersected with the box, and in the safety map's SAFE zone
  (the paper's Fig. 3b; :class:`~branchbench.feasible_sets.InformedSet`). Samples are drawn from that set
  (box samples filtered with one vectorised map lookup per batch).
* ``force-aware``: informed, plus :meth:`Planner.replan`: each new node within ``penalty_radius_m`` (r') of
  an earlier failed path zeta gets ``c = w / (min dist(q, zeta) + penalty_epsilon_m)`` added to its cost
  (paper Eq. 8, weighted by ``penalty_weight_m2``), summed over all failed paths, so choose-parent and
  rewiring route the new path away from the old ones. A node keeps its own penalty through rewires (it does
  not depend on the parent). A replan starts at the current grasp position and orientation and may end
  anywhere in the goal region; one that starts inside it ends there.

Leaving an infeasible start. The start (and a replan's current state, which is often where the force got
high) is accepted whatever its zone. If it is not feasible, the tree may leave it only downhill
(:class:`~branchbench.feasible_sets.DownhillExit`): every point is scored with ``m(p)``, 0 in the feasible
set and otherwise its distance to the nearest feasible point (a grid of feasible points at ``exit_grid_m``,
built once per planner when first needed; for ``baseline``, the exact distance to the box). A node that is
not feasible is accepted only if it is not RISKY and ``m(node) < m(parent)`` (strictly nearer the safe
zone than its parent); edge samples must have ``m <= m(edge start)`` and may be RISKY only on an edge out of
a RISKY node (that is, the start). A tree grown from a feasible start therefore never leaves the feasible
set, and one grown from a caution start never goes deeper into caution and never enters a risky zone.

Edges and waypoints. Every edge is checked at points no more than ``edge_resolution_m`` apart that include,
bit for bit, the waypoints the edge will carry (``waypoint_spacing_m``; see :func:`edge_check_points`), so
every waypoint of a plan has been checked. Plans keep the tree's vertices (no corner cutting) and get their
orientations by SLERP from the start to the goal quaternion by arc-length fraction.

Determinism. Random numbers come in batches of fixed, doubling sizes, so the same config and
``numpy.random.Generator`` seed give the same plan, bit for bit, as long as no wall-time budget
(``refine_time_s``, ``max_time_s``) cuts the search.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.sections import PlannerConfig
from branchbench.errors import ConfigError
from branchbench.geometry.orientation import slerp_along_path
from branchbench.planning.cost_terms import FailedPathPenalty, Objective
from branchbench.planning.edge_points import EdgePoints
from branchbench.planning.feasible_sets import FeasibleSet, ZoneLookup, zones_function
from branchbench.planning.goal_region import GoalRegion
from branchbench.planning.plan import OrientationFn, Plan, plan_along
from branchbench.planning.search_setup import SearchSetup
from branchbench.planning.strategies import PlannerStrategy, strategy_of

__all__ = ["GraspState", "Planner", "edge_check_points"]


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


def _strategy_of(variant: str) -> PlannerStrategy:
    """The planner strategy of a registered variant (:mod:`branchbench.config.variants`)."""
    try:
        return strategy_of(variants.get(variant))
    except ConfigError as err:
        raise ValueError(str(err)) from None


class Planner:
    """RRT* for one goal, built once and reused for plans and replans.

    Args:
        cfg: Planner settings.
        goal_in_base: Centre of the goal region (3,) [m].
        quat_goal_xyzw: Gripper orientation at the goal (a plan may override it).
        branch_base_in_base_m: Clamped base of the branch (3,) [m] (reach constraint of informed variants).
        grasp_arc_length_m: Arc length L from the base to the grasp point [m].
        safety_map: Zone lookup; required by ``informed`` and ``force-aware``, unused by ``baseline``.
        variant: Overrides ``cfg.variant``.

    Raises:
        ValueError: an unknown variant, an informed variant without a safety map, or malformed vectors.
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
        variant: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.variant: str = variant or cfg.variant
        self.strategy = _strategy_of(self.variant)
        self.zone_aware = self.strategy.zone_aware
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
        self.edges = EdgePoints(cfg.waypoint_spacing_m, cfg.edge_resolution_m)
        self.feasible_set = self.strategy.feasible_set(self)
        # The search accepts goal nodes within R minus a margin: the servo's final tolerance.
        self.goal_region = GoalRegion(
            self.goal_in_base,
            cfg.goal_radius_m,
            cfg.goal_margin_m,
            self.feasible_set,
            self.edges,
            self.variant,
        )
        zones = zones_function(safety_map) if self.zone_aware and safety_map is not None else None
        self._searches = SearchSetup(
            cfg, self.lo, self.hi, self.feasible_set, self.edges, zones, self.goal_region.ball, self.variant
        )

    @classmethod
    def from_config(
        cls,
        cfg: ExperimentConfig,
        safety_map: ZoneLookup | None = None,
        *,
        goal_in_base: Sequence[float] | np.ndarray | None = None,
        variant: str | None = None,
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
        return self.feasible_set.contains_points(np.asarray(points_in_base, dtype=float).reshape(-1, 3))

    def exit_measure(self, points_in_base: np.ndarray) -> np.ndarray:
        """``m(p)``: 0 in the feasible set, else the distance to the nearest feasible point [m].

        For ``baseline`` the exact distance to the box; for informed variants the distance to the nearest
        point of a feasible grid of spacing ``exit_grid_m`` (built once, on first use).
        """
        return self.feasible_set.distance(np.asarray(points_in_base, dtype=float).reshape(-1, 3))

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
        feasible_set: FeasibleSet | None = None,
        costs: Objective | None = None,
        finish_at: np.ndarray | None = None,
        orientations: OrientationFn | None = None,
        max_iterations: int | None = None,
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
            quat_goal_xyzw: Gripper orientation at the path's end; None: the planner's ``quat_goal_xyzw``.
            feasible_set: The set this plan's tree grows in, for a set that changes between plans (one
                that depends on an online estimate, say, intersected with :attr:`feasible_set`); None: the
                variant's own, built once.
            costs: Node and edge terms added to this plan's objective (besides the Eq. 8 penalty).
            finish_at: A point of the goal region to end at instead of its centre (appended when the last
                segment is feasible; implies finishing); the goal-biased samples aim at it.
            orientations: ``(waypoints (n, 3), q_start, q_goal) -> (n, 4)`` gripper orientations; default
                SLERP by arc-length fraction (paper Eq. 7).
            max_iterations: Overrides ``max_iterations`` of the config for this search.

        Returns:
            The plan.

        Raises:
            NoPlanError: the goal region is out of reach or infeasible (raised at once), or no node reached
                it within ``max_iterations`` / ``max_time_s``.
            ValueError: a malformed start or orientation.
        """
        start = _vec(p_start_in_base, 3, "p_start_in_base")
        q_start = _vec(quat_start_xyzw, 4, "quat_start_xyzw")
        q_goal = self.quat_goal_xyzw if quat_goal_xyzw is None else _vec(quat_goal_xyzw, 4, "quat_goal_xyzw")
        feasible = self.feasible_set if feasible_set is None else feasible_set
        self.goal_region.check(feasible)
        penalty = self._penalty(failed_paths)
        objective = self.strategy.objective(self, penalty)
        if costs is not None:
            objective = Objective(
                objective.node_terms + costs.node_terms, objective.edge_terms + costs.edge_terms
            )
        refine = self.cfg.refine_iterations if refine_iterations is None else refine_iterations
        # Where the path ends if it can, and where the goal-biased samples aim.
        end = self.goal_in_base if finish_at is None else _vec(finish_at, 3, "finish_at")
        s = self._searches.run(
            start, rng, objective, refine, feasible, max_iterations or self.cfg.max_iterations, end
        )
        nodes = s.path_nodes()  # (k, 3) [m]
        finish = self.cfg.finish_at_goal_center if finish_at_goal_center is None else finish_at_goal_center
        if (finish or finish_at is not None) and self.goal_region.can_finish_at(nodes[-1], end, feasible):
            nodes = np.vstack([nodes, end])  # not a tree node: the tree cost is unchanged
        return plan_along(
            nodes,
            s,
            self.edges,
            orientations or slerp_along_path,
            q_start,
            q_goal,
            variant=self.variant,
            start=start,
            goal=self.goal_in_base,
            goal_radius_m=self.cfg.goal_radius_m,
            failed_paths=penalty.count,
        )

    def _penalty(self, failed_paths: Sequence[np.ndarray]) -> FailedPathPenalty:
        """The Eq. 8 penalty of these failed paths, with the configured radius, epsilon and weight."""
        c = self.cfg
        return FailedPathPenalty(failed_paths, c.penalty_radius_m, c.penalty_epsilon_m, c.penalty_weight_m2)

    def replan(
        self,
        state: GraspState,
        failed_paths: Sequence[np.ndarray],
        rng: np.random.Generator,
        *,
        quat_goal_xyzw: Sequence[float] | np.ndarray | None = None,
        feasible_set: FeasibleSet | None = None,
        costs: Objective | None = None,
        finish_at: np.ndarray | None = None,
        orientations: OrientationFn | None = None,
        max_iterations: int | None = None,
    ) -> Plan:
        """Force-aware replanning: from the current grasp pose, away from all failed paths, to the goal.

        Args:
            state: Current grasp position (3,) [m] and gripper orientation (``p_grasp_in_base``,
                ``quat_xyzw``); accepted whatever its zone.
            failed_paths: All earlier paths that exceeded the force bound, each (m, 3) [m]; their penalties
                add up.
            rng: The only source of randomness.
            quat_goal_xyzw, feasible_set, costs, finish_at, orientations, max_iterations: As :meth:`plan`.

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
            feasible_set=feasible_set,
            costs=costs,
            finish_at=finish_at,
            orientations=orientations,
            max_iterations=max_iterations,
        )


def edge_check_points(src_in_base: np.ndarray, dst_in_base: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The points at which the planner checks the edge src -> dst (parent to child), (m - 1, 3) [m].

    Exposed so tests and tools can verify a plan exactly where the planner verified it.
    """
    return EdgePoints(cfg.waypoint_spacing_m, cfg.edge_resolution_m).check_points(src_in_base, dst_in_base)


def _vec(v: Sequence[float] | np.ndarray, size: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (size,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {size} finite numbers, got {np.asarray(v).tolist()}")
    return a
