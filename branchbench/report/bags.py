"""Trials from MCAP bags (branchbench's own trial logs or a robot's rosbag2 recordings).

A bag's row is judged from its topics the way the simulation judges a trial: the executed grasp-point
path (from /grasp_pose, /tool_pose or the joint states), the wrist force, the events, and a slip seen as
the force collapsing.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench.errors import AmbiguousInputError, InputFileError
from branchbench.io.log_reader import TrialRecord, capped, read_log
from branchbench.io.mcap_records import probe_mcap
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATES_TOPIC,
    TOOL_POSE_TOPIC,
    WRENCH_TOPIC,
)
from branchbench.report.context import RunContext

START_MATCH_RADIUS_M = 0.10
"""A bag's first grasp point within this of a configured start is assigned to that start [m]; else start 0."""


SLIP_COLLAPSE_FRACTION = 0.1
"""Inferred slip (bags without events): the force had reached the slip force and the last second of the
trace is below this fraction of its peak (the paper's Fig. 3a: the force drops to zero)."""


POST_SLIP_SETTLE_S = 0.2
"""The force after a slip is measured from this long after the slip event on (the rod springs free) [s]."""


MAX_PLAUSIBLE_FORCE_N = 1e4
"""A force component beyond this is no reading of a wrist sensor (a UR5's takes some hundreds of N): such a
sample, like a NaN or an Inf one, is unreadable [N]."""


_LOG_NAME = re.compile(r"^(?P<variant>.+)-s(?P<start>\d+)-t(?P<trial>\d+)$")


def log_path(run_dir: Path, variant: str, start: int, trial: int) -> Path:
    """Where run-trials puts a trial's MCAP."""
    return run_dir / "mcap" / f"{variant}-s{int(start)}-t{int(trial)}.mcap"


def _time_above(t: np.ndarray, above: np.ndarray) -> float:
    if t.size < 2:
        return 0.0
    dt = np.diff(t, append=t[-1] + np.median(np.diff(t)))
    return float(dt[above].sum())


@functools.cache
def _kinematics() -> Any:
    from branchbench.sim.kinematics import Kinematics

    return Kinematics()


def executed_path_in_base(rec: TrialRecord, ctx: RunContext) -> tuple[np.ndarray, np.ndarray, str]:
    """The grasp point's executed path: from /grasp_pose; else /tool_pose (tool0) plus
    ``ctx.grasp_offset_m`` along tool0 z; else computed from /joint_states with the UR5 model (pinocchio FK
    of example-robot-data's UR5, base_link frame) plus the same offset.

    Returns:
        (t_s (n,) [s], p (n, 3) [m], source: "grasp", "tool", "joint_states" or "none").
    """
    if len(rec.grasp_pose):
        df = rec.grasp_pose
        return df["t_s"].to_numpy(dtype=float), df[["x", "y", "z"]].to_numpy(dtype=float), "grasp"
    if len(rec.tool_pose):
        t, p = grasp_from_tool_pose(rec.tool_pose, ctx.grasp_offset_m)
        return t, p, "tool"
    from branchbench.sim.kinematics import ARM_JOINTS

    cols = [f"q_{name}" for name in ARM_JOINTS]
    js = rec.joint_states
    if len(js) and all(c in js.columns for c in cols):
        q = js[cols].to_numpy(dtype=float)
        ok = np.isfinite(q).all(axis=1)
        kin = _kinematics()
        p = np.empty((int(ok.sum()), 3))
        for i, qi in enumerate(q[ok]):
            pose = kin.fk(qi)
            p[i] = pose.p_tool_in_base + pose.R_base_tool[:, 2] * ctx.grasp_offset_m
        return js["t_s"].to_numpy(dtype=float)[ok], p, "joint_states"
    return np.zeros(0), np.zeros((0, 3)), "none"


def grasp_from_tool_pose(tool_pose: pd.DataFrame, grasp_offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Grasp points from tool0 poses: p_tool + grasp_offset_m * (tool0 z axis in base_link).

    Args:
        tool_pose: Columns t_s, x, y, z [m], qx, qy, qz, qw (as
            :func:`branchbench.io.log_reader.read_log` gives).
        grasp_offset_m: tool0 -> grasp point along tool0 z [m].

    Returns:
        (t_s (n,) [s], p (n, 3) [m]); poses with a non-finite or zero quaternion are dropped.
    """
    xyz = tool_pose[["x", "y", "z"]].to_numpy(dtype=float)  # (n, 3) [m]
    q = tool_pose[["qx", "qy", "qz", "qw"]].to_numpy(dtype=float)  # (n, 4) x, y, z, w
    norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(q).all(axis=1) & np.isfinite(xyz).all(axis=1) & (norm > 1e-9)
    x, y, z, w = (q[ok] / norm[ok, None]).T
    z_axis = np.stack([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)], axis=1)
    return tool_pose["t_s"].to_numpy(dtype=float)[ok], xyz[ok] + grasp_offset_m * z_axis


def _readable_forces(rec: TrialRecord) -> tuple[np.ndarray, np.ndarray, int]:
    """(t_s (n,) [s], forces (n, 3) [N], unreadable): the wrench samples with three finite, plausible force
    components (at most :data:`MAX_PLAUSIBLE_FORCE_N`), and how many others there were."""
    f = rec.wrench[["fx", "fy", "fz"]].to_numpy(dtype=float)
    tw = rec.wrench["t_s"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(f).all(axis=1) & (np.abs(f) <= MAX_PLAUSIBLE_FORCE_N).all(axis=1)
    ok &= np.isfinite(tw)
    return tw[ok], f[ok], int((~ok).sum())


def unjudged_reason(rec: TrialRecord, n_points: int, pose_source: str, unreadable: int) -> str:
    """Why a bag's trial cannot be judged ("" when it can): no pose, no readable joint states, no force,
    or force samples that are NaN, Inf or beyond :data:`MAX_PLAUSIBLE_FORCE_N` (one of them could hide the
    peak). ``n_points``: grasp points of the executed path."""
    reasons = []
    if n_points == 0:
        if pose_source == "joint_states" or len(rec.joint_states):
            reasons.append("no readable joint states of the arm's six joints (and no pose topic)")
        elif pose_source == "none":
            reasons.append(f"no pose ({GRASP_POSE_TOPIC}, {TOOL_POSE_TOPIC} or {JOINT_STATES_TOPIC})")
        else:
            reasons.append(f"no readable pose on the {pose_source} topic (NaN, Inf or zero quaternions)")
    if rec.wrench.empty:
        reasons.append(
            f"none of the {rec.wrench_undecoded} force messages could be decoded"
            if rec.wrench_undecoded
            else "no force (no WrenchStamped messages)"
        )
    elif unreadable:
        reasons.append(
            f"{unreadable} of {len(rec.wrench)} force samples are NaN, Inf or beyond "
            f"{MAX_PLAUSIBLE_FORCE_N:g} N"
        )
    return "; ".join(reasons)


def _outcome(
    rec: TrialRecord, ctx: RunContext, tw: np.ndarray, norm: np.ndarray, offset: float, why: str
) -> tuple[str, str, bool]:
    """(outcome, source, slip) of a bag's trial (see the module docstring)."""
    events = rec.parsed_events()
    kinds = [e.kind for _, e in events]
    outcomes = [e.value for _, e in events if e.kind == "outcome"]
    peak = float(norm.max()) if norm.size else math.nan
    slip = "slip" in kinds
    if not slip and not events and norm.size and peak >= ctx.slip_force_n and not why:
        tail = norm[tw >= tw[-1] - 1.0]
        slip = bool(np.median(tail) < SLIP_COLLAPSE_FRACTION * peak)
    if why:
        return "unjudged", "unjudged", slip
    if outcomes:
        return outcomes[-1], "event", slip
    if slip:
        return "slip", "inferred", slip
    if np.isfinite(offset) and offset <= ctx.goal_radius_m:
        return "success", "inferred", slip
    return "failure", "inferred", slip


def trial_row_from_log(rec: TrialRecord, ctx: RunContext, default_variant: str) -> dict[str, Any]:
    """One trials.csv row derived from a log (see the module docstring for how the outcome is found).

    A bag without what the outcome needs (a pose or joint states, a readable force) is ``unjudged``, its
    reason in ``unjudged_reason``; peaks are over the readable samples, ``unreadable_force_samples`` counts
    the others."""
    meta = rec.metadata.get("trial", {})
    m = _LOG_NAME.match(rec.path.stem)
    variant = meta.get("variant") or (m.group("variant") if m else default_variant)
    _, p, pose_source = executed_path_in_base(rec, ctx)
    start_txt = meta.get("start") or (m.group("start") if m else None)
    start = int(start_txt) if start_txt is not None else _nearest_start(p[0] if len(p) else None, ctx)
    trial_txt = meta.get("trial") or (m.group("trial") if m else None)
    t0 = rec.start_time_s
    tw, f, unreadable = _readable_forces(rec)
    why = unjudged_reason(rec, len(p), pose_source, unreadable)
    norm = np.linalg.norm(f, axis=1) if len(f) else np.zeros(0)
    above = (
        norm > ctx.threshold_n if ctx.threshold_mode == "norm" else (np.abs(f) > ctx.threshold_n).any(axis=1)
    )
    events = rec.parsed_events()
    replan_idx = [int(e.value) for _, e in events if e.kind == "replan"]
    offset = float(np.linalg.norm(p[-1] - ctx.goal_m)) if len(p) else math.nan
    outcome, source, slip = _outcome(rec, ctx, tw, norm, offset, why)
    ends = [
        df["t_s"].max() for df in (rec.wrench, rec.grasp_pose, rec.tool_pose, rec.joint_states) if len(df)
    ]
    t_out = [t for t, e in events if e.kind == "outcome"]
    t_end = t_out[-1] if t_out else (max(ends) if ends else math.nan)
    return {
        "variant": str(variant),
        "start": int(start),
        "trial": int(trial_txt) if trial_txt is not None else -1,
        "seed": meta.get("seed", ""),
        "success": outcome == "success",
        "outcome": outcome,
        "goal_offset_m": offset,
        "euclidean_distance_m": float(np.linalg.norm(p[0] - ctx.goal_m)) if len(p) else math.nan,
        "path_length_m": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else math.nan,
        "trial_time_s": float(t_end - t0) if np.isfinite(t0) else math.nan,
        "compute_time_s": math.nan,
        "replans": max(replan_idx) if replan_idx else 0,
        "peak_fx_n": float(np.abs(f[:, 0]).max()) if len(f) else math.nan,
        "peak_fy_n": float(np.abs(f[:, 1]).max()) if len(f) else math.nan,
        "peak_fz_n": float(np.abs(f[:, 2]).max()) if len(f) else math.nan,
        "peak_force_norm_n": float(norm.max()) if norm.size else math.nan,
        "time_above_threshold_s": _time_above(tw, above),
        "slip": slip,
        "start_x": p[0, 0] if len(p) else math.nan,
        "start_y": p[0, 1] if len(p) else math.nan,
        "start_z": p[0, 2] if len(p) else math.nan,
        "outcome_source": source,
        "unjudged_reason": why,
        "unreadable_force_samples": unreadable,
        "log_path": str(rec.path),
        "pose_topic": pose_source,
        "wrench_topic": rec.wrench_topic,
        "truncated": rec.truncated,
        "damage": rec.damage,
    }


def _nearest_start(p0: np.ndarray | None, ctx: RunContext) -> int:
    if p0 is None or not len(ctx.starts_m):
        return 0
    d = np.linalg.norm(ctx.starts_m - p0, axis=1)
    i = int(np.argmin(d))
    return i + 1 if d[i] <= START_MATCH_RADIUS_M else 0


_BAG_TOPICS = (
    WRENCH_TOPIC,
    GRASP_POSE_TOPIC,
    TOOL_POSE_TOPIC,
    EVENTS_TOPIC,
    JOINT_STATES_TOPIC,
)


def _read_bag(path: Path) -> tuple[TrialRecord | None, str | None]:
    """(record, None), or (None, why the bag is skipped). Several wrench topics is not a skip: it raises."""
    problem = probe_mcap(path)
    if problem:
        return None, problem
    try:
        rec = read_log(path, topics=_BAG_TOPICS)
    except AmbiguousInputError:
        raise
    except InputFileError as err:
        return None, str(err).removeprefix(f"{path}: ")
    if all(df.empty for df in (rec.wrench, rec.grasp_pose, rec.tool_pose, rec.joint_states, rec.events)):
        return None, "no wrench, pose, joint-state or event messages" + (
            f" ({rec.damage})" if rec.damage else ""
        )
    return rec, None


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
        rec, problem = _read_bag(f)
        if rec is None:
            skipped.append(f"{f} ({problem})")
        else:
            rows.append(trial_row_from_log(rec, ctx, default_variant))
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


def post_slip_force_n(rec: TrialRecord) -> float:
    """Median |F| of the wrench from :data:`POST_SLIP_SETTLE_S` after the first slip event on [N] (NaN when
    the log has no slip event or no samples after it). The paper's Fig. 3a shows it dropping to zero."""
    t_slip = [t for t, e in rec.parsed_events() if e.kind == "slip"]
    if not t_slip or rec.wrench.empty:
        return math.nan
    after = rec.wrench[rec.wrench["t_s"] >= t_slip[0] + POST_SLIP_SETTLE_S]
    if after.empty:
        return math.nan
    return float(np.median(np.linalg.norm(after[["fx", "fy", "fz"]].to_numpy(dtype=float), axis=1)))


def _add_post_slip_force(trials: pd.DataFrame) -> pd.DataFrame:
    values = []
    for slip, path in zip(trials["slip"].astype(bool), trials["log_path"], strict=True):
        if slip and path:
            values.append(post_slip_force_n(read_log(path, topics=[WRENCH_TOPIC, EVENTS_TOPIC])))
        else:
            values.append(math.nan)
    return trials.assign(post_slip_force_n=values)


def find_logs(run_dir: Path) -> list[Path]:
    """Every ``*.mcap`` under ``run_dir`` (recursively, so rosbag2 bag directories work), sorted."""
    return sorted(p for p in run_dir.rglob("*.mcap") if p.is_file())
