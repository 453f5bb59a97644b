"""The paper's task geometry: each start's natural branch, the grasp frame, the flower and the camera.

The paper grasps a branch at rest and turns a flower on it to face a camera on another arm (V-A). Here:

* **Each start is its own natural branch.** With ``branch.rest_shape = "start"`` the branch's stress-free
  shape is the geometric model's shape with the grasp point at that start (:class:`RestBranch`): the
  gripper closes on a branch in its natural pose, unloaded, so the wrist reads zero and every newton the
  sensor sees is load the manipulation put there.
* **Grasp frame convention** (:func:`grasp_rotation`): the gripper (tool0) holds the branch with its x axis
  along minus the branch tangent (the tangent runs from the base towards the free tip), and its z axis (the
  approach, along which the grasp point lies ``scene.grasp_offset_m`` ahead of the flange) horizontal-most:
  the horizontal direction from the robot's base towards the grasp point, made perpendicular to the tangent;
  y = z x x. A vertical branch in front of the robot is thus held with tool0 x down and z forward.
* **Flower.** ``task.flower_arc_m`` beyond the grasp point along the free tip, facing
  ``task.flower_normal_in_tool`` (a direction fixed in the grasp frame; +z: away from the manipulating arm).
* **Camera.** ``task.camera_m``, or (default) placed for the five starts together: at
  ``task.camera_distance_m`` from the mean flower position along the mean flower direction, both taken at
  each start's *natural* goal pose (grasp point at the goal, gripper on the tangent of the moment-free shape
  of that start's branch there): the paper's team put the camera where the flower came into view.
* **Goal orientation** (``campaign.goal_quat_xyzw`` unset): per start, the gripper orientation nearest the
  natural one whose flower faces the camera (the smallest extra rotation); :attr:`StartTask.turn_rad` is how
  far it turns from the natural one.

Everything here is computed once per experiment (a few model solves) and is a pure function of the config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from branchbench.config import ExperimentConfig
from branchbench.errors import NoPlanError, SolverError
from branchbench.kinematics import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from branchbench.model import BranchModel, BranchShape

if TYPE_CHECKING:
    from branchbench.scene import BranchGeometry

#: Goal-orientation fixed point: iterations and tolerance [rad] (the flower's position moves with the turn).
_AIM_ITERATIONS = 20
_AIM_TOL_RAD = 1e-10


def grasp_rotation(tangent_in_base: np.ndarray, p_grasp_in_base: np.ndarray) -> np.ndarray:
    """tool0 orientation (3, 3) holding a branch whose tangent at the grasp point is ``tangent_in_base``.

    Convention (module docstring): x_tool = -tangent; z_tool = the horizontal direction from the robot base
    to the grasp point, made perpendicular to the tangent; y_tool = z_tool x x_tool.
    """
    t = np.asarray(tangent_in_base, dtype=float).reshape(1, 3)
    return grasp_rotations(t, np.asarray(p_grasp_in_base, dtype=float).reshape(1, 3))[0]


def grasp_rotations(tangent_in_base: np.ndarray, p_grasp_in_base: np.ndarray) -> np.ndarray:
    """:func:`grasp_rotation` for n tangents (n, 3) at n grasp points (n, 3): (n, 3, 3).

    A tangent along the approach hint (a horizontal branch pointing away from the robot) is approached
    from above instead.
    """
    t = np.asarray(tangent_in_base, dtype=float)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    p = np.asarray(p_grasp_in_base, dtype=float)
    hint = np.column_stack([p[:, 0], p[:, 1], np.zeros(len(t))])
    hint[np.linalg.norm(hint, axis=1) < 1e-9] = (1.0, 0.0, 0.0)
    z = hint - np.einsum("ij,ij->i", hint, t)[:, None] * t
    flat = np.linalg.norm(z, axis=1) < 1e-6
    z[flat] = np.array([0.0, 0.0, -1.0]) - t[flat, 2:3] * t[flat]
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = -t
    return np.stack([x, np.cross(z, x), z], axis=2)


def tangent_of_shape(
    model: BranchModel, shape: BranchShape, p_grasp_in_base: np.ndarray, base_in_base_m: np.ndarray
) -> np.ndarray:
    """Unit tangent (3,) at the grasp point of a planar model shape, in the vertical plane of that point."""
    theta_tip = model.tip_angle_rad(shape.coeffs)
    e_r = _radial(p_grasp_in_base, base_in_base_m)
    return np.array([math.cos(theta_tip) * e_r[0], math.cos(theta_tip) * e_r[1], math.sin(theta_tip)])


@dataclass(frozen=True)
class RestBranch:
    """The natural branch of one start: the model's shape with the grasp point there, stress-free."""

    start: int  # 1-based start index
    p_start_in_base: np.ndarray  # (3,) grasp point [m]
    rest_coeffs: np.ndarray  # reduced model coefficients in sigma = s/L (BranchModel.reduced) [rad]
    points_in_base: np.ndarray  # (K, 3) the shape, base to grasp point [m]
    tangent_in_base: np.ndarray  # (3,) unit tangent at the grasp point
    quat_start_xyzw: np.ndarray  # (4,) gripper orientation of the grasp convention there


@dataclass(frozen=True)
class StartTask:
    """What a trial from one start aims for."""

    rest: RestBranch
    quat_goal_xyzw: np.ndarray  # (4,) gripper orientation at the goal (flower facing the camera)
    quat_natural_goal_xyzw: np.ndarray  # (4,) gripper on the moment-free tangent at the goal
    turn_rad: float  # angle between the two [rad]


@dataclass(frozen=True)
class TaskGeometry:
    """The task of a whole experiment: one :class:`StartTask` per start, the camera and the flower."""

    starts: tuple[StartTask, ...]
    camera_in_base_m: np.ndarray  # (3,)
    camera_placed: bool  # True when placed by the rule (task.camera_m unset)
    flower_arc_m: float
    flower_normal_in_tool: np.ndarray  # (3,) unit

    def start(self, index: int) -> StartTask:
        """The task of 1-based start ``index``."""
        return self.starts[index - 1]

    def summary(self) -> dict[str, object]:
        """JSON-ready facts for run records and README."""
        return {
            "camera_m": self.camera_in_base_m.round(6).tolist(),
            "camera_placed": self.camera_placed,
            "starts": [
                {
                    "start": st.rest.start,
                    "quat_start_xyzw": st.rest.quat_start_xyzw.round(8).tolist(),
                    "quat_goal_xyzw": st.quat_goal_xyzw.round(8).tolist(),
                    "goal_turn_from_natural_deg": round(math.degrees(st.turn_rad), 3),
                }
                for st in self.starts
            ],
        }


def rest_branch(
    model: BranchModel, cfg: ExperimentConfig, start: int, p_start_in_base: np.ndarray
) -> RestBranch:
    """The natural branch of a start: the paper model's (straight-rest, free-tip) shape there.

    Raises:
        SolverError: the model has no shape for that grasp point.
    """
    base = np.asarray(cfg.scene.branch_base_in_base_m, dtype=float)
    p = np.asarray(p_start_in_base, dtype=float)
    shape = _solve_at(model, cfg, p, rest=None)
    tangent = tangent_of_shape(model, shape, p, base)
    return RestBranch(
        start=start,
        p_start_in_base=p,
        rest_coeffs=model.reduced(shape.coeffs),
        points_in_base=_lift(np.asarray(shape.points), p, base),
        tangent_in_base=tangent,
        quat_start_xyzw=matrix_to_quat_xyzw(grasp_rotation(tangent, p)),
    )


def natural_rotation(
    model: BranchModel, cfg: ExperimentConfig, rest: RestBranch | None, p_grasp_in_base: np.ndarray
) -> np.ndarray:
    """Gripper orientation (3, 3) on the moment-free tangent of the branch with the grasp point at ``p``.

    ``rest`` None is the straight branch (the paper's model).
    """
    base = np.asarray(cfg.scene.branch_base_in_base_m, dtype=float)
    p = np.asarray(p_grasp_in_base, dtype=float)
    shape = _solve_at(model, cfg, p, rest=None if rest is None else rest.rest_coeffs)
    return grasp_rotation(tangent_of_shape(model, shape, p, base), p)


def flower_in_base(R_base_tool: np.ndarray, p_grasp_in_base: np.ndarray, flower_arc_m: float) -> np.ndarray:
    """Flower position (3,) [m] for a held branch: ``flower_arc_m`` along the grasped tangent (-x_tool)."""
    return np.asarray(p_grasp_in_base, dtype=float) - flower_arc_m * np.asarray(R_base_tool)[:, 0]


def flower_on_rod(
    rod_vertices_in_base: np.ndarray,
    geometry: BranchGeometry,
    grasp_arc_length_m: float,
    flower_arc_m: float,
    quat_tool_xyzw: np.ndarray,
    flower_normal_in_tool: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Flower position [m] and facing direction on a simulated rod: (3,) each for one rod (V, 3), or (n, 3)
    each for n rods (n, V, 3) held with n tool0 orientations (n, 4).

    The flower sits at arc length L + ``flower_arc_m`` of the rod (interpolated between vertices). It faces
    ``flower_normal_in_tool`` carried by the gripper, turned by the smallest rotation that takes the
    gripper's branch axis (-x_tool) onto the rod's tangent there: exact for a clamped grasp, and for a
    ball grasp it follows the branch as it pivots in the fingers.

    Raises:
        ValueError: the flower lies beyond the rod's free tip.
    """
    verts = np.asarray(rod_vertices_in_base, dtype=float)
    one = verts.ndim == 2
    verts = verts[None] if one else verts
    quats = np.asarray(quat_tool_xyzw, dtype=float).reshape(-1, 4)
    s_v = geometry.arc_length_m
    s_f = grasp_arc_length_m + flower_arc_m
    if s_f > s_v[-1] + 1e-9:
        raise ValueError(f"flower at arc {s_f:.3f} m beyond the rod's tip at {s_v[-1]:.3f} m")
    j = min(max(int(np.searchsorted(s_v, s_f)) - 1, 0), len(s_v) - 2)
    w = (s_f - s_v[j]) / (s_v[j + 1] - s_v[j])
    p = (1.0 - w) * verts[:, j] + w * verts[:, j + 1]  # (n, 3)
    edge = verts[:, j + 1] - verts[:, j]
    tangent = edge / np.linalg.norm(edge, axis=1, keepdims=True)
    n_tool = _unit(np.asarray(flower_normal_in_tool, dtype=float))
    normals = np.empty_like(p)
    for k, (q, t) in enumerate(zip(quats, tangent, strict=True)):
        R = quat_xyzw_to_matrix(q)
        normals[k] = _rotation_between(-R[:, 0], t) @ R @ n_tool
    return (p[0], normals[0]) if one else (p, normals)


def flower_camera_angle_rad(
    flower_in_base_m: np.ndarray, flower_normal_in_base: np.ndarray, camera_in_base_m: np.ndarray
) -> float:
    """Angle between the flower's facing direction and its line of sight to the camera [rad]."""
    sight = _unit(np.asarray(camera_in_base_m, dtype=float) - np.asarray(flower_in_base_m, dtype=float))
    n = _unit(np.asarray(flower_normal_in_base, dtype=float))
    return math.acos(min(1.0, max(-1.0, float(n @ sight))))


def aim_rotation(
    R_natural: np.ndarray,
    p_grasp_in_base: np.ndarray,
    camera_in_base_m: np.ndarray,
    flower_arc_m: float,
    flower_normal_in_tool: np.ndarray,
) -> np.ndarray:
    """The rotation nearest ``R_natural`` whose flower faces the camera (3, 3).

    The extra rotation is the smallest one that turns the natural flower direction onto the line of sight;
    since the flower moves with the turn, it is found by fixed-point iteration.
    """
    n_tool = _unit(np.asarray(flower_normal_in_tool, dtype=float))
    R = np.asarray(R_natural, dtype=float)
    for _ in range(_AIM_ITERATIONS):
        sight = _unit(camera_in_base_m - flower_in_base(R, p_grasp_in_base, flower_arc_m))
        R_new = _rotation_between(R_natural @ n_tool, sight) @ R_natural
        step = _angle_between_rotations(R, R_new)
        R = R_new
        if step < _AIM_TOL_RAD:
            break
    return R


def build_task(cfg: ExperimentConfig, model: BranchModel | None = None) -> TaskGeometry:
    """The task of ``cfg``: natural branches, camera, goal orientations (a few model solves).

    ``model`` is the paper's model of ``cfg.model`` (built when not given); the rest shapes always come from
    its straight-rest solution at each start, whatever ``model.rest`` says.

    Raises:
        NoPlanError: the goal is out of the branch's reach.
        SolverError: the model has no shape at a start or at the goal.
    """
    model = model or BranchModel(cfg.model)
    t = cfg.task
    goal = np.asarray(cfg.campaign.goal_m, dtype=float)
    _check_goal_in_reach(cfg, goal)
    n_tool = _unit(np.asarray(t.flower_normal_in_tool, dtype=float))
    rests = [rest_branch(model, cfg, i + 1, np.asarray(p)) for i, p in enumerate(cfg.campaign.starts_m)]
    R_nat = [_natural_goal_rotation(model, cfg, r) for r in rests]
    if t.camera_m is not None:
        camera = np.asarray(t.camera_m, dtype=float)
    else:
        flowers = np.array([flower_in_base(R, goal, t.flower_arc_m) for R in R_nat])
        normals = np.array([R @ n_tool for R in R_nat])
        camera = flowers.mean(axis=0) + t.camera_distance_m * _unit(normals.mean(axis=0))
    geometry = TaskGeometry((), camera, t.camera_m is None, t.flower_arc_m, n_tool)
    starts = tuple(_start_task(cfg, geometry, r, R) for r, R in zip(rests, R_nat, strict=True))
    return TaskGeometry(starts, camera, t.camera_m is None, t.flower_arc_m, n_tool)


def start_task_at(
    cfg: ExperimentConfig, model: BranchModel, task: TaskGeometry, p_start_in_base: np.ndarray
) -> StartTask:
    """The task from a start point outside the campaign's list (``plan --start x,y,z``): its own natural
    branch, aimed at the experiment's camera.

    Raises:
        SolverError: the model has no shape there or at the goal.
    """
    rest = rest_branch(model, cfg, 0, p_start_in_base)
    return _start_task(cfg, task, rest, _natural_goal_rotation(model, cfg, rest))


def _natural_goal_rotation(model: BranchModel, cfg: ExperimentConfig, rest: RestBranch) -> np.ndarray:
    """Gripper at the goal on the moment-free tangent of this start's branch (straight when the branch's
    rest shape is straight)."""
    natural = rest if cfg.branch.rest_shape == "start" else None
    return natural_rotation(model, cfg, natural, np.asarray(cfg.campaign.goal_m, dtype=float))


def _start_task(cfg: ExperimentConfig, task: TaskGeometry, rest: RestBranch, R_nat: np.ndarray) -> StartTask:
    c = cfg.campaign
    if c.goal_quat_xyzw is not None:
        R_goal = quat_xyzw_to_matrix(np.asarray(c.goal_quat_xyzw, dtype=float))
    else:
        goal = np.asarray(c.goal_m, dtype=float)
        R_goal = aim_rotation(
            R_nat, goal, task.camera_in_base_m, task.flower_arc_m, task.flower_normal_in_tool
        )
    if c.start_quat_xyzw is not None:
        rest = _with_start_quat(rest, np.asarray(c.start_quat_xyzw, dtype=float))
    return StartTask(
        rest=rest,
        quat_goal_xyzw=matrix_to_quat_xyzw(R_goal),
        quat_natural_goal_xyzw=matrix_to_quat_xyzw(R_nat),
        turn_rad=_angle_between_rotations(R_nat, R_goal),
    )


# ----------------------------------------------------------------------------------------------- helpers
def _check_goal_in_reach(cfg: ExperimentConfig, goal: np.ndarray) -> None:
    """A goal the branch cannot reach has no natural pose, and no plan (raised as the planner would)."""
    base = np.asarray(cfg.scene.branch_base_in_base_m, dtype=float)
    L = cfg.branch.grasp_arc_length_m
    dist = float(np.linalg.norm(goal - base))
    if dist > L:
        raise NoPlanError(
            f"no plan: goal {np.round(goal, 4).tolist()} is out of the branch's reach: {dist:.3f} m from the "
            f"branch base, arc length L = {L} m"
        )


def _with_start_quat(rest: RestBranch, quat_xyzw: np.ndarray) -> RestBranch:
    return RestBranch(
        rest.start,
        rest.p_start_in_base,
        rest.rest_coeffs,
        rest.points_in_base,
        rest.tangent_in_base,
        quat_xyzw,
    )


def _solve_at(
    model: BranchModel, cfg: ExperimentConfig, p_in_base: np.ndarray, rest: np.ndarray | None
) -> BranchShape:
    base = np.asarray(cfg.scene.branch_base_in_base_m, dtype=float)
    rel = p_in_base - base
    shape = model.solve(math.hypot(rel[0], rel[1]), float(rel[2]), cfg.branch.grasp_arc_length_m, rest=rest)
    if not shape.ok:
        raise SolverError(
            f"branch model has no shape for the grasp point {np.round(p_in_base, 4).tolist()}: {shape.reason}"
        )
    return shape


def _radial(p_in_base: np.ndarray, base_in_base_m: np.ndarray) -> np.ndarray:
    d = np.asarray(p_in_base, dtype=float) - np.asarray(base_in_base_m, dtype=float)
    r = math.hypot(d[0], d[1])
    return np.array([d[0] / r, d[1] / r, 0.0]) if r > 1e-12 else np.array([1.0, 0.0, 0.0])


def _lift(points_xz: np.ndarray, p_grasp_in_base: np.ndarray, base_in_base_m: np.ndarray) -> np.ndarray:
    """Planar (r, z) points in the vertical plane through the base and the grasp point, base frame (K, 3)."""
    e_r = _radial(p_grasp_in_base, base_in_base_m)
    return base_in_base_m + points_xz[:, :1] * e_r + points_xz[:, 1:2] * np.array([0.0, 0.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("zero vector has no direction")
    return v / n


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector a onto unit vector b (Rodrigues)."""
    a, b = _unit(a), _unit(b)
    v = np.cross(a, b)
    c = float(a @ b)
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = _unit(np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0]))
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K * ((1.0 - c) / (s * s))


def _angle_between_rotations(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (float(np.trace(R1.T @ R2)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))
