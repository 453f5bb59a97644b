"""The rig's oracle of the goal region: the least load the simulated branch carries at a pose of the goal
region, which no planner ever sees (issue 16, item 8).

With the stiffness unknown (E drawn per trial), some trials have no goal pose under the bound at all: a
target on every trial would reward entering the region over the bound. The oracle says, per trial, whether
the goal region is feasible at that trial's true E. It probes in the simulation: the model, given the true
rest shape (rig side only), ranks the goal region's boundary (``BOUNDARY`` R, where the least load lies) and
centre; the arm then follows a straight line from the start to each of the ``PROBE_BEST`` best and the
settled load there is read. The probe runs once per start at the campaign's nominal E; a trial's least load
is that times E / E_nominal: with the rod's positions fixed by the grasp, its elastic load is proportional to
E (the rod's weight, 0.4-0.5 N at the wrist, is the part that does not scale).
"""

from __future__ import annotations

import math

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.experiment.task import StartTask
from branchbench.geometry.orientation import slerp_along_path
from branchbench.model.branch_model import BranchModel
from branchbench.model.force_level import force_level
from branchbench.model.force_model import WristForceModel
from branchbench.sim.simulation import Simulation

#: The boundary shell of the probe, a fraction of R [-].
BOUNDARY = 0.999
#: Boundary points of the probe (a Fibonacci lattice) [-].
PROBE_POINTS = 200
#: The model's least-loaded probe points checked in the simulation [-].
PROBE_BEST = 6
#: Waypoints of each straight probe path [-].
_PATH_POINTS = 25


def least_goal_load_n(
    cfg: ExperimentConfig, model: BranchModel, sim: Simulation, start_task: StartTask
) -> float:
    """The least settled force level [N] (``sensing.threshold_mode``) over the probed goal poses, at the
    simulation's E; NaN when no probe path could be followed to its end."""
    goal = np.asarray(cfg.campaign.goal_m, dtype=float)
    probe = _ranked_probe(cfg, model, start_task, goal)
    rest = start_task.rest
    least = math.nan
    for end in probe[:PROBE_BEST]:
        sim.reset_to_start(rest.p_start_in_base, rest.quat_start_xyzw)
        path = np.linspace(rest.p_start_in_base, end, _PATH_POINTS)
        quats = slerp_along_path(path, rest.quat_start_xyzw, start_task.quat_goal_xyzw)
        res = sim.follow(path, quats, time_limit_s=120.0)
        if res.status == "done" and len(res.force_n):
            level = force_level(np.asarray(res.force_n[-1]), cfg.sensing.threshold_mode)
            least = level if math.isnan(least) else min(least, level)
    return least


def _ranked_probe(
    cfg: ExperimentConfig, model: BranchModel, start_task: StartTask, goal: np.ndarray
) -> np.ndarray:
    """The goal's centre and its boundary shell (n, 3) [m], the model's least loaded first (true rest
    shape, at the goal orientation)."""
    k = np.arange(PROBE_POINTS) + 0.5
    phi, th = np.arccos(1 - 2 * k / PROBE_POINTS), math.pi * (1 + 5**0.5) * k
    dirs = np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])
    points = np.vstack([goal, goal + BOUNDARY * cfg.planner.goal_radius_m * dirs])
    wrist = WristForceModel(
        model,
        start_task.rest.base_in_base_m,
        cfg.branch.grasp_arc_length_m,
        clamped=cfg.branch.grasp == "clamped",
        rest_coeffs=start_task.rest.rest_coeffs,
    )
    pred = wrist.predict(points, np.tile(start_task.quat_goal_xyzw, (len(points), 1)))
    per_ei = np.asarray(pred.force_in_sensor_over_EI)
    levels = np.array([force_level(f, cfg.sensing.threshold_mode) for f in per_ei])
    levels = np.where(np.asarray(pred.ok), levels, np.inf)
    return points[np.argsort(levels, kind="stable")]
