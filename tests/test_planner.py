"""Constrained RRT* (branchbench.planner) and ``branchbench plan``."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config import ExperimentConfig, load_config, with_overrides
from branchbench.cost_terms import FailedPathPenalty
from branchbench.errors import NoPlanError
from branchbench.orientation import quat_angle_rad
from branchbench.plan_file import PlanFile, dumps_plan, load_plan
from branchbench.planner import Plan, Planner, edge_check_points
from branchbench.safety_map import SafetyMap, load_or_build_safety_map
from branchbench.zones import Zone

SEEDS = range(6)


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


def _quat(cfg: ExperimentConfig) -> np.ndarray:
    return np.array(cfg.campaign.start_quat_xyzw)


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
def test_informed_plans_respect_reach_and_zones(
    variant: str, cfg: ExperimentConfig, smap: SafetyMap, planners: dict[str, Planner]
) -> None:
    planner = planners[variant]
    failed = []
    if variant == "force-aware":
        failed = [planners["informed"].plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(99))]
    R = cfg.planner.goal_radius_m
    for start in cfg.campaign.starts_m:
        for seed in SEEDS:
            plan = planner.plan(
                start,
                _quat(cfg),
                np.random.default_rng(seed),
                failed_paths=[f.p_grasp_in_base for f in failed],
            )
            _assert_in_feasible_set(_check_points(plan, cfg), cfg, smap)
            assert np.array_equal(plan.p_grasp_in_base[0], np.array(start))  # starts exactly at the start
            assert plan.goal_offset_m <= R  # ends in the goal region
            # Waypoints no further apart than the configured spacing (1e-12 m: rounding of the division).
            steps = np.linalg.norm(np.diff(plan.p_grasp_in_base, axis=0), axis=1)
            assert steps.max() <= cfg.planner.waypoint_spacing_m + 1e-12


def test_baseline_stays_in_box_and_reaches_goal(cfg: ExperimentConfig, planners: dict[str, Planner]) -> None:
    lo, hi = np.array(cfg.planner.workspace_min_m), np.array(cfg.planner.workspace_max_m)
    for start in cfg.campaign.starts_m:
        for seed in SEEDS:
            plan = planners["baseline"].plan(start, _quat(cfg), np.random.default_rng(seed))
            assert np.all(plan.tree_in_base >= lo) and np.all(plan.tree_in_base <= hi)
            assert plan.goal_offset_m <= cfg.planner.goal_radius_m
            # Tree cost of a penalty-free path is its length (sums of the same edge lengths: 1e-9 m),
            # less the final segment to the goal centre when one was appended (not a tree edge).
            nodes = plan.path_nodes_in_base
            extra = 0.0
            appended = len(nodes) > 1 and np.linalg.norm(nodes[-2] - plan.goal_in_base) <= plan.goal_radius_m
            if np.array_equal(nodes[-1], plan.goal_in_base) and appended:
                extra = float(np.linalg.norm(nodes[-1] - nodes[-2]))
            assert plan.cost == pytest.approx(plan.length_m - extra, abs=1e-9)


def test_orientations_slerp_from_start_to_goal(cfg: ExperimentConfig, planners: dict[str, Planner]) -> None:
    q_start = np.array([0.0, 0.0, 0.0, 1.0])
    plan = planners["informed"].plan(cfg.campaign.starts_m[2], q_start, np.random.default_rng(0))
    q = plan.quat_xyzw
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)  # unit, to rounding
    assert np.array_equal(q[0], q_start)
    total = quat_angle_rad(q_start, np.array(cfg.campaign.goal_quat_xyzw))
    assert quat_angle_rad(q[-1], np.array(cfg.campaign.goal_quat_xyzw)) < 1e-9  # ends at the goal's
    # Constant rotation per metre of path: angle step / distance step is total angle / length (1e-6 rad/m:
    # float rounding of short steps).
    ds = np.linalg.norm(np.diff(plan.p_grasp_in_base, axis=0), axis=1)
    dang = np.array([quat_angle_rad(a, b) for a, b in zip(q[:-1], q[1:], strict=True)])
    np.testing.assert_allclose(dang / ds, total / plan.length_m, atol=1e-6)


@pytest.mark.parametrize("variant", ["baseline", "informed"])
def test_best_cost_never_increases(variant: str, cfg: ExperimentConfig, smap: SafetyMap) -> None:
    refined = with_overrides(cfg, {"planner.refine_iterations": 1500})
    planner = Planner.from_config(refined, smap, variant=variant)  # type: ignore[arg-type]
    for seed in range(4):
        plan = planner.plan(cfg.campaign.starts_m[seed], _quat(cfg), np.random.default_rng(seed))
        hist = plan.cost_history
        assert hist.shape[0] >= 1
        assert np.all(np.diff(hist[:, 1]) < 0.0)  # recorded only on improvement: strictly decreasing
        assert np.all(np.diff(hist[:, 0]) > 0)
        assert hist[0, 0] == plan.first_solution_iteration
        assert plan.iterations == plan.first_solution_iteration + 1500
        assert plan.cost == hist[-1, 1]
        # Refining cannot make the path worse than the first solution.
        assert plan.cost <= hist[0, 1]


def _mean_distance(points: np.ndarray, zeta: np.ndarray) -> float:
    return float(np.linalg.norm(points[:, None, :] - zeta[None, :, :], axis=2).min(axis=1).mean())


@pytest.mark.parametrize("refine", [0, 300])
def test_penalised_replan_keeps_away_from_failed_path(
    refine: int, cfg: ExperimentConfig, smap: SafetyMap
) -> None:
    rcfg = with_overrides(cfg, {"planner.replan_refine_iterations": refine})
    planner = Planner.from_config(rcfg, smap, variant="force-aware")
    plain, penalised = [], []
    for seed in range(8):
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


def test_penalties_of_failed_paths_add_up(cfg: ExperimentConfig, smap: SafetyMap) -> None:
    z1 = np.array([[0.5, 0.0, 0.5], [0.6, 0.0, 0.5]])
    z2 = np.array([[0.5, 0.05, 0.5]])
    eps, r = cfg.planner.penalty_epsilon_m, cfg.planner.penalty_radius_m
    q = (0.5, 0.02, 0.5)
    one, both = FailedPathPenalty([z1], r, eps), FailedPathPenalty([z1, z2], r, eps)
    # Eq. 8: 1 / (min distance + eps); distances 0.02 m and 0.03 m. Exact up to float rounding (1e-9).
    assert one(*q) == pytest.approx(1 / (0.02 + eps), rel=1e-9)
    assert both(*q) == pytest.approx(1 / (0.02 + eps) + 1 / (0.03 + eps), rel=1e-9)
    assert both(0.5, 0.5, 0.5) == 0.0  # farther than r' from both


def test_unreachable_goal_fails_fast(cfg: ExperimentConfig, smap: SafetyMap) -> None:
    start = cfg.campaign.starts_m[0]
    out_of_reach = Planner.from_config(cfg, smap, goal_in_base=(1.0, 0.5, 0.9))  # 1.41 m from the base
    with pytest.raises(NoPlanError, match="out of the branch's reach"):
        out_of_reach.plan(start, _quat(cfg), np.random.default_rng(0))
    outside_box = Planner.from_config(cfg, smap, goal_in_base=(2.0, 0.0, 0.4), variant="baseline")
    with pytest.raises(NoPlanError, match="outside the workspace box"):
        outside_box.plan(start, _quat(cfg), np.random.default_rng(0))
    # Within reach but with no safe point in the goal ball: 0.45 m out and only 0.35 m above the base the
    # branch must bow up above the grasp point (caution); the safe band starts ~0.3 m higher.
    base = np.array(cfg.scene.branch_base_in_base_m)
    goal = base + np.array([0.45, 0.0, 0.35])
    assert smap.zone_code(goal) != Zone.SAFE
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


def _first_non_safe_point(smap: SafetyMap, cfg: ExperimentConfig, zone: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    pts = rng.uniform(cfg.planner.workspace_min_m, cfg.planner.workspace_max_m, (20000, 3))
    rel = pts - np.array(cfg.scene.branch_base_in_base_m)
    zones, _ = smap.zone_of(pts)
    return pts[(zones == zone) & (np.linalg.norm(rel, axis=1) < 0.97)][0]


def test_leaves_a_caution_start_downhill(
    cfg: ExperimentConfig, smap: SafetyMap, planners: dict[str, Planner]
) -> None:
    planner = planners["informed"]
    start = _first_non_safe_point(smap, cfg, Zone.CAUTION)
    for seed in range(3):
        plan = planner.plan(start, _quat(cfg), np.random.default_rng(seed))
        pts = _check_points(plan, cfg)
        zones, _ = smap.zone_of(pts)
        assert not np.any(zones == Zone.RISKY)  # never enters a risky zone
        # Along the path, every tree vertex is strictly nearer the safe zone than its parent until safe.
        m = planner.exit_measure(plan.path_nodes_in_base)
        unsafe = m > 0
        assert np.all(np.diff(m[unsafe]) < 0.0)
        assert np.all(unsafe[: unsafe.sum()])  # once safe, it stays safe
        # No point on an edge is deeper in caution than the vertex the edge leaves from.
        for a, b, ma in zip(plan.path_nodes_in_base[:-1], plan.path_nodes_in_base[1:], m[:-1], strict=True):
            assert planner.exit_measure(edge_check_points(a, b, cfg.planner)).max(initial=0.0) <= ma
        assert plan.goal_offset_m <= cfg.planner.goal_radius_m


def test_leaves_a_risky_start(cfg: ExperimentConfig, smap: SafetyMap, planners: dict[str, Planner]) -> None:
    base = np.array(cfg.scene.branch_base_in_base_m)
    s1 = np.array(cfg.campaign.starts_m[0])
    start = base + (s1 - base) * 1.02 / np.linalg.norm(s1 - base)  # 2% beyond reach: RISKY
    assert smap.zone_code(start) == Zone.RISKY
    plan = planners["informed"].plan(start, _quat(cfg), np.random.default_rng(0))
    zones, _ = smap.zone_of(plan.path_nodes_in_base)
    assert zones[0] == Zone.RISKY and np.all(zones[1:] != Zone.RISKY)  # only the start itself is risky
    # Baseline from outside the box: it walks into the box and stays there.
    outside = planners["baseline"].plan([0.1, 0.0, 0.5], _quat(cfg), np.random.default_rng(0))
    lo = np.array(cfg.planner.workspace_min_m)
    assert np.all(outside.path_nodes_in_base[1:][:, 0] > outside.path_nodes_in_base[0, 0])
    assert np.all(outside.path_nodes_in_base[-3:] >= lo)


def test_plan_command_writes_plan_and_figure(tmp_path: Path) -> None:
    runner = CliRunner()
    for variant in ("baseline", "informed", "force-aware"):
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
    res = runner.invoke(app, ["plan", "--goal", "1.0,0.5,0.9", "--out", str(out)])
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


def test_plans_finish_at_the_goal_centre_when_feasible(cfg: ExperimentConfig, smap: SafetyMap) -> None:
    """The last segment to the goal centre is appended only when it is feasible; without the option the
    path ends at the first node inside the goal region."""
    goal = np.array(cfg.campaign.goal_m)
    on = Planner.from_config(cfg, smap, variant="informed")
    off = Planner.from_config(
        with_overrides(cfg, {"planner.finish_at_goal_center": False}), smap, variant="informed"
    )
    for seed in SEEDS:
        a = on.plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(seed))
        b = off.plan(cfg.campaign.starts_m[0], _quat(cfg), np.random.default_rng(seed))
        assert np.array_equal(a.p_grasp_in_base[-1], goal)  # the goal (0.45, -0.43, 0.36) is SAFE
        assert 0.0 < b.goal_offset_m <= cfg.planner.goal_radius_m
        assert a.cost == b.cost  # the same tree: the extra segment is not a tree edge
        _assert_in_feasible_set(_check_points(a, cfg), cfg, smap)


def test_penalised_cost_is_length_plus_node_penalties(cfg: ExperimentConfig, smap: SafetyMap) -> None:
    """Eq. 8: a node's cost is its path length plus its own penalty, kept through every rewire; so a
    replan's cost equals its tree-path length plus the penalties of its nodes (root excluded)."""
    planner = Planner.from_config(cfg, smap, variant="force-aware")
    q = _quat(cfg)
    for seed in range(5):
        failed = planner.plan(cfg.campaign.starts_m[0], q, np.random.default_rng(100 + seed))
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
