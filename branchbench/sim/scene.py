"""The MuJoCo scene: a UR5 with an FT300-like wrist sensor and a gripper, holding an elastic branch.

Three builders, composed in one place (:func:`build_scene`), in the spirit of mujoco_menagerie keeping the
robot file apart from the scene that includes it:

* :func:`build_robot_spec`: the UR5 from example-robot-data's URDF with gravity compensation, then its own
  builders for the position actuators (with armature), the gripper body on ``tool0`` (with the F/T sensor
  site and the grasp site) and the F/T sensor.
* :func:`build_branch_spec`: the branch, a chain of rigid segments with bending and twist hinges at every
  node (:mod:`branchbench.sim.branch_rod`), clamped at the branch base, with a node exactly at the grasp
  arc length.
* :func:`build_scene`: attaches the branch to the robot's world, adds the switchable grasp constraints
  (their own builder: a weld for the clamped grasp, a connect for the ball grasp) and resolves every id
  once into :class:`SceneIds`.

Frames: the MuJoCo world frame is the URDF's ``base_link`` (the robot base frame of the plans).
Contacts are disabled: the experiment has no obstacles, and the UR5's collision meshes touch each other.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import mujoco
import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.world import BranchConfig, SceneConfig
from branchbench.errors import SimulationError
from branchbench.sim.assets import example_robot_data_share, ur5_urdf_path
from branchbench.sim.branch_compile import compile_config_file, compiled_branch_xml
from branchbench.sim.branch_rod import (
    ROD_GRASP_SITE,
    ROD_NAME,
    ROD_TIP_SITE,
    BranchGeometry,
    branch_geometry,
    branch_xml,
    hinge_names,
)
from branchbench.sim.kinematics import ARM_JOINTS

ROBOT_PREFIX = ""
BRANCH_PREFIX = "branch/"
GRIPPER_BODY = "gripper"
SENSOR_SITE = "ft_sensor"
GRASP_SITE = "grasp"
FORCE_SENSOR = "ft_force"
TORQUE_SENSOR = "ft_torque"
GRASP_EQUALITIES = ("grasp_weld", "grasp_connect")  # clamped: the weld; ball: the connect


def _urdf_for_mujoco() -> str:
    """The UR5 URDF with absolute mesh paths, no Gazebo tags and MuJoCo compiler options."""
    share = example_robot_data_share()
    text = ur5_urdf_path().read_text()
    text = text.replace("package://example-robot-data/", f"{share}/")
    text = re.sub(r"<gazebo>.*?</gazebo>", "", text, flags=re.S)
    # fusestatic=false keeps tool0 (a massless fixed link); visual .dae meshes are not loadable by MuJoCo.
    compiler = '<mujoco><compiler fusestatic="false" discardvisual="true" balanceinertia="true"/></mujoco>'
    return re.sub(r"(<robot[^>]*>)", r"\1" + compiler, text, count=1)


def build_robot_spec(scene: SceneConfig) -> mujoco.MjSpec:
    """The UR5 with position actuators, gravity compensation and the gripper (F/T site, grasp site).

    Actuator torques are clipped to the URDF's effort limits; joint ranges are the URDF's.
    """
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco())
    spec.option.timestep = scene.timestep_s
    spec.option.gravity = (0.0, 0.0, -scene.gravity_m_s2)
    # Rod elasticity is only integrated by the discrete (velocity-stepping) integrator.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    for body in spec.bodies:
        if body.name not in ("world",):
            body.gravcomp = 1.0
    for geom in spec.geoms:
        geom.contype = 0
        geom.conaffinity = 0
        geom.group = 2
    _add_arm_actuators(spec, scene)
    _add_gripper(spec, scene)
    _add_ft_sensor(spec)
    return spec


def _urdf_effort_limits() -> dict[str, float]:
    """The URDF's effort limit of every arm joint [N m]."""
    effort = {}
    urdf = ur5_urdf_path().read_text()
    for name in ARM_JOINTS:
        m = re.search(rf'<joint name="{name}".*?effort="([0-9.]+)"', urdf, flags=re.S)
        if m is None:
            raise SimulationError(f"joint {name} has no effort limit in the URDF")
        effort[name] = float(m.group(1))
    return effort


def _add_arm_actuators(spec: mujoco.MjSpec, scene: SceneConfig) -> None:
    """One position actuator per arm joint (gains from ``scene``), torque clipped to the URDF's effort."""
    effort = _urdf_effort_limits()
    for name, kp in zip(ARM_JOINTS, scene.joint_kp_nm_rad, strict=True):
        joint = spec.joint(name)
        joint.armature = scene.joint_armature_kg_m2
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, dampratio=scene.joint_dampratio)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = (-effort[name], effort[name])
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _add_gripper(spec: mujoco.MjSpec, scene: SceneConfig) -> None:
    """The gripper body on ``tool0``: a cylinder of ``scene.grasp_offset_m``, the F/T and grasp sites."""
    gripper = spec.body("tool0").add_body(name=GRIPPER_BODY)
    # The gripper's mass is not gravity compensated: the F/T sensor must feel its weight as the real one does.
    gripper.gravcomp = 0.0
    half = scene.grasp_offset_m / 2
    gripper.add_geom(
        name="gripper_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=(0.04, half, 0),
        pos=(0, 0, half),
        mass=scene.gripper_mass_kg,
        contype=0,
        conaffinity=0,
        rgba=(0.2, 0.2, 0.25, 1),
    )
    gripper.add_site(name=SENSOR_SITE, pos=(0, 0, 0), size=(0.01, 0, 0))
    # The grasp site: the point between the fingers, in tool0's orientation (the weld's first frame).
    gripper.add_site(name=GRASP_SITE, pos=(0, 0, scene.grasp_offset_m), size=(0.008, 0, 0))


def _add_ft_sensor(spec: mujoco.MjSpec) -> None:
    """The wrist F/T sensor: MuJoCo force and torque sensors at the sensor site (on the flange)."""
    spec.add_sensor(
        name=FORCE_SENSOR,
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=SENSOR_SITE,
    )
    spec.add_sensor(
        name=TORQUE_SENSOR,
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=SENSOR_SITE,
    )


def build_branch_spec(
    branch: BranchConfig, scene: SceneConfig, rest_vertices_in_base: np.ndarray | None = None
) -> mujoco.MjSpec:
    """The branch (:mod:`branchbench.sim.branch_rod`), base clamped at ``scene.branch_base_in_base_m``,
    stress-free in its compiled shape: straight and vertical by default, or ``rest_vertices_in_base``
    (n_vertices, 3) [m]."""
    return mujoco.MjSpec.from_string(
        branch_xml(branch, np.asarray(scene.branch_base_in_base_m, dtype=float), rest_vertices_in_base)
    )


@dataclass(frozen=True)
class SceneIds:
    """Every id and address the simulation needs, resolved once."""

    arm_qpos: np.ndarray  # (6,) qpos addresses of the arm joints
    arm_dof: np.ndarray  # (6,) dof addresses of the arm joints
    arm_actuators: np.ndarray  # (6,) actuator ids
    tool_body: int
    gripper_body: int
    sensor_site: int
    grasp_site: int  # the gripper's grasp site
    rod_grasp_site: int  # the branch's site at the grasp point (the weld's second frame)
    force_adr: int  # sensordata address of the 3 force components
    torque_adr: int  # sensordata address of the 3 torque components
    grasp_eq: tuple[int, int]  # (clamped: weld, ball: connect)
    segment_body: np.ndarray  # (n_segments,) body id of each rod segment (node i is its base)
    tip_site: int  # the end of the last segment
    hinge_qpos: np.ndarray  # (n_segments, 3) qpos addresses of each node's bend x, bend y, twist hinges
    hinge_dof: np.ndarray  # (n_segments, 3) dof addresses


@dataclass(frozen=True)
class Scene:
    """A compiled scene: model, ids, rod layout and the configuration it was built from."""

    model: mujoco.MjModel
    ids: SceneIds
    geometry: BranchGeometry
    branch_base_in_base_m: np.ndarray  # (3,) [m]
    grasp_offset_m: float  # tool0 -> grasp point along tool0 z [m]
    joint_names: tuple[str, ...]
    rest_vertices_in_base: np.ndarray | None = (
        None  # (n_vertices, 3) compiled stress-free shape; None: straight
    )


def compiled_vertices(scene: Scene) -> np.ndarray:
    """The rod's nodes in the shape it was compiled in (n_vertices, 3) [m]: its stress-free shape."""
    if scene.rest_vertices_in_base is not None:
        return scene.rest_vertices_in_base
    geo = scene.geometry
    return scene.branch_base_in_base_m + np.column_stack([np.zeros((geo.n_vertices, 2)), geo.arc_length_m])


def build_scene(cfg: ExperimentConfig, rest_vertices_in_base: np.ndarray | None = None) -> Scene:
    """Compose robot + branch + grasp constraints, compile, resolve ids.

    With ``branch.file`` the branch is that file's
    (:func:`branchbench.sim.branch_compile.compile_config_file`: stress-free on its centreline, based at
    its first point) and ``rest_vertices_in_base`` is not used.

    Args:
        cfg: The experiment.
        rest_vertices_in_base: The branch's stress-free shape (n_vertices, 3) [m]; None: straight.

    Raises:
        SimulationError: the model does not compile.
        ConfigError: the branch file does not load or is too short for its free tip.
    """
    robot = build_robot_spec(cfg.scene)
    geo = branch_geometry(cfg.branch)
    base = np.array(cfg.scene.branch_base_in_base_m, dtype=float)
    try:  # MuJoCo's refusal (a branch too thin or too light to have a mass, say) names the values to change
        if cfg.branch.file is None:
            branch = build_branch_spec(cfg.branch, cfg.scene, rest_vertices_in_base)
        else:  # the file's chain, stress-free on its centreline, its base the centreline's first point
            compiled = compile_config_file(cfg.branch)
            branch = mujoco.MjSpec.from_string(compiled_branch_xml(compiled, cfg.branch.damping))
            geo, rest_vertices_in_base = compiled.geometry, compiled.rest_vertices_in_base
            base = compiled.rest_vertices_in_base[0].copy()
        frame = robot.worldbody.add_frame()
        robot.attach(branch, frame=frame, prefix=BRANCH_PREFIX)
        _add_grasp_equalities(robot, cfg.scene.constraint_timeconst_s)
        model = robot.compile()
    except ValueError as err:
        raise SimulationError(
            f"the scene does not compile in MuJoCo ({' '.join(str(err).split())}); check the branch.* "
            "and scene.* values of the config"
        ) from None
    ids = _resolve_ids(model, geo)
    # The branch's grasp site is moved onto the gripper's when the grasp closes (Simulation): its frame
    # must be read from site_pos / site_quat, not taken for its body's.
    model.site_sameframe[ids.rod_grasp_site] = 0
    return Scene(
        model=model,
        ids=ids,
        geometry=geo,
        branch_base_in_base_m=base,
        grasp_offset_m=cfg.scene.grasp_offset_m,
        joint_names=ARM_JOINTS,
        rest_vertices_in_base=None if rest_vertices_in_base is None else np.array(rest_vertices_in_base),
    )


def _add_grasp_equalities(spec: mujoco.MjSpec, timeconst_s: float) -> None:
    """The switchable grasp, off at first: a weld from the gripper's grasp site to the branch's (a clamped
    grasp: force, bending moment and twist) and a connect (a ball grasp: force only)."""
    for name, kind in zip(GRASP_EQUALITIES, (mujoco.mjtEq.mjEQ_WELD, mujoco.mjtEq.mjEQ_CONNECT), strict=True):
        eq = spec.add_equality(
            name=name,
            type=kind,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            name1=GRASP_SITE,
            name2=f"{BRANCH_PREFIX}{ROD_GRASP_SITE}",
            active=False,
        )
        eq.solref = (timeconst_s, 1.0)


def _resolve_ids(model: mujoco.MjModel, geo: BranchGeometry) -> SceneIds:
    """Every id and address of :class:`SceneIds`, looked up by name once in the compiled model."""

    def jid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    def sid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)

    def sensor_adr(name: str) -> int:
        return int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)])

    arm_j = [jid(n) for n in ARM_JOINTS]
    hinges = np.array([[jid(BRANCH_PREFIX + n) for n in hinge_names(i)] for i in range(geo.n_segments)])
    return SceneIds(
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm_j]),
        arm_dof=np.array([model.jnt_dofadr[j] for j in arm_j]),
        arm_actuators=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ARM_JOINTS]
        ),
        tool_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "tool0"),
        gripper_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, GRIPPER_BODY),
        sensor_site=sid(SENSOR_SITE),
        grasp_site=sid(GRASP_SITE),
        rod_grasp_site=sid(f"{BRANCH_PREFIX}{ROD_GRASP_SITE}"),
        force_adr=sensor_adr(FORCE_SENSOR),
        torque_adr=sensor_adr(TORQUE_SENSOR),
        grasp_eq=tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, n) for n in GRASP_EQUALITIES),
        segment_body=np.array(
            [
                mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{BRANCH_PREFIX}{ROD_NAME}_{i}")
                for i in range(geo.n_segments)
            ]
        ),
        tip_site=sid(f"{BRANCH_PREFIX}{ROD_TIP_SITE}"),
        hinge_qpos=model.jnt_qposadr[hinges],
        hinge_dof=model.jnt_dofadr[hinges],
    )


def check_warnings(data: mujoco.MjData, t_s: float) -> None:
    """Raise if MuJoCo raised any warning or the state is not finite.

    Raises:
        SimulationError: naming the warning and the simulation time.
    """
    counts = data.warning.number  # (mjNWARNING,) vectorised view: this runs after every physics batch
    if counts.any():
        i = int(np.flatnonzero(counts)[0])
        kind = mujoco.mjtWarning(i).name
        info = data.warning[i].lastinfo
        raise SimulationError(f"MuJoCo warning {kind} (x{counts[i]}, info {info}) at t = {t_s:.3f} s")
    if not np.isfinite(data.qvel).all():
        raise SimulationError(f"non-finite state at t = {t_s:.3f} s")
