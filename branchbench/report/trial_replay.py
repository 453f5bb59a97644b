"""``branchbench show --video``: a campaign trial of a run directory, run again and rendered.

The MCAP holds the wrist, the arm and the plans, not the rod's state, so the scene is rendered from a
replay (:mod:`branchbench.experiment.replay`): the run's config from its ``run.json``, the trial's variant,
start, trial number and seed from its ``trials.csv`` row. The replay's row is then compared with the
recorded one: the decisions (outcome, replans, route changes) exactly and the numbers (peak force, path
length, goal offset, trial time) to :data:`REPLAY_RTOL`, because a trial is a pure function of those
inputs on this code and these versions. A difference is reported (another version or machine made the
run), and the video still shows the replay. A robot's bag has no scene to replay and is refused in one line.

Maps the replay needs go to the user cache, whatever cache the run used: nothing is written outside the
video's path and the user cache.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.overrides import with_overrides
from branchbench.errors import InputFileError, SimulationError
from branchbench.experiment.trial_spec import TrialSpec
from branchbench.io.user_cache import cache_root
from branchbench.report.context import load_context

REPLAY_RTOL = 1e-6
"""Relative tolerance of a replay's numbers against the recorded row (same code, same versions: the rows
repeat to 1e-12; the margin covers another CPU's last bits, which decide nothing at this size)."""
VIDEO_MAX_S = 20.0
"""Longest video [s]: a longer trial (a force-aware one replans for minutes) plays faster than real time."""
DECISIONS = ("outcome", "replans", "route_changes")
NUMBERS = ("peak_force_norm_n", "path_length_m", "goal_offset_m", "trial_time_s")


@dataclass(frozen=True)
class VideoReplay:
    """What ``show --video`` did.

    Attributes:
        path: The video written.
        differences: Fields where the replay differs from the recorded row ("" each: none).
    """

    path: Path
    differences: tuple[str, ...]


def _recorded(run: Path, key: str) -> dict[str, Any]:
    """The trials.csv row of ``key``; raises InputFileError naming what is missing."""
    table = run / "trials.csv"
    if not table.is_file():
        raise InputFileError(f"{table}: no such file; --video replays a trial of a run's trials.csv")
    df = pd.read_csv(table, keep_default_na=False, encoding="utf-8-sig")
    missing = [c for c in ("variant", "start", "trial", "seed") if c not in df.columns]
    if missing:
        raise InputFileError(f"{table}: no {', '.join(missing)} column, so the trial cannot be replayed")
    keys = df["variant"].astype(str) + "-s" + df["start"].astype(str) + "-t" + df["trial"].astype(str)
    hit = df[keys == key]
    if hit.empty:
        raise InputFileError(f"{table}: no row for {key}, so it cannot be replayed")
    return dict(hit.iloc[0].to_dict())


def _config(run: Path) -> ExperimentConfig:
    """The run's config (``run.json``), its maps read from and written to the user cache."""
    cfg = load_context(run).config
    if cfg is None:
        raise InputFileError(f"{run}: no run.json with the run's config, so its trials cannot be replayed")
    return with_overrides(cfg, {"model.cache_dir": str(cache_root())})


def _differences(recorded: dict[str, Any], replayed: dict[str, Any]) -> tuple[str, ...]:
    """``name: recorded -> replayed`` for each decision that differs and each number beyond the
    tolerance."""
    out = []
    for name in DECISIONS:
        if name in recorded and str(recorded[name]) != str(replayed[name]):
            out.append(f"{name}: {recorded[name]} -> {replayed[name]}")
    for name in NUMBERS:
        try:
            a, b = float(recorded[name]), float(replayed[name])
        except (KeyError, TypeError, ValueError):
            continue
        both_nan = math.isnan(a) and math.isnan(b)
        if not both_nan and not math.isclose(a, b, rel_tol=REPLAY_RTOL, abs_tol=1e-12):
            out.append(f"{name}: {a:.6g} -> {b:.6g}")
    return tuple(out)


def check_replayable(run: Path | None, key: str, video: Path) -> tuple[dict[str, Any], ExperimentConfig]:
    """(the recorded row, the run's config) of a trial that ``show --video`` can replay to ``video``;
    checked before anything is written.

    Raises:
        InputFileError: no run directory (a robot's bag), no run.json or trials.csv row, or a video path
            or format that cannot be written.
    """
    from branchbench.sim.video import check_video_path

    if run is None:
        raise InputFileError(
            "--video replays a simulated trial and needs its run directory (run.json, trials.csv); "
            "a robot's bag has no scene to render"
        )
    check_video_path(video)
    return _recorded(run, key), _config(run)


def replay_video(run: Path | None, key: str, video: Path, say: Callable[[str], None]) -> VideoReplay:
    """Replay trial ``key`` of the run directory ``run`` and render it to ``video``; ``say`` gets the
    progress lines.

    Raises:
        InputFileError: no run directory (a bag), no run.json, no trials.csv row of ``key``, or a video
            path or format that cannot be written (checked before the replay).
        SimulationError: the trial never moved (nothing to render).
    """
    from branchbench.experiment.replay import render_trial_video, replay_trial, trial_frames

    row, cfg = check_replayable(run, key, video)
    spec = TrialSpec(str(row["variant"]), int(row["start"]), int(row["trial"]), int(row["seed"]))
    say(f"replaying {key} in the simulation (seed {spec.seed}) to render it")
    replay = replay_trial(cfg, spec)
    frames = trial_frames(replay.follows)
    if replay.sim is None or frames is None:
        raise SimulationError(f"--video: {key} never moved ({replay.result.outcome}): nothing to render")
    duration_s = float(frames[1][-1] - frames[1][0])
    speed = max(1.0, duration_s / VIDEO_MAX_S)
    say(f"rendering {duration_s:.1f} s of the trial at {speed:.3g}x real time to {video}")
    path = render_trial_video(replay.sim, cfg, video, frames, speed=speed)
    return VideoReplay(path, _differences(row, replay.result.row()))
