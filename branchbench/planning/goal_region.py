"""The goal region of a planner (the paper's ball of radius R around the goal): the smaller ball its searches
accept, the test, before any search, that a feasible set leaves a feasible point in the region, and the final
segment from a path's end to a chosen point of the region.

The up-front test asks the feasible set first (its ``excludes_ball``: out of reach, below the base), then
probes the ball on a small grid: no feasible probe point means the region is, to that resolution, disjoint
from the set, and the planner says so instead of searching for nothing.
"""

from __future__ import annotations

import numpy as np

from branchbench.errors import NoPlanError
from branchbench.planning.edge_points import EdgePoints
from branchbench.planning.feasible_sets import FeasibleSet
from branchbench.planning.rrt_star import GoalBall

#: Points per axis of the goal-ball probe used to decide up front that the goal region is infeasible.
_GOAL_PROBE_POINTS = 9


class GoalRegion:
    """The goal region of one planner: the ball of radius ``radius_m`` around ``centre``.

    Args:
        centre: The goal (3,) [m].
        radius_m: R [m].
        margin_m: The servo's final tolerance [m]: the searches accept goal nodes within R minus it.
        own_set: The planner's own feasible set; its answer to :meth:`check` never changes, so it is
            computed once.
        edges: Where the final segment is checked.
        variant: The planner variant (for messages).

    Attributes:
        ball: The goal ball the searches accept (radius R minus the margin; a start within R has arrived).
    """

    def __init__(
        self,
        centre: np.ndarray,
        radius_m: float,
        margin_m: float,
        own_set: FeasibleSet,
        edges: EdgePoints,
        variant: str,
    ) -> None:
        self.centre = centre
        self.radius_m = radius_m
        self.ball = GoalBall(centre, radius_m - margin_m, start_radius_m=radius_m)
        self.own_set = own_set
        self.edges = edges
        self.variant = variant
        self._own_problem: str | None = None
        self._own_checked = False

    def check(self, feasible: FeasibleSet) -> None:
        """Raise NoPlanError at once when the region cannot contain a node of ``feasible`` (cached for the
        planner's own set)."""
        if feasible is not self.own_set:
            problem = self.problem(feasible)
        else:
            if not self._own_checked:
                self._own_problem = self.problem(feasible)
                self._own_checked = True
            problem = self._own_problem
        if problem:
            raise NoPlanError(problem)

    def problem(self, feasible: FeasibleSet) -> str | None:
        """Why no point of the region is in ``feasible`` (the message of a NoPlanError), or None."""
        g, big_r = self.centre, self.radius_m
        where = f"goal {np.round(g, 4).tolist()} (R = {big_r} m)"
        why = feasible.excludes_ball(g, big_r)
        if why:
            return f"no plan: {where} {why}"
        # Probe the goal ball on a small grid (plus its centre): no feasible probe point means the goal
        # region is (to that resolution) disjoint from the feasible set.
        t = np.linspace(-big_r, big_r, _GOAL_PROBE_POINTS)
        cube = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
        probe = g + np.vstack([np.zeros(3), cube[np.einsum("ij,ij->i", cube, cube) <= big_r**2]])
        if not feasible.contains_points(probe).any():
            return f"no plan: {where}: no point of the goal region is feasible ({self.variant})"
        return None

    def can_finish_at(self, p_end: np.ndarray, end: np.ndarray, feasible: FeasibleSet) -> bool:
        """Whether the segment from a path's end ``p_end`` (3,) [m], feasible and inside the region, to
        ``end`` (3,) [m] is feasible (a plan may then end at ``end``)."""
        if np.linalg.norm(p_end - end) < 1e-9 or not feasible.contains_points(p_end[None])[0]:
            return False
        pts = np.vstack([self.edges.check_points(p_end, end), end])
        return bool(feasible.contains_points(pts).all())
