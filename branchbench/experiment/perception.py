"""What the robot perceives of its branch before the trials from a start: a scan of the rest centreline.

The planners that use a rest shape (``model.rest = "start"`` and the force-predicting variants) get it from
here, never from the rod's compiled curve: :func:`perceive_rest` scans the branch at rest at the start
(points every ``perception.spacing_m`` along the centreline from the base to the grasp point, each with
Gaussian noise of ``perception.noise_m``; :func:`branchbench.model.scan.scan_centreline`) and fits the
model's rest shape to the scan (:func:`branchbench.model.scan.fit_rest_shape`), with the tangent at the
grasp point that a clamping gripper knows from its own orientation. The scan's noise comes from
its own stream of the campaign seed and the start, so every trial from a start, in any worker, plans with
the same perceived branch, as a robot that scans once before its trials would.
"""

from __future__ import annotations

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.experiment.task import RestBranch, StartTask
from branchbench.geometry.orientation import quat_xyzw_to_matrix
from branchbench.model.branch_model import BranchModel
from branchbench.model.scan import RestFit, fit_rest_shape, scan_centreline

#: The scan's stream of the campaign seed (trials draw from theirs: trial_seed) [-].
SCAN_STREAM = 0x5CA7


def perceive_rest(cfg: ExperimentConfig, model: BranchModel, start_task: StartTask) -> RestFit:
    """The rest shape the planners of ``start_task`` believe: the model's fit to a noisy scan of it."""
    return perceive_branch(cfg, model, start_task.rest)


def perceive_branch(cfg: ExperimentConfig, model: BranchModel, rest: RestBranch) -> RestFit:
    """The model's fit to a noisy scan of ``rest.points_in_base`` (the branch as it stands at the start)."""
    scan = scan_of(cfg, rest.points_in_base, rest.start)
    tangent = None  # a clamping gripper knows the branch's tangent at the grasp: its jaw axis, -x_tool
    if cfg.perception.grasp_assumed == "clamped":
        tangent = -quat_xyzw_to_matrix(rest.quat_start_xyzw)[:, 0]
    up = cfg.scene.branch_up_in_base
    return fit_rest_shape(
        model,
        scan,
        rest.base_in_base_m,
        rest.p_start_in_base,
        cfg.branch.grasp_arc_length_m,
        tangent,
        None if up is None else np.asarray(up, dtype=float),
    )


def scan_of(cfg: ExperimentConfig, points_in_base: np.ndarray, start: int) -> np.ndarray:
    """The noisy scan (M, 3) [m] of a branch at rest whose centreline is ``points_in_base``, as the
    planners of ``start`` get it (the same draw as :func:`perceive_branch`'s)."""
    rng = np.random.default_rng((cfg.campaign.seed, SCAN_STREAM, start))
    return scan_centreline(points_in_base, cfg.perception.noise_m, rng, cfg.perception.spacing_m)


def scanned_base_direction(
    cfg: ExperimentConfig, scan_in_base: np.ndarray, base_in_base_m: np.ndarray
) -> np.ndarray:
    """The branch's direction at its base (3,), unit, seen on a scan: the line through the base (the trunk's
    joint, known) that fits the scan points within ``perception.base_span_m`` of it (the first two points
    when fewer are that near), in the least squares, pointing along the branch."""
    rel = np.asarray(scan_in_base, dtype=float) - np.asarray(base_in_base_m, dtype=float)
    near = rel[np.linalg.norm(rel, axis=1) <= cfg.perception.base_span_m]
    if len(near) < 2:
        near = rel[:2]
    direction = np.linalg.svd(near, full_matrices=False)[2][0]
    return direction if direction @ near.sum(axis=0) >= 0.0 else -direction
