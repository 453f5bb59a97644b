"""A bag's topics reduced as they stream to what a trials row and the figures need, in memory that does not
grow with the number of samples: running peaks, the time above the bound summed sample by sample, the
path's ends and length, the events' verdicts, the force of the last second (the inferred-slip rule), and,
for figures, traces of at most :data:`branchbench.report.bounded.TRACE_BUCKETS` buckets.

Each reduction takes its topic's rows batch by batch in time order; :mod:`branchbench.report.bag_reduce`
feeds them from a streamed file or from a record in memory.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATES_TOPIC,
    TOOL_POSE_TOPIC,
    WRENCH_TOPIC,
    parse_event,
)
from branchbench.report.bounded import CountMedian, Envelope, Thinned

MAX_PLAUSIBLE_FORCE_N = 1e4
"""A force component beyond this is no reading of a wrist sensor (a UR5's takes some hundreds of N): such a
sample, like a NaN or an Inf one, is unreadable [N]."""

SLIP_TAIL_S = 1.0
"""The inferred-slip rule looks at the force of the trace's last this long [s]."""

BAG_TOPICS = (WRENCH_TOPIC, GRASP_POSE_TOPIC, TOOL_POSE_TOPIC, EVENTS_TOPIC, JOINT_STATES_TOPIC)


@dataclass(frozen=True)
class ForceSummary:
    """The readable wrench samples (three finite components of at most :data:`MAX_PLAUSIBLE_FORCE_N`).

    Attributes:
        rows: Wrench messages decoded; ``unreadable`` of them are not readable, ``n`` are.
        peak_abs_n: Largest |F_x|, |F_y|, |F_z| (3,) [N] (NaN when ``n`` is 0).
        peak_norm_n: Largest |F| [N].
        time_above_s: Sum over readable samples above the bound of the gap to the next one, the last one's
            gap the median gap [s].
        tail_median_n: Median |F| of the samples of the last :data:`SLIP_TAIL_S` [N].
        t_min_s, t_max_s: First and last stamp of any row [s] (NaN when ``rows`` is 0).
        trace: (t (k,) [s], F (k, 3) [N], |F| (k,) [N]) of an :class:`Envelope` when asked, else None.
    """

    rows: int
    unreadable: int
    n: int
    peak_abs_n: np.ndarray
    peak_norm_n: float
    time_above_s: float
    tail_median_n: float
    t_min_s: float
    t_max_s: float
    trace: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


class ForceStats:
    """Running reduction of the wrench rows (in time order) to a :class:`ForceSummary`."""

    def __init__(self, threshold_n: float, threshold_mode: str, trace: bool) -> None:
        self.threshold_n, self.norm_mode = threshold_n, threshold_mode == "norm"
        self.rows = self.unreadable = self.n = 0
        self.t_min, self.t_max = math.inf, -math.inf
        self.peak_abs, self.peak_norm = np.full(3, -math.inf), -math.inf
        self.above_s, self.gaps = 0.0, CountMedian()
        self.last_t, self.last_above = math.nan, False
        self.tail_t, self.tail_norm = np.zeros(0), np.zeros(0)
        self.envelope = Envelope(4) if trace else None

    def add(self, df: pd.DataFrame) -> None:
        t, f = df["t_s"].to_numpy(dtype=float), df[["fx", "fy", "fz"]].to_numpy(dtype=float)
        self.rows += len(t)
        self.t_min, self.t_max = min(self.t_min, float(t.min())), max(self.t_max, float(t.max()))
        with np.errstate(invalid="ignore"):
            ok = (
                np.isfinite(f).all(axis=1) & (np.abs(f) <= MAX_PLAUSIBLE_FORCE_N).all(axis=1) & np.isfinite(t)
            )
        self.unreadable += int((~ok).sum())
        t, f = t[ok], f[ok]
        if not len(t):
            return
        norm = np.linalg.norm(f, axis=1)
        above = norm > self.threshold_n if self.norm_mode else (np.abs(f) > self.threshold_n).any(axis=1)
        gaps = np.diff(t, prepend=self.last_t) if self.n else np.diff(t)
        gap_above = np.r_[self.last_above, above[:-1]] if self.n else above[:-1]
        self.above_s += float(gaps[gap_above].sum())
        self.gaps.add(gaps)
        self.n += len(t)
        self.last_t, self.last_above = float(t[-1]), bool(above[-1])
        self.peak_abs = np.maximum(self.peak_abs, np.abs(f).max(axis=0))
        self.peak_norm = max(self.peak_norm, float(norm.max()))
        keep = np.r_[self.tail_t, t] >= t[-1] - SLIP_TAIL_S
        self.tail_t, self.tail_norm = np.r_[self.tail_t, t][keep], np.r_[self.tail_norm, norm][keep]
        if self.envelope is not None:
            self.envelope.add(t, np.column_stack([f, norm]))

    def result(self) -> ForceSummary:
        time_above = 0.0
        if self.n >= 2:
            last = (self.last_t + self.gaps.median()) - self.last_t if self.last_above else 0.0
            time_above = self.above_s + last
        trace = None
        if self.envelope is not None:
            t, v = self.envelope.points()
            trace = (t, v[:, :3], v[:, 3])
        return ForceSummary(
            rows=self.rows,
            unreadable=self.unreadable,
            n=self.n,
            peak_abs_n=self.peak_abs if self.n else np.full(3, math.nan),
            peak_norm_n=self.peak_norm if self.n else math.nan,
            time_above_s=time_above,
            tail_median_n=float(np.median(self.tail_norm)) if self.n else math.nan,
            t_min_s=self.t_min if self.rows else math.nan,
            t_max_s=self.t_max if self.rows else math.nan,
            trace=trace,
        )


@dataclass(frozen=True)
class PathSummary:
    """The executed grasp-point path.

    Attributes:
        source: "grasp", "tool", "joint_states" or "none" (see :func:`executed_path_points`).
        rows: Messages of the source topic; ``n`` grasp points came from them.
        first_m, last_m: First and last grasp point (3,) [m] (None when ``n`` is 0).
        length_m: Sum of the distances between consecutive points [m] (NaN below 2 points).
        points: At most :data:`~branchbench.report.bounded.TRACE_BUCKETS` + 1 points (k, 3) [m] evenly
            thinned when asked, else None.
    """

    source: str
    rows: int
    n: int
    first_m: np.ndarray | None
    last_m: np.ndarray | None
    length_m: float
    points: np.ndarray | None = None


class PathStats:
    """Running reduction of grasp points (in time order) to a :class:`PathSummary`."""

    def __init__(self, trace: bool) -> None:
        self.rows = self.n = 0
        self.t_min, self.t_max = math.inf, -math.inf
        self.first: np.ndarray | None = None
        self.last: np.ndarray | None = None
        self.length = 0.0
        self.thinned = Thinned(3) if trace else None
        self.columns: set[str] = set()

    def add_rows(self, df: pd.DataFrame) -> None:
        t = df["t_s"].to_numpy(dtype=float)
        self.rows += len(t)
        self.t_min, self.t_max = min(self.t_min, float(t.min())), max(self.t_max, float(t.max()))
        self.columns.update(df.columns)

    def add_points(self, p: np.ndarray) -> None:
        if not len(p):
            return
        joined = np.vstack([self.last, p]) if self.last is not None else p
        self.length += float(np.linalg.norm(np.diff(joined, axis=0), axis=1).sum())
        self.first = p[0].copy() if self.first is None else self.first
        self.last = p[-1].copy()
        self.n += len(p)
        if self.thinned is not None:
            self.thinned.add(p)

    def result(self, source: str) -> PathSummary:
        points = self.thinned.points() if self.thinned is not None else None
        length = self.length if self.n > 1 else math.nan
        return PathSummary(source, self.rows, self.n, self.first, self.last, length, points)


@dataclass(frozen=True)
class EventSummary:
    """The /events of a bag, in time order.

    Attributes:
        n: Events.
        outcome: The last outcome event's value ("" when none), stamped ``t_outcome_s`` [s] (NaN: none).
        replans: Largest replan index (0 when none).
        first_slip_s: Stamp of the first slip event [s] (NaN when none).
        t_min_s: First event's stamp [s] (NaN when none).
        marks: (t [s], kind) of the replan and slip events, for figures.
    """

    n: int
    outcome: str
    t_outcome_s: float
    replans: int
    first_slip_s: float
    t_min_s: float
    marks: tuple[tuple[float, str], ...]

    @property
    def outcome_seen(self) -> bool:
        return not math.isnan(self.t_outcome_s)


class EventStats:
    def __init__(self) -> None:
        self.n, self.outcome, self.t_outcome = 0, "", math.nan
        self.replans: int | None = None
        self.first_slip, self.t_min = math.nan, math.nan
        self.marks: list[tuple[float, str]] = []

    def add(self, df: pd.DataFrame) -> None:
        for t, text in zip(df["t_s"].to_numpy(dtype=float), df["text"], strict=True):
            e = parse_event(text)
            self.t_min = float(t) if not self.n else self.t_min
            self.n += 1
            if e.kind == "outcome":
                self.outcome, self.t_outcome = e.value, float(t)
            elif e.kind == "replan":
                k = int(e.value)
                self.replans = k if self.replans is None else max(self.replans, k)
            if e.kind == "slip" and math.isnan(self.first_slip):
                self.first_slip = float(t)
            if e.kind in ("replan", "slip"):
                self.marks.append((float(t), e.kind))

    def result(self) -> EventSummary:
        return EventSummary(
            self.n,
            self.outcome,
            self.t_outcome,
            self.replans if self.replans is not None else 0,
            self.first_slip,
            self.t_min,
            tuple(self.marks),
        )


@functools.cache
def _kinematics() -> Any:
    from branchbench.sim.kinematics import Kinematics

    return Kinematics()


def _arm_columns() -> list[str]:
    from branchbench.sim.kinematics import ARM_JOINTS

    return [f"q_{name}" for name in ARM_JOINTS]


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


def grasp_from_joint_states(js: pd.DataFrame, grasp_offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Grasp points from joint states with the UR5 model (pinocchio FK of example-robot-data's UR5,
    base_link frame) plus ``grasp_offset_m`` along tool0 z; rows without six finite arm joints are dropped.

    Returns:
        (t_s (n,) [s], p (n, 3) [m]).
    """
    cols = _arm_columns()
    if not all(c in js.columns for c in cols):
        return np.zeros(0), np.zeros((0, 3))
    q = js[cols].to_numpy(dtype=float)
    ok = np.isfinite(q).all(axis=1)
    kin = _kinematics()
    p = np.empty((int(ok.sum()), 3))
    for i, qi in enumerate(q[ok]):
        pose = kin.fk(qi)
        p[i] = pose.p_tool_in_base + pose.R_base_tool[:, 2] * grasp_offset_m
    return js["t_s"].to_numpy(dtype=float)[ok], p


def pose_source(grasp_rows: int, tool_rows: int, joint_rows: int, joint_columns: set[str]) -> str:
    """Which topic the executed path comes from: /grasp_pose when it has messages, else /tool_pose, else
    /joint_states when they name the arm's six joints, else "none"."""
    if grasp_rows:
        return "grasp"
    if tool_rows:
        return "tool"
    return "joint_states" if joint_rows and set(_arm_columns()) <= joint_columns else "none"


__all__ = [
    "BAG_TOPICS",
    "MAX_PLAUSIBLE_FORCE_N",
    "EventStats",
    "EventSummary",
    "ForceStats",
    "ForceSummary",
    "PathStats",
    "PathSummary",
    "grasp_from_joint_states",
    "grasp_from_tool_pose",
    "pose_source",
]
