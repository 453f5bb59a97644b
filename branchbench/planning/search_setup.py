"""How a planner composes one RRT* search from its parts (the role of OMPL's ``SimpleSetup``) and runs it.

Per search: the growth rule the start decides (a feasible start: stay inside the feasible set; otherwise
leave it downhill, :class:`~branchbench.planning.feasible_sets.DownhillExit`), the goal-biased sample
stream of the feasible set, aimed at a point of the goal region, the termination rule of the budgets, and
the tree's preallocation. A search that ends without a goal node is a NoPlanError. The clock starts here,
so the rule's set-up (a downhill exit's distance grid) counts as planning time.
"""

from __future__ import annotations

import time

import numpy as np

from branchbench.config.sections import PlannerConfig
from branchbench.errors import NoPlanError
from branchbench.planning.cost_terms import Objective
from branchbench.planning.edge_points import EdgePoints
from branchbench.planning.feasible_sets import (
    BoxSet,
    DownhillExit,
    FeasibleSet,
    GrowthRule,
    StayInside,
    ZonesFn,
)
from branchbench.planning.rrt_star import GoalBall, SearchResult, Termination, rrt_star
from branchbench.planning.sampling import goal_biased_samples


class SearchSetup:
    """What a planner's searches share, built once per planner.

    Args:
        cfg: Planner settings (step, radius, budgets, goal bias).
        lo: Workspace box lower corner (3,) [m]: where samples are drawn, and the spatial hash's origin.
        hi: Upper corner (3,) [m].
        own_set: The planner's own feasible set (its stay-inside rule is built here, once).
        edges: Where edges are checked.
        zones: Vectorised zone lookup for the downhill exit; None where no point counts as RISKY.
        goal: The goal ball the searches accept.
        variant: The planner variant (for messages).
    """

    def __init__(
        self,
        cfg: PlannerConfig,
        lo: np.ndarray,
        hi: np.ndarray,
        own_set: FeasibleSet,
        edges: EdgePoints,
        zones: ZonesFn | None,
        goal: GoalBall,
        variant: str,
    ) -> None:
        self.cfg = cfg
        self.lo, self.hi = lo, hi
        self.own_set = own_set
        self.edges = edges
        self.zones = zones
        self.goal = goal
        self.variant = variant
        self._inside = StayInside(own_set, edges)

    def run(
        self,
        start: np.ndarray,
        rng: np.random.Generator,
        objective: Objective,
        refine_it: int,
        feasible: FeasibleSet,
        max_it: int,
        aim: np.ndarray,
    ) -> SearchResult:
        """Compose the search's parts for this start and run it.

        Args:
            start: Root of the tree (3,) [m].
            rng: The only source of randomness.
            objective: What the search minimises.
            refine_it: Iterations after the first solution.
            feasible: The set the tree grows in.
            max_it: Iteration budget.
            aim: The point of the goal region the goal-biased samples take (3,) [m].

        Raises:
            NoPlanError: no node reached the goal region within the budget.
        """
        cfg = self.cfg
        t0 = time.perf_counter()
        timed = cfg.max_time_s is not None or cfg.refine_time_s > 0.0
        # Preallocated for the iteration budget (a timed search starts smaller and doubles as needed).
        capacity = min(max_it + 1, 1 << 16) if timed else max_it + 1
        inside = self._inside if feasible is self.own_set else StayInside(feasible, self.edges)
        # Start feasibility decides the rule: from a feasible start every node and edge must be feasible;
        # otherwise the downhill exit applies (slower, rare).
        rule: GrowthRule = inside
        if not inside.node_ok(*start.tolist()):
            rule = DownhillExit(feasible, self.edges, self.zones, start)
        # Box samples are all in the box: no filtering (and no numpy call) per batch for the box itself.
        accept = None if isinstance(feasible, BoxSet) else feasible.contains_points
        s = rrt_star(
            start,
            goal_biased_samples(rng, self.lo, self.hi, aim, cfg.goal_bias, accept),
            rule,
            objective,
            self.goal,
            Termination(max_it, cfg.max_time_s, refine_it, cfg.refine_time_s),
            step_m=cfg.step_m,
            radius_m=cfg.neighbour_radius_m,
            origin=self.lo,
            capacity=capacity,
            started_s=t0,
        )
        if s.goal_node < 0:
            it = s.iterations
            why = "iterations" if it >= max_it else f"iterations ({cfg.max_time_s} s budget)"
            raise NoPlanError(
                f"no plan ({self.variant}): the goal region (R = {cfg.goal_radius_m} m) was not reached in "
                f"{it} {why}; tree of {s.nodes.shape[0]} nodes",
                iterations=it,
            )
        return s
