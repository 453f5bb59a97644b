"""The executor: a straight start-goal segment, slip, force stop, determinism, logging."""

from __future__ import annotations

import numpy as np
import pytest

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import SimulationError
from branchbench.experiment.rig import TrialRig, rest_vertices_for
from branchbench.experiment.task import StartTask
from branchbench.sim.force_stop import ForceStop
from branchbench.sim.simulation import Simulation


@pytest.fixture(scope="module")
def cfg(tmp_path_factory: pytest.TempPathFactory) -> ExperimentConfig:
    """The smoke config (a coarse rod: these tests check the executor, not the physics)."""
    cache = tmp_path_factory.mktemp("cache")
    return with_overrides(load_config("configs/smoke.toml"), {"model.cache_dir": str(cache)})


@pytest.fixture(scope="module")
def rig(cfg) -> TrialRig:
    return TrialRig(cfg)


def _segment(a, b, spacing=0.02):
    n = max(2, int(np.ceil(np.linalg.norm(np.subtract(b, a)) / spacing)) + 1)
    return np.linspace(a, b, n)


def _quats(st: StartTask, n):
    return np.tile(st.rest.quat_start_xyzw, (n, 1))


def _start(rig: TrialRig, i: int) -> tuple[Simulation, StartTask]:
    st = rig.task.start(i)
    sim = rig.simulation(st)
    sim.reset_to_start(st.rest.p_start_in_base, st.rest.quat_start_xyzw)
    return sim, st


def test_follow_before_reset_raises(cfg, rig) -> None:
    st = rig.task.start(1)
    s = Simulation.build(cfg, np.random.default_rng(0), rest_vertices_for(cfg, st))
    with pytest.raises(SimulationError, match="reset_to_start"):
        s.follow(np.zeros((2, 3)), _quats(st, 2), time_limit_s=1.0)


def test_a_rest_shape_simulation_refuses_another_start(rig) -> None:
    sim = rig.simulation(rig.task.start(1))
    other = rig.task.start(2)
    with pytest.raises(SimulationError, match="build one per start"):
        sim.reset_to_start(other.rest.p_start_in_base, other.rest.quat_start_xyzw)


def test_preloaded_start_matches_the_model_shape(cfg) -> None:
    """The straight rod of branch.rest_shape = "straight" is placed, preloaded, on the model's curve."""
    c = with_overrides(
        cfg, {"branch.rest_shape": "straight", "branch.grasp": "ball", "campaign.variants": ["informed"]}
    )
    rig = TrialRig(c)
    sim = rig.simulation(rig.task.start(1))
    for st in rig.task.starts:
        state = sim.reset_to_start(st.rest.p_start_in_base, st.rest.quat_start_xyzw)
        # Placed on the model's minimum-energy curve, the coarse smoke rod (10 edges of 20 cm) settles off
        # it by less than an edge's sagitta under the preload: 3 cm.
        assert state.shape_error_m < 0.03
        # The servo holds the start pose during the settle against the preload (residual a few mm).
        assert np.linalg.norm(state.p_grasp_in_base - st.rest.p_start_in_base) < 5e-3
        assert state.grasp_force_true_n > 2.0  # preloaded: the straight branch is bent at the start
        assert sim.grasp_on


def test_straight_segment_enters_the_goal_region(rig, cfg) -> None:
    from branchbench.geometry.orientation import slerp_along_path

    sim, st = _start(rig, 1)
    goal = np.array(cfg.campaign.goal_m)
    p = _segment(st.rest.p_start_in_base, goal)
    q = slerp_along_path(p, st.rest.quat_start_xyzw, st.quat_goal_xyzw)
    r = sim.follow(p, q, time_limit_s=60.0, goal_m=goal, goal_radius_m=0.05)
    assert r.status == "goal", r.reason
    assert r.reached_goal and not r.slipped
    # The arm stops as soon as the grasp point is in the region (the paper's rule): within one 100 Hz
    # sample of travel (5 cm/s tool speed: 0.5 mm) of its edge.
    assert 0.05 - 2e-3 < np.linalg.norm(r.p_grasp_in_base - goal) <= 0.05
    assert r.executed_path_in_base.shape == (len(r.force_t_s), 3)
    assert r.tool_quat_xyzw.shape == (len(r.force_t_s), 4)
    # Base-frame force is a rotation of the sensor-frame force: equal norms to round-off.
    assert np.allclose(
        np.linalg.norm(r.force_in_base_n, axis=1), np.linalg.norm(r.force_n, axis=1), atol=1e-9
    )
    assert np.all(np.diff(r.force_t_s) > 0)
    # 100 Hz samples: spacing equals the sensor period to float round-off.
    assert np.allclose(np.diff(r.force_t_s), 1 / cfg.sensing.rate_hz, atol=1e-9)


def test_force_stop(cfg) -> None:
    c = with_overrides(cfg, {"sensing.threshold_n": 5.0})
    rig = TrialRig(c)
    s, st = _start(rig, 2)
    p = _segment(st.rest.p_start_in_base, np.array(c.campaign.goal_m))
    stop = ForceStop(c.sensing)
    r = s.follow(p, _quats(st, len(p)), force_stop=stop, time_limit_s=60.0)
    assert r.status == "force"
    assert np.abs(r.force_n[-1]).max() > 5.0
    assert r.time_above_threshold_s == pytest.approx(1 / c.sensing.rate_hz)  # stopped at the first sample
    assert s.grasp_on
    # A second follow() continues the same simulation (a replan): time goes on, no reset, and the sensor's
    # 100 Hz grid continues across the hand-over (no duplicate sample; float round-off).
    r2 = s.follow(p[-3:], _quats(st, 3), time_limit_s=0.3)
    assert r2.t_start_s == pytest.approx(r.t_end_s)
    assert r2.force_t_s[0] - r.force_t_s[-1] == pytest.approx(1 / c.sensing.rate_hz, abs=1e-9)
    assert r2.status == "timeout"


def test_same_seed_same_trace(rig, cfg) -> None:
    st = rig.task.start(2)
    p = _segment(st.rest.p_start_in_base, np.array(cfg.campaign.goal_m))
    traces = []
    for _ in range(2):
        s = Simulation.build(cfg, np.random.default_rng(42), rest_vertices_for(cfg, st))
        s.reset_to_start(st.rest.p_start_in_base, st.rest.quat_start_xyzw)
        traces.append(s.follow(p, _quats(st, len(p)), time_limit_s=2.0))
    assert np.array_equal(traces[0].force_n, traces[1].force_n)
    assert np.array_equal(traces[0].executed_path_in_base, traces[1].executed_path_in_base)


def test_log_and_video_frames(rig, cfg, tmp_path) -> None:
    from branchbench.io.log_reader import read_log
    from branchbench.io.log_writer import TrialLog

    sim, st = _start(rig, 2)
    p = _segment(st.rest.p_start_in_base, np.array(cfg.campaign.goal_m))
    with TrialLog(tmp_path / "t.mcap") as log:
        r = sim.follow(p, _quats(st, len(p)), time_limit_s=1.0, log=log, record_qpos_hz=10)
    rec = read_log(tmp_path / "t.mcap")
    assert len(rec.wrench) == len(r.force_t_s)
    assert np.allclose(rec.wrench[["fx", "fy", "fz"]].to_numpy(), r.force_n)
    assert len(rec.grasp_pose) == len(r.force_t_s) and len(rec.joint_states) == len(r.force_t_s)
    assert (
        r.qpos_frames.shape == (len(r.qpos_t_s), sim.model.nq) and len(r.qpos_t_s) == 11
    )  # both ends of 1 s


def test_execute_command(rig, cfg, tmp_path) -> None:
    import json

    from typer.testing import CliRunner

    from branchbench.cli import app
    from branchbench.io.log_reader import read_log
    from branchbench.io.plan_file import PlanFile, save_plan

    st = rig.task.start(2)
    start = st.rest.p_start_in_base
    p = _segment(start, start + np.array([-0.04, -0.03, 0.0]))  # 5 cm: a short, fast run
    save_plan(tmp_path / "plan.json", PlanFile("base_link", "straight", p, _quats(st, len(p))))
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(
        'extends = "' + str(__import__("pathlib").Path("configs/smoke.toml").resolve()) + '"\n'
        f'[model]\ncache_dir = "{cfg.model.cache_dir}"\n'
    )
    out = tmp_path / "out"
    runner = CliRunner()
    res = runner.invoke(
        app,
        [
            "execute",
            "--config",
            str(cfg_file),
            "--plan",
            str(tmp_path / "plan.json"),
            "--start",
            "2",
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
        app,
        [
            "execute",
            "--config",
            str(cfg_file),
            "--plan",
            str(tmp_path / "plan.json"),
            "--start",
            "9",
            "--out",
            str(out),
        ],
    )
    assert bad.exit_code == 2 and "valid starts are 1..2" in bad.output


def test_clamped_grasp_follows_a_gripper_rotation(rig, cfg) -> None:
    from branchbench.geometry.orientation import matrix_to_quat_xyzw, quat_xyzw_to_matrix

    s, st = _start(rig, 1)
    start, goal = st.rest.p_start_in_base, np.array(cfg.campaign.goal_m)
    p = _segment(start, start + 0.3 * (goal - start))
    R0 = quat_xyzw_to_matrix(st.rest.quat_start_xyzw)
    a = np.linspace(0.0, -0.3, len(p))  # 0.3 rad about the base z axis along the way
    Rz = np.stack([[np.cos(a), -np.sin(a), 0 * a], [np.sin(a), np.cos(a), 0 * a], [0 * a, 0 * a, 1 + 0 * a]])
    q = np.array([matrix_to_quat_xyzw(Rz[:, :, k] @ R0) for k in range(len(p))])
    r = s.follow(p, q, time_limit_s=30.0)
    assert r.status == "done", r.reason
    R_end = quat_xyzw_to_matrix(r.quat_xyzw)
    # Orientation tolerance of the last waypoint (servo.orientation_tolerance_rad = 0.05 rad).
    angle = np.arccos(np.clip((np.trace(R_end.T @ Rz[:, :, -1] @ R0) - 1) / 2, -1, 1))
    assert angle <= cfg.servo.orientation_tolerance_rad
    # The clamped branch turns with the gripper: the wrist feels a torque.
    assert np.linalg.norm(r.torque_nm, axis=1).max() > 0.1


def test_recorder_grows() -> None:
    from branchbench.sim.trace import Recorder

    rec = Recorder(2)
    rec.t[:2] = [1.0, 2.0]
    rec.grow()
    assert len(rec.t) == 4 and rec.R_sensor.shape == (4, 3, 3) and rec.t[:2].tolist() == [1.0, 2.0]


def test_mujoco_warning_becomes_an_error_status(rig) -> None:
    import mujoco

    s, st = _start(rig, 1)
    start = st.rest.p_start_in_base
    s.data.qvel[s.scene.ids.hinge_dof[5, 0]] = 1e30  # an exploded rod node
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda msg: None)  # keep MuJoCo from writing MUJOCO_LOG.TXT into the cwd
    try:
        p = np.linspace(start, start + [0.0, 0.0, 0.02], 3)
        r = s.follow(p, _quats(st, 3), time_limit_s=1.0)
    finally:
        mujoco.set_mju_user_warning(previous)
    assert r.status == "error" and "mjWARN_BADQVEL" in r.reason
    # The next trial starts clean: reset_to_start clears MuJoCo's warning counters.
    state = s.reset_to_start(start, st.rest.quat_start_xyzw)
    assert state.grasp_force_true_n < 2.0
