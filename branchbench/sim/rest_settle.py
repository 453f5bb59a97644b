"""A branch at rest under gravity: the chain let go from its stress-free shape and settled, arm clear of it.

A branch file's centreline is its shape without gravity (:mod:`branchbench.config.branch_file`); the branch
a camera sees and a gripper closes on hangs under its own weight and its masses. :func:`settle_rod` finds
that shape in the scene itself: the grasp is off, the arm holds its IK seed (contacts are disabled, so it
never touches the branch), and the simulation steps in batches of ``SETTLE_BATCH_S`` until no branch joint
moves faster than ``SETTLE_SPEED_RAD_S``. The equilibrium does not depend on the damping, only the time to
reach it does.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import SimulationError
from branchbench.sim.branch_rod import node_positions
from branchbench.sim.scene import BRANCH_PREFIX, Scene, check_warnings

#: Simulated time between two checks of the branch's speed [s].
SETTLE_BATCH_S = 0.1
#: Settled when every branch joint is slower than this [rad/s, m/s]. The chain's Rayleigh damping
#: (``branch.damping``) over-damps its bending: apple-lateral.toml settles in 0.4 s, and its nodes are then
#: within 10 um of where they are after 10 s.
SETTLE_SPEED_RAD_S = 1e-6
#: Simulated time allowed to settle [s] (a margin: the examples take under a second).
SETTLE_LIMIT_S = 60.0


@dataclass(frozen=True)
class SettledRod:
    """The branch settled under gravity, as the trials find it.

    Attributes:
        qpos_adr: (n,) qpos addresses of the branch's joints (its hinges and the base slide).
        qpos: (n,) their positions at rest [rad, m].
        vertices_in_base: (n_vertices, 3) the chain's nodes at rest, base to free tip [m].
        grasp_vertex: Index of the node at the grasp point.
        settle_time_s: Simulated time it took [s].
    """

    qpos_adr: np.ndarray
    qpos: np.ndarray
    vertices_in_base: np.ndarray
    grasp_vertex: int
    settle_time_s: float

    def __post_init__(self) -> None:
        for name in ("qpos_adr", "qpos", "vertices_in_base"):
            getattr(self, name).setflags(write=False)

    @property
    def p_grasp_in_base(self) -> np.ndarray:
        """The grasp point at rest (3,) [m]."""
        return np.array(self.vertices_in_base[self.grasp_vertex])

    @property
    def tangent_in_base(self) -> np.ndarray:
        """The unit tangent (3,) at the grasp point at rest, base to tip (the chords either side of it)."""
        v, g = self.vertices_in_base, self.grasp_vertex
        t = v[min(g + 1, len(v) - 1)] - v[g - 1]
        return np.asarray(t / np.linalg.norm(t))


def branch_joint_addresses(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """The qpos and dof addresses (n,) each of every joint of the branch (its name has the branch prefix)."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or "" for j in range(model.njnt)]
    ids = [j for j, n in enumerate(names) if n.startswith(BRANCH_PREFIX)]
    return np.array(model.jnt_qposadr[ids]), np.array(model.jnt_dofadr[ids])


def settle_rod(scene: Scene, cfg: ExperimentConfig) -> SettledRod:
    """The scene's branch settled under gravity from its compiled (stress-free) shape (module docstring).

    Raises:
        SimulationError: a MuJoCo warning, or the branch still moving after ``SETTLE_LIMIT_S``.
    """
    m, ids = scene.model, scene.ids
    d = mujoco.MjData(m)
    q_arm = np.array(cfg.scene.ik_seed_q_rad)
    d.qpos[ids.arm_qpos] = q_arm
    d.ctrl[ids.arm_actuators] = q_arm
    qpos_adr, dof_adr = branch_joint_addresses(m)
    batch = max(1, round(SETTLE_BATCH_S / m.opt.timestep))
    speed = np.inf
    while d.time < SETTLE_LIMIT_S:
        mujoco.mj_step(m, d, batch)
        check_warnings(d, d.time)
        speed = float(np.abs(d.qvel[dof_adr]).max())
        if speed < SETTLE_SPEED_RAD_S:
            break
    else:
        raise SimulationError(
            f"the branch did not settle under gravity in {SETTLE_LIMIT_S} s (a joint still at {speed:.2g} "
            "rad/s): check branch.damping and the file's masses"
        )
    mujoco.mj_forward(m, d)
    return SettledRod(
        qpos_adr=qpos_adr,
        qpos=d.qpos[qpos_adr].copy(),
        vertices_in_base=node_positions(d, ids.segment_body, ids.tip_site),
        grasp_vertex=scene.geometry.grasp_vertex,
        settle_time_s=float(d.time),
    )
