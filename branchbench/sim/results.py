"""What a simulation hands back: the settled start of a trial and the outcome and traces of one follow.

Both are frozen values; :class:`FollowResult`'s arrays are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

FollowStatus = Literal["done", "goal", "force", "slip", "timeout", "stuck", "error"]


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
    """Outcome and traces of one :meth:`branchbench.sim.simulation.Simulation.follow` call.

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
    tool_quat_xyzw: np.ndarray  # (m, 4) tool0 (sensor) orientation at each sensor sample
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
    #: (m, 3) the noise-free, unfiltered force at each sample, tared like the reading, sensor frame [N]: what
    #: the wrench is without the FT300's noise and low-pass (a metric's input; it decides nothing).
    force_true_n: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: (m,) the rod's elastic deformation energy at each sample (:mod:`branchbench.sim.deformation`) [J].
    deformation_energy_j: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: Samples taken with the branch in the gripper: all m, or those up to the slip (0: none recorded).
    held_samples: int = 0

    def __post_init__(self) -> None:
        for v in self.__dict__.values():
            if isinstance(v, np.ndarray):
                v.setflags(write=False)
