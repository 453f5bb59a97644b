"""The closed-loop trial: force-aware replanning, its log, and ``execute --replan``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.experiment.rig import TrialRig
from branchbench.experiment.task import TaskGeometry
from branchbench.experiment.trial import SHORT_REPLAN_M, run_trial_detailed
from branchbench.experiment.trial_spec import TrialSpec, trial_seed, trial_streams
from branchbench.io.log_reader import read_log
from branchbench.io.log_writer import TrialLog
from branchbench.io.topics import PLAN_TOPIC
from branchbench.planning.planner import Planner
from branchbench.sim.simulation import Simulation


@pytest.fixture(scope="module")
def low_bound_cfg(tmp_path_factory: pytest.TempPathFactory) -> ExperimentConfig:
    """Smoke config with a 25 N bound: the smoke starts' paths pass it, so replanning has work to do."""
    cfg = load_config("configs/smoke.toml")
    cache = tmp_path_factory.mktemp("cache")
    return with_overrides(cfg, {"sensing.threshold_n": 25.0, "model.cache_dir": str(cache)})


def _parts(cfg: ExperimentConfig, start: int = 1) -> tuple[Simulation, Planner, TaskGeometry]:
    rig = TrialRig(cfg)
    st = rig.task.start(start)
    return rig.simulation(st), rig.kit(st).planners["force-aware"], rig.task


def test_force_aware_trial_replans_and_logs_every_plan(
    low_bound_cfg: ExperimentConfig, tmp_path: Path
) -> None:
    sim, planner, task = _parts(low_bound_cfg)
    spec = TrialSpec("force-aware", 1, 1, trial_seed(low_bound_cfg.campaign.seed, 1, 1))
    with TrialLog(tmp_path / "t.mcap") as log:
        result, follows = run_trial_detailed(low_bound_cfg, spec, sim, planner, task, log)
    assert result.replans >= 1, result.reason
    # Follows alternate: a plan that ends on the force test, then the unloading retreat's steps (each a
    # short straight follow, ended at its end or by another stop), then the replan.
    plans = [f for f in follows if len(f.executed_path_in_base) and f.status != "done" or f is follows[-1]]
    assert plans[-1] is follows[-1]
    assert sum(f.status == "force" for f in follows) >= result.replans
    assert result.retreats >= 1
    assert 0 <= result.short_replans <= result.replans
    assert result.median_replan_move_m >= 0.0
    # A trial that ends with the branch held, within R of the goal, in time, is a success (the paper's rule:
    # the plan followed to its end); a miss ends outside R.
    R = low_bound_cfg.planner.goal_radius_m
    if result.outcome == "missed":
        assert result.goal_offset_m > R
    if not result.slip and result.outcome in ("success", "missed"):
        assert result.success == (result.goal_offset_m <= R)
    assert SHORT_REPLAN_M == 0.01
    rec = read_log(tmp_path / "t.mcap")
    assert len(rec.paths) == result.replans + 1  # the first plan and every replan on /plan
    texts = list(rec.events["text"])
    assert "replan 1" in texts and texts[-1] == f"outcome: {result.outcome}"
    assert PLAN_TOPIC in rec.topics
    # Samples are streamed to the log during each follow(): every sample once, in time order.
    assert len(rec.wrench) == sum(len(f.force_t_s) for f in follows)
    assert np.all(np.diff(rec.wrench["t_s"].to_numpy()) > 0)


def test_same_seed_same_trial(low_bound_cfg: ExperimentConfig) -> None:
    # The time limit counts the planner's wall time, so a trial that runs into it ends a few samples
    # apart from run to run; a limit the trial does not reach (and a replan cap, to keep it short) makes
    # it a pure function of the seed.
    cfg = with_overrides(low_bound_cfg, {"campaign.time_limit_s": 400.0, "campaign.max_replans": 4})
    sim, planner, task = _parts(cfg, 2)
    spec = TrialSpec("force-aware", 2, 1, 12345)
    a, _ = run_trial_detailed(cfg, spec, sim, planner, task)
    b, _ = run_trial_detailed(cfg, spec, sim, planner, task)
    assert a.outcome != "timeout"
    ra, rb = a.row(), b.row()
    for timing in ("compute_time_s", "planning_time_s", "trial_time_s"):
        ra.pop(timing), rb.pop(timing)
    assert ra == rb


def test_streams_are_paired_across_variants() -> None:
    """Branch and sensor streams are shared by the variants of one (start, trial); the planner's is not."""
    a = trial_streams(TrialSpec("baseline", 1, 1, 7))
    b = trial_streams(TrialSpec("force-aware", 1, 1, 7))
    assert a[0].random() == b[0].random() and a[1].random() == b[1].random()
    assert a[2].random() != b[2].random()


def test_execute_replan_cli(low_bound_cfg: ExperimentConfig, tmp_path: Path) -> None:
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(
        f'extends = "{Path("configs/smoke.toml").resolve()}"\n[sensing]\nthreshold_n = 25.0\n'
        f'[model]\ncache_dir = "{low_bound_cfg.model.cache_dir}"\n'
    )
    runner = CliRunner()
    plan = tmp_path / "plan.json"
    res = runner.invoke(
        app, ["plan", "--config", str(cfg_file), "--start", "1", "--variant", "informed", "--out", str(plan)]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(
        app,
        [
            "execute",
            "--config",
            str(cfg_file),
            "--plan",
            str(plan),
            "--start",
            "1",
            "--replan",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "replans" in res.output
    import json

    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["replans"] >= 1 and summary["variant"] == "force-aware"


def test_trial_logs_replay_in_ros_tools(low_bound_cfg: ExperimentConfig, tmp_path: Path) -> None:
    """Every topic of a campaign trial's log decodes with an independent reader (rosbags' ROS 2 type
    store), the viewer topics included, for successive trials run on one simulation."""
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader

    rig = TrialRig(low_bound_cfg)
    for k in (1, 2):
        path = tmp_path / f"t{k}.mcap"
        with TrialLog(path) as log:
            result = rig.run(TrialSpec("informed", 1, k, trial_seed(low_bound_cfg.campaign.seed, 1, k)), log)
        counts: dict[str, int] = {}
        with AnyReader([path]) as reader:
            for conn, _, raw in reader.messages():
                reader.deserialize(raw, conn.msgtype)
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
        assert counts["/robot_description"] == 1 and counts["/tf_static"] == 1
        n = counts["/force_torque_sensor_broadcaster/wrench"]
        assert counts["/tf"] == n and counts["/joint_states"] == n
        # Markers at 20 Hz over the trial's motion, in each trial (the rate starts over with each log).
        assert abs(counts["/branch/markers"] - 20 * result.motion_time_s) <= 3


def _through_the_goal(cfg: ExperimentConfig, beyond_m: float) -> tuple[np.ndarray, np.ndarray, TrialRig]:
    """Waypoints from start 1 straight through the goal centre and ``beyond_m`` past it, orientation held."""
    rig = TrialRig(cfg, variant_names=("informed",))
    st = rig.task.start(1)
    p0, goal = st.rest.p_start_in_base, np.array(cfg.campaign.goal_m)
    u = (goal - p0) / np.linalg.norm(goal - p0)
    end = goal + beyond_m * u
    n = int(np.linalg.norm(end - p0) / 0.02) + 1
    return np.linspace(p0, end, n), np.tile(st.rest.quat_start_xyzw, (n, 1)), rig


@pytest.mark.parametrize("stop_on_entry", [False, True])
def test_success_is_judged_where_the_plan_ends(low_bound_cfg: ExperimentConfig, stop_on_entry: bool) -> None:
    """A plan through the goal region that ends 4 cm beyond its edge: by the paper's rule (followed to the
    end) a miss, with the closest approach inside R; by the earlier stop-on-entry reading a success at
    the region's edge (issue 16)."""
    cfg = with_overrides(
        low_bound_cfg,
        {
            "sensing.threshold_n": 500.0,
            "branch.slip_force_n": 1000.0,
            "campaign.stop_on_entry": stop_on_entry,
        },
    )
    R = cfg.planner.goal_radius_m
    p, q, rig = _through_the_goal(cfg, R + 0.04)
    st = rig.task.start(1)
    spec = TrialSpec("informed", 1, 1, trial_seed(cfg.campaign.seed, 1, 1))
    result, _ = run_trial_detailed(
        cfg, spec, rig.simulation(st), rig.kit(st).planners["informed"], rig.task, first_waypoints=(p, q)
    )
    if stop_on_entry:
        assert result.outcome == "success" and R - 0.005 <= result.goal_offset_m <= R
    else:
        assert result.min_goal_distance_m < R / 2  # it went through the region
        # the servo ends within its 2 mm final tolerance of the last waypoint, 4 cm outside R
        assert result.outcome == "missed" and result.goal_offset_m == pytest.approx(R + 0.04, abs=0.003)


def test_a_plan_ends_at_its_first_node_in_the_goal_region(low_bound_cfg: ExperimentConfig) -> None:
    """planner.finish_at_goal_center = false (the paper's code): the path's last waypoint is the first tree
    node inside R - goal_margin of the goal; every earlier waypoint is outside it."""
    rig = TrialRig(low_bound_cfg, variant_names=("informed",))
    st = rig.task.start(1)
    assert not low_bound_cfg.planner.finish_at_goal_center
    plan = (
        rig.kit(st)
        .planners["informed"]
        .plan(
            st.rest.p_start_in_base,
            st.rest.quat_start_xyzw,
            np.random.default_rng(3),
            quat_goal_xyzw=st.quat_goal_xyzw,
        )
    )
    pc = low_bound_cfg.planner
    d = np.linalg.norm(np.asarray(plan.path_nodes_in_base) - np.array(low_bound_cfg.campaign.goal_m), axis=1)
    assert (
        d[-1] <= pc.goal_radius_m - pc.goal_margin_m and (d[:-1] > pc.goal_radius_m - pc.goal_margin_m).all()
    )
    assert np.allclose(plan.p_grasp_in_base[-1], plan.path_nodes_in_base[-1])
