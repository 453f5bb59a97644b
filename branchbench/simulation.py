"""The executor: follow grasp-point waypoints with the UR5 in MuJoCo, sensing the wrist force.

:class:`Simulation` builds the scene once, then alternates :meth:`Simulation.reset_to_start` (IK for the arm,
the rod placed in the geometric model's minimum-energy shape, grasp on, settle, tare) and one or more
:meth:`Simulation.follow` calls that continue the same simulation (a replan after a force stop simply calls
``follow`` again).

Timing: physics runs in batches of ``mj_step(nstep=k)`` between events; events are control ticks
(``servo.rate_hz``) and sensor samples (``sensing.rate_hz``), both integer multiples of the physics step.
Plans give the GRASP POINT (a branch vertex) and the gripper (tool0) orientation; the gripper holds the grasp
point at ``scene.grasp_offset_m`` along tool0 z, so tool0 targets are ``p_grasp - R[:, 2] * offset``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import mujoco
import numpy as np

from branchbench.config import ExperimentConfig
from branchbench.errors import SimulationError, SolverError
from branchbench.kinematics import Kinematics, matrix_to_quat_xyzw, quat_xyzw_to_matrix
from branchbench.scene import Scene, build_scene, check_warnings
from branchbench.sensing import ForceSensor, exceeds_threshold
from branchbench.servo import PoseServo, WaypointFollower

if TYPE_CHECKING:
    from branchbench.log import TrialLog
    from branchbench.model import BranchModel

FollowStatus = Literal["done", "force", "slip", "timeout", "stuck", "error"]
#: Samples buffered before they are written to the trial log (1 s at the FT300's 100 Hz).
_LOG_EVERY_SAMPLES = 100
SENSOR_FRAME = "tool0"  # the FT300 sits on the flange: sensor frame = tool0
BASE_FRAME = "base_link"


@dataclass(frozen=True)
class StartState:
    """The settled, tared state a trial starts from."""

    t_s: float  # simulation time after the settle [s]
    q_rad: np.ndarray  # (6,) arm joints [rad]
    p_grasp_in_base: np.ndarray  # (3,) grasp point held by the gripper [m]
    quat_xyzw: np.ndarray  # (4,) tool0 orientation
    rod_vertices_in_base: np.ndarray  # (n_vertices, 3) settled rod [m]
    model_points_in_base: np.ndarray  # (K, 3) the geometric model's shape the rod was placed in [m]
    shape_error_m: float  # max distance of settled rod vertices (base..grasp) from the model curve [m]
    grasp_force_true_n: float  # constraint force in the grasp after the settle [N]
    zone: str  # the model's zone of the start


@dataclass(frozen=True)
class FollowResult:
    """Outcome and traces of one :meth:`Simulation.follow` call.

    Forces are the tared, filtered sensor readings in the sensor (tool0) frame [N].
    """

    status: FollowStatus
    reason: str
    t_start_s: float
    t_end_s: float
    p_grasp_in_base: np.ndarray  # (3,) at the end [m]
    quat_xyzw: np.ndarray  # (4,) tool0 at the end
    peak_force_n: np.ndarray  # (3,) max |F_i| over the call [N]
    peak_force_norm_n: float  # max |F| [N]
    time_above_threshold_s: float  # time the force test was true [s]
    executed_path_in_base: np.ndarray  # (m, 3) grasp point at each sensor sample [m]
    force_t_s: np.ndarray  # (m,) sample times [s]
    force_n: np.ndarray  # (m, 3) tared filtered force, sensor frame [N]
    force_in_base_n: np.ndarray  # (m, 3) the same force in base-frame axes [N]
    torque_nm: np.ndarray  # (m, 3) tared filtered torque, sensor frame [N m]
    steps: int  # physics steps
    waypoints_reached: int  # index of the waypoint being servoed at the end
    slipped: bool
    grasp_force_true_n: float  # peak true grasp constraint force [N]
    reached_goal: bool | None  # grasp point within goal_radius_m of goal_m at the end (None: no goal given)
    wall_time_s: float
    qpos_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (f,) video frame times [s]
    qpos_frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # (f, nq) for video

    def __post_init__(self) -> None:
        for v in self.__dict__.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)


def _distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 3) to the polyline (K, 3), segments included [m]."""
    a, b = polyline[:-1], polyline[1:]  # (K-1, 3)
    ab = b - a
    t = np.einsum("nkj,kj->nk", points[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-18)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]  # (n, K-1, 3)
    return np.linalg.norm(points[:, None, :] - foot, axis=2).min(axis=1)


class _Recorder:
    """Preallocated per-sample buffers (no per-row Python lists)."""

    def __init__(self, n: int) -> None:
        self.n = 0
        self.t = np.empty(n)
        self.wrench = np.empty((n, 6))
        self.R_sensor = np.empty((n, 3, 3))
        self.p_grasp = np.empty((n, 3))
        self.p_tool = np.empty((n, 3))
        self.q_tool = np.empty((n, 4))
        self.q = np.empty((n, 6))
        self.qd = np.empty((n, 6))
        self.effort = np.empty((n, 6))

    def grow(self) -> None:
        for name in ("t", "wrench", "R_sensor", "p_grasp", "p_tool", "q_tool", "q", "qd", "effort"):
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.empty_like(a)]))


class Simulation:
    """UR5 + branch simulation, built once, reset per trial.

    Use :meth:`build`. Attributes ``model`` and ``data`` are the MuJoCo model and state.
    """

    def __init__(self, cfg: ExperimentConfig, scene: Scene, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.kin = Kinematics()
        self.servo = PoseServo(self.kin, cfg.servo)
        dt = cfg.scene.timestep_s
        self.steps_per_control = self._steps(cfg.servo.rate_hz, "servo.rate_hz")
        self.steps_per_sample = self._steps(cfg.sensing.rate_hz, "sensing.rate_hz")
        self.dt_s = dt
        ids = scene.ids
        self.sensor = ForceSensor(
            cfg.sensing,
            rng,
            payload_mass_kg=float(self.model.body_subtreemass[ids.gripper_body]),
            payload_com_in_sensor_m=np.array([0.0, 0.0, cfg.scene.grasp_offset_m / 2]),
            gravity_in_base_m_s2=np.array(self.model.opt.gravity),
        )
        self._branch_model: BranchModel | None = None
        self._grasp_on = False
        self._grasp_eqs: tuple[int, ...] = ()
        self._grasp_rows: tuple[int, int] | None = None  # (first efc row of the grasp, ne) cache
        self._q_seed = np.array(cfg.scene.ik_seed_q_rad)
        self._vertex_body_pos0 = np.zeros((scene.geometry.n_vertices, 3))
        for i in range(2, scene.geometry.n_vertices):
            self._vertex_body_pos0[i] = self.model.body_pos[ids.vertex_body[i]]
        self._free = np.arange(2, scene.geometry.n_vertices)
        self._started = False
        self._last_sample_t: float | None = None  # time of the last sensor sample of the previous follow()

    def _steps(self, rate_hz: float, name: str) -> int:
        k = 1.0 / (rate_hz * self.cfg.scene.timestep_s)
        if abs(k - round(k)) > 1e-6 or round(k) < 1:
            raise SimulationError(
                f"{name} = {rate_hz} Hz is not an integer divisor of the physics rate "
                f"{1 / self.cfg.scene.timestep_s:.0f} Hz (scene.timestep_s)"
            )
        return round(k)

    @classmethod
    def build(cls, cfg: ExperimentConfig, rng: np.random.Generator) -> Simulation:
        """Build the scene and the controllers once. ``rng`` drives the sensor noise."""
        return cls(cfg, build_scene(cfg), rng)

    # ------------------------------------------------------------------ state accessors
    @property
    def time_s(self) -> float:
        """Current simulation time [s]."""
        return float(self.data.time)

    @property
    def grasp_on(self) -> bool:
        """Whether the gripper still holds the branch."""
        return self._grasp_on

    @property
    def q_rad(self) -> np.ndarray:
        """Arm joints (6,) [rad]."""
        return self.data.qpos[self.scene.ids.arm_qpos].copy()

    @property
    def p_grasp_in_base(self) -> np.ndarray:
        """Grasp point (the gripper's grasp site) (3,) [m]."""
        return self.data.site_xpos[self.scene.ids.grasp_site].copy()

    @property
    def tool_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """tool0 position (3,) [m] and quaternion x, y, z, w (4,)."""
        b = self.scene.ids.tool_body
        return self.data.xpos[b].copy(), matrix_to_quat_xyzw(self.data.xmat[b].reshape(3, 3))

    @property
    def rod_vertices_in_base(self) -> np.ndarray:
        """All rod vertices (n_vertices, 3) [m]."""
        return self.data.flexvert_xpos.copy()

    def tool_target(
        self, p_grasp_in_base: np.ndarray, quat_xyzw: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """tool0 targets (n, 3), (n, 3, 3) for grasp-point waypoints (n, 3) and gripper quaternions (n, 4)."""
        p = np.atleast_2d(np.asarray(p_grasp_in_base, dtype=float))
        qs = np.atleast_2d(np.asarray(quat_xyzw, dtype=float))
        R = np.stack([quat_xyzw_to_matrix(q) for q in qs])
        return p - R[:, :, 2] * self.scene.grasp_offset_m, R

    # ------------------------------------------------------------------ grasp
    def _set_grasp(self, on: bool) -> None:
        ids = self.scene.ids
        m, d = self.model, self.data
        if on:
            eqs = ids.grasp_eq[:1] if self.cfg.branch.grasp == "ball" else ids.grasp_eq
            if self.cfg.branch.grasp == "clamped":
                # Put the auxiliary gripper sites where the neighbouring vertices are now (gripper frame).
                b = ids.gripper_body
                R, p = d.xmat[b].reshape(3, 3), d.xpos[b]
                for site, eq in zip(ids.grasp_aux_sites, ids.grasp_eq[1:], strict=True):
                    v_site = m.eq_obj2id[eq]
                    m.site_pos[site] = R.T @ (d.site_xpos[v_site] - p)
            for eq in eqs:
                d.eq_active[eq] = 1
            self._grasp_eqs = tuple(int(e) for e in eqs)
            self._grasp_rows = None
        else:
            for eq in ids.grasp_eq:
                d.eq_active[eq] = 0
            self._grasp_eqs = ()
        self._grasp_on = on

    def grasp_force_true_n(self) -> float:
        """Magnitude of the total grasp constraint force (ball: one connect; clamped: sum of three) [N]."""
        if not self._grasp_eqs:
            return 0.0
        d = self.data
        ne = d.ne
        # Equality rows come first in efc and keep their order; locate the grasp rows once per layout.
        if self._grasp_rows is None or self._grasp_rows[1] != ne:
            start = int(np.flatnonzero(d.efc_id[:ne] == self._grasp_eqs[0])[0])
            self._grasp_rows = (start, ne)
        start = self._grasp_rows[0]
        f = d.efc_force[start : start + 3 * len(self._grasp_eqs)]
        if len(self._grasp_eqs) == 1:
            return math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        return float(np.linalg.norm(f.reshape(-1, 3).sum(axis=0)))

    def _raw_wrench(self) -> np.ndarray:
        """MuJoCo's force and torque at the sensor site (6,), sensor frame."""
        ids, sd = self.scene.ids, self.data.sensordata
        return np.concatenate(
            [sd[ids.force_adr : ids.force_adr + 3], sd[ids.torque_adr : ids.torque_adr + 3]]
        )

    # ------------------------------------------------------------------ start
    def _rod_in_model_shape(self, p_grasp_in_base: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
        """Rod vertices (n, 3) and model curve (K, 3) for the grasp point, in the base frame."""
        from branchbench.model import BranchModel

        if self._branch_model is None:
            self._branch_model = BranchModel(self.cfg.model)
        base = self.scene.branch_base_in_base_m
        rel = np.asarray(p_grasp_in_base, dtype=float) - base
        horiz = math.hypot(rel[0], rel[1])
        u = rel[:2] / horiz if horiz > 1e-9 else np.array([1.0, 0.0])
        L = self.cfg.branch.grasp_arc_length_m
        shape = self._branch_model.solve(horiz, rel[2], L)
        if not shape.ok:
            raise SolverError(
                f"branch model has no shape for the grasp point {np.round(p_grasp_in_base, 4).tolist()}: "
                f"{shape.reason}"
            )
        pts = np.asarray(shape.points)  # (K, 2) [m]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s_curve = np.concatenate([[0.0], np.cumsum(seg)]) * (L / max(seg.sum(), 1e-12))
        s_v = self.scene.geometry.arc_length_m
        xz = np.empty((len(s_v), 2))
        inside = s_v <= L
        xz[inside, 0] = np.interp(s_v[inside], s_curve, pts[:, 0])
        xz[inside, 1] = np.interp(s_v[inside], s_curve, pts[:, 1])
        g = self.scene.geometry.grasp_vertex
        xz[g] = pts[-1]
        # Beyond the grasp point the free tip continues straight along the end tangent.
        tangent = pts[-1] - pts[-2]
        tangent /= np.linalg.norm(tangent)
        xz[~inside] = pts[-1] + (s_v[~inside] - L)[:, None] * tangent

        def lift(a: np.ndarray) -> np.ndarray:
            return base + a[:, :1] * np.array([u[0], u[1], 0.0]) + a[:, 1:2] * np.array([0.0, 0.0, 1.0])

        return lift(xz), lift(pts), shape.zone

    def reset_to_start(
        self, p_grasp_in_base: np.ndarray, quat_xyzw: np.ndarray, *, rng: np.random.Generator | None = None
    ) -> StartState:
        """Place arm and rod at the start, grasp, settle ``campaign.settle_s`` and tare. Deterministic.

        Args:
            p_grasp_in_base: Grasp point (3,) [m].
            quat_xyzw: Gripper (tool0) orientation (4,).
            rng: Optional new sensor-noise source for this trial.

        Raises:
            SolverError: IK or the branch model fails for this start.
            SimulationError: MuJoCo warning during the settle.
        """
        m, d, ids = self.model, self.data, self.scene.ids
        mujoco.mj_resetData(m, d)
        self._set_grasp(False)
        self.sensor.reset(rng)
        p_tool, R = self.tool_target(p_grasp_in_base, quat_xyzw)
        q = self.kin.ik(p_tool[0], R[0], self._q_seed)
        d.qpos[ids.arm_qpos] = q
        d.ctrl[ids.arm_actuators] = q
        verts, model_pts, zone = self._rod_in_model_shape(np.asarray(p_grasp_in_base, dtype=float))
        for i in self._free:
            d.qpos[ids.vertex_qpos[i]] = verts[i] - self._vertex_body_pos0[i]
        mujoco.mj_forward(m, d)
        self._set_grasp(True)
        # Settle with the pose servo holding the start pose, as the real arm holds its commanded pose: it
        # takes out the joints' compliance under the branch's preload.
        self.servo.reset(q)
        n_ticks = max(1, round(self.cfg.campaign.settle_s / (self.dt_s * self.steps_per_control)))
        for _ in range(n_ticks):
            self.servo.step(d.qpos[ids.arm_qpos], p_tool[0], R[0])
            d.ctrl[ids.arm_actuators] = self.servo.q_cmd
            mujoco.mj_step(m, d, self.steps_per_control)
            check_warnings(d, d.time)
        R_s = d.site_xmat[ids.sensor_site].reshape(3, 3)
        self.sensor.tare(self._raw_wrench(), R_s)
        self._started = True
        self._last_sample_t = None
        rod = d.flexvert_xpos.copy()
        g = self.scene.geometry.grasp_vertex
        dists = _distance_to_polyline(rod[: g + 1], model_pts)
        p_t, q_t = self.tool_pose
        return StartState(
            t_s=float(d.time),
            q_rad=d.qpos[ids.arm_qpos].copy(),
            p_grasp_in_base=self.p_grasp_in_base,
            quat_xyzw=q_t,
            rod_vertices_in_base=rod,
            model_points_in_base=model_pts,
            shape_error_m=float(dists.max()),
            grasp_force_true_n=self.grasp_force_true_n(),
            zone=zone,
        )

    def _log_samples(self, log: TrialLog, rec: _Recorder, lo: int, hi: int) -> None:
        """Write recorded samples [lo, hi) as wrench, tool and grasp poses and joint states."""
        from branchbench.log import GRASP_POSE_TOPIC, TOOL_POSE_TOPIC

        t = rec.t[lo:hi]
        log.write_wrenches(t, rec.wrench[lo:hi, :3], rec.wrench[lo:hi, 3:], SENSOR_FRAME)
        q_xyzw = rec.q_tool[lo:hi][:, [1, 2, 3, 0]]
        log.write_poses(TOOL_POSE_TOPIC, t, rec.p_tool[lo:hi], q_xyzw, BASE_FRAME)
        log.write_poses(GRASP_POSE_TOPIC, t, rec.p_grasp[lo:hi], q_xyzw, BASE_FRAME)
        log.write_joint_states(
            t, list(self.scene.joint_names), rec.q[lo:hi], rec.qd[lo:hi], rec.effort[lo:hi]
        )

    # ------------------------------------------------------------------ follow
    def follow(
        self,
        p_grasp_in_base: np.ndarray,
        quat_xyzw: np.ndarray,
        *,
        stop_on_force: bool,
        time_limit_s: float,
        log: TrialLog | None = None,
        goal_m: np.ndarray | None = None,
        goal_radius_m: float | None = None,
        record_qpos_hz: float | None = None,
        force_stop_from_n: float | None = None,
    ) -> FollowResult:
        """Servo through grasp-point waypoints from the current state (no reset).

        Ends with status ``done`` (last waypoint reached, or the grasp point inside the goal region when
        ``goal_m`` is given), ``force`` (force test true and ``stop_on_force``), ``slip`` (grasp force above
        ``branch.slip_force_n``; ``branch.slip_record_s`` more is simulated with the arm still, to record the
        force drop), ``timeout`` (``time_limit_s`` of simulated time in this call, or a waypoint time-out),
        ``stuck`` (no progress towards a waypoint for ``servo.stuck_time_s``) or ``error`` (MuJoCo warning;
        the reason names it).

        Args:
            p_grasp_in_base: Grasp-point waypoints (n, 3) [m].
            quat_xyzw: Gripper (tool0) orientations (n, 4).
            stop_on_force: Stop when the force test (``sensing.threshold_n`` / ``threshold_mode``) trips.
            time_limit_s: Simulated time budget of this call [s].
            log: When given, wrench, poses and joint states are written to it at the end of the call,
                events as they happen.
            goal_m: Goal of the grasp point (3,) [m]; with ``goal_radius_m`` ends the call on arrival.
            goal_radius_m: Goal region radius [m].
            record_qpos_hz: When given, store qpos snapshots at this rate for video rendering.
            force_stop_from_n: After a replan the path starts where the force was high. When given, the
                force stop is disarmed until the force test has been false once, and meanwhile trips only
                if a force component (or the norm, per ``threshold_mode``) exceeds this level [N].
        """
        if not self._started:
            raise SimulationError("follow() called before reset_to_start()")
        wall0 = time.perf_counter()
        cfg = self.cfg
        m, d, ids = self.model, self.data, self.scene.ids
        p_way = np.atleast_2d(np.asarray(p_grasp_in_base, dtype=float))
        q_way = np.atleast_2d(np.asarray(quat_xyzw, dtype=float))
        if p_way.shape[1] != 3 or q_way.shape != (len(p_way), 4) or len(p_way) < 1:
            raise SimulationError(f"waypoints must be (n, 3) and (n, 4), got {p_way.shape} and {q_way.shape}")
        p_tool, R_tool = self.tool_target(p_way, q_way)
        self.servo.reset(self.servo.q_cmd if self._grasp_on else d.qpos[ids.arm_qpos])
        follower = WaypointFollower(self.servo, cfg.servo, p_tool, R_tool, float(d.time))
        goal = None if goal_m is None or goal_radius_m is None else np.asarray(goal_m, dtype=float)
        radius = float(goal_radius_m) if goal_radius_m is not None else 0.0

        t0 = float(d.time)
        spc, sps = self.steps_per_control, self.steps_per_sample
        max_steps = max(1, round(time_limit_s / self.dt_s))
        thr, mode = cfg.sensing.threshold_n, cfg.sensing.threshold_mode
        n_est = int(time_limit_s * cfg.sensing.rate_hz) + 2
        rec = _Recorder(min(n_est, 20_000) + int(cfg.branch.slip_record_s * cfg.sensing.rate_hz) + 2)
        frames: list[np.ndarray] = []
        frame_t: list[float] = []
        steps_per_frame = max(1, round(1.0 / (record_qpos_hz * self.dt_s))) if record_qpos_hz else 0

        status: FollowStatus | None = None
        reason = ""
        above = 0
        peak_grasp = 0.0
        k = 0
        next_ctrl = 0
        # Keep the sensor's 100 Hz grid across calls: a replan continues one period after the last sample
        # (no duplicate sample at the hand-over).
        next_sample = 0
        if self._last_sample_t is not None:
            next_sample = max(0, round((self._last_sample_t + sps * self.dt_s - float(d.time)) / self.dt_s))
        next_frame = 0
        slip_until = -1
        slipped = False
        logged = 0  # samples already written to the log
        armed = force_stop_from_n is None
        disarmed_bound = float(force_stop_from_n) if force_stop_from_n is not None else np.inf
        f_adr, t_adr = ids.force_adr, ids.torque_adr
        tool_b, grasp_s, sens_s = ids.tool_body, ids.grasp_site, ids.sensor_site
        arm_q, arm_d, act = ids.arm_qpos, ids.arm_dof, ids.arm_actuators
        while True:
            if k == next_ctrl and slip_until < 0:
                q = d.qpos[arm_q]
                st = follower.tick(float(d.time), q)
                if st != "running":
                    status, reason = (
                        st,
                        {
                            "done": "last waypoint reached",
                            "stuck": f"no progress to waypoint {follower.index} in {cfg.servo.stuck_time_s}s",
                            "timeout": f"waypoint {follower.index} not reached in "
                            f"{cfg.servo.waypoint_timeout_s} s",
                        }[st],
                    )
                    break
                d.ctrl[act] = self.servo.q_cmd
                next_ctrl += spc
            if k == next_sample:
                if rec.n == len(rec.t):
                    rec.grow()
                i = rec.n
                R_s = d.site_xmat[sens_s].reshape(3, 3)
                w = self.sensor.sample(
                    np.concatenate([d.sensordata[f_adr : f_adr + 3], d.sensordata[t_adr : t_adr + 3]]), R_s
                )
                rec.t[i] = d.time
                rec.wrench[i] = w
                rec.R_sensor[i] = R_s
                rec.p_grasp[i] = d.site_xpos[grasp_s]
                rec.p_tool[i] = d.xpos[tool_b]
                rec.q_tool[i] = d.xquat[tool_b]
                rec.q[i] = d.qpos[arm_q]
                rec.qd[i] = d.qvel[arm_d]
                rec.effort[i] = d.actuator_force[act]
                rec.n += 1
                if log is not None and rec.n - logged >= _LOG_EVERY_SAMPLES:
                    # Stream to the log as we go: a killed process keeps all but the last chunk.
                    self._log_samples(log, rec, logged, rec.n)
                    logged = rec.n
                f = w[:3]
                hit = bool(exceeds_threshold(f, thr, mode))
                armed = armed or not hit
                above += hit
                fg = self.grasp_force_true_n()
                peak_grasp = max(peak_grasp, fg)
                if slip_until >= 0:
                    if k >= slip_until:
                        status, reason = (
                            "slip",
                            f"grasp force {peak_grasp:.1f} N > {cfg.branch.slip_force_n} N",
                        )
                        break
                elif self._grasp_on and fg > cfg.branch.slip_force_n:
                    self._set_grasp(False)
                    slipped = True
                    slip_until = k + max(1, round(cfg.branch.slip_record_s / self.dt_s))
                    d.ctrl[act] = d.qpos[arm_q]
                    self.servo.reset(d.qpos[arm_q])
                    if log is not None:
                        log.write_event(float(d.time), "slip")
                elif stop_on_force and hit and not armed and exceeds_threshold(f, disarmed_bound, mode):
                    status, reason = (
                        "force",
                        f"force {np.round(f, 1).tolist()} N beyond {disarmed_bound:.1f} N before re-arming",
                    )
                    if log is not None:
                        log.write_event(float(d.time), "force_limit")
                    break
                elif stop_on_force and hit and armed:
                    status, reason = "force", f"force {np.round(f, 1).tolist()} N beyond {thr} N ({mode})"
                    if log is not None:
                        log.write_event(float(d.time), "force_limit")
                    break
                elif goal is not None and np.linalg.norm(rec.p_grasp[i] - goal) <= radius:
                    status, reason = "done", "grasp point in the goal region"
                    break
                next_sample += sps
            if steps_per_frame and k == next_frame:
                frames.append(d.qpos.copy())
                frame_t.append(float(d.time))
                next_frame += steps_per_frame
            if k >= max_steps and slip_until < 0:
                status, reason = "timeout", f"time limit {time_limit_s} s reached"
                break
            nxt = min(next_ctrl if slip_until < 0 else next_sample, next_sample)
            if steps_per_frame:
                nxt = min(nxt, next_frame)
            n = max(1, nxt - k)
            mujoco.mj_step(m, d, n)
            k += n
            try:
                check_warnings(d, float(d.time))
            except SimulationError as err:
                status, reason = "error", str(err)
                break

        n_rec = rec.n
        if n_rec:
            self._last_sample_t = float(rec.t[n_rec - 1])
        force = rec.wrench[:n_rec, :3].copy()
        torque = rec.wrench[:n_rec, 3:].copy()
        hold = d.ctrl[act].copy()
        self.servo.q_cmd = hold
        if log is not None and n_rec > logged:
            self._log_samples(log, rec, logged, n_rec)
        p_end = self.p_grasp_in_base
        reached = None if goal is None else bool(np.linalg.norm(p_end - goal) <= radius)
        if log is not None and status == "done":
            # Failures are the trial's to report (it knows the outcome); physical events are logged here.
            log.write_event(float(d.time), "goal_reached" if reached else "plan_end")
        return FollowResult(
            status=status or "error",
            reason=reason,
            t_start_s=t0,
            t_end_s=float(d.time),
            p_grasp_in_base=p_end,
            quat_xyzw=self.tool_pose[1],
            peak_force_n=np.abs(force).max(axis=0) if n_rec else np.zeros(3),
            peak_force_norm_n=float(np.linalg.norm(force, axis=1).max()) if n_rec else 0.0,
            time_above_threshold_s=above / cfg.sensing.rate_hz,
            executed_path_in_base=rec.p_grasp[:n_rec].copy(),
            force_t_s=rec.t[:n_rec].copy(),
            force_n=force,
            force_in_base_n=np.einsum("nij,nj->ni", rec.R_sensor[:n_rec], force),
            torque_nm=torque,
            steps=k,
            waypoints_reached=follower.index,
            slipped=slipped,
            grasp_force_true_n=peak_grasp,
            reached_goal=reached,
            wall_time_s=time.perf_counter() - wall0,
            qpos_t_s=np.array(frame_t),
            qpos_frames=np.array(frames) if frames else np.zeros((0, m.nq)),
        )
