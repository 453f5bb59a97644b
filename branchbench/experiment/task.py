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

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import NoPlanError, SolverError
from branchbench.geometry.orientation import matrix_to_quat_xyzw, quat_xyzw_to_matrix, rotation_between, unit
from branchbench.model.base_frame import Rotation3, base_rotation, lift, plane_axes, to_model
from branchbench.model.branch_model import BranchModel
from branchbench.model.branch_shape import BranchShape
from branchbench.model.grasp import flower_in_base, grasp_rotation

#: Goal-orientation fixed point: iterations and tolerance [rad] (the flower's position moves with the turn).
_AIM_ITERATIONS = 20
_AIM_TOL_RAD = 1e-10


def tangent_of_shape(
    model: BranchModel,
    shape: BranchShape,
    p_grasp_in_base: np.ndarray,
    base_in_base_m: np.ndarray,
    Q: Rotation3 | None = None,
) -> np.ndarray:
    """Unit tangent (3,) at the grasp point of a planar model shape, in the model's plane of that point
    (vertical; ``Q``: the turn of a tilted base, :mod:`branchbench.model.base_frame`)."""
    theta_tip = model.tip_angle_rad(shape.coeffs)
    if Q is not None:
        e_r, e_up, _ = plane_axes(p_grasp_in_base, base_in_base_m, Q)
        return math.cos(theta_tip) * e_r + math.sin(theta_tip) * e_up
    e_r = _radial(p_grasp_in_base, base_in_base_m)
    return np.array([math.cos(theta_tip) * e_r[0], math.cos(theta_tip) * e_r[1], math.sin(theta_tip)])


def base_turn(cfg: ExperimentConfig) -> Rotation3 | None:
    """The turn of the model's frame at the branch's base (``scene.branch_up_in_base``; None: upright)."""
    return base_rotation(cfg.scene.branch_up_in_base)


@dataclass(frozen=True)
class RestBranch:
    """The natural branch of one start: the model's shape with the grasp point there, stress-free."""

    start: int  # 1-based start index
    p_start_in_base: np.ndarray  # (3,) grasp point [m]
    base_in_base_m: np.ndarray  # (3,) the branch's clamped base at this start [m] (its pot)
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
    model: BranchModel,
    cfg: ExperimentConfig,
    start: int,
    p_start_in_base: np.ndarray,
    base_in_base_m: np.ndarray | None = None,
) -> RestBranch:
    """The natural branch of a start: the paper model's (straight-rest, free-tip) shape there, with its base
    at ``base_in_base_m`` (default ``scene.branch_base_in_base_m``).

    Raises:
        SolverError: the model has no shape for that grasp point.
    """
    base = np.asarray(
        cfg.scene.branch_base_in_base_m if base_in_base_m is None else base_in_base_m, dtype=float
    )
    p = np.asarray(p_start_in_base, dtype=float)
    shape = _solve_at(model, cfg, p, rest=None, base=base)
    Q = base_turn(cfg)
    tangent = tangent_of_shape(model, shape, p, base, Q)
    return RestBranch(
        start=start,
        p_start_in_base=p,
        base_in_base_m=base,
        rest_coeffs=model.reduced(shape.coeffs),
        points_in_base=lift(np.asarray(shape.points), p, base, Q),
        tangent_in_base=tangent,
        quat_start_xyzw=matrix_to_quat_xyzw(grasp_rotation(tangent, p)),
    )


def moved_branch(rest: RestBranch, start: int, p_start_in_base: np.ndarray) -> RestBranch:
    """``rest``'s branch with its pot moved so that the branch is at rest with its grasp point at
    ``p_start_in_base`` (``branch.placement = "moved-pot"``): the same shape, translated."""
    p = np.asarray(p_start_in_base, dtype=float)
    shift = p - rest.p_start_in_base
    return RestBranch(
        start=start,
        p_start_in_base=p,
        base_in_base_m=rest.base_in_base_m + shift,
        rest_coeffs=rest.rest_coeffs,
        points_in_base=rest.points_in_base + shift,
        tangent_in_base=rest.tangent_in_base,
        quat_start_xyzw=matrix_to_quat_xyzw(grasp_rotation(rest.tangent_in_base, p)),
    )


def start_branches(model: BranchModel, cfg: ExperimentConfig) -> list[RestBranch]:
    """The branch at every campaign start: its own natural branch (``per-start``), or the natural branch of
    start ``branch.moved_pot_shape_start`` with its pot moved under each start (``moved-pot``)."""
    starts = [np.asarray(p, dtype=float) for p in cfg.campaign.starts_m]
    if cfg.branch.placement == "moved-pot":
        k = cfg.branch.moved_pot_shape_start
        one = rest_branch(model, cfg, k, starts[k - 1])
        return [moved_branch(one, i + 1, p) for i, p in enumerate(starts)]
    return [rest_branch(model, cfg, i + 1, p) for i, p in enumerate(starts)]


def natural_rotation(
    model: BranchModel, cfg: ExperimentConfig, rest: RestBranch | None, p_grasp_in_base: np.ndarray
) -> np.ndarray:
    """Gripper orientation (3, 3) on the moment-free tangent of the branch with the grasp point at ``p``.

    ``rest`` None is the straight branch (the paper's model).
    """
    base = np.asarray(cfg.scene.branch_base_in_base_m if rest is None else rest.base_in_base_m, dtype=float)
    p = np.asarray(p_grasp_in_base, dtype=float)
    shape = _solve_at(model, cfg, p, rest=None if rest is None else rest.rest_coeffs, base=base)
    return grasp_rotation(tangent_of_shape(model, shape, p, base, base_turn(cfg)), p)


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
    n_tool = unit(np.asarray(flower_normal_in_tool, dtype=float))
    R = np.asarray(R_natural, dtype=float)
    for _ in range(_AIM_ITERATIONS):
        sight = unit(camera_in_base_m - flower_in_base(R, p_grasp_in_base, flower_arc_m))
        R_new = rotation_between(R_natural @ n_tool, sight) @ R_natural
        step = _angle_between_rotations(R, R_new)
        R = R_new
        if step < _AIM_TOL_RAD:
            break
    return R


def build_task(
    cfg: ExperimentConfig, model: BranchModel | None = None, rests: list[RestBranch] | None = None
) -> TaskGeometry:
    """The task of ``cfg``: natural branches, camera, goal orientations (a few model solves).

    ``model`` is the paper's model of ``cfg.model`` (built when not given); the rest shapes come from its
    straight-rest solution at each start, whatever ``model.rest`` says, unless ``rests`` gives the branch
    at every start (a branch file's, as the robot perceives it: :mod:`branchbench.experiment.file_branch`).

    Raises:
        NoPlanError: the goal is out of the branch's reach.
        SolverError: the model has no shape at a start or at the goal.
    """
    model = model or BranchModel(cfg.model)
    t = cfg.task
    goal = np.asarray(cfg.campaign.goal_m, dtype=float)
    n_tool = unit(np.asarray(t.flower_normal_in_tool, dtype=float))
    rests = start_branches(model, cfg) if rests is None else rests
    for r in rests:
        _check_goal_in_reach(cfg, goal, r.base_in_base_m)
    R_nat = [_natural_goal_rotation(model, cfg, r) for r in rests]
    if t.camera_m is not None:
        camera = np.asarray(t.camera_m, dtype=float)
    else:
        flowers = np.array([flower_in_base(R, goal, t.flower_arc_m) for R in R_nat])
        normals = np.array([R @ n_tool for R in R_nat])
        facing = _about_vertical(math.radians(t.flower_turn_deg)) @ unit(normals.mean(axis=0))
        camera = flowers.mean(axis=0) + t.camera_distance_m * facing
    geometry = TaskGeometry((), camera, t.camera_m is None, t.flower_arc_m, n_tool)
    starts = tuple(_start_task(cfg, geometry, r, R) for r, R in zip(rests, R_nat, strict=True))
    return TaskGeometry(starts, camera, t.camera_m is None, t.flower_arc_m, n_tool)


def config_at(cfg: ExperimentConfig, start_task: StartTask) -> ExperimentConfig:
    """``cfg`` with the branch's base where it stands at this start (its pot moved, for
    ``branch.placement = "moved-pot"``; ``cfg`` itself when the base is the scene's)."""
    base = start_task.rest.base_in_base_m
    if np.array_equal(base, np.asarray(cfg.scene.branch_base_in_base_m, dtype=float)):
        return cfg
    scene = cfg.scene.model_copy(update={"branch_base_in_base_m": tuple(float(v) for v in base)})
    return cfg.model_copy(update={"scene": scene})


def start_task_at(
    cfg: ExperimentConfig, model: BranchModel, task: TaskGeometry, p_start_in_base: np.ndarray
) -> StartTask:
    """The task from a start point outside the campaign's list (``plan --start x,y,z``): its own natural
    branch, aimed at the experiment's camera.

    Raises:
        SolverError: the model has no shape there or at the goal.
    """
    if cfg.branch.placement == "moved-pot" and task.starts:
        rest = moved_branch(task.starts[0].rest, 0, p_start_in_base)
    else:
        rest = rest_branch(model, cfg, 0, p_start_in_base)
    return _start_task(cfg, task, rest, _natural_goal_rotation(model, cfg, rest))


def _natural_goal_rotation(model: BranchModel, cfg: ExperimentConfig, rest: RestBranch) -> np.ndarray:
    """Gripper at the goal on the moment-free tangent of this start's branch (straight when the branch's
    rest shape is straight; its base where this start's branch stands)."""
    goal = np.asarray(cfg.campaign.goal_m, dtype=float)
    if cfg.scene.branch_up_in_base is not None:  # a branch file's branch: roll with it from the start
        return _carried_rotation(rest, natural_rotation(model, cfg, rest, goal))
    if cfg.branch.rest_shape == "start":
        return natural_rotation(model, cfg, rest, goal)
    shape = _solve_at(model, cfg, goal, rest=None, base=rest.base_in_base_m)
    return grasp_rotation(tangent_of_shape(model, shape, goal, rest.base_in_base_m, base_turn(cfg)), goal)


def _carried_rotation(rest: RestBranch, R_convention: np.ndarray) -> np.ndarray:
    """The gripper at the goal as the branch carries it from its start orientation: the start's turned by
    the least rotation from the start's tangent to the goal's (``R_convention``'s, -x of tool0).

    The grasp convention (:func:`~branchbench.model.grasp.grasp_rotation`) picks the roll about the tangent
    from the grasp point's place around the robot. For a branch that points at the robot, as a lateral shoot
    grown toward the aisle does, that choice is near its degenerate case, and the start's and the goal's
    rolls came out 120-180° apart on the generated branches: a turn the gripper would force on the branch,
    which no bending asks for. A branch deflected without twist carries the gripper this way.
    """
    R_start = quat_xyzw_to_matrix(rest.quat_start_xyzw)
    return rotation_between(-R_start[:, 0], -R_convention[:, 0]) @ R_start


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
def _check_goal_in_reach(cfg: ExperimentConfig, goal: np.ndarray, base: np.ndarray) -> None:
    """A goal the branch cannot reach has no natural pose, and no plan (raised as the planner would)."""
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
        rest.base_in_base_m,
        rest.rest_coeffs,
        rest.points_in_base,
        rest.tangent_in_base,
        quat_xyzw,
    )


def _solve_at(
    model: BranchModel,
    cfg: ExperimentConfig,
    p_in_base: np.ndarray,
    rest: np.ndarray | None,
    base: np.ndarray,
) -> BranchShape:
    rel = to_model(p_in_base - np.asarray(base, dtype=float), base_turn(cfg))
    shape = model.solve(math.hypot(rel[0], rel[1]), float(rel[2]), cfg.branch.grasp_arc_length_m, rest=rest)
    if not shape.ok:
        raise SolverError(
            f"branch model has no shape for the grasp point {np.round(p_in_base, 4).tolist()}: {shape.reason}"
        )
    return shape


def _about_vertical(angle_rad: float) -> np.ndarray:
    """The rotation (3, 3) by ``angle_rad`` about the base frame's z axis."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _radial(p_in_base: np.ndarray, base_in_base_m: np.ndarray) -> np.ndarray:
    d = np.asarray(p_in_base, dtype=float) - np.asarray(base_in_base_m, dtype=float)
    r = math.hypot(d[0], d[1])
    return np.array([d[0] / r, d[1] / r, 0.0]) if r > 1e-12 else np.array([1.0, 0.0, 0.0])


def _angle_between_rotations(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (float(np.trace(R1.T @ R2)) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))
