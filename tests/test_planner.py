"""Constrained RRT* (branchbench.planner) and ``branchbench plan``.

Invariants are checked with hypothesis over seeds and starts. Example generation is derandomized and
uses no example database, so a run repeats exactly and leaves nothing in the work tree; a failure prints
the falsifying seed and start.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import NoPlanError
from branchbench.geometry.orientation import quat_angle_rad
from branchbench.io.plan_file import PlanFile, dumps_plan, load_plan
from branchbench.model.safety_map import SafetyMap, load_or_build_safety_map
from branchbench.model.zones import Zone
from branchbench.planning.cost_terms import FailedPathPenalty, Objective
from branchbench.planning.feasible_sets import FeasibleSet, Intersection
from branchbench.planning.plan import Plan
from branchbench.planning.planner import Planner, edge_check_points
from branchbench.planning.strategies import INFORMED, PlannerStrategy

#: Hypothesis settings of the planner invariants: an informed plan takes a few milliseconds.
PLANS = settings(max_examples=20, deadline=None, derandomize=True, database=None)
SEEDS = st.integers(min_value=0, max_value=2**32 - 1)
STARTS = st.integers(min_value=0, max_value=4)  # index into campaign.starts_m


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    return load_config("configs/paper.toml")


@pytest.fixture(scope="module")
def smap(cfg: ExperimentConfig) -> SafetyMap:
    return load_or_build_safety_map(
        cfg.model, cfg.branch.grasp_arc_length_m, np.array(cfg.scene.branch_base_in_base_m)
    )


@pytest.fixture(scope="module")
def planners(cfg: ExperimentConfig, smap: SafetyMap) -> dict[str, Planner]:
    return {v: Planner.from_config(cfg, smap, variant=v) for v in ("baseline", "informed", "force-aware")}


@pytest.fixture(scope="module")
def failed_path(cfg: ExperimentConfig, planners: dict[str, Planner]) -> np.ndarray:
    """A path from start 1 that 'exceeded the force bound', for force-aware plans."""
    plan = planners["informed"].plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(99))
    return np.asarray(plan.p_grasp_in_base)


@pytest.fixture(scope="module")
def caution_starts(cfg: ExperimentConfig, smap: SafetyMap) -> np.ndarray:
    """(20, 3) CAUTION points within 0.97 L of the branch base (where the safe zone is reachable)."""
    # (the fixture asserts there are some: an empty set would make the downhill test vacuous)
    pts = _zone_points(cfg, smap, Zone.CAUTION)[:20]
    assert len(pts) == 20
    return pts


#: A gripper orientation for the planner tests (tool0 z forward, x down); plans only carry it.
QUAT = np.array([0.0, 0.70710678, 0.0, 0.70710678])


def _quat(cfg: ExperimentConfig) -> np.ndarray:
    return QUAT


def _zone_points(cfg: ExperimentConfig, smap: SafetyMap, zone: Zone) -> np.ndarray:
    rng = np.random.default_rng(0)
    pts = rng.uniform(cfg.planner.workspace_min_m, cfg.planner.workspace_max_m, (20000, 3))
    rel = pts - np.array(cfg.scene.branch_base_in_base_m)
    zones, _ = smap.zone_of(pts)
    return pts[(zones == zone) & (np.linalg.norm(rel, axis=1) < 0.97 * cfg.branch.grasp_arc_length_m)]


def _check_points(plan: Plan, cfg: ExperimentConfig) -> np.ndarray:
    """Every point the planner checked along the plan's tree edges, plus the waypoints themselves."""
    nodes = plan.path_nodes_in_base
    edges = [edge_check_points(a, b, cfg.planner) for a, b in zip(nodes[:-1], nodes[1:], strict=True)]
    return np.vstack([plan.p_grasp_in_base, nodes, *edges])


def _assert_in_feasible_set(points: np.ndarray, cfg: ExperimentConfig, smap: SafetyMap) -> None:
    base = np.array(cfg.scene.branch_base_in_base_m)
    rel = points - base
    # Reach |q - base| <= L exactly (the planner compares squared norms; 1e-12 m covers that rounding).
    assert np.linalg.norm(rel, axis=1).max() <= cfg.branch.grasp_arc_length_m + 1e-12
    assert rel[:, 2].min() >= 0.0  # clamped upright: the grasp point stays above the base
    assert np.all(points >= np.array(cfg.planner.workspace_min_m))
    assert np.all(points <= np.array(cfg.planner.workspace_max_m))
    zones, _ = smap.zone_of(points)
    assert np.all(zones == Zone.SAFE), f"{np.sum(zones != Zone.SAFE)} points outside the safe zone"


@pytest.mark.parametrize("variant", ["informed", "force-aware"])
@PLANS
@given(seed=SEEDS, start=STARTS)
def test_informed_plans_respect_reach_and_zones(
    variant: str,
    seed: int,
    start: int,
    cfg: ExperimentConfig,
    smap: SafetyMap,
    planners: dict[str, Planner],
    failed_path: np.ndarray,
) -> None:
    p_start = np.array(cfg.campaign.starts_m[start])
    failed = [failed_path] if variant == "force-aware" else []
    plan = planners[variant].plan(p_start, _quat(cfg), np.random.default_rng(seed), failed_paths=failed)
    _assert_in_feasible_set(_check_points(plan, cfg), cfg, smap)
    assert np.array_equal(plan.p_grasp_in_base[0], p_start)  # starts exactly at the start
    assert plan.goal_offset_m <= cfg.planner.goal_radius_m  # ends in the goal region
    # Waypoints no further apart than the configured spacing (1e-12 m: rounding of the division).
    steps = np.linalg.norm(np.diff(plan.p_grasp_in_base, axis=0), axis=1)
    assert steps.max() <= cfg.planner.waypoint_spacing_m + 1e-12


@PLANS
@given(seed=SEEDS, start=STARTS)
def test_edges_are_checked_at_their_waypoints(
    seed: int, start: int, cfg: ExperimentConfig, planners: dict[str, Planner]
) -> None:
    """Every waypoint is a tree vertex or, bit for bit, one of the points its edge was checked at."""
    plan = planners["informed"].plan(cfg.campaign.starts_m[start], _quat(cfg), np.random.default_rng(seed))
    nodes = plan.path_nodes_in_base
    checked = {tuple(p) for p in nodes.tolist()}
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        checked.update(tuple(p) for p in edge_check_points(a, b, cfg.planner).tolist())
    missing = [p for p in plan.p_grasp_in_base.tolist() if tuple(p) not in checked]
    assert not missing, f"{len(missing)} waypoints were never checked, e.g. {missing[0]}"


@PLANS
@given(seed=SEEDS, start=STARTS)
def test_baseline_stays_in_box_and_costs_its_length(
    seed: int, start: int, cfg: ExperimentConfig, planners: dict[str, Planner]
) -> None:
    lo, hi = np.array(cfg.planner.workspace_min_m), np.array(cfg.planner.workspace_max_m)
    plan = planners["baseline"].plan(cfg.campaign.starts_m[start], _quat(cfg), np.random.default_rng(seed))
    assert np.all(plan.tree_in_base >= lo) and np.all(plan.tree_in_base <= hi)
    assert plan.goal_offset_m <= cfg.planner.goal_radius_m
    # Tree cost of a penalty-free path is its length (sums of the same edge lengths: 1e-9 m), less the
    # final segment to the goal centre when one was appended (not a tree edge).
    nodes = plan.path_nodes_in_base
    extra = 0.0
    appended = len(nodes) > 1 and np.linalg.norm(nodes[-2] - plan.goal_in_base) <= plan.goal_radius_m
    if np.array_equal(nodes[-1], plan.goal_in_base) and appended:
        extra = float(np.linalg.norm(nodes[-1] - nodes[-2]))
    assert plan.cost == pytest.approx(plan.length_m - extra, abs=1e-9)


def test_orientations_slerp_from_start_to_goal(cfg: ExperimentConfig, planners: dict[str, Planner]) -> None:
    q_start = np.array([0.0, 0.0, 0.0, 1.0])
    plan = planners["informed"].plan(
        cfg.campaign.starts_m[2], q_start, np.random.default_rng(0), quat_goal_xyzw=QUAT
    )
    q = plan.quat_xyzw
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)  # unit, to rounding
    assert np.array_equal(q[0], q_start)
    total = quat_angle_rad(q_start, QUAT)
    assert quat_angle_rad(q[-1], QUAT) < 1e-9  # ends at the goal's
    # Constant rotation per metre of path: angle step / distance step is total angle / length (1e-6 rad/m:
    # float rounding of short steps).
    ds = np.linalg.norm(np.diff(plan.p_grasp_in_base, axis=0), axis=1)
    dang = np.array([quat_angle_rad(a, b) for a, b in zip(q[:-1], q[1:], strict=True)])
    np.testing.assert_allclose(dang / ds, total / plan.length_m, atol=1e-6)


def test_plan_takes_a_goal_orientation_per_call(cfg: ExperimentConfig, planners: dict[str, Planner]) -> None:
    q_goal = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])  # 0.6 rad about z
    for planner in planners.values():
        plan = planner.plan(
            cfg.campaign.starts_m[1], _quat(cfg), np.random.default_rng(3), quat_goal_xyzw=q_goal
        )
        assert quat_angle_rad(plan.quat_xyzw[-1], q_goal) < 1e-9  # SLERP ends at it (rounding)
        assert quat_angle_rad(plan.quat_xyzw[0], _quat(cfg)) < 1e-9  # and starts at the start's
        state = SimpleNamespace(p_grasp_in_base=plan.p_grasp_in_base[3], quat_xyzw=plan.quat_xyzw[3])
        again = planner.replan(state, [], np.random.default_rng(4), quat_goal_xyzw=q_goal)
        assert quat_angle_rad(again.quat_xyzw[-1], q_goal) < 1e-9
    # The planner's own goal orientation is unchanged.
    default = planners["informed"].plan(cfg.campaign.starts_m[1], _quat(cfg), np.random.default_rng(3))
    assert quat_angle_rad(default.quat_xyzw[-1], planners["informed"].quat_goal_xyzw) < 1e-9
    with pytest.raises(ValueError, match="quat_goal_xyzw"):
        planners["baseline"].plan(
            cfg.campaign.starts_m[1], _quat(cfg), np.random.default_rng(3), quat_goal_xyzw=[1, 0]
        )


@pytest.mark.parametrize("variant", ["baseline", "informed"])
@settings(max_examples=6, deadline=None, derandomize=True, database=None)
@given(seed=SEEDS, start=STARTS)
def test_best_cost_never_increases(
    variant: str, seed: int, start: int, cfg: ExperimentConfig, smap: SafetyMap
) -> None:
    refined = with_overrides(cfg, {"planner.refine_iterations": 600})
    planner = Planner.from_config(refined, smap, variant=variant)
    plan = planner.plan(cfg.campaign.starts_m[start], _quat(cfg), np.random.default_rng(seed))
    hist = plan.cost_history
    assert hist.shape[0] >= 1
    assert np.all(np.diff(hist[:, 1]) < 0.0)  # recorded only on improvement: strictly decreasing
    assert np.all(np.diff(hist[:, 0]) > 0)
    assert hist[0, 0] == plan.first_solution_iteration
    assert plan.iterations == plan.first_solution_iteration + 600
    assert plan.cost == hist[-1, 1]


def _mean_distance(points: np.ndarray, zeta: np.ndarray) -> float:
    return float(np.linalg.norm(points[:, None, :] - zeta[None, :, :], axis=2).min(axis=1).mean())


@pytest.mark.parametrize("refine", [0, 300])
def test_penalised_replan_keeps_away_from_failed_path(
    refine: int, cfg: ExperimentConfig, smap: SafetyMap
) -> None:
    rcfg = with_overrides(cfg, {"planner.replan_refine_iterations": refine})
    planner = Planner.from_config(rcfg, smap, variant="force-aware")
    plain, penalised = [], []
    # The factor below scatters +-20 % over 8 seeds (random trees); 32 seeds estimate it to a few percent.
    for seed in range(32):
        zeta = planner.plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(100 + seed))
        k = zeta.p_grasp_in_base.shape[0] * 2 // 5  # the force tripped 40% of the way along
        state = SimpleNamespace(p_grasp_in_base=zeta.p_grasp_in_base[k], quat_xyzw=zeta.quat_xyzw[k])
        # Same seed, same start: the unpenalised replan differs only by the penalty.
        free = planner.plan(
            state.p_grasp_in_base, state.quat_xyzw, np.random.default_rng(seed), refine_iterations=refine
        )
        new = planner.replan(state, [zeta.p_grasp_in_base], np.random.default_rng(seed))
        assert new.failed_paths == 1 and np.array_equal(new.p_grasp_in_base[0], state.p_grasp_in_base)
        assert new.goal_offset_m <= cfg.planner.goal_radius_m
        plain.append(_mean_distance(free.p_grasp_in_base, zeta.p_grasp_in_base))
        penalised.append(_mean_distance(new.p_grasp_in_base, zeta.p_grasp_in_base))
    # Sample positions do not depend on costs, so both trees hold the same nodes; the penalty acts only
    # through choose-parent and rewiring. It must push the path away on average; with refinement the
    # rewiring has room to act and the penalty (~100 per node on the old path vs 0.05 m of length per
    # node) dominates, so the mean distance should at least grow by half.
    assert np.mean(penalised) > np.mean(plain)
    if refine:
        assert np.mean(penalised) > 1.5 * np.mean(plain)


@PLANS
@given(seed=SEEDS)
def test_penalised_cost_is_length_plus_node_penalties(
    seed: int, cfg: ExperimentConfig, planners: dict[str, Planner]
) -> None:
    """Eq. 8: a node's cost is its path length plus its own penalty, kept through every rewire; so a
    replan's cost equals its tree-path length plus the penalties of its nodes (root excluded)."""
    planner = planners["force-aware"]
    q = _quat(cfg)
    failed = planner.plan(cfg.campaign.starts_m[0], q, np.random.default_rng(seed ^ 0x5EED))
    state = SimpleNamespace(p_grasp_in_base=np.array(cfg.campaign.starts_m[0]), quat_xyzw=q)
    replan = planner.replan(state, [failed.p_grasp_in_base], np.random.default_rng(seed))
    pen = FailedPathPenalty(
        [failed.p_grasp_in_base], cfg.planner.penalty_radius_m, cfg.planner.penalty_epsilon_m
    )
    nodes = replan.path_nodes_in_base  # replans end at a tree node (no goal-centre segment)
    length = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
    penalties = sum(pen(*p) for p in nodes[1:])
    assert penalties > 0  # the replan starts on the failed path: its first nodes are penalised
    # Sums of the same terms in another order: 1e-9 relative.
    assert replan.cost == pytest.approx(length + penalties, rel=1e-9)


@pytest.mark.parametrize("variant", ["baseline", "force-aware"])
def test_a_start_inside_the_goal_region_is_its_own_plan(
    variant: str, cfg: ExperimentConfig, planners: dict[str, Planner]
) -> None:
    """A replan that starts inside the goal region (within R: the arm stands still, so the servo's margin
    does not apply) ends at once where it is, with no sample drawn; a start just outside R searches."""
    planner, q = planners[variant], _quat(cfg)
    goal = np.array(cfg.campaign.goal_m)
    accepted = cfg.planner.goal_radius_m
    direction = np.array(cfg.campaign.starts_m[2]) - goal
    direction /= np.linalg.norm(direction)
    inside = goal + 0.999 * accepted * direction
    state = SimpleNamespace(p_grasp_in_base=inside, quat_xyzw=q)
    failed = [np.vstack([inside + 0.1 * direction, inside])]
    here = planner.replan(state, failed, np.random.default_rng(0))
    assert here.iterations == 0 and here.length_m == 0.0 and here.cost == 0.0
    np.testing.assert_array_equal(here.p_grasp_in_base, inside[None, :])
    assert quat_angle_rad(here.quat_xyzw[0], q) < 1e-9  # kept as it is (1e-9 rad: normalising q's digits)
    outside = goal + 1.001 * accepted * direction
    searched = planner.plan(outside, q, np.random.default_rng(0))
    assert searched.iterations > 0 and searched.length_m > 0.0


def test_penalty_weight_scales_eq8(
    cfg: ExperimentConfig, smap: SafetyMap, planners: dict[str, Planner]
) -> None:
    """``planner.penalty_weight_m2`` multiplies every node's Eq. 8 penalty; 0 switches it off."""
    zeta = [np.array([[0.5, 0.0, 0.5], [0.6, 0.0, 0.5]])]
    r, eps = cfg.planner.penalty_radius_m, cfg.planner.penalty_epsilon_m
    one, heavy, off = (FailedPathPenalty(zeta, r, eps, w) for w in (1.0, 0.25, 0.0))
    q = (0.55, 0.03, 0.5)  # 0.0304 m from the path's nearest point
    assert heavy(*q) == pytest.approx(0.25 * one(*q), rel=1e-12) and one(*q) > 0
    assert off(*q) == 0.0 and off.count == 1
    planner = Planner.from_config(with_overrides(cfg, {"planner.penalty_weight_m2": 0.0}), smap)
    state = SimpleNamespace(p_grasp_in_base=np.array(cfg.campaign.starts_m[0]), quat_xyzw=_quat(cfg))
    failed = planners["force-aware"].plan(state.p_grasp_in_base, state.quat_xyzw, np.random.default_rng(1))
    unweighted = planner.replan(state, [failed.p_grasp_in_base], np.random.default_rng(2))
    assert unweighted.cost == pytest.approx(unweighted.length_m, rel=1e-9)  # no penalty in the cost


def test_unreachable_goal_fails_fast(cfg: ExperimentConfig, smap: SafetyMap) -> None:
    start = cfg.campaign.starts_m[0]
    # A corner of the workspace box 2.53 m from the branch base (L = 2 m).
    out_of_reach = Planner.from_config(cfg, smap, goal_in_base=(0.2, -0.7, 0.9))
    with pytest.raises(NoPlanError, match="out of the branch's reach"):
        out_of_reach.plan(start, _quat(cfg), np.random.default_rng(0))
    outside_box = Planner.from_config(cfg, smap, goal_in_base=(2.0, 0.0, 0.4), variant="baseline")
    with pytest.raises(NoPlanError, match="outside the workspace box"):
        outside_box.plan(start, _quat(cfg), np.random.default_rng(0))
    # Within reach but with no safe point in the goal ball: low in the box and far out from the base the
    # branch must bow up above the grasp point (caution).
    goal = np.array([0.25, -0.2, 0.05])
    probe = goal + np.random.default_rng(0).uniform(-0.05, 0.05, (500, 3))
    probe = probe[np.linalg.norm(probe - goal, axis=1) <= 0.05]
    assert not np.any(smap.zones_of(probe) == Zone.SAFE)
    infeasible = Planner.from_config(cfg, smap, goal_in_base=goal)
    with pytest.raises(NoPlanError, match="no point of the goal region is feasible"):
        infeasible.plan(start, _quat(cfg), np.random.default_rng(0))


def test_budget_exhausted_raises(cfg: ExperimentConfig) -> None:
    tiny = with_overrides(cfg, {"planner.max_iterations": 5, "planner.variant": "baseline"})
    with pytest.raises(NoPlanError, match="not reached in 5 iterations"):
        Planner.from_config(tiny).plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(0))


def test_deterministic_for_a_seed(cfg: ExperimentConfig, planners: dict[str, Planner]) -> None:
    for variant, planner in planners.items():
        a = planner.plan(cfg.campaign.starts_m[1], _quat(cfg), np.random.default_rng(7))
        b = planner.plan(cfg.campaign.starts_m[1], _quat(cfg), np.random.default_rng(7))
        c = planner.plan(cfg.campaign.starts_m[1], _quat(cfg), np.random.default_rng(8))
        meta_a = {k: v for k, v in a.meta().items() if k != "planning_wall_time_s"}
        meta_b = {k: v for k, v in b.meta().items() if k != "planning_wall_time_s"}
        files = [
            dumps_plan(PlanFile("base_link", variant, p.p_grasp_in_base, p.quat_xyzw, m))
            for p, m in ((a, meta_a), (b, meta_b))
        ]
        assert files[0] == files[1]
        assert np.array_equal(a.tree_in_base, b.tree_in_base)
        assert not np.array_equal(a.p_grasp_in_base, c.p_grasp_in_base)


@settings(max_examples=12, deadline=None, derandomize=True, database=None)
@given(seed=SEEDS, which=st.integers(min_value=0, max_value=19))
def test_leaves_a_caution_start_downhill(
    seed: int,
    which: int,
    cfg: ExperimentConfig,
    smap: SafetyMap,
    planners: dict[str, Planner],
    caution_starts: np.ndarray,
) -> None:
    planner = planners["informed"]
    plan = planner.plan(caution_starts[which], _quat(cfg), np.random.default_rng(seed))
    zones, _ = smap.zone_of(_check_points(plan, cfg))
    assert not np.any(zones == Zone.RISKY)  # never enters a risky zone
    # Along the path, every tree vertex is strictly nearer the safe zone than its parent until safe.
    m = planner.exit_measure(plan.path_nodes_in_base)
    unsafe = m > 0
    assert unsafe[0]
    assert np.all(np.diff(m[unsafe]) < 0.0)
    assert np.all(unsafe[: unsafe.sum()])  # once safe, it stays safe
    # No point on an edge is deeper in caution than the vertex the edge leaves from.
    for a, b, ma in zip(plan.path_nodes_in_base[:-1], plan.path_nodes_in_base[1:], m[:-1], strict=True):
        assert planner.exit_measure(edge_check_points(a, b, cfg.planner)).max(initial=0.0) <= ma
    assert plan.goal_offset_m <= cfg.planner.goal_radius_m


def test_leaves_a_risky_start(cfg: ExperimentConfig, smap: SafetyMap, planners: dict[str, Planner]) -> None:
    base = np.array(cfg.scene.branch_base_in_base_m)
    s1 = np.array(cfg.campaign.starts_m[0])
    L = cfg.branch.grasp_arc_length_m
    start = base + (s1 - base) * 1.02 * L / np.linalg.norm(s1 - base)  # 2% beyond reach: RISKY
    assert smap.zone_code(start) == Zone.RISKY
    plan = planners["informed"].plan(start, _quat(cfg), np.random.default_rng(0))
    zones, _ = smap.zone_of(plan.path_nodes_in_base)
    assert zones[0] == Zone.RISKY and np.all(zones[1:] != Zone.RISKY)  # only the start itself is risky
    # Baseline from outside the box: it walks into the box and stays there.
    outside = planners["baseline"].plan([0.1, 0.0, 0.5], _quat(cfg), np.random.default_rng(0))
    lo = np.array(cfg.planner.workspace_min_m)
    assert np.all(outside.path_nodes_in_base[1:][:, 0] > outside.path_nodes_in_base[0, 0])
    assert np.all(outside.path_nodes_in_base[-3:] >= lo)


class _BelowPlane(FeasibleSet):
    """A toy constraint, z <= z_max, standing in for a predicted-force bound: one class, nothing else."""

    def __init__(self, planner: Planner, z_max: float) -> None:
        super().__init__(planner.lo, planner.hi, planner.cfg.exit_grid_m, "below-plane")
        self.z_max = z_max

    def contains(self, x: float, y: float, z: float) -> bool:
        return z <= self.z_max

    def contains_points(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points)[:, 2] <= self.z_max

    def excludes_ball(self, centre: np.ndarray, radius_m: float) -> str | None:
        return f"lies above z = {self.z_max} m" if centre[2] - radius_m > self.z_max else None


class _Height:
    """A toy node cost (1 per metre of height), standing in for a predicted-force cost term."""

    def __call__(self, x: float, y: float, z: float) -> float:
        return z


def test_a_feasible_set_and_a_cost_term_plug_in(
    cfg: ExperimentConfig, smap: SafetyMap, planners: dict[str, Planner], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The extension points of the predictive variant: a new feasible set intersected with the informed
    one and a new cost term, per plan or as a registered strategy, with no change to the search."""
    informed = planners["informed"]
    z_max = 0.55  # start 1 is at z = 0.52, the goal at 0.36; the informed paths from it rise to ~0.6
    below = Intersection(informed.feasible_set, _BelowPlane(informed, z_max))
    for seed in range(3):
        plan = informed.plan(
            cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(seed), feasible_set=below
        )
        assert plan.tree_in_base[:, 2].max() <= z_max  # every node (not only the path) obeys it
        assert _check_points(plan, cfg)[:, 2].max() <= z_max + 1e-12  # and every edge check point
        _assert_in_feasible_set(_check_points(plan, cfg), cfg, smap)
    with pytest.raises(NoPlanError, match="lies above z = 0.1 m"):
        informed.plan(
            cfg.campaign.starts_m[0],
            _quat(cfg),
            np.random.default_rng(0),
            feasible_set=Intersection(informed.feasible_set, _BelowPlane(informed, 0.1)),
        )
    # A cost term adds to the tree cost of the path: its nodes' heights (root excluded).
    plan = informed.plan(
        cfg.campaign.starts_m[0],
        _quat(cfg),
        np.random.default_rng(5),
        costs=Objective(node_terms=(_Height(),)),
        finish_at_goal_center=False,
    )
    nodes = plan.path_nodes_in_base
    length = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
    assert plan.cost == pytest.approx(length + nodes[1:, 2].sum(), rel=1e-9)  # other summation order
    # As a registered variant: one registry entry with its strategy.
    strategy = PlannerStrategy(
        zone_aware=True,
        feasible_set=lambda p: Intersection(INFORMED.feasible_set(p), _BelowPlane(p, z_max)),
    )
    entry = variants.Variant(
        "below-plane",
        "a toy",
        True,
        False,
        False,
        "k",
        "x",
        "-",
        variants.plugin_seed_index("below-plane"),
        strategy=strategy,
    )
    variants.register(entry)
    try:
        toy = Planner.from_config(cfg, smap, variant="below-plane")
        plan = toy.plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(1))
        assert plan.variant == "below-plane" and plan.tree_in_base[:, 2].max() <= z_max
    finally:
        variants.unregister("below-plane")


def test_plan_command_writes_plan_and_figure(tmp_path: Path) -> None:
    runner = CliRunner()
    for variant in ("baseline", "informed", "force-aware", "predictive"):
        out = tmp_path / f"{variant}.json"
        res = runner.invoke(
            app, ["plan", "--start", "3", "--variant", variant, "--seed", "4", "--out", str(out)]
        )
        assert res.exit_code == 0, res.output
        pf = load_plan(out)
        assert pf.variant == variant and out.with_suffix(".png").stat().st_size > 10_000
        meta = pf.meta
        for key in (
            "variant",
            "seed",
            "start",
            "goal",
            "goal_radius",
            "branch_base",
            "grasp_arc_length",
            "iterations",
            "nodes",
            "planning_wall_time_s",
            "path_length_m",
            "refine_iterations",
            "refine_time_s",
            "config_digest",
        ):
            assert key in meta, key
        # The predictive variant plans through its predictor (prior EI) and says what it assumed.
        predicted = {"predicted_ei_n_m2", "predicted_limit_n", "predicted_peak_n", "provisional"}
        assert predicted <= set(meta) if variant == "predictive" else not predicted & set(meta)
        if variant == "predictive":
            assert meta["predicted_peak_n"] <= meta["predicted_limit_n"] <= 40.0
        assert meta["seed"] == 4 and meta["start_index"] == 3
    # Same config and seed: the same bytes, but for the measured wall time.
    again = tmp_path / "again.json"
    res = runner.invoke(
        app,
        [
            "plan",
            "--start",
            "3",
            "--variant",
            "force-aware",
            "--seed",
            "4",
            "--out",
            str(again),
            "--plot",
            str(tmp_path / "fig.png"),
        ],
    )
    assert res.exit_code == 0, res.output

    def masked(p: Path) -> str:
        data = json.loads(p.read_text())
        data["meta"]["planning_wall_time_s"] = 0.0
        return json.dumps(data)

    assert masked(again) == masked(tmp_path / "force-aware.json")
    lines = [
        a != b
        for a, b in zip(
            again.read_text().splitlines(),
            (tmp_path / "force-aware.json").read_text().splitlines(),
            strict=True,
        )
    ]
    assert sum(lines) <= 1  # only the wall-time line may differ


def test_plan_command_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "none.json"
    res = runner.invoke(app, ["plan", "--goal", "0.2,-0.7,0.9", "--out", str(out)])
    assert res.exit_code == 4 and "out of the branch's reach" in res.output
    assert not out.exists() and not out.with_suffix(".png").exists()
    res = runner.invoke(app, ["plan", "--start", "9", "--out", str(out)])
    assert res.exit_code == 2 and "--start: index 9 out of range 1..5" in res.output
    res = runner.invoke(app, ["plan", "--start", "0.5,0.1", "--out", str(out)])
    assert res.exit_code == 2 and "x,y,z" in res.output
    res = runner.invoke(
        app, ["plan", "--start", "0.62,0.15,0.43", "--variant", "baseline", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert load_plan(out).meta["start_index"] is None


@PLANS
@given(seed=SEEDS)
def test_plans_finish_at_the_goal_centre_when_feasible(
    seed: int, cfg: ExperimentConfig, smap: SafetyMap
) -> None:
    """The last segment to the goal centre is appended only when it is feasible; without the option the
    path ends at the first node inside the goal region."""
    goal = np.array(cfg.campaign.goal_m)
    on = Planner.from_config(
        with_overrides(cfg, {"planner.finish_at_goal_center": True}), smap, variant="informed"
    )
    off = Planner.from_config(
        with_overrides(cfg, {"planner.finish_at_goal_center": False}), smap, variant="informed"
    )
    a = on.plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(seed))
    b = off.plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(seed))
    assert np.array_equal(a.p_grasp_in_base[-1], goal)  # the goal (0.45, -0.43, 0.36) is SAFE
    assert b.goal_offset_m <= cfg.planner.goal_radius_m
    if b.goal_offset_m == 0.0:  # a goal sample became the goal node itself: nothing to append
        assert np.array_equal(a.p_grasp_in_base, b.p_grasp_in_base)
    else:
        assert a.p_grasp_in_base.shape[0] > b.p_grasp_in_base.shape[0]
    assert a.cost == b.cost  # the same tree: the extra segment is not a tree edge
    _assert_in_feasible_set(_check_points(a, cfg), cfg, smap)
