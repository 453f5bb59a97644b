"""One row of trials.csv: what a trial measured, and the row of a trial that could not start."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.experiment.trial_spec import TrialSpec

OUTCOMES = ("success", "slip", "timeout", "no-plan", "stuck", "missed", "replan-limit", "error")

#: Per-trial metrics added after trials tables were committed (issue 19, item 5): a table written before
#: them lacks them, and reads them as NaN.
METRIC_COLUMNS = (
    "start_deformation_energy_j",
    "peak_deformation_energy_j",
    "final_deformation_energy_j",
    "model_error_median_n",
    "model_error_p90_n",
    "model_error_median_pct",
    "model_error_p90_pct",
)


@dataclass(frozen=True)
class TrialResult:
    """One row of ``trials.csv``. Forces are the sensor readings the bound tests [N]; times in seconds."""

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
    min_goal_distance_m: float  # closest approach of the grasp point to the goal [m]
    euclidean_distance_m: float  # |start - goal| [m]
    path_length_m: float  # executed grasp-point path [m]
    trial_time_s: float  # motion + counted planning compute: what the 400 s limit counts [s]
    motion_time_s: float  # simulated time from the settled start to the end [s]
    planning_time_s: float  # planner wall time, all plans [s] (a measurement: decides nothing)
    compute_time_s: float  # CPU time of planning and control [s]
    replans: int  # new plans that were followed after a force stop
    route_changes: int  # replans whose path left the stopped plan's remainder by >= 5 cm
    short_replans: int  # replans followed for less than SHORT_REPLAN_M before the next force stop
    median_replan_move_m: float  # median grasp-point travel of a replan before its stop or the end [m]
    retreats: int  # unloading retreats after force stops
    peak_fx_n: float
    peak_fy_n: float
    peak_fz_n: float
    peak_force_norm_n: float
    peak_torque_norm_nm: float
    final_force_level_n: float  # the load the bound tests at the end (per axis or norm) [N]
    final_torque_norm_nm: float  # |wrist torque| at the end [N m]
    final_twist_torque_nm: float  # wrist torque about the branch's axis (tool0 x) at the end [N m]
    time_above_threshold_s: float
    start_grasp_force_n: float  # true grasp force after the start settle (the preload) [N]
    flower_camera_angle_deg: float  # flower facing vs line of sight to the camera, at the end [deg]
    ei_estimate_n_m2: float  # the predictive planner's EI estimate at the end (NaN for other variants)
    slip: bool
    youngs_modulus_pa: float
    #: The simulation's least goal-region load at this trial's E, from the rig's oracle (NaN: no oracle;
    #: ``campaign.goal_oracle``) [N]. The planners never see it.
    goal_least_load_n: float = math.nan
    #: The simulated branch's elastic deformation energy (:mod:`branchbench.sim.deformation`) after the start
    #: settle, its peak along the executed path (every follow, replans and retreats included) and at the
    #: end [J]. Measurements: they decide nothing.
    start_deformation_energy_j: float = math.nan
    peak_deformation_energy_j: float = math.nan
    final_deformation_energy_j: float = math.nan
    #: |F_model - F_sim| along the executed path: the planners' wrist-force model against the noise-free
    #: simulated force, median and 90th percentile [N], and both over the median |F_sim| [%]
    #: (:mod:`branchbench.experiment.model_error`; evaluated after the trial, in none of its times).
    model_error_median_n: float = math.nan
    model_error_p90_n: float = math.nan
    model_error_median_pct: float = math.nan
    model_error_p90_pct: float = math.nan

    def row(self) -> dict[str, Any]:
        return asdict(self)


def unstarted_result(cfg: ExperimentConfig, spec: TrialSpec, outcome: str, reason: str) -> TrialResult:
    """The row of a trial that could not start (its task has no natural pose or no plan)."""
    start = np.array(cfg.campaign.starts_m[spec.start - 1], dtype=float)
    goal = np.array(cfg.campaign.goal_m, dtype=float)
    d = float(np.linalg.norm(start - goal))
    nan = math.nan
    return TrialResult(
        variant=spec.variant,
        start=spec.start,
        trial=spec.trial,
        seed=spec.seed,
        start_x=float(start[0]),
        start_y=float(start[1]),
        start_z=float(start[2]),
        success=False,
        outcome=outcome,
        reason=reason,
        goal_offset_m=d,
        min_goal_distance_m=d,
        euclidean_distance_m=d,
        path_length_m=0.0,
        trial_time_s=0.0,
        motion_time_s=0.0,
        planning_time_s=0.0,
        compute_time_s=0.0,
        replans=0,
        route_changes=0,
        short_replans=0,
        median_replan_move_m=nan,
        retreats=0,
        peak_fx_n=0.0,
        peak_fy_n=0.0,
        peak_fz_n=0.0,
        peak_force_norm_n=0.0,
        peak_torque_norm_nm=0.0,
        final_force_level_n=nan,
        final_torque_norm_nm=nan,
        final_twist_torque_nm=nan,
        time_above_threshold_s=0.0,
        start_grasp_force_n=nan,
        flower_camera_angle_deg=nan,
        ei_estimate_n_m2=nan,
        slip=False,
        youngs_modulus_pa=float(cfg.branch.youngs_modulus_pa),
    )
