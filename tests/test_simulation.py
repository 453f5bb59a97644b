"""The executor: a straight start-goal segment, slip, force stop, determinism, logging."""

from __future__ import annotations

import numpy as np
import pytest

from branchbench.config import ExperimentConfig, with_overrides
from branchbench.errors import SimulationError
from branchbench.simulation import Simulation


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    return ExperimentConfig()


@pytest.fixture(scope="module")
def sim(cfg) -> Simulation:
    return Simulation.build(cfg, np.random.default_rng(0))


def _segment(a, b, spacing=0.02):
    n = max(2, int(np.ceil(np.linalg.norm(np.subtract(b, a)) / spacing)) + 1)
    return np.linspace(a, b, n)


def _quats(cfg, n):
    return np.tile(cfg.campaign.start_quat_xyzw, (n, 1))


def test_follow_before_reset_raises(cfg) -> None:
    s = Simulation.build(cfg, np.random.default_rng(0))
    with pytest.raises(SimulationError, match="reset_to_start"):
        s.follow(np.zeros((2, 3)), _quats(cfg, 2), stop_on_force=False, time_limit_s=1.0)


def test_start_state_matches_the_model_shape(sim, cfg) -> None:
    for p in cfg.campaign.starts_m:
        st = sim.reset_to_start(np.array(p), np.array(cfg.campaign.start_quat_xyzw))
        # The rod is placed on the model's minimum-energy curve and settles off it by 1-9 mm (measured): the
        # 20-edge discretisation dominates (40 edges: <= 4.6 mm), plus the grasp point's <= 1.6 mm servo
        # residual; the rod's own weight is negligible (same with gravity off). Issue 3 asks for 2 cm.
        assert st.shape_error_m < 0.02
        # The servo holds the start pose during the settle against the preload (measured residual <= 1.6 mm).
        assert np.linalg.norm(st.p_grasp_in_base - p) < 3e-3
        assert st.zone == "safe"
        assert sim.grasp_on


def test_straight_segment_reaches_goal_below_60_n(sim, cfg) -> None:
    start, goal = np.array(cfg.campaign.starts_m[0]), np.array(cfg.campaign.goal_m)
    sim.reset_to_start(start, np.array(cfg.campaign.start_quat_xyzw))
    p = _segment(start, goal)
    r = sim.follow(
        p, _quats(cfg, len(p)), stop_on_force=False, time_limit_s=60.0, goal_m=goal, goal_radius_m=0.05
    )
    assert r.status == "done", r.reason
    assert r.reached_goal
    assert not r.slipped
    # Calibration target (issue 3): a straight segment in the safe zone stays below the informed planner's
    # 60 N in every axis of the tared reading.
    assert r.peak_force_n.max() < 60.0
    assert r.executed_path_in_base.shape == (len(r.force_t_s), 3)
    # Base-frame force is a rotation of the sensor-frame force: equal norms to round-off.
    assert np.allclose(
        np.linalg.norm(r.force_in_base_n, axis=1), np.linalg.norm(r.force_n, axis=1), atol=1e-9
    )
    assert np.all(np.diff(r.force_t_s) > 0)
    # 100 Hz samples: spacing equals the sensor period to float round-off.
    assert np.allclose(np.diff(r.force_t_s), 1 / cfg.sensing.rate_hz, atol=1e-9)


def test_pulling_beyond_reach_slips_and_force_drops(sim, cfg) -> None:
    start = np.array(cfg.campaign.starts_m[0])
    base = np.array(cfg.scene.branch_base_in_base_m)
    sim.reset_to_start(start, np.array(cfg.campaign.start_quat_xyzw))
    end = base + (start - base) / np.linalg.norm(start - base) * 1.15 * cfg.branch.grasp_arc_length_m
    p = _segment(start, end)
    r = sim.follow(p, _quats(cfg, len(p)), stop_on_force=False, time_limit_s=30.0)
    assert r.status == "slip"
    assert r.slipped and not sim.grasp_on
    assert r.grasp_force_true_n > cfg.branch.slip_force_n
    # The tared peak passes 100 N too (paper Fig. 3a).
    assert r.peak_force_norm_n > 100.0
    # After the release the sensor carries only the (compensated) gripper: the untared reading, tared value
    # + bias, returns to ~0. Tolerance 2 N: 0.3 N noise through the filter plus the arm's small motion.
    untared = r.force_n[-10:] + sim.sensor.bias[:3]
    assert np.abs(untared).max() < 2.0


def test_force_stop(cfg) -> None:
    c = with_overrides(cfg, {"sensing.threshold_n": 5.0})
    s = Simulation.build(c, np.random.default_rng(0))
    start, goal = np.array(c.campaign.starts_m[1]), np.array(c.campaign.goal_m)
    s.reset_to_start(start, np.array(c.campaign.start_quat_xyzw))
    p = _segment(start, goal)
    r = s.follow(p, _quats(c, len(p)), stop_on_force=True, time_limit_s=60.0)
    assert r.status == "force"
    assert np.abs(r.force_n[-1]).max() > 5.0
    assert r.time_above_threshold_s == pytest.approx(1 / c.sensing.rate_hz)  # stopped at the first sample
    assert s.grasp_on
    # A second follow() continues the same simulation (a replan): time goes on, no reset, and the sensor's
    # 100 Hz grid continues across the hand-over (no duplicate sample; float round-off).
    r2 = s.follow(p[-3:], _quats(c, 3), stop_on_force=False, time_limit_s=0.3)
    assert r2.t_start_s == pytest.approx(r.t_end_s)
    assert r2.force_t_s[0] - r.force_t_s[-1] == pytest.approx(1 / c.sensing.rate_hz, abs=1e-9)
    assert r2.status == "timeout"
    # Starting above the threshold, a disarmed force stop (force_stop_from_n) does not trip until the force
    # passes that level.
    r3 = s.follow(p[-3:], _quats(c, 3), stop_on_force=True, time_limit_s=0.3, force_stop_from_n=1000.0)
    assert np.abs(r3.force_n[0]).max() > 5.0
    assert r3.status == "timeout", r3.reason


def test_same_seed_same_trace(cfg) -> None:
    start, goal = np.array(cfg.campaign.starts_m[2]), np.array(cfg.campaign.goal_m)
    p = _segment(start, goal)
    traces = []
    for _ in range(2):
        s = Simulation.build(cfg, np.random.default_rng(42))
        s.reset_to_start(start, np.array(cfg.campaign.start_quat_xyzw))
        traces.append(s.follow(p, _quats(cfg, len(p)), stop_on_force=False, time_limit_s=2.0))
    assert np.array_equal(traces[0].force_n, traces[1].force_n)
    assert np.array_equal(traces[0].executed_path_in_base, traces[1].executed_path_in_base)


def test_log_and_video_frames(sim, cfg, tmp_path) -> None:
    from branchbench.log import TrialLog, read_log

    start, goal = np.array(cfg.campaign.starts_m[3]), np.array(cfg.campaign.goal_m)
    sim.reset_to_start(start, np.array(cfg.campaign.start_quat_xyzw))
    p = _segment(start, goal)
    with TrialLog(tmp_path / "t.mcap") as log:
        r = sim.follow(
            p, _quats(cfg, len(p)), stop_on_force=False, time_limit_s=1.0, log=log, record_qpos_hz=10
        )
    rec = read_log(tmp_path / "t.mcap")
    assert len(rec.wrench) == len(r.force_t_s)
    assert np.allclose(rec.wrench[["fx", "fy", "fz"]].to_numpy(), r.force_n)
    assert len(rec.grasp_pose) == len(r.force_t_s) and len(rec.joint_states) == len(r.force_t_s)
    assert (
        r.qpos_frames.shape == (len(r.qpos_t_s), sim.model.nq) and len(r.qpos_t_s) == 11
    )  # both ends of 1 s


def test_execute_command(cfg, tmp_path) -> None:
    import json

    from typer.testing import CliRunner

    from branchbench.cli import app
    from branchbench.log import read_log
    from branchbench.plan_file import PlanFile, save_plan

    start = np.array(cfg.campaign.starts_m[2])
    p = _segment(start, start + np.array([-0.04, -0.03, 0.0]))  # 5 cm: a short, fast run
    save_plan(tmp_path / "plan.json", PlanFile("base_link", "straight", p, _quats(cfg, len(p))))
    out = tmp_path / "out"
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "execute",
            "--plan",
            str(tmp_path / "plan.json"),
            "--start",
            "3",
            "--out",
            str(out),
            "--seed",
            "1",
            "--video",
            str(out / "run.gif"),
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "done" and not summary["slip"]
    assert summary["outcome"] == "missed"  # the plan ends far from the goal
    rec = read_log(out / "trial.mcap")
    assert len(rec.paths) == 1 and len(rec.wrench) > 0
    assert rec.events.text.iloc[-1] == "outcome: missed"
    assert (out / "run.gif").stat().st_size > 0
    bad = runner.invoke(
        app, ["execute", "--plan", str(tmp_path / "plan.json"), "--start", "9", "--out", str(out)]
    )
    assert bad.exit_code == 2 and "valid starts are 1..5" in bad.output


def test_clamped_grasp_with_a_gripper_rotation(cfg) -> None:
    from branchbench.kinematics import matrix_to_quat_xyzw, quat_xyzw_to_matrix

    c = with_overrides(cfg, {"branch.grasp": "clamped"})
    s = Simulation.build(c, np.random.default_rng(0))
    start, goal = np.array(c.campaign.starts_m[0]), np.array(c.campaign.goal_m)
    st = s.reset_to_start(start, np.array(c.campaign.start_quat_xyzw))
    # Holding the rod's tangent too, the settled rod is as close to the model curve as with a ball grasp.
    assert st.shape_error_m < 0.02
    p = _segment(start, start + 0.3 * (goal - start))
    R0 = quat_xyzw_to_matrix(c.campaign.start_quat_xyzw)
    a = np.linspace(0.0, -0.3, len(p))  # 0.3 rad about the base z axis along the way
    Rz = np.stack([[np.cos(a), -np.sin(a), 0 * a], [np.sin(a), np.cos(a), 0 * a], [0 * a, 0 * a, 1 + 0 * a]])
    q = np.array([matrix_to_quat_xyzw(Rz[:, :, k] @ R0) for k in range(len(p))])
    r = s.follow(p, q, stop_on_force=False, time_limit_s=30.0)
    assert r.status == "done", r.reason
    R_end = quat_xyzw_to_matrix(r.quat_xyzw)
    # Orientation tolerance of the last waypoint (servo.orientation_tolerance_rad = 0.05 rad).
    angle = np.arccos(np.clip((np.trace(R_end.T @ Rz[:, :, -1] @ R0) - 1) / 2, -1, 1))
    assert angle <= c.servo.orientation_tolerance_rad


def test_recorder_grows() -> None:
    from branchbench.simulation import _Recorder

    rec = _Recorder(2)
    rec.t[:2] = [1.0, 2.0]
    rec.grow()
    assert len(rec.t) == 4 and rec.R_sensor.shape == (4, 3, 3) and rec.t[:2].tolist() == [1.0, 2.0]


def test_mujoco_warning_becomes_an_error_status(cfg) -> None:
    import mujoco

    s = Simulation.build(cfg, np.random.default_rng(0))
    start = np.array(cfg.campaign.starts_m[0])
    s.reset_to_start(start, np.array(cfg.campaign.start_quat_xyzw))
    s.data.qvel[s.scene.ids.vertex_dof[10, 0]] = 1e30  # an exploded rod vertex
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None)  # keep MuJoCo from writing MUJOCO_LOG.TXT into the cwd
    try:
        p = np.linspace(start, start + [0.0, 0.0, 0.02], 3)
        r = s.follow(p, _quats(cfg, 3), stop_on_force=False, time_limit_s=1.0)
    finally:
        mujoco.set_mju_user_warning(previous)
    assert r.status == "error" and "mjWARN_BADQVEL" in r.reason
    # The next trial starts clean: reset_to_start clears MuJoCo's warning counters.
    st = s.reset_to_start(start, np.array(cfg.campaign.start_quat_xyzw))
    assert st.shape_error_m < 0.02
