"""A campaign trial run again, for its video (``branchbench show --video``), and the video of any trial.

A trial's MCAP holds what the sensors and the planner saw, not the rod's state, so a video of the scene is
made by running the trial again: a campaign trial is a pure function of the run's config and the trial's
spec (variant, start, trial number, seed): the same inputs give the same rows on any load
(``tests/test_campaign.py``'s busy-machine test), and so the same motion. :func:`replay_trial` runs it on a
rig of its variant alone, storing qpos snapshots; the caller compares the replay's row with the recorded one
before trusting the video. :func:`trial_frames` and :func:`render_trial_video` turn the follows of any trial
(``execute --video`` too) into a video through :mod:`branchbench.sim.video`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.experiment.trial_result import TrialResult
from branchbench.experiment.trial_spec import TrialSpec
from branchbench.sim.results import FollowResult
from branchbench.sim.simulation import Simulation

VIDEO_FPS = 25.0
"""qpos snapshots stored per simulated second for a video, and the video's frame rate [1/s]."""


@dataclass(frozen=True)
class Replay:
    """A trial run again.

    Attributes:
        result: Its row, as the campaign would write it.
        follows: Every follow of the trial in order, with qpos snapshots at :data:`VIDEO_FPS`.
        sim: The simulation it ran in (None: the trial never started, e.g. no plan for the task).
    """

    result: TrialResult
    follows: list[FollowResult]
    sim: Simulation | None


def replay_trial(cfg: ExperimentConfig, spec: TrialSpec) -> Replay:
    """Run the campaign trial ``spec`` of ``cfg`` again, storing its motion for a video."""
    from branchbench.experiment.rig import TrialRig

    rig = TrialRig(cfg, variant_names=(spec.variant,))
    result, follows, sim = rig.run_detailed(spec, None, record_qpos_hz=VIDEO_FPS)
    return Replay(result, follows, sim)


def trial_frames(follows: list[FollowResult]) -> tuple[np.ndarray, np.ndarray] | None:
    """(qpos (f, nq), times (f,) [s]) of every follow's snapshots in order; None when none moved."""
    frames = [f.qpos_frames for f in follows if len(f.qpos_frames)]
    if not frames:
        return None
    return np.concatenate(frames), np.concatenate([f.qpos_t_s for f in follows if len(f.qpos_frames)])


def render_trial_video(
    sim: Simulation,
    cfg: ExperimentConfig,
    path: Path,
    frames: tuple[np.ndarray, np.ndarray],
    speed: float = 1.0,
) -> Path:
    """Render qpos snapshots (f, nq) at their times (f,) [s] of ``sim`` to ``path`` (.gif or .mp4), with
    the goal marked, at ``speed`` simulated seconds per video second."""
    from branchbench.sim.video import render_video

    return render_video(
        sim.model,
        np.asarray(frames[0]),
        path,
        fps=VIDEO_FPS,
        t_s=np.asarray(frames[1]),
        speed=speed,
        markers_m=np.array(cfg.campaign.goal_m)[None, :],
    )
