"""One trial: settle at the start, plan, execute; for ``force-aware``, replan when the force test trips.

The trial loop (paper IV-D, V-C): follow the plan with the pose servo; when the tared wrist force passes
the bound, stop, log the event, add the path that caused it to the failed paths, replan from the current
grasp pose with the penalty of all failed paths (Eq. 8), and go on. After a replan the force stop is
re-armed only once the force has dropped back under the bound (the new path starts where the force was
high), and meanwhile trips if the force grows ``sensing.rearm_margin_n`` beyond the level of the last stop.

A trial ends on ``success`` (grasp point within the goal radius, branch still held), ``slip``,
``timeout`` (``campaign.time_limit_s`` of simulated time), ``no-plan``, ``stuck`` (the servo made no
progress), ``missed`` (the plan ended outside the goal region), ``replan-limit`` or ``error``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from branchbench.config import ExperimentConfig
from branchbench.errors import BranchbenchError, NoPlanError
from branchbench.log import PLAN_TOPIC, TrialLog, event_failure, event_outcome, event_plan, event_replan
from branchbench.planner import Plan, Planner
from branchbench.sensing import exceeds_threshold
from branchbench.simulation import BASE_FRAME, FollowResult, Simulation

OUTCOMES = ("success", "slip", "timeout", "no-plan", "stuck", "missed", "replan-limit", "error")

#: Stable indices of the variants in seed derivation (independent of the order a campaign lists them).
VARIANT_INDEX = {"baseline": 0, "informed": 1, "force-aware": 2}


@dataclass(frozen=True)
class TrialSpec:
    """Which trial: variant, 1-based start index and trial number, and its seeds.

    ``seed`` is shared by the three variants of the same (start, trial) so that they face the same
    branch jitter and sensor noise (a paired comparison); the planner stream adds the variant.
    """

    variant: str
    start: int
    trial: int
    seed: int

    @property
    def key(self) -> str:
        return f"{self.variant}-s{self.start}-t{self.trial}"


def trial_seed(campaign_seed: int, start: int, trial: int) -> int:
    """Seed of one (start, trial) pair, derived from the campaign seed (order-independent)."""
    return int(np.random.SeedSequence([campaign_seed, start, trial]).generate_state(1)[0])


def trial_streams(spec: TrialSpec) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """(branch jitter, sensor noise, planner) generators of a trial."""
    branch_ss, sensor_ss, plan_ss = np.random.SeedSequence(spec.seed).spawn(3)
    plan_ss = np.random.SeedSequence([int(plan_ss.generate_state(1)[0]), VARIANT_INDEX[spec.variant]])
    return np.random.default_rng(branch_ss), np.random.default_rng(sensor_ss), np.random.default_rng(plan_ss)


def jittered_config(cfg: ExperimentConfig, rng: np.random.Generator) -> ExperimentConfig:
    """The trial's config: Young's modulus jittered uniformly by +-``campaign.youngs_modulus_jitter``."""
    j = cfg.campaign.youngs_modulus_jitter
    factor = float(rng.uniform(1.0 - j, 1.0 + j)) if j > 0 else 1.0
    if factor == 1.0:
        return cfg
    branch = cfg.branch.model_copy(update={"youngs_modulus_pa": cfg.branch.youngs_modulus_pa * factor})
    return cfg.model_copy(update={"branch": branch})


@dataclass(frozen=True)
class TrialResult:
    """One row of ``trials.csv``. Forces are tared sensor readings [N]; times in seconds."""

    variant: str
    start: int
    trial: int
    seed: int
    start_x: float
    start_y: float
    start_z: float
    success: bool
    outcome: str
    reason: str
    goal_offset_m: float  # final |grasp point - goal| [m]
    euclidean_distance_m: float  # |start - goal| [m]
    path_length_m: float  # executed grasp-point path [m]
    trial_time_s: float  # simulated time from the settled start to the end (the paper's planning time)
    compute_time_s: float  # CPU time of planning and control [s]
    planning_time_s: float  # planner wall time, all plans [s]
    replans: int
    peak_fx_n: float
    peak_fy_n: float
    peak_fz_n: float
    peak_force_norm_n: float
    time_above_threshold_s: float
    slip: bool
    youngs_modulus_pa: float

    def row(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class _Totals:
    """Running totals over the follow() calls of one trial."""

    start: np.ndarray  # (3,) [m]
    peak: np.ndarray = field(default_factory=lambda: np.zeros(3))
    peak_norm: float = 0.0
    above_s: float = 0.0
    paths: list[np.ndarray] = field(default_factory=list)
    slipped: bool = False

    def add(self, res: FollowResult) -> None:
        self.peak = np.maximum(self.peak, res.peak_force_n)
        self.peak_norm = max(self.peak_norm, res.peak_force_norm_n)
        self.above_s += res.time_above_threshold_s
        self.paths.append(res.executed_path_in_base)
        self.slipped |= res.slipped

    def path_length_m(self) -> float:
        """Length of the executed grasp-point path, from the start [m]."""
        path = np.concatenate([self.start[None], *(p for p in self.paths if len(p))])
        return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _force_level(force_n: np.ndarray, mode: str) -> float:
    """The quantity the force test compares with the bound: max |F_i| (per axis) or |F| (norm) [N]."""
    return float(np.abs(force_n).max() if mode == "per_axis" else np.linalg.norm(force_n))


@dataclass(frozen=True)
class _Waypoints:
    """Waypoints given from outside (a plan file) in place of a first plan."""

    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray
    wall_time_s: float = 0.0


def _log_plan(log: TrialLog | None, t_s: float, plan: Plan | _Waypoints, k: int) -> None:
    if log is None:
        return
    log.write_path(PLAN_TOPIC, t_s, plan.p_grasp_in_base, plan.quat_xyzw, BASE_FRAME)
    log.write_event(t_s, event_plan(k) if k == 0 else event_replan(k))


def run_trial(
    cfg: ExperimentConfig,
    spec: TrialSpec,
    sim: Simulation,
    planner: Planner,
    log: TrialLog | None = None,
) -> TrialResult:
    """Run one trial in ``sim`` (already built for ``cfg``'s branch) with ``planner``.

    Never raises for trial-level failures: a solver or simulation failure becomes outcome ``error``.
    """
    return run_trial_detailed(cfg, spec, sim, planner, log)[0]


def run_trial_detailed(
    cfg: ExperimentConfig,
    spec: TrialSpec,
    sim: Simulation,
    planner: Planner,
    log: TrialLog | None = None,
    *,
    start_in_base: np.ndarray | None = None,
    first_waypoints: tuple[np.ndarray, np.ndarray] | None = None,
    record_qpos_hz: float | None = None,
) -> tuple[TrialResult, list[FollowResult]]:
    """:func:`run_trial`, also returning every :class:`FollowResult` (traces, video frames).

    Args:
        start_in_base: Start of the grasp point (3,) [m]; default ``campaign.starts_m[spec.start - 1]``.
        first_waypoints: (p (n, 3), quat (n, 4)) to follow first instead of planning (a plan file);
            replans, when the variant replans, come from ``planner``.
        record_qpos_hz: Store qpos snapshots at this rate in each FollowResult (for video).
    """
    cpu0 = time.process_time()
    _, sensor_rng, plan_rng = trial_streams(spec)
    c = cfg.campaign
    start = (
        np.array(c.starts_m[spec.start - 1], dtype=float)
        if start_in_base is None
        else np.asarray(start_in_base, dtype=float)
    )
    follows: list[FollowResult] = []
    goal = np.array(c.goal_m, dtype=float)
    R = cfg.planner.goal_radius_m
    totals = _Totals(start)
    outcome, reason, replans, planning_s = "error", "", 0, 0.0
    t0 = 0.0
    try:
        state = sim.reset_to_start(start, np.array(c.start_quat_xyzw), rng=sensor_rng)
        t0 = state.t_s
        if log is not None:
            log.write_event(t0, "settled")
        failed: list[np.ndarray] = []
        plan: Plan | _Waypoints | None
        if first_waypoints is not None:
            p_way, q_way = first_waypoints
            plan = _Waypoints(np.asarray(p_way, dtype=float), np.asarray(q_way, dtype=float))
        else:
            try:
                plan = planner.plan(state.p_grasp_in_base, state.quat_xyzw, plan_rng)
            except NoPlanError as err:
                plan, outcome, reason = None, "no-plan", str(err)
        if plan is not None:
            planning_s += plan.wall_time_s
            _log_plan(log, sim.time_s, plan, 0)
        stop_from: float | None = None
        while plan is not None:
            remaining = c.time_limit_s - (sim.time_s - t0)
            if remaining <= 0:
                outcome, reason = "timeout", f"trial time limit {c.time_limit_s} s"
                break
            res = sim.follow(
                plan.p_grasp_in_base,
                plan.quat_xyzw,
                stop_on_force=spec.variant == "force-aware",
                force_stop_from_n=stop_from,
                time_limit_s=remaining,
                log=log,
                record_qpos_hz=record_qpos_hz,
            )
            follows.append(res)
            totals.add(res)
            if res.status == "done":  # the plan was followed to its end; judge where the grasp point is
                held = sim.grasp_on
                if np.linalg.norm(res.p_grasp_in_base - goal) <= R and held:
                    outcome, reason = "success", "grasp point in the goal region"
                else:
                    outcome, reason = (
                        "missed",
                        f"plan ended {np.linalg.norm(res.p_grasp_in_base - goal):.3f} m from goal",
                    )
                break
            if res.status != "force":
                outcome = {"slip": "slip", "timeout": "timeout", "stuck": "stuck"}.get(res.status, "error")
                reason = res.reason
                if res.status == "timeout" and sim.time_s - t0 < c.time_limit_s - 1e-9:
                    outcome = "stuck"  # a waypoint time-out, not the trial's time limit
                break
            # Force-aware replanning from the current state, away from every failed path.
            if replans >= c.max_replans:
                outcome, reason = "replan-limit", f"force bound passed again after {c.max_replans} replans"
                break
            replans += 1
            failed.append(np.asarray(plan.p_grasp_in_base))
            # The disarmed bound is fixed per episode above the bound (from the first stop after the force was
            # last under it), so consecutive stops cannot ratchet it upwards.
            rearmed = stop_from is None or bool(
                np.any(~exceeds_threshold(res.force_n, cfg.sensing.threshold_n, cfg.sensing.threshold_mode))
            )
            if rearmed:
                stop_from = (
                    _force_level(res.force_n[-1], cfg.sensing.threshold_mode) + cfg.sensing.rearm_margin_n
                )
            try:
                plan = planner.replan(_State(res.p_grasp_in_base, res.quat_xyzw), failed, plan_rng)
            except NoPlanError as err:
                outcome, reason = "no-plan", f"replan {replans}: {err}"
                break
            planning_s += plan.wall_time_s
            _log_plan(log, sim.time_s, plan, replans)
    except BranchbenchError as err:
        outcome, reason = "error", f"{type(err).__name__}: {err}"
    except (FloatingPointError, np.linalg.LinAlgError, ValueError) as err:
        outcome, reason = "error", f"{type(err).__name__}: {err}"
    t_end = sim.time_s
    p_end = sim.p_grasp_in_base
    if log is not None:
        if outcome != "success":
            log.write_event(t_end, event_failure(reason or outcome))
        log.write_event(t_end, event_outcome(outcome))
    result = TrialResult(
        variant=spec.variant,
        start=spec.start,
        trial=spec.trial,
        seed=spec.seed,
        start_x=float(start[0]),
        start_y=float(start[1]),
        start_z=float(start[2]),
        success=outcome == "success",
        outcome=outcome,
        reason=reason,
        goal_offset_m=float(np.linalg.norm(p_end - goal)),
        euclidean_distance_m=float(np.linalg.norm(start - goal)),
        path_length_m=totals.path_length_m(),
        trial_time_s=float(t_end - t0),
        compute_time_s=time.process_time() - cpu0,
        planning_time_s=planning_s,
        replans=replans,
        peak_fx_n=float(totals.peak[0]),
        peak_fy_n=float(totals.peak[1]),
        peak_fz_n=float(totals.peak[2]),
        peak_force_norm_n=float(totals.peak_norm),
        time_above_threshold_s=float(totals.above_s),
        slip=bool(totals.slipped),
        youngs_modulus_pa=float(cfg.branch.youngs_modulus_pa),
    )
    return result, follows


@dataclass(frozen=True)
class _State:
    """The grasp pose a replan starts from."""

    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray
