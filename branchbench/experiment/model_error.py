"""How far the planners' wrist-force model is from the simulated branch, along a trial's executed path.

At up to ``MAX_MODEL_POSES`` grasp poses evenly spaced over the samples of every follow of the trial (replans
and retreats included, each while the gripper held the branch), the planners' own model
(:class:`~branchbench.model.force_model.WristForceModel` of the rig's start kit, built from what the planners
perceive, times the EI they are given) predicts the sensor-frame force F_model; the simulation recorded the
noise-free, unfiltered, tared force F_sim at the same pose (``FollowResult.force_true_n``: the reading without
the FT300's noise and low-pass, so that the error is the model's, not the sensor's). The error is
|F_model - F_sim| [N], summarised by its median and 90th percentile, and both over the median |F_sim| of the
same poses [%]. Poses the model cannot solve (out of reach) are left out.

It runs after the trial (one NLP solve per pose): no trial time counts it, and no decision reads it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from branchbench.model.force_model import WristForceModel
from branchbench.sim.results import FollowResult

#: Poses evaluated per trial: the model is one NLP solve per pose, the trace 100 samples a second.
MAX_MODEL_POSES = 60


@dataclass(frozen=True)
class ModelError:
    """|F_model - F_sim| along a trial's executed path (NaN: no pose the model solved); the
    ``TrialResult.model_error_*`` columns."""

    median_n: float
    p90_n: float
    median_pct: float  # over the median |F_sim| of the same poses [%]
    p90_pct: float


def held_samples(follows: Sequence[FollowResult]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grasp points (m, 3) [m], tool0 quaternions xyzw (m, 4) and true forces (m, 3) [N] of every sample
    taken with the branch in the gripper, in the order of the follows."""
    p = np.vstack([np.zeros((0, 3))] + [f.executed_path_in_base[: f.held_samples] for f in follows])
    q = np.vstack([np.zeros((0, 4))] + [f.tool_quat_xyzw[: f.held_samples] for f in follows])
    force = np.vstack([np.zeros((0, 3))] + [f.force_true_n[: f.held_samples] for f in follows])
    return p, q, force


def model_error(
    follows: Sequence[FollowResult],
    wrist: WristForceModel,
    ei_n_m2: float,
    max_poses: int = MAX_MODEL_POSES,
) -> ModelError:
    """The model's error along the follows' held samples (module docstring).

    Args:
        follows: Every follow of the trial, in order.
        wrist: The planners' wrist-force model of the trial's start.
        ei_n_m2: The bending stiffness the planners are given [N m^2].
        max_poses: At most this many poses, evenly spaced over the samples.
    """
    p, q, f_sim = held_samples(follows)
    nan = ModelError(math.nan, math.nan, math.nan, math.nan)
    if not len(p):
        return nan
    idx = np.unique(np.linspace(0, len(p) - 1, min(max_poses, len(p))).round().astype(int))
    pred = wrist.predict(p[idx], q[idx])
    ok = np.asarray(pred.ok)
    if not ok.any():
        return nan
    f_model = np.asarray(pred.force_in_sensor_over_EI)[ok] * ei_n_m2
    f_true = f_sim[idx][ok]
    err = np.linalg.norm(f_model - f_true, axis=1)
    median, p90 = float(np.median(err)), float(np.percentile(err, 90))
    scale = float(np.median(np.linalg.norm(f_true, axis=1)))
    pct = 100.0 / scale if scale > 0 else math.nan
    return ModelError(median, p90, median * pct, p90 * pct)
