"""Trials from MCAP bags (branchbench's own trial logs or a robot's rosbag2 recordings).

A bag's row is judged from its topics the way the simulation judges a trial: the executed grasp-point
path (from /grasp_pose, /tool_pose or the joint states), the wrist force, the events, and a slip seen as
the force collapsing.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pandas as pd

from branchbench.errors import AmbiguousInputError, InputFileError
from branchbench.io.log_reader import TrialRecord, capped, stream_log
from branchbench.io.mcap_records import probe_mcap
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATES_TOPIC,
    TOOL_POSE_TOPIC,
    WRENCH_TOPIC,
)
from branchbench.report.bag_reduce import BagSummary, reduce_bag, reduce_record
from branchbench.report.bag_stream import (
    MAX_PLAUSIBLE_FORCE_N,
    EventStats,
    grasp_from_joint_states,
    grasp_from_tool_pose,
    pose_source,
)
from branchbench.report.bounded import CountMedian
from branchbench.report.context import RunContext

START_MATCH_RADIUS_M = 0.10
"""A bag's first grasp point within this of a configured start is assigned to that start [m]; else start 0."""


SLIP_COLLAPSE_FRACTION = 0.1
"""Inferred slip (bags without events): the force had reached the slip force and the last second of the
trace is below this fraction of its peak (the paper's Fig. 3a: the force drops to zero)."""


POST_SLIP_SETTLE_S = 0.2
"""The force after a slip is measured from this long after the slip event on (the rod springs free) [s]."""


R = TypeVar("R")

_LOG_NAME = re.compile(r"^(?P<variant>.+)-s(?P<start>\d+)-t(?P<trial>\d+)$")


def log_path(run_dir: Path, variant: str, start: int, trial: int) -> Path:
    """Where run-trials puts a trial's MCAP."""
    return run_dir / "mcap" / f"{variant}-s{int(start)}-t{int(trial)}.mcap"


def executed_path_in_base(rec: TrialRecord, ctx: RunContext) -> tuple[np.ndarray, np.ndarray, str]:
    """The grasp point's executed path: from /grasp_pose; else /tool_pose (tool0) plus
    ``ctx.grasp_offset_m`` along tool0 z; else computed from /joint_states with the UR5 model (pinocchio FK
    of example-robot-data's UR5, base_link frame) plus the same offset (the rule of
    :func:`branchbench.report.bag_stream.pose_source`).

    Returns:
        (t_s (n,) [s], p (n, 3) [m], source: "grasp", "tool", "joint_states" or "none").
    """
    js = rec.joint_states
    source = pose_source(len(rec.grasp_pose), len(rec.tool_pose), len(js), set(js.columns))
    if source == "grasp":
        df = rec.grasp_pose
        return df["t_s"].to_numpy(dtype=float), df[["x", "y", "z"]].to_numpy(dtype=float), source
    if source == "tool":
        return (*grasp_from_tool_pose(rec.tool_pose, ctx.grasp_offset_m), source)
    if source == "joint_states":
        return (*grasp_from_joint_states(js, ctx.grasp_offset_m), source)
    return np.zeros(0), np.zeros((0, 3)), "none"


def unjudged_reason(bag: BagSummary) -> str:
    """Why a bag's trial cannot be judged ("" when it can): no pose, no readable joint states, no force,
    or force samples that are NaN, Inf or beyond :data:`MAX_PLAUSIBLE_FORCE_N` (one of them could hide the
    peak)."""
    reasons = []
    force, pose = bag.force, bag.pose
    if pose.n == 0:
        if pose.source == "joint_states" or bag.joint_state_rows:
            reasons.append("no readable joint states of the arm's six joints (and no pose topic)")
        elif pose.source == "none":
            reasons.append(f"no pose ({GRASP_POSE_TOPIC}, {TOOL_POSE_TOPIC} or {JOINT_STATES_TOPIC})")
        else:
            reasons.append(f"no readable pose on the {pose.source} topic (NaN, Inf or zero quaternions)")
    if not force.rows:
        reasons.append(
            f"none of the {bag.wrench_undecoded} force messages could be decoded"
            if bag.wrench_undecoded
            else "no force (no WrenchStamped messages)"
        )
    elif force.unreadable:
        reasons.append(
            f"{force.unreadable} of {force.rows} force samples are NaN, Inf or beyond "
            f"{MAX_PLAUSIBLE_FORCE_N:g} N"
        )
    return "; ".join(reasons)


def _outcome(bag: BagSummary, ctx: RunContext, offset: float, why: str) -> tuple[str, str, bool]:
    """(outcome, source, slip) of a bag's trial (see the module docstring)."""
    ev, force = bag.events, bag.force
    peak = force.peak_norm_n
    slip = not math.isnan(ev.first_slip_s)
    if not slip and not ev.n and force.n and peak >= ctx.slip_force_n and not why:
        slip = bool(force.tail_median_n < SLIP_COLLAPSE_FRACTION * peak)
    if why:
        return "unjudged", "unjudged", slip
    if ev.outcome_seen:
        return ev.outcome, "event", slip
    if slip:
        return "slip", "inferred", slip
    if np.isfinite(offset) and offset <= ctx.goal_radius_m:
        return "success", "inferred", slip
    return "failure", "inferred", slip


def trial_row_from_log(rec: TrialRecord, ctx: RunContext, default_variant: str) -> dict[str, Any]:
    """One trials.csv row derived from a log read whole (:func:`trial_row_from_bag` of its tables)."""
    return trial_row_from_bag(reduce_record(rec, ctx), ctx, default_variant)


def trial_row_from_bag(bag: BagSummary, ctx: RunContext, default_variant: str) -> dict[str, Any]:
    """One trials.csv row derived from a reduced bag (see the module docstring for how the outcome is
    found).

    A bag without what the outcome needs (a pose or joint states, a readable force) is ``unjudged``, its
    reason in ``unjudged_reason``; peaks are over the readable samples, ``unreadable_force_samples`` counts
    the others."""
    meta = bag.metadata.get("trial", {})
    m = _LOG_NAME.match(bag.path.stem)
    variant = meta.get("variant") or (m.group("variant") if m else default_variant)
    pose, force, ev = bag.pose, bag.force, bag.events
    p0, p1 = pose.first_m, pose.last_m
    start_txt = meta.get("start") or (m.group("start") if m else None)
    start = int(start_txt) if start_txt is not None else _nearest_start(p0, ctx)
    trial_txt = meta.get("trial") or (m.group("trial") if m else None)
    t0 = bag.start_time_s
    why = unjudged_reason(bag)
    offset = float(np.linalg.norm(p1 - ctx.goal_m)) if p1 is not None else math.nan
    outcome, source, slip = _outcome(bag, ctx, offset, why)
    t_end = ev.t_outcome_s if ev.outcome_seen else bag.end_time_s
    return {
        "variant": str(variant),
        "start": int(start),
        "trial": int(trial_txt) if trial_txt is not None else -1,
        "seed": meta.get("seed", ""),
        "success": outcome == "success",
        "outcome": outcome,
        "goal_offset_m": offset,
        "euclidean_distance_m": float(np.linalg.norm(p0 - ctx.goal_m)) if p0 is not None else math.nan,
        "path_length_m": pose.length_m,
        "trial_time_s": float(t_end - t0) if np.isfinite(t0) else math.nan,
        "compute_time_s": math.nan,
        "replans": ev.replans,
        "peak_fx_n": float(force.peak_abs_n[0]),
        "peak_fy_n": float(force.peak_abs_n[1]),
        "peak_fz_n": float(force.peak_abs_n[2]),
        "peak_force_norm_n": force.peak_norm_n,
        "time_above_threshold_s": force.time_above_s,
        "slip": slip,
        "start_x": p0[0] if p0 is not None else math.nan,
        "start_y": p0[1] if p0 is not None else math.nan,
        "start_z": p0[2] if p0 is not None else math.nan,
        "outcome_source": source,
        "unjudged_reason": why,
        "unreadable_force_samples": force.unreadable,
        "log_path": str(bag.path),
        "pose_topic": pose.source,
        "wrench_topic": bag.wrench_topic,
        "truncated": bag.truncated,
        "damage": bag.damage,
    }


def _nearest_start(p0: np.ndarray | None, ctx: RunContext) -> int:
    if p0 is None or not len(ctx.starts_m):
        return 0
    d = np.linalg.norm(ctx.starts_m - p0, axis=1)
    i = int(np.argmin(d))
    return i + 1 if d[i] <= START_MATCH_RADIUS_M else 0


def _read_bag(path: Path, ctx: RunContext) -> tuple[BagSummary | None, str | None]:
    """(reduced bag, None), or (None, why the bag is skipped). Several wrench topics is not a skip: it
    raises."""
    problem = probe_mcap(path)
    if problem:
        return None, problem
    try:
        bag = reduce_bag(path, ctx)
    except AmbiguousInputError:
        raise
    except InputFileError as err:
        return None, str(err).removeprefix(f"{path}: ")
    if bag.empty:
        return None, "no wrench, pose, joint-state or event messages" + (
            f" ({bag.damage})" if bag.damage else ""
        )
    return bag, None


def trials_from_logs(
    files: Sequence[Path], ctx: RunContext, default_variant: str
) -> tuple[pd.DataFrame, list[str]]:
    """Rows derived from MCAP logs; trials without an index are numbered per (variant, start) by file name.

    Returns:
        (rows, skipped): unreadable, empty or zero-byte bags are skipped, each as "name (reason)".

    Raises:
        InputFileError: no bag is readable, or two bags name the same (variant, start, trial).
        AmbiguousInputError: a bag with several wrench topics and no choice made (``--wrench-topic``).
    """
    rows, skipped = [], []
    for f in sorted(files):
        bag, problem = _read_bag(f, ctx)
        if bag is None:
            skipped.append(f"{f} ({problem})")
        else:
            rows.append(trial_row_from_bag(bag, ctx, default_variant))
    if not rows:
        raise InputFileError(f"no readable MCAP bag: {len(skipped)} skipped: {capped(skipped, sep='; ')}")
    df = pd.DataFrame(rows)
    for _, idx in df.groupby(["variant", "start"]).groups.items():
        unnamed = [i for i in idx if df.at[i, "trial"] < 0]
        used = set(df.loc[idx, "trial"]) - {-1}
        k = 0
        for i in unnamed:
            while k in used:
                k += 1
            df.at[i, "trial"] = k
            used.add(k)
    twice = df[df.duplicated(["variant", "start", "trial"], keep=False)]
    if len(twice):
        r = twice.iloc[0]
        others = twice[(twice["variant"] == r["variant"]) & (twice["start"] == r["start"])]
        others = others[others["trial"] == r["trial"]]
        raise InputFileError(
            f"trial {r['variant']}-s{r['start']}-t{r['trial']} is in {len(others)} bags "
            f"({', '.join(others['log_path'])}); remove the copies or rename them"
        )
    return df.sort_values(["variant", "start", "trial"], kind="stable").reset_index(drop=True), skipped


def post_slip_force_n(path: str | Path) -> float:
    """Median |F| of the wrench from :data:`POST_SLIP_SETTLE_S` after the first slip event on [N] (NaN when
    the log has no slip event or no samples after it). The paper's Fig. 3a shows it dropping to zero.

    Two passes over the log, each in bounded memory: the events, then the wrench after the slip (the
    median from value counts, :class:`~branchbench.report.bounded.CountMedian`)."""
    events = _picked(path, EVENTS_TOPIC, "events", EventStats, lambda red, rows: red.add(rows))
    t_slip = events.result().first_slip_s
    if math.isnan(t_slip):
        return math.nan

    def add(red: CountMedian, rows: pd.DataFrame) -> None:
        f = rows.loc[rows["t_s"] >= t_slip + POST_SLIP_SETTLE_S, ["fx", "fy", "fz"]].to_numpy(dtype=float)
        red.add(np.linalg.norm(f, axis=1))

    return _picked(path, WRENCH_TOPIC, "wrench", CountMedian, add).median()


def _picked(
    path: str | Path, topic: str, role: str, make: Callable[[], R], add: Callable[[R, pd.DataFrame], None]
) -> R:
    """A reduction (``make()``, then ``add`` of each batch) of the channel that ``role`` picks when the
    log's ``topic`` is streamed."""
    by_channel: dict[int, R] = {}

    def on_batch(cid: int, _topic: str, _kind: str, rows: pd.DataFrame) -> None:
        add(by_channel.setdefault(cid, make()), rows)

    streamed = stream_log(path, [topic], on_batch)
    cid = streamed.picked.get(role)
    return by_channel[cid] if cid in by_channel else make()


def _add_post_slip_force(trials: pd.DataFrame) -> pd.DataFrame:
    values = []
    for slip, path in zip(trials["slip"].astype(bool), trials["log_path"], strict=True):
        values.append(post_slip_force_n(path) if slip and path else math.nan)
    return trials.assign(post_slip_force_n=values)


def find_logs(run_dir: Path) -> list[Path]:
    """Every ``*.mcap`` under ``run_dir`` (recursively, so rosbag2 bag directories work), sorted."""
    return sorted(p for p in run_dir.rglob("*.mcap") if p.is_file())
