"""Reading a trial log: :func:`read_log` turns an MCAP file (ours, or any ROS 2 bag with these topics and
types) into a :class:`TrialRecord` of DataFrames.

The reader parses the records itself (:mod:`branchbench.io.mcap_records`), stops cleanly at a truncation,
decodes the standard types in numpy and falls back to mcap-ros2-support's decoder for anything else it can
decode (:mod:`branchbench.io.log_decode`). It never guesses the wrench topic (see :func:`read_log`).
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench.errors import AmbiguousInputError, InputFileError
from branchbench.io.in_order import InOrder
from branchbench.io.log_decode import (
    EVENT_COLUMNS,
    POSE_COLUMNS,
    WRENCH_COLUMNS,
    decode_events,
    decode_joint_states,
    decode_paths,
    decode_stamped,
)
from branchbench.io.mcap_records import MCAP_MAGIC, RawChannel, scan_file
from branchbench.io.msgdefs import short_type_name
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATE_TYPE,
    JOINT_STATES_TOPIC,
    PATH_TYPE,
    PLAN_TOPIC,
    POSE_TYPE,
    STRING_TYPE,
    TOOL_POSE_TOPIC,
    TOPIC_TYPES,
    VIEWER_TOPIC_TYPES,
    WRENCH_TOPIC,
    WRENCH_TYPE,
    Event,
    parse_event,
)


@dataclass(frozen=True)
class TrialRecord:
    """What :func:`read_log` found in one MCAP file. Tables are sorted by ``t_s`` [s].

    Attributes:
        path: The file.
        wrench: Columns t_s, fx, fy, fz [N], tx, ty, tz [N m], frame_id.
        tool_pose: Columns t_s, x, y, z [m], qx, qy, qz, qw, frame_id.
        grasp_pose: Same columns as ``tool_pose``.
        joint_states: Columns t_s, then ``q_<name>`` [rad], ``qd_<name>`` [rad/s], ``effort_<name>`` [N m]
            per joint (NaN where a message lacks the value).
        paths: One (t_s, table) per /plan message; tables have columns x, y, z, qx, qy, qz, qw.
        events: Columns t_s, text.
        topics: Every topic in the file and its schema name.
        metadata: MCAP metadata records by name.
        truncated: The file ended early (killed writer) or was damaged; everything before that was read.
        skipped_messages: Messages on the wanted topics that could not be decoded.
        wrench_topic: The topic ``wrench`` was read from ("" when the file has none, or none of its
            messages could be decoded).
        damage: Why reading stopped early ("" when the file is complete): a truncation, a CRC mismatch, a
            chunk that cannot be decompressed...
        wrench_undecoded: Messages of the wrench topic that could not be decoded.
    """

    path: Path
    wrench: pd.DataFrame
    tool_pose: pd.DataFrame
    grasp_pose: pd.DataFrame
    joint_states: pd.DataFrame
    paths: list[tuple[float, pd.DataFrame]]
    events: pd.DataFrame
    topics: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    skipped_messages: int = 0
    wrench_topic: str = ""
    damage: str = ""
    wrench_undecoded: int = 0

    @property
    def start_time_s(self) -> float:
        """Earliest stamp of any wrench, pose or joint-state message, else of any event [s] (NaN if empty)."""
        tables = (self.wrench, self.tool_pose, self.grasp_pose, self.joint_states)
        vals = [float(df["t_s"].min()) for df in tables if len(df)]
        if not vals and len(self.events):
            vals = [float(self.events["t_s"].min())]
        return min(vals) if vals else float("nan")

    def parsed_events(self) -> list[tuple[float, Event]]:
        """Events as (t_s, :class:`Event`) pairs, in time order."""
        return [
            (float(t), parse_event(x)) for t, x in zip(self.events["t_s"], self.events["text"], strict=True)
        ]


def _empty(columns: Sequence[str]) -> pd.DataFrame:
    return pd.DataFrame({c: pd.Series(dtype=object if c in ("frame_id", "text") else float) for c in columns})


_BY_TYPE_TOPICS = (WRENCH_TOPIC, JOINT_STATES_TOPIC, PLAN_TOPIC, EVENTS_TOPIC)
_KINDS = {
    short_type_name(WRENCH_TYPE): "wrench",
    short_type_name(POSE_TYPE): "pose",
    short_type_name(JOINT_STATE_TYPE): "joints",
    short_type_name(PATH_TYPE): "plan",
    short_type_name(STRING_TYPE): "events",
}
DECODE_BATCH = 16_384
"""A kept channel's raw messages are decoded once this many have come (a DataFrame per few messages would
cost more than the decoding), and at the end."""
LIST_CAP = 5
"""A message lists at most this many names, then how many more."""


def capped(names: Sequence[str], cap: int = LIST_CAP, sep: str = ", ") -> str:
    """``names`` joined by ``sep``, the first ``cap`` of them and then "and N more"."""
    head = sep.join(names[:cap])
    return head if len(names) <= cap else f"{head} and {len(names) - cap} more"


@dataclass
class _Decoded:
    """What one kept channel decoded to, batch by batch (``parts``), and how many messages failed."""

    topic: str
    schema_name: str
    kind: str
    parts: list[Any] = field(default_factory=list)
    skipped: int = 0
    received: int = 0
    pending: RawChannel | None = None
    cid: int = -1
    rows: int = 0
    order: InOrder = field(default_factory=InOrder)


BatchHandler = Callable[[int, str, str, pd.DataFrame], None]
"""Called by :func:`stream_log` with (a kept channel's id, its topic, its kind: "wrench", "pose", "joints"
or "events", decoded rows in time order)."""


class _Collector:
    """The :class:`~branchbench.io.mcap_records.RecordSink` of :func:`read_log`: decodes each batch of a
    kept channel as it comes (the raw bytes are dropped after it), so that memory holds the decoded tables,
    never the file."""

    def __init__(self, wanted: set[str] | None, on_batch: BatchHandler | None = None) -> None:
        self.wanted = wanted
        self.on_batch = on_batch
        # Types read_log may find by type when their standard topic is absent (a bag from another driver).
        self.wanted_types = {short_type_name(TOPIC_TYPES[t]) for t in wanted or () if t in _BY_TYPE_TOPICS}
        self.topics: dict[str, str] = {}
        self.decoded: dict[int, _Decoded] = {}
        self.meta: dict[str, dict[str, str]] = {}

    def channel(self, cid: int, ch: RawChannel) -> bool:
        self.topics.setdefault(ch.topic, ch.schema_name)
        kind = _KINDS.get(short_type_name(ch.schema_name))
        # Viewer topics (/tf, markers, the URDF) are never decoded here: their payloads are not kept.
        if kind is None or ch.topic in VIEWER_TOPIC_TYPES:
            return False
        wanted = self.wanted
        by_type = wanted is None or short_type_name(ch.schema_name) in self.wanted_types
        if not (by_type or (wanted is not None and ch.topic in wanted)):
            return False
        self.decoded[cid] = _Decoded(ch.topic, ch.schema_name, kind, cid=cid)
        return True

    def messages(self, cid: int, ch: RawChannel) -> None:
        d = self.decoded[cid]
        d.received += len(ch.datas)
        if d.pending is None:
            d.pending = RawChannel(
                ch.topic, ch.schema_name, ch.schema_encoding, ch.schema_data, ch.message_encoding
            )
        d.pending.log_ns.extend(ch.log_ns)
        d.pending.datas.extend(ch.datas)
        if len(d.pending.datas) >= DECODE_BATCH:
            self._decode(d)

    def finish(self) -> None:
        """Decode what is still pending (after the scan), and hand on the rows held back for order."""
        for d in self.decoded.values():
            self._decode(d)
            if self.on_batch is not None and d.kind != "plan":
                self._hand_on(d, d.order.flush())

    def _decode(self, d: _Decoded) -> None:
        ch, d.pending = d.pending, None
        if ch is None or not ch.datas:
            return
        skipped = [0]
        if d.kind == "wrench":
            part = decode_stamped(ch, 6, WRENCH_COLUMNS[1:-1], skipped)
        elif d.kind == "pose":
            part = decode_stamped(ch, 7, POSE_COLUMNS[1:-1], skipped)
        elif d.kind == "joints":
            part = decode_joint_states(ch, skipped)
        elif d.kind == "plan":
            part = None
            d.parts.extend(decode_paths(ch, skipped))
        else:
            part = decode_events(ch, skipped)
        d.skipped += skipped[0]
        if part is not None:
            d.rows += len(part)
            if self.on_batch is None:
                d.parts.append(part)
            else:
                self._hand_on(d, d.order.push(part))

    def _hand_on(self, d: _Decoded, rows: pd.DataFrame | None) -> None:
        if rows is not None and len(rows) and self.on_batch is not None:
            self.on_batch(d.cid, d.topic, d.kind, rows)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self.meta[name] = values

    def pick(self, topic: str, type_name: str, by_type: bool) -> _Decoded | None:
        """The channel on ``topic`` with ``type_name``; else, when ``by_type``, the only channel of that
        type (never a viewer topic: /robot_description is a String but not the events)."""
        want = short_type_name(type_name)
        same = [d for d in self.decoded.values() if short_type_name(d.schema_name) == want]
        for d in same:
            if d.topic == topic:
                return d
        return same[0] if by_type and len(same) == 1 else None

    def pick_wrench(self, topic: str | None, path: Path) -> _Decoded | None:
        """The wrench channel: ``topic`` when given (strictly); else :data:`WRENCH_TOPIC`, else the only
        WrenchStamped channel. Several WrenchStamped channels and none of them the default: refused."""
        exact = self.pick(topic or WRENCH_TOPIC, WRENCH_TYPE, by_type=False)
        if exact is not None or topic is not None:
            return exact
        want = short_type_name(WRENCH_TYPE)
        same = sorted({t for t, s in self.topics.items() if short_type_name(s) == want})
        if len(same) > 1:
            raise AmbiguousInputError(
                f"{path}: {len(same)} WrenchStamped topics ({capped(same)}) and none is {WRENCH_TOPIC}; "
                "choose one with --wrench-topic"
            )
        return self.pick(same[0], WRENCH_TYPE, by_type=False) if same else None


_WRENCH_TOPIC_CHOICE: contextvars.ContextVar[str | None] = contextvars.ContextVar("wrench", default=None)


@contextlib.contextmanager
def wrench_topic_choice(topic: str | None) -> Iterator[None]:
    """Within the block, :func:`read_log` calls that name no ``wrench_topic`` use ``topic`` (None: the
    default rule). The report scopes its ``--wrench-topic`` this way, so that every reader of a bag in one
    report (rows, figures) takes the force from the same topic."""
    token = _WRENCH_TOPIC_CHOICE.set(topic)
    try:
        yield
    finally:
        _WRENCH_TOPIC_CHOICE.reset(token)


def _table(d: _Decoded | None, columns: Sequence[str]) -> pd.DataFrame:
    """The channel's batches as one table sorted by ``t_s`` (an empty one of ``columns`` when none)."""
    parts = [p for p in d.parts if len(p)] if d is not None else []
    if not parts:
        return _empty(columns) if columns else pd.DataFrame({"t_s": np.empty(0)})
    df = pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]
    return df.sort_values("t_s", kind="stable").reset_index(drop=True)


def _check_mcap(path: Path) -> None:
    """Refuse a file that is missing, unreadable or not an MCAP file.

    Raises:
        InputFileError: as above.
    """
    if not path.is_file():
        raise InputFileError(f"{path}: MCAP file not found")
    try:
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as err:
        raise InputFileError(f"{path}: cannot read: {err}") from None
    if head != MCAP_MAGIC:
        raise InputFileError(f"{path}: not an MCAP file (bad magic bytes)")


def read_log(
    path: str | Path,
    topics: Iterable[str] | None = None,
    *,
    wrench_topic: str | None = None,
    tool_pose_topic: str = TOOL_POSE_TOPIC,
    grasp_pose_topic: str = GRASP_POSE_TOPIC,
) -> TrialRecord:
    """Read a trial log (or any ROS 2 MCAP bag with these topics and types) into DataFrames.

    A topic that is absent gives an empty table. When the joint-state, plan or event topic has another
    name but exactly one channel of its type exists (a bag from another driver), that channel is used.

    The wrench (the force every verdict rests on) is never guessed: ``wrench_topic`` when given, else
    :data:`WRENCH_TOPIC`, else the bag's only WrenchStamped topic; a bag with several WrenchStamped topics
    (raw and filtered, say) and none of them the default raises :class:`AmbiguousInputError`.

    The file is streamed (:func:`branchbench.io.mcap_records.scan_file`): memory holds the decoded tables
    of the kept topics and one chunk, whatever the file's size.

    Args:
        path: The ``.mcap`` file.
        topics: Decode only these topic names (the others stay empty); None: all.
        wrench_topic: Topic of the WrenchStamped messages (None: the rule above).
        tool_pose_topic: Topic of the tool0 PoseStamped messages.
        grasp_pose_topic: Topic of the grasp-point PoseStamped messages.

    Returns:
        The record; ``truncated`` is set (and ``damage`` says why) when the file ends early or is damaged.

    Raises:
        InputFileError: missing or unreadable file, or not an MCAP file.
        AmbiguousInputError: several WrenchStamped topics and no rule to choose (see above).
    """
    path = Path(path)
    book, damage, too_large, picked = _scan(path, topics, wrench_topic, tool_pose_topic, grasp_pose_topic)
    wrench_d, plan_d = picked["wrench"], picked["plan"]
    wrench = _table(wrench_d, WRENCH_COLUMNS)
    paths = sorted(plan_d.parts, key=lambda item: item[0]) if plan_d is not None else []
    return TrialRecord(
        path=path,
        wrench=wrench,
        tool_pose=_table(picked["tool_pose"], POSE_COLUMNS),
        grasp_pose=_table(picked["grasp_pose"], POSE_COLUMNS),
        joint_states=_table(picked["joint_states"], ()),
        paths=paths,
        events=_table(picked["events"], EVENT_COLUMNS),
        topics=book.topics,
        metadata=book.meta,
        truncated=bool(damage),
        skipped_messages=sum(d.skipped for d in picked.values() if d is not None) + too_large,
        wrench_topic=wrench_d.topic if wrench_d is not None and len(wrench) else "",
        damage=damage,
        wrench_undecoded=wrench_d.skipped if wrench_d is not None else 0,
    )


def _scan(
    path: Path,
    topics: Iterable[str] | None,
    wrench_topic: str | None,
    tool_pose_topic: str,
    grasp_pose_topic: str,
    on_batch: BatchHandler | None = None,
) -> tuple[_Collector, str, int, dict[str, _Decoded | None]]:
    """Scan ``path``: (the collector, the damage, messages too large, the channel picked per role)."""
    wrench_topic = wrench_topic if wrench_topic is not None else _WRENCH_TOPIC_CHOICE.get()
    _check_mcap(path)
    wanted = None if topics is None else set(topics) | ({wrench_topic} if wrench_topic else set())
    book = _Collector(wanted, on_batch)
    try:
        damage, too_large = scan_file(path, book)
        book.finish()
    except OSError as err:
        raise InputFileError(f"{path}: cannot read: {err}") from None
    want_wrench = wanted is None or WRENCH_TOPIC in wanted or wrench_topic is not None
    picked = {
        "wrench": book.pick_wrench(wrench_topic, path) if want_wrench else None,
        "tool_pose": book.pick(tool_pose_topic, POSE_TYPE, False),
        "grasp_pose": book.pick(grasp_pose_topic, POSE_TYPE, False),
        "joint_states": book.pick(JOINT_STATES_TOPIC, JOINT_STATE_TYPE, True),
        "plan": book.pick(PLAN_TOPIC, PATH_TYPE, True),
        "events": book.pick(EVENTS_TOPIC, STRING_TYPE, True),
    }
    return book, damage, too_large, picked


@dataclass(frozen=True)
class StreamedLog:
    """What :func:`stream_log` found besides the rows it handed on (see :class:`TrialRecord`).

    Attributes:
        picked: The channel id per role ("wrench", "tool_pose", "grasp_pose", "joint_states", "events")
            that :func:`read_log` would read that table from; a role without a channel is absent.
        rows: Decoded rows per role in ``picked`` (the length of :func:`read_log`'s table).
        late: Rows of the picked channels handed on out of time order (stamped earlier than a row handed on
            before them, by more than :data:`branchbench.io.in_order.HOLD_ROWS` rows); 0: the order of
            every picked channel is :func:`read_log`'s.
    """

    path: Path
    picked: dict[str, int]
    rows: dict[str, int]
    late: int
    topics: dict[str, str]
    metadata: dict[str, dict[str, str]]
    truncated: bool
    skipped_messages: int
    wrench_topic: str
    damage: str
    wrench_undecoded: int


def stream_log(
    path: str | Path,
    topics: Iterable[str],
    on_batch: BatchHandler,
    *,
    wrench_topic: str | None = None,
    tool_pose_topic: str = TOOL_POSE_TOPIC,
    grasp_pose_topic: str = GRASP_POSE_TOPIC,
) -> StreamedLog:
    """Read a log as :func:`read_log` does, but hand each kept channel's decoded rows to ``on_batch`` in
    time order (:class:`branchbench.io.in_order.InOrder`) instead of keeping them: memory holds one chunk
    and a few batches per channel, whatever the number of messages. Plans (/plan) are not handed on.

    ``on_batch`` sees every kept channel, also those no role picks (a second WrenchStamped topic, say);
    only at the end does :attr:`StreamedLog.picked` say which channel is which table.

    Raises:
        InputFileError, AmbiguousInputError: as :func:`read_log`.
    """
    path = Path(path)
    book, damage, too_large, found = _scan(
        path, topics, wrench_topic, tool_pose_topic, grasp_pose_topic, on_batch
    )
    picked = {role: d for role, d in found.items() if d is not None and role != "plan"}
    wrench_d = found["wrench"]
    return StreamedLog(
        path=path,
        picked={role: d.cid for role, d in picked.items()},
        rows={role: d.rows for role, d in picked.items()},
        late=sum(d.order.late for d in picked.values()),
        topics=book.topics,
        metadata=book.meta,
        truncated=bool(damage),
        skipped_messages=sum(d.skipped for d in found.values() if d is not None) + too_large,
        wrench_topic=wrench_d.topic if wrench_d is not None and wrench_d.rows else "",
        damage=damage,
        wrench_undecoded=wrench_d.skipped if wrench_d is not None else 0,
    )


__all__ = [
    "LIST_CAP",
    "BatchHandler",
    "StreamedLog",
    "TrialRecord",
    "capped",
    "read_log",
    "stream_log",
    "wrench_topic_choice",
]
