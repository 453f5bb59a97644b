"""A bag reduced to a :class:`BagSummary`: :func:`reduce_bag` streams the file
(:func:`branchbench.io.log_reader.stream_log`) into the reductions of :mod:`branchbench.report.bag_stream`;
:func:`reduce_record` reduces a :class:`~branchbench.io.log_reader.TrialRecord` already in memory the same
way, so that a row has one rule whatever its source.

Memory does not grow with the number of samples: a chunk, the stream's hold of a few batches per channel,
the last second of force, and the traces of at most :data:`~branchbench.report.bounded.TRACE_BUCKETS`
buckets. A bag whose messages are out of time order beyond the stream's hold is read whole and reduced from
its sorted tables: its summary is the same, its memory is not bounded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from branchbench.io.log_reader import StreamedLog, TrialRecord, read_log, stream_log
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATES_TOPIC,
    TOOL_POSE_TOPIC,
    WRENCH_TOPIC,
)
from branchbench.report.bag_stream import (
    BAG_TOPICS,
    EventStats,
    EventSummary,
    ForceStats,
    ForceSummary,
    PathStats,
    PathSummary,
    grasp_from_joint_states,
    grasp_from_tool_pose,
    pose_source,
)
from branchbench.report.context import RunContext


@dataclass(frozen=True)
class BagSummary:
    """A bag reduced (see the module docstring); the file's facts are those of
    :class:`~branchbench.io.log_reader.TrialRecord`.

    Attributes:
        joint_state_rows: Messages of the joint-state topic (whatever the path's source).
        start_time_s: Earliest stamp of a wrench, pose or joint-state message, else of an event [s].
        end_time_s: Latest stamp of a wrench, pose or joint-state message [s] (NaN when none).
    """

    path: Path
    force: ForceSummary
    pose: PathSummary
    events: EventSummary
    joint_state_rows: int
    start_time_s: float
    end_time_s: float
    metadata: dict[str, dict[str, str]]
    truncated: bool
    damage: str
    wrench_topic: str
    wrench_undecoded: int

    @property
    def empty(self) -> bool:
        """No wrench, pose, joint-state or event message."""
        return not (self.force.rows or self.pose.rows or self.joint_state_rows or self.events.n)


class _Reducers:
    """The :data:`~branchbench.io.log_reader.BatchHandler` of :func:`reduce_bag`: one reduction per kept
    channel (which channel is which table is known only at the end)."""

    def __init__(self, ctx: RunContext, trace: bool, joint_points: bool = False) -> None:
        self.ctx, self.trace, self.joint_points = ctx, trace, joint_points
        self.by_channel: dict[int, Any] = {}

    def __call__(self, cid: int, topic: str, kind: str, rows: pd.DataFrame) -> None:
        red = self.by_channel.get(cid)
        if red is None:
            red = self.by_channel[cid] = self._new(kind)
        if kind in ("wrench", "events"):
            red.add(rows)
            return
        red.add_rows(rows)
        offset = self.ctx.grasp_offset_m
        if kind == "joints":
            if self.joint_points:
                red.add_points(grasp_from_joint_states(rows, offset)[1])
        elif topic == TOOL_POSE_TOPIC:
            red.add_points(grasp_from_tool_pose(rows, offset)[1])
        else:
            red.add_points(rows[["x", "y", "z"]].to_numpy(dtype=float))

    def _new(self, kind: str) -> Any:
        if kind == "wrench":
            return ForceStats(self.ctx.threshold_n, self.ctx.threshold_mode, self.trace)
        return EventStats() if kind == "events" else PathStats(self.trace)

    def role(self, picked: dict[str, int], name: str, default: Any) -> Any:
        return self.by_channel.get(picked[name], default) if name in picked else default


def _summarize(
    streamed: StreamedLog, reds: _Reducers, joints: _Reducers | None, joint_picked: dict[str, int]
) -> BagSummary:
    """The summary from the reductions of the picked channels (``joints``: those of a second pass that
    computed the grasp points of the joint states, when the path comes from them)."""
    picked = streamed.picked
    force = reds.role(picked, "wrench", ForceStats(0.0, "norm", False)).result()
    paths = {r: reds.role(picked, r, PathStats(False)) for r in ("grasp_pose", "tool_pose", "joint_states")}
    grasp, tool, js = paths["grasp_pose"], paths["tool_pose"], paths["joint_states"]
    source = pose_source(grasp.rows, tool.rows, js.rows, js.columns)
    if source == "joint_states" and joints is not None:
        paths["joint_states"] = joints.role(joint_picked, "joint_states", js)
    by_source = {"grasp": grasp, "tool": tool, "joint_states": paths["joint_states"]}
    pose = by_source[source].result(source) if source != "none" else PathStats(False).result("none")
    events = reds.role(picked, "events", EventStats()).result()
    starts = [r.t_min for r in (grasp, tool, js) if r.rows] + ([force.t_min_s] if force.rows else [])
    ends = [r.t_max for r in (grasp, tool, js) if r.rows] + ([force.t_max_s] if force.rows else [])
    return BagSummary(
        path=streamed.path,
        force=force,
        pose=pose,
        events=events,
        joint_state_rows=js.rows,
        start_time_s=min(starts) if starts else events.t_min_s,
        end_time_s=max(ends) if ends else math.nan,
        metadata=streamed.metadata,
        truncated=streamed.truncated,
        damage=streamed.damage,
        wrench_topic=streamed.wrench_topic,
        wrench_undecoded=streamed.wrench_undecoded,
    )


def reduce_bag(
    path: str | Path, ctx: RunContext, topics: Sequence[str] = BAG_TOPICS, trace: bool = False
) -> BagSummary:
    """Stream the bag's ``topics`` into a :class:`BagSummary` (``trace``: with the figures' traces).

    The grasp points of joint states (a forward kinematics each) are computed in a second pass over the
    joint-state topic, only when the path comes from them. A bag out of time order beyond the stream's
    hold (:attr:`~branchbench.io.log_reader.StreamedLog.late`) is read whole (:func:`reduce_record`).

    Raises:
        InputFileError, AmbiguousInputError: as :func:`branchbench.io.log_reader.read_log`.
    """
    reds = _Reducers(ctx, trace)
    streamed = stream_log(path, topics, reds)
    if streamed.late:
        return reduce_record(read_log(path, topics), ctx, trace)
    joints, joint_picked = None, {}
    if _path_from_joints(reds, streamed.picked):
        joints = _Reducers(ctx, trace, joint_points=True)
        second = stream_log(path, [JOINT_STATES_TOPIC], joints)
        if second.late:
            return reduce_record(read_log(path, topics), ctx, trace)
        joint_picked = second.picked
    return _summarize(streamed, reds, joints, joint_picked)


def _path_from_joints(reds: _Reducers, picked: dict[str, int]) -> bool:
    """Whether the executed path comes from the joint states (no pose topic has messages)."""
    grasp, tool, js = (
        reds.role(picked, r, PathStats(False)) for r in ("grasp_pose", "tool_pose", "joint_states")
    )
    return pose_source(grasp.rows, tool.rows, js.rows, js.columns) == "joint_states"


def reduce_record(rec: TrialRecord, ctx: RunContext, trace: bool = False) -> BagSummary:
    """:func:`reduce_bag` of a record already read (its tables are each one batch in time order)."""
    tables = {
        "wrench": (rec.wrench, "wrench", WRENCH_TOPIC),
        "grasp_pose": (rec.grasp_pose, "pose", GRASP_POSE_TOPIC),
        "tool_pose": (rec.tool_pose, "pose", TOOL_POSE_TOPIC),
        "joint_states": (rec.joint_states, "joints", JOINT_STATES_TOPIC),
        "events": (rec.events, "events", EVENTS_TOPIC),
    }
    reds, joints = _Reducers(ctx, trace), _Reducers(ctx, trace, joint_points=True)
    picked = {role: k for k, role in enumerate(tables)}
    for role, (df, kind, topic) in tables.items():
        if len(df):
            reds(picked[role], topic, kind, df)
    if _path_from_joints(reds, picked):
        joints(picked["joint_states"], JOINT_STATES_TOPIC, "joints", rec.joint_states)
    streamed = StreamedLog(
        path=rec.path,
        picked=picked,
        rows={role: len(df) for role, (df, _, _) in tables.items()},
        late=0,
        topics=rec.topics,
        metadata=rec.metadata,
        truncated=rec.truncated,
        skipped_messages=rec.skipped_messages,
        wrench_topic=rec.wrench_topic,
        damage=rec.damage,
        wrench_undecoded=rec.wrench_undecoded,
    )
    return _summarize(streamed, reds, joints, picked)


__all__ = ["BagSummary", "reduce_bag", "reduce_record"]
