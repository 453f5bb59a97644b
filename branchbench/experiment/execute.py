"""Execution of one plan file (the ``branchbench execute`` command's core).

Runs a plan in the simulation, open loop or with replanning, writes ``trial.mcap`` (through
:mod:`branchbench.io.log_writer`) and ``summary.json``, and optionally a video (through
:mod:`branchbench.sim.video`). This is orchestration with I/O; the physics and control live in
:mod:`branchbench.sim.simulation`, the closed loop in :mod:`branchbench.experiment.trial`.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import ConfigError, SimulationError
from branchbench.experiment.replay import VIDEO_FPS, render_trial_video, trial_frames
from branchbench.experiment.trial import run_trial_detailed
from branchbench.experiment.trial_result import TrialResult
from branchbench.experiment.trial_spec import TrialSpec
from branchbench.io.atomic import atomic_path, check_output_path, ensure_dir, remove_stale_temps, write_text
from branchbench.io.log_writer import TrialLog
from branchbench.io.plan_file import PlanFile
from branchbench.io.run_lock import RunLock
from branchbench.io.topics import EVENT_SETTLED, PLAN_TOPIC, event_failure, event_outcome, event_plan
from branchbench.sim.results import FollowResult, StartState
from branchbench.sim.simulation import Simulation

OUTPUTS = ("trial.mcap", "summary.json")
"""What ``execute`` writes into ``--out`` (besides the lock)."""


@dataclass(frozen=True)
class ExecuteOutputs:
    """What :func:`execute_plan` wrote."""

    summary: dict[str, Any]
    mcap_path: Path
    summary_path: Path
    video_path: Path | None


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _start_and_seed(
    cfg: ExperimentConfig,
    plan: PlanFile,
    out_dir: Path,
    start_index: int | None,
    seed: int | None,
    video_path: Path | None = None,
) -> tuple[np.ndarray, int]:
    """Validate ``--start``, ``--seed`` and every output path (``--video``'s format too) before anything is
    simulated, create ``out_dir``; the start point (3,) [m] and the seed to use."""
    starts = cfg.campaign.starts_m
    if start_index is not None and not 1 <= start_index <= len(starts):
        raise ConfigError(f"--start {start_index}: valid starts are 1..{len(starts)} (campaign.starts_m)")
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed {seed}: must be >= 0")
    if video_path is not None:
        from branchbench.sim.video import check_video_format

        check_video_format(video_path)
    ensure_dir(out_dir)
    for name in OUTPUTS:
        check_output_path(out_dir / name)
    if video_path is not None:  # after creating out_dir: the video may go inside it
        from branchbench.sim.video import check_video_path

        check_video_path(video_path)
    start = np.array(starts[start_index - 1]) if start_index else np.array(plan.p_grasp_in_base[0])
    return start, cfg.campaign.seed if seed is None else seed


def _lock_out(out_dir: Path, video_path: Path | None) -> RunLock:
    """One ``execute`` per output directory at a time: lock it, then remove the temporary files that an
    earlier, killed ``execute`` left there (and beside the video), whose writers are gone."""
    lock = RunLock(out_dir).acquire()
    try:
        remove_stale_temps(out_dir, tuple(f".{name}.*.tmp" for name in OUTPUTS))
        if video_path is not None:
            remove_stale_temps(video_path.parent, (f".{video_path.name}.*{video_path.suffix}",))
    except BaseException:
        lock.release()
        raise
    return lock


def execute_plan(
    cfg: ExperimentConfig,
    plan: PlanFile,
    out_dir: Path,
    *,
    start_index: int | None = None,
    seed: int | None = None,
    video_path: Path | None = None,
    plan_path: Path | None = None,
) -> ExecuteOutputs:
    """Follow ``plan`` open loop from a settled start; stop at its end, on slip or at the time limit.

    Args:
        cfg: The experiment.
        plan: Grasp-point waypoints and gripper orientations (base frame).
        out_dir: Directory for trial.mcap and summary.json (created).
        start_index: 1-based index into ``campaign.starts_m`` for the start; None: the plan's first waypoint.
        seed: Sensor-noise seed; None: ``campaign.seed``.
        video_path: Also render the run to this .gif / .mp4.
        plan_path: Where the plan came from (recorded in the summary).

    Raises:
        ConfigError: ``start_index`` out of range.
        OutputPathError: ``out_dir`` cannot be created, or an output path is not a regular file.
        SolverError, SimulationError: the start cannot be reached or MuJoCo fails at the start.
        RunLockedError: another ``execute`` writes ``out_dir``.
    """
    start, seed = _start_and_seed(cfg, plan, out_dir, start_index, seed, video_path)
    with _lock_out(out_dir, video_path):
        return _execute_open_loop(cfg, plan, out_dir, start, start_index, seed, video_path, plan_path)


def _execute_open_loop(
    cfg: ExperimentConfig,
    plan: PlanFile,
    out_dir: Path,
    start: np.ndarray,
    start_index: int | None,
    seed: int,
    video_path: Path | None,
    plan_path: Path | None,
) -> ExecuteOutputs:
    from branchbench.experiment.rig import TrialRig

    wall0 = time.perf_counter()
    rig = TrialRig(cfg, variant_names=())  # open loop: no planner, only the simulated branch
    sim = rig.simulation(rig.start_task(start_index, None if start_index else start))
    mcap_path = out_dir / "trial.mcap"
    with atomic_path(mcap_path) as tmp, TrialLog(tmp) as log:
        log.write_metadata("config", {"digest": cfg.digest(), "seed": str(seed)})
        run = _follow_open_loop(cfg, sim, plan, start, seed, log, VIDEO_FPS if video_path else None)
    summary = {
        **run.summary(cfg, plan, start, start_index),
        "wall_time_s": time.perf_counter() - wall0,
        "plan": str(plan_path) if plan_path else None,
        "seed": seed,
        "config_digest": cfg.digest(),
        "machine": platform.node(),
    }
    summary_path = out_dir / "summary.json"
    _write_json_atomic(summary_path, summary)
    frames = (run.follow.qpos_frames, run.follow.qpos_t_s)
    written = render_trial_video(sim, cfg, video_path, frames) if video_path is not None else None
    return ExecuteOutputs(summary, mcap_path, summary_path, written)


@dataclass(frozen=True)
class _OpenLoopRun:
    """One plan followed open loop: the settled start, the follow and its verdict."""

    start: StartState
    follow: FollowResult
    outcome: str
    goal_offset_m: float
    reached: bool

    def summary(
        self, cfg: ExperimentConfig, plan: PlanFile, start: np.ndarray, start_index: int | None
    ) -> dict[str, Any]:
        """The summary.json fields that describe the run (the caller adds provenance)."""
        res = self.follow
        path = res.executed_path_in_base
        return {
            "outcome": self.outcome,
            "status": res.status,
            "reason": res.reason,
            "reached": self.reached,
            "goal_m": list(cfg.campaign.goal_m),
            "goal_radius_m": cfg.planner.goal_radius_m,
            "goal_offset_m": self.goal_offset_m,
            "start_m": np.asarray(start).tolist(),
            "start_index": start_index,
            "start_shape_error_m": self.start.shape_error_m,
            "peak_force_n": res.peak_force_n.tolist(),
            "peak_force_norm_n": res.peak_force_norm_n,
            "peak_grasp_force_true_n": res.grasp_force_true_n,
            "time_above_threshold_s": res.time_above_threshold_s,
            "threshold_n": cfg.sensing.threshold_n,
            "slip": res.slipped,
            "path_length_m": float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
            if len(path) > 1
            else 0.0,
            "sim_time_s": res.t_end_s - res.t_start_s,
            "follow_wall_time_s": res.wall_time_s,
            "real_time_factor": (res.t_end_s - res.t_start_s) / max(res.wall_time_s, 1e-9),
            "steps": res.steps,
            "waypoints": plan.n_waypoints,
            "waypoint_reached": res.waypoints_reached,
            "plan_variant": plan.variant,
        }


def _follow_open_loop(
    cfg: ExperimentConfig,
    sim: Simulation,
    plan: PlanFile,
    start: np.ndarray,
    seed: int,
    log: TrialLog,
    record_qpos_hz: float | None,
) -> _OpenLoopRun:
    """Settle at the start, follow the whole plan and judge it (success: within R of the goal at the end,
    branch held), logging as a campaign trial does."""
    goal = np.array(cfg.campaign.goal_m)
    radius = cfg.planner.goal_radius_m
    st = sim.reset_to_start(start, plan.quat_xyzw[0], rng=np.random.default_rng(seed))
    sim.start_log(log)
    log.write_event(st.t_s, EVENT_SETTLED)
    log.write_path(PLAN_TOPIC, st.t_s, plan.p_grasp_in_base, plan.quat_xyzw, "base_link")
    log.write_event(st.t_s, event_plan(0))
    res = sim.follow(
        plan.p_grasp_in_base,
        plan.quat_xyzw,
        time_limit_s=cfg.campaign.time_limit_s,
        goal_m=goal,
        goal_radius_m=radius,
        log=log,
        record_qpos_hz=record_qpos_hz,
    )
    offset = float(np.linalg.norm(res.p_grasp_in_base - goal))
    reached = offset <= radius and not res.slipped
    if res.slipped:
        outcome = "slip"
    elif res.status in ("done", "goal"):
        outcome = "success" if reached else "missed"
    else:
        outcome = res.status
    if outcome not in ("success",):
        log.write_event(res.t_end_s, event_failure(f"{outcome}: {res.reason}"))
    log.write_event(res.t_end_s, event_outcome(outcome))
    return _OpenLoopRun(st, res, outcome, offset, reached)


def execute_closed_loop(
    cfg: ExperimentConfig,
    plan: PlanFile,
    out_dir: Path,
    *,
    start_index: int | None = None,
    seed: int | None = None,
    video_path: Path | None = None,
    plan_path: Path | None = None,
) -> ExecuteOutputs:
    """Follow ``plan`` with force-aware replanning (``execute --replan``): one closed-loop trial.

    The plan is followed first; when the force test trips the planner (``planner.variant``, which must
    replan: force-aware by default) replans from the current grasp pose away from every failed path,
    exactly as in a campaign trial (:mod:`~branchbench.experiment.trial`). ``seed`` seeds the sensor noise
    and the planner (default ``campaign.seed``).
    """
    start, seed = _start_and_seed(cfg, plan, out_dir, start_index, seed, video_path)
    variant = cfg.planner.variant
    if not variants.get(variant).replans:
        raise ConfigError(
            f"execute --replan: variant {variant!r} does not replan; use force-aware or predictive "
            "(--set planner.variant=...)"
        )
    with _lock_out(out_dir, video_path):
        return _execute_closed_loop(cfg, plan, out_dir, start, start_index, seed, video_path, plan_path)


def _execute_closed_loop(
    cfg: ExperimentConfig,
    plan: PlanFile,
    out_dir: Path,
    start: np.ndarray,
    start_index: int | None,
    seed: int,
    video_path: Path | None,
    plan_path: Path | None,
) -> ExecuteOutputs:
    from branchbench.experiment.rig import TrialRig

    variant = cfg.planner.variant
    wall0 = time.perf_counter()
    rig = TrialRig(cfg, variant_names=(variant,))
    start_task = rig.start_task(start_index, None if start_index else start)
    kit = rig.kit(start_task)
    sim = rig.simulation(start_task)
    spec = TrialSpec(variant, start_index or 0, 1, seed)
    mcap_path = out_dir / "trial.mcap"
    with atomic_path(mcap_path) as tmp, TrialLog(tmp) as log:
        log.write_metadata("config", {"digest": cfg.digest(), "seed": str(seed)})
        result, follows = run_trial_detailed(
            cfg,
            spec,
            sim,
            kit.planners[variant],
            rig.task,
            log,
            start_task=start_task,
            predictor=kit.predictor(cfg) if variants.get(variant).predicts_force else None,
            first_waypoints=(plan.p_grasp_in_base, plan.quat_xyzw),
            record_qpos_hz=VIDEO_FPS if video_path else None,
        )
    summary = {
        **_closed_loop_summary(cfg, result, follows),
        "wall_time_s": time.perf_counter() - wall0,
        "plan": str(plan_path) if plan_path else None,
        "plan_variant": plan.variant,
        "config_digest": cfg.digest(),
        "machine": platform.node(),
    }
    summary_path = out_dir / "summary.json"
    _write_json_atomic(summary_path, summary)
    written = None
    if video_path is not None:
        frames = _closed_loop_frames(result, follows, summary_path, mcap_path)
        written = render_trial_video(sim, cfg, video_path, frames)
    return ExecuteOutputs(summary, mcap_path, summary_path, written)


def _closed_loop_summary(
    cfg: ExperimentConfig, result: TrialResult, follows: list[FollowResult]
) -> dict[str, Any]:
    """The summary.json fields of a closed-loop trial: its trials.csv row and the run's totals."""
    return {
        **result.row(),
        "goal_m": list(cfg.campaign.goal_m),
        "goal_radius_m": cfg.planner.goal_radius_m,
        "threshold_n": cfg.sensing.threshold_n,
        "sim_time_s": result.trial_time_s,
        "peak_force_n": [result.peak_fx_n, result.peak_fy_n, result.peak_fz_n],
        "steps": sum(f.steps for f in follows),
        "slip": result.slip,
    }


def _closed_loop_frames(
    result: TrialResult, follows: list[FollowResult], summary_path: Path, mcap_path: Path
) -> tuple[np.ndarray, np.ndarray]:
    """The video frames of every follow of a trial, and their times.

    Raises:
        SimulationError: the trial ended before moving (nothing to render).
    """
    frames = trial_frames(follows)
    if frames is None:
        raise SimulationError(
            f"--video: nothing to render, the trial ended before moving "
            f"({result.outcome}: {result.reason}); "
            f"{summary_path} and {mcap_path} were written"
        )
    return frames
