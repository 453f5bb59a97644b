"""One trial: settle at the start, plan, execute; for ``force-aware``, unload and replan on a force stop.

The trial loop (paper IV-D, V-C): follow the plan with the pose servo, to its last waypoint (the paper's
code ends a path at its first node inside the goal region). The trial succeeds when the settled grasp point
at the end is within ``planner.goal_radius_m`` of the goal, the branch held, within the time limit (the
paper's rule: its goal offsets of 1.7-2.6 cm show that its robot followed the plan to the end);
``campaign.stop_on_entry`` keeps an earlier reading, success the moment the region is entered. When the
wrist force passes the bound (:class:`~branchbench.sim.force_stop.ForceStop`)
the arm stops, **unloads** the branch by a short retreat along minus the measured force (at most
``sensing.unload_retreat_m``, until the force is ``sensing.unload_margin_n`` under the bound), and replans
from there with the Eq. 8 penalty of every path that passed the bound. Only a new plan that is then followed
counts as a replan.

The time limit (``campaign.time_limit_s``, 400 s in the paper) counts simulated motion plus the planner's
compute, since the real robot waited for its planner. The compute is counted as
``campaign.planning_time_per_iteration_s`` per RRT* iteration, so that the same inputs give the same rows on
any machine, busy or not; the planner's wall time is recorded apart (``planning_time_s``).

A replan is a **route change** when its path leaves the remainder of the plan it replaces (from where that
plan was stopped) by at least ``ROUTE_CHANGE_M`` outside the goal region: the paper's Eq. 8 penalty exists to
produce those, rather than a new approach to the same force bound a centimetre away.

A trial ends on ``success``, ``slip``, ``timeout``, ``no-plan``, ``stuck`` (the servo made no progress),
``missed`` (a plan ended outside the goal region), ``replan-limit`` (only with the optional
``campaign.max_replans``) or ``error``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import BranchbenchError, NoPlanError
from branchbench.experiment.task import StartTask, TaskGeometry
from branchbench.experiment.trial_result import TrialResult
from branchbench.experiment.trial_spec import TrialSpec, trial_streams
from branchbench.geometry.polyline import distance_to_polyline, path_length_m, prefix_count
from branchbench.io.log_writer import TrialLog
from branchbench.io.topics import PLAN_TOPIC, event_failure, event_outcome, event_plan, event_replan
from branchbench.model.grasp import flower_camera_angle_rad
from branchbench.planning.plan import Plan
from branchbench.planning.planner import Planner
from branchbench.planning.predictive import Predictor
from branchbench.sim.deformation import deformation_energy_j, rod_springs
from branchbench.sim.flower import flower_on_rod
from branchbench.sim.force_stop import ForceStop
from branchbench.sim.results import FollowResult
from branchbench.sim.simulation import Simulation
from branchbench.sim.trace import BASE_FRAME

#: A replan followed for less than this before the next stop is "short" (chatter) [m].
SHORT_REPLAN_M = 0.01
#: A replan whose path strays this far from the stopped plan's remainder (outside the goal region) changed
#: the route [m] (issue 16).
ROUTE_CHANGE_M = 0.05


@dataclass
class _Totals:
    """Running totals over the follow() calls of one trial."""

    start: np.ndarray  # (3,) [m]
    goal: np.ndarray  # (3,) [m]
    peak: np.ndarray = field(default_factory=lambda: np.zeros(3))
    peak_norm: float = 0.0
    peak_torque: float = 0.0
    above_s: float = 0.0
    paths: list[np.ndarray] = field(default_factory=list)
    slipped: bool = False

    def add(self, res: FollowResult) -> None:
        self.peak = np.maximum(self.peak, res.peak_force_n)
        self.peak_norm = max(self.peak_norm, res.peak_force_norm_n)
        if len(res.torque_nm):
            self.peak_torque = max(self.peak_torque, float(np.linalg.norm(res.torque_nm, axis=1).max()))
        self.above_s += res.time_above_threshold_s
        self.paths.append(res.executed_path_in_base)
        self.slipped |= res.slipped

    def path(self) -> np.ndarray:
        return np.concatenate([self.start[None], *(p for p in self.paths if len(p))])

    def path_length_m(self) -> float:
        """Length of the executed grasp-point path, from the start [m]."""
        return path_length_m(self.path())

    def min_goal_distance_m(self) -> float:
        return float(np.linalg.norm(self.path() - self.goal, axis=1).min())


@dataclass(frozen=True)
class _Waypoints:
    """Waypoints given from outside (a plan file) in place of a first plan."""

    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray
    wall_time_s: float = 0.0


@dataclass(frozen=True)
class _State:
    """The grasp pose a replan starts from."""

    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray


def run_trial(
    cfg: ExperimentConfig,
    spec: TrialSpec,
    sim: Simulation,
    planner: Planner,
    task: TaskGeometry,
    log: TrialLog | None = None,
    predictor: Predictor | None = None,
) -> TrialResult:
    """Run one trial in ``sim`` (built for ``cfg``'s branch at this start) with ``planner``.

    Never raises for trial-level failures: a solver or simulation failure becomes outcome ``error``.
    """
    return run_trial_detailed(cfg, spec, sim, planner, task, log, predictor=predictor)[0]


def run_trial_detailed(
    cfg: ExperimentConfig,
    spec: TrialSpec,
    sim: Simulation,
    planner: Planner,
    task: TaskGeometry,
    log: TrialLog | None = None,
    *,
    start_task: StartTask | None = None,
    first_waypoints: tuple[np.ndarray, np.ndarray] | None = None,
    record_qpos_hz: float | None = None,
    predictor: Predictor | None = None,
) -> tuple[TrialResult, list[FollowResult]]:
    """:func:`run_trial`, also returning every :class:`FollowResult` (traces, video frames).

    Args:
        task: The experiment's task geometry (start and goal orientations, camera).
        start_task: Where the trial starts (its natural branch, start and goal orientations); default
            ``task.start(spec.start)``.
        first_waypoints: (p (n, 3), quat (n, 4)) to follow first instead of planning (a plan file);
            replans, when the variant replans, come from ``planner``.
        record_qpos_hz: Store qpos snapshots at this rate in each FollowResult (for video).
        predictor: The predictive planner's state (a variant that predicts force), fresh for this trial.
    """
    start_task = start_task or task.start(spec.start)
    run = _TrialRun(cfg, spec, sim, planner, task, start_task, log, record_qpos_hz, predictor)
    return run.execute(np.asarray(start_task.rest.p_start_in_base, dtype=float), first_waypoints)


class _TrialRun:
    """The state of one trial while it runs; :meth:`execute` is the whole loop."""

    def __init__(
        self,
        cfg: ExperimentConfig,
        spec: TrialSpec,
        sim: Simulation,
        planner: Planner,
        task: TaskGeometry,
        start_task: StartTask,
        log: TrialLog | None,
        record_qpos_hz: float | None,
        predictor: Predictor | None = None,
    ) -> None:
        self.cfg, self.spec, self.sim, self.planner, self.task, self.log = cfg, spec, sim, planner, task, log
        self.predictor = predictor
        self.provisional = False  # following a predictive plan made with the EI mean: replan after learning
        self.record_qpos_hz = record_qpos_hz
        self.start_task = start_task
        _, self.sensor_rng, self.plan_rng = trial_streams(spec)
        self.variant = variants.get(spec.variant)
        self.replanning = self.variant.replans
        self.force_stop = ForceStop(cfg.sensing)
        self.goal = np.array(cfg.campaign.goal_m, dtype=float)
        self.follows: list[FollowResult] = []
        self.failed: list[np.ndarray] = []
        self.replan_moves: list[tuple[float, bool]] = []  # (travel [m], ended by a force stop)
        self.outcome, self.reason = "error", ""
        self.replans = self.retreats = self.route_changes = 0
        self.planning_s = 0.0  # planner wall time [s] (recorded, never decides anything)
        self.counted_planning_s = 0.0  # planning compute the time limit counts [s] (module docstring)
        self.t0 = 0.0
        self.start_force = self.start_energy_j = math.nan
        self.cpu0 = time.process_time()
        self.springs = rod_springs(sim.model, sim.scene.ids.segment_body)  # for the deformation energy

    # ------------------------------------------------------------------ the loop
    def execute(
        self, start: np.ndarray, first_waypoints: tuple[np.ndarray, np.ndarray] | None
    ) -> tuple[TrialResult, list[FollowResult]]:
        self.totals = _Totals(start, self.goal)
        try:
            plan = self._begin(start, first_waypoints)
            while plan is not None:
                res = self._follow(plan)
                if not self._continues(res):
                    break
                plan = self._recover(res, plan)
        except (BranchbenchError, FloatingPointError, np.linalg.LinAlgError, ValueError) as err:
            self.outcome, self.reason = "error", f"{type(err).__name__}: {err}"
        if self.log is not None:
            t_end = self.sim.time_s
            if self.outcome != "success":
                self.log.write_event(t_end, event_failure(self.reason or self.outcome))
            self.log.write_event(t_end, event_outcome(self.outcome))
        return self._result(start), self.follows

    def _begin(
        self, start: np.ndarray, first_waypoints: tuple[np.ndarray, np.ndarray] | None
    ) -> Plan | _Waypoints | None:
        """Settle at the start and make (or take) the first plan."""
        state = self.sim.reset_to_start(start, self.start_task.rest.quat_start_xyzw, rng=self.sensor_rng)
        self.t0, self.start_force = state.t_s, state.grasp_force_true_n
        self.start_energy_j = deformation_energy_j(self.springs, self.sim.data.qpos)  # decides nothing
        if self.log is not None:
            self.sim.start_log(self.log)
            self.log.write_event(self.t0, "settled")
        if first_waypoints is not None:
            p_way, q_way = first_waypoints
            plan: Plan | _Waypoints = _Waypoints(
                np.asarray(p_way, dtype=float), np.asarray(q_way, dtype=float)
            )
        else:
            try:
                plan = self._plan(state.p_grasp_in_base, state.quat_xyzw, replan=False)
            except NoPlanError as err:
                self.outcome, self.reason = "no-plan", str(err)
                return None
        self._log_plan(plan, 0)
        return plan

    def _remaining_s(self) -> float:
        """What the time limit leaves: it counts motion and the counted planning compute [s]."""
        return self.cfg.campaign.time_limit_s - (self.sim.time_s - self.t0) - self.counted_planning_s

    def _follow(self, plan: Plan | _Waypoints) -> FollowResult:
        p, q = np.asarray(plan.p_grasp_in_base), np.asarray(plan.quat_xyzw)
        if self.provisional:  # follow only the learning stretch, then replan with what it taught
            n = prefix_count(p, self.cfg.predictive.learn_replan_m)
            p, q = p[:n], q[:n]
        res = self.sim.follow(
            p,
            q,
            time_limit_s=max(self._remaining_s(), self.sim.dt_s),
            force_stop=self.force_stop if self.replanning else None,
            goal_m=self.goal if self.cfg.campaign.stop_on_entry else None,
            goal_radius_m=self.cfg.planner.goal_radius_m,
            log=self.log,
            record_qpos_hz=self.record_qpos_hz,
        )
        self._add(res)
        if self.replans and len(self.replan_moves) < self.replans:
            self.replan_moves.append((path_length_m(res.executed_path_in_base), res.status == "force"))
        return res

    def _add(self, res: FollowResult) -> None:
        self.follows.append(res)
        self.totals.add(res)
        if self.predictor is not None:
            self.predictor.observe(res)

    def _continues(self, res: FollowResult) -> bool:
        """Judge a follow: True when it ended on a force stop that the trial answers with a replan."""
        if res.status == "goal":  # campaign.stop_on_entry: success on entering the region
            self.outcome, self.reason = "success", "grasp point in the goal region"
            return False
        if res.status == "done" and self.provisional:
            return True  # the learning stretch of a provisional plan: replan (_recover)
        if res.status == "done":
            d = float(np.linalg.norm(res.p_grasp_in_base - self.goal))
            if d <= self.cfg.planner.goal_radius_m:
                self.outcome, self.reason = "success", f"plan followed to its end, {d:.3f} m from the goal"
            else:
                self.outcome, self.reason = "missed", f"plan ended {d:.3f} m from goal"
            return False
        if res.status != "force":
            self.outcome, self.reason = self._failure(res)
            return False
        cap = self.cfg.campaign.max_replans
        if cap is not None and self.replans >= cap:
            self.outcome, self.reason = "replan-limit", f"force bound passed again after {cap} replans"
            return False
        return True

    def _failure(self, res: FollowResult) -> tuple[str, str]:
        if res.status == "timeout":  # the follow's budget was what the trial's time limit left
            return "timeout", f"trial time limit {self.cfg.campaign.time_limit_s} s (motion + planning)"
        outcome = {"slip": "slip", "stuck": "stuck"}.get(res.status, "error")
        return outcome, res.reason

    def _recover(self, res: FollowResult, plan: Plan | _Waypoints) -> Plan | None:
        """After a force stop: unload, then replan away from every failed path (Eq. 8). After the learning
        stretch of a provisional predictive plan: replan from there with the updated estimate."""
        here = res
        if res.status == "force":
            self.force_stop.stopped(res.force_n[-1])
            self.failed.append(np.asarray(plan.p_grasp_in_base))
            here = self._unload(res)
            if here.status not in ("done", "force"):
                self.outcome, self.reason = self._failure(here)
                return None
        try:
            new = self._plan(here.p_grasp_in_base, here.quat_xyzw, replan=True)
        except NoPlanError as err:
            self.outcome, self.reason = "no-plan", f"replan {self.replans + 1}: {err}"
            return None
        if self._remaining_s() <= 0:
            self.outcome, self.reason = "timeout", f"trial time limit {self.cfg.campaign.time_limit_s} s"
            return None
        self.replans += 1
        self.route_changes += self._changes_route(new, plan, res)
        self._log_plan(new, self.replans)
        return new

    def _changes_route(self, new: Plan, old: Plan | _Waypoints, stopped: FollowResult) -> bool:
        """Whether ``new`` leaves what was left of ``old`` when it stopped by ``ROUTE_CHANGE_M``, outside the
        goal region (inside it, two plans may end anywhere within R of the goal)."""
        left = np.vstack(
            [stopped.p_grasp_in_base, np.asarray(old.p_grasp_in_base)[stopped.waypoints_reached :]]
        )
        p = np.asarray(new.p_grasp_in_base)
        outside = p[np.linalg.norm(p - self.goal, axis=1) > self.cfg.planner.goal_radius_m]
        return bool(len(outside)) and float(distance_to_polyline(outside, left).max()) >= ROUTE_CHANGE_M

    def _unload(self, res: FollowResult) -> FollowResult:
        """Retreat in steps of ``unload_step_m`` along minus the measured force, orientation held, until the
        force is ``unload_margin_n`` under the bound or ``unload_retreat_m`` is covered.

        Each step ends converged on its end point (nearly at rest), so the force read there is the branch's
        elastic load, not the viscous part that vanishes as soon as the arm stops. Returns the last follow
        (``res`` itself when no step was needed).
        """
        s = self.cfg.sensing
        last = res
        travelled = 0.0
        while travelled < s.unload_retreat_m - 1e-9 and len(last.force_in_base_n):
            f = last.force_in_base_n[-1]
            n = float(np.linalg.norm(f))
            if self.force_stop.level(last.force_n[-1]) <= s.threshold_n - s.unload_margin_n or n < 1e-9:
                break
            step = min(s.unload_step_m, s.unload_retreat_m - travelled)
            p0 = last.p_grasp_in_base
            if self.log is not None and last is res:
                self.log.write_event(self.sim.time_s, "unload")
            last = self.sim.follow(
                np.stack([p0, p0 - step * f / n]),
                np.tile(last.quat_xyzw, (2, 1)),
                time_limit_s=max(self._remaining_s(), self.sim.dt_s),
                log=self.log,
                record_qpos_hz=self.record_qpos_hz,
            )
            self._add(last)
            travelled += step
            if last.status != "done":
                break
        if last is not res:
            self.retreats += 1
        return last

    def _plan(self, p: np.ndarray, quat_xyzw: np.ndarray, *, replan: bool) -> Plan:
        """Plan (or replan) from a grasp pose; its wall time is recorded, its iterations counted."""
        t0 = time.perf_counter()
        try:
            plan, iterations = self._search(p, quat_xyzw, replan=replan)
        except NoPlanError as err:
            self._count(err.iterations)
            raise
        finally:
            self.planning_s += time.perf_counter() - t0
        self._count(iterations)
        return plan

    def _count(self, iterations: int) -> None:
        self.counted_planning_s += iterations * self.cfg.campaign.planning_time_per_iteration_s

    def _search(self, p: np.ndarray, quat_xyzw: np.ndarray, *, replan: bool) -> tuple[Plan, int]:
        """The variant's plan, and the RRT* iterations it cost (every search, a given-up one included)."""
        quat_goal = self.start_task.quat_goal_xyzw
        if self.predictor is not None:
            pp = self.predictor.plan(
                self.planner,
                p,
                quat_xyzw,
                self.plan_rng,
                quat_goal_xyzw=quat_goal,
                failed_paths=self.failed if replan else (),
            )
            self.provisional = pp.provisional
            return pp.plan, pp.search_iterations
        if replan:
            plan = self.planner.replan(
                _State(p, quat_xyzw), self.failed, self.plan_rng, quat_goal_xyzw=quat_goal
            )
        else:
            plan = self.planner.plan(p, quat_xyzw, self.plan_rng, quat_goal_xyzw=quat_goal)
        return plan, plan.iterations

    def _log_plan(self, plan: Plan | _Waypoints, k: int) -> None:
        if self.log is None:
            return
        t_s = self.sim.time_s
        self.log.write_path(PLAN_TOPIC, t_s, plan.p_grasp_in_base, plan.quat_xyzw, BASE_FRAME)
        self.log.write_event(t_s, event_plan(k) if k == 0 else event_replan(k))

    # ------------------------------------------------------------------ the row
    def _flower_angle_deg(self) -> float:
        sim, task = self.sim, self.task
        try:
            p_flower, n_flower = flower_on_rod(
                sim.rod_vertices_in_base,
                sim.scene.geometry,
                self.cfg.branch.grasp_arc_length_m,
                task.flower_arc_m,
                sim.tool_pose[1],
                task.flower_normal_in_tool,
            )
        except ValueError:
            return math.nan
        return math.degrees(flower_camera_angle_rad(p_flower, n_flower, task.camera_in_base_m))

    def _final_level_n(self) -> float:
        """The load the bound tests at the end, over the last 0.1 s of readings [N] (NaN: none)."""
        last = self._last_readings()
        return self.force_stop.level(last[:, :3].mean(axis=0)) if len(last) else math.nan

    def _final_torque(self, *, norm: bool) -> float:
        """|torque| at the end, or its part about the branch's axis (tool0 x: twist), over the last 0.1 s of
        readings [N m] (NaN: none)."""
        last = self._last_readings()
        if not len(last):
            return math.nan
        t = last[:, 3:].mean(axis=0)
        return float(np.linalg.norm(t)) if norm else float(abs(t[0]))

    def _last_readings(self) -> np.ndarray:
        """The wrench readings (k, 6) of the last 0.1 s of the trial's last follow [N, N m]."""
        for res in reversed(self.follows):
            if len(res.force_t_s):
                keep = res.force_t_s >= res.force_t_s[-1] - 0.1 + 1e-9
                return np.hstack([res.force_n[keep], res.torque_nm[keep]])
        return np.zeros((0, 6))

    def _result(self, start: np.ndarray) -> TrialResult:
        t = self.totals
        p_end = self.sim.p_grasp_in_base
        motion = self.sim.time_s - self.t0 if self.follows else 0.0
        moves = [m for m, _ in self.replan_moves]
        started = math.isfinite(self.start_energy_j)  # the rod's deformation energy [J]: start, path, end
        final_j = deformation_energy_j(self.springs, self.sim.data.qpos) if started else math.nan
        path_j = [float(r.deformation_energy_j.max(initial=0.0)) for r in self.follows]
        return TrialResult(
            variant=self.spec.variant,
            start=self.spec.start,
            trial=self.spec.trial,
            seed=self.spec.seed,
            start_x=float(start[0]),
            start_y=float(start[1]),
            start_z=float(start[2]),
            success=self.outcome == "success",
            outcome=self.outcome,
            reason=self.reason,
            goal_offset_m=float(np.linalg.norm(p_end - self.goal)),
            min_goal_distance_m=t.min_goal_distance_m(),
            euclidean_distance_m=float(np.linalg.norm(start - self.goal)),
            path_length_m=t.path_length_m(),
            trial_time_s=float(motion + self.counted_planning_s),
            motion_time_s=float(motion),
            planning_time_s=self.planning_s,
            compute_time_s=time.process_time() - self.cpu0,
            replans=self.replans,
            route_changes=self.route_changes,
            short_replans=sum(m < SHORT_REPLAN_M and stopped for m, stopped in self.replan_moves),
            median_replan_move_m=float(np.median(moves)) if moves else math.nan,
            retreats=self.retreats,
            peak_fx_n=float(t.peak[0]),
            peak_fy_n=float(t.peak[1]),
            peak_fz_n=float(t.peak[2]),
            peak_force_norm_n=float(t.peak_norm),
            peak_torque_norm_nm=float(t.peak_torque),
            final_force_level_n=self._final_level_n(),
            final_torque_norm_nm=self._final_torque(norm=True),
            final_twist_torque_nm=self._final_torque(norm=False),
            time_above_threshold_s=float(t.above_s),
            start_grasp_force_n=float(self.start_force),
            flower_camera_angle_deg=self._flower_angle_deg(),
            ei_estimate_n_m2=self.predictor.estimate.mean_n_m2 if self.predictor is not None else math.nan,
            slip=bool(t.slipped),
            youngs_modulus_pa=float(self.cfg.branch.youngs_modulus_pa),
            start_deformation_energy_j=self.start_energy_j,
            peak_deformation_energy_j=max(self.start_energy_j, final_j, *path_j),  # NaN: never started
            final_deformation_energy_j=final_j,
        )
