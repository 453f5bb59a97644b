"""What a planner variant changes in the search: its feasible set and its objective (OMPL's validity checker
and optimization objective, passed in). Everything else (the loop, tree, spatial index, growth rules) is
shared by every variant; :mod:`branchbench.variants` names which strategy a variant uses.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from branchbench.cost_terms import FailedPathPenalty, Objective
from branchbench.feasible_sets import BoxSet, FeasibleSet, InformedSet

if TYPE_CHECKING:
    from branchbench.planner import Planner


def box_set(planner: Planner) -> FeasibleSet:
    """The workspace box (plain RRT*, the paper's baseline)."""
    return BoxSet(planner.lo, planner.hi, planner.cfg.exit_grid_m, planner.variant)


def informed_set(planner: Planner) -> FeasibleSet:
    """The box, the branch's reach above its base, and the safety map's SAFE zone (the paper's informed)."""
    if planner.safety_map is None:
        raise ValueError(f"planner variant {planner.variant!r} needs a safety map")
    return InformedSet(
        planner.lo,
        planner.hi,
        planner.cfg.exit_grid_m,
        planner.variant,
        branch_base_in_base_m=planner.branch_base_in_base_m,
        grasp_arc_length_m=planner.grasp_arc_length_m,
        safety_map=planner.safety_map,
    )


def penalised_length(planner: Planner, penalty: FailedPathPenalty) -> Objective:
    """Path length plus the Eq. 8 penalty of the failed paths, when there are any."""
    return Objective(node_terms=(penalty,) if penalty.count else ())


@dataclass(frozen=True)
class PlannerStrategy:
    """What a variant changes in the search.

    Attributes:
        zone_aware: Needs a safety map (its zones are also what the downhill exit calls RISKY).
        feasible_set: Builds the set the tree grows in, once per planner. A set that changes between plans
            (one that depends on an online estimate) is passed to ``Planner.plan(feasible_set=...)``
            instead, intersected with this one.
        objective: Builds the objective of one plan from the Eq. 8 penalty of its failed paths.
    """

    zone_aware: bool
    feasible_set: Callable[[Planner], FeasibleSet]
    objective: Callable[[Planner, FailedPathPenalty], Objective] = penalised_length


BOX = PlannerStrategy(zone_aware=False, feasible_set=box_set)
INFORMED = PlannerStrategy(zone_aware=True, feasible_set=informed_set)
