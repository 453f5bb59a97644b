"""The traces of a follow: preallocated per-sample buffers, and their writing to the trial log.

Every sensor sample stores the reading and the state it was taken in (grasp and tool poses, joints, the rod,
the noise-free wrist force and the rod's deformation energy);
:func:`log_samples` streams a range of them to the MCAP trial log as wrench, poses and joint states (and, with
a viewer attached, the viewer's /tf and markers).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from branchbench.sim.branch_rod import node_positions
from branchbench.sim.scene import SceneIds
from branchbench.sim.viewer import Viewer

if TYPE_CHECKING:
    from branchbench.io.log_writer import TrialLog

SENSOR_FRAME = "tool0"  # the FT300 sits on the flange: sensor frame = tool0
BASE_FRAME = "base_link"


class Recorder:
    """Preallocated per-sample buffers (no per-row Python lists)."""

    def __init__(self, n: int, n_vertices: int = 0) -> None:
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
        self.rod = np.empty((n, n_vertices, 3))  # rod vertices, for the viewer's markers [m]
        self.force_true = np.empty((n, 3))  # noise-free, unfiltered tared force, sensor frame [N]
        self.energy_j = np.empty(n)  # the rod's elastic deformation energy [J]

    def grow(self) -> None:
        names = ("t", "wrench", "R_sensor", "p_grasp", "p_tool", "q_tool", "q", "qd", "effort", "rod")
        for name in (*names, "force_true", "energy_j"):
            a = getattr(self, name)
            setattr(self, name, np.concatenate([a, np.empty_like(a)]))

    def store(
        self,
        d: mujoco.MjData,
        ids: SceneIds,
        wrench: np.ndarray,
        R_sensor: np.ndarray,
        force_true: np.ndarray,
        energy_j: float,
    ) -> None:
        """Append one sample: the sensor reading, the state it was taken in, the true force (3,) [N] and the
        rod's deformation energy [J]."""
        i = self.n
        self.t[i] = d.time
        self.wrench[i] = wrench
        self.R_sensor[i] = R_sensor
        self.p_grasp[i] = d.site_xpos[ids.grasp_site]
        self.p_tool[i] = d.xpos[ids.tool_body]
        self.q_tool[i] = d.xquat[ids.tool_body]
        self.q[i] = d.qpos[ids.arm_qpos]
        self.qd[i] = d.qvel[ids.arm_dof]
        self.effort[i] = d.actuator_force[ids.arm_actuators]
        self.force_true[i] = force_true
        self.energy_j[i] = energy_j
        if self.rod.shape[1]:
            self.rod[i] = node_positions(d, ids.segment_body, ids.tip_site)
        self.n += 1


def log_samples(
    log: TrialLog, rec: Recorder, lo: int, hi: int, joint_names: tuple[str, ...], viewer: Viewer | None
) -> None:
    """Write recorded samples [lo, hi) as wrench, tool and grasp poses and joint states (and, with a
    viewer attached, /tf and the rod, flower, camera and goal markers)."""
    from branchbench.io.topics import GRASP_POSE_TOPIC, TOOL_POSE_TOPIC

    t = rec.t[lo:hi]
    log.write_wrenches(t, rec.wrench[lo:hi, :3], rec.wrench[lo:hi, 3:], SENSOR_FRAME)
    q_xyzw = rec.q_tool[lo:hi][:, [1, 2, 3, 0]]
    log.write_poses(TOOL_POSE_TOPIC, t, rec.p_tool[lo:hi], q_xyzw, BASE_FRAME)
    log.write_poses(GRASP_POSE_TOPIC, t, rec.p_grasp[lo:hi], q_xyzw, BASE_FRAME)
    log.write_joint_states(t, list(joint_names), rec.q[lo:hi], rec.qd[lo:hi], rec.effort[lo:hi])
    if viewer is not None and rec.rod.shape[1]:
        rod = rec.rod[lo:hi]
        flower, normal = viewer.flowers(rod, q_xyzw)
        viewer.frames.write_samples(log, t, rec.q[lo:hi], rod, flower, normal)
