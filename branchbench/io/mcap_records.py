"""The MCAP record scanner behind the reader: streams a file's records (and those of its chunks) and hands
the raw CDR messages of the channels a :class:`RecordSink` keeps to it in batches, stopping cleanly at a
truncation or a damaged chunk, and saying which (:func:`scan_file` returns the damage in words).

Memory is bounded by design, whatever the file's size: records are read one at a time from the file (an
attachment or index is skipped, never read), a chunk is held only while its records are parsed, and
messages go to the sink at least every :data:`FLUSH_MESSAGES`. A chunk larger than :data:`MAX_CHUNK_BYTES`
(compressed or not) or a record larger than :data:`MAX_RECORD_BYTES` is where reading stops, named as such;
the writers of ROS 2 bags make chunks of a few MiB.

It parses the records itself (the mcap package only reads the bodies of the few schema, channel and
metadata records), so reading a trial costs one pass over the bytes. :func:`probe_mcap` tells from 8 bytes
whether a file can be an MCAP file at all.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Protocol

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_METADATA, _OP_DATA_END, _OP_FOOTER = (
    0x03,
    0x04,
    0x05,
    0x06,
    0x0C,
    0x0F,
    0x02,
)
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")

MAX_CHUNK_BYTES = 256 * 2**20
"""Largest chunk (compressed, and once decompressed) the scanner holds [bytes]."""
MAX_RECORD_BYTES = 64 * 2**20
"""Largest message, schema, channel or metadata record read [bytes]; a larger message is skipped, counted."""
FLUSH_MESSAGES = 65_536
"""Messages kept outside chunks are handed to the sink at least this often."""


@dataclass
class RawChannel:
    """One channel of the file, its schema, and the raw CDR messages of the current batch (log times [ns])."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    log_ns: list[int] = field(default_factory=list)
    datas: list[bytes] = field(default_factory=list)


class RecordSink(Protocol):
    """Where the scanner's findings go."""

    def channel(self, cid: int, ch: RawChannel) -> bool:
        """A new channel; True to keep its messages."""
        ...

    def messages(self, cid: int, ch: RawChannel) -> None:
        """A batch of a kept channel's messages (``ch.log_ns``, ``ch.datas``), cleared after the call."""
        ...

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """An MCAP metadata record."""
        ...


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _Damaged(Exception):
    """Reading stops here; the message says why (the reader's ``damage``)."""


class _Scan:
    """One pass over a file's records. ``skipped``: messages too large to read."""

    def __init__(self, sink: RecordSink) -> None:
        # Imported once per scan, not per record: mcap.records takes tens of ms to import.
        from mcap.data_stream import ReadDataStream
        from mcap.records import Channel, Metadata, Schema

        self.sink = sink
        self.schemas: dict[int, Any] = {}
        self.keep: dict[int, RawChannel | None] = {}
        self.pending: set[int] = set()
        self.n_pending = 0
        self.skipped = 0
        self._stream = ReadDataStream
        self._kinds: dict[int, Any] = {_OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_METADATA: Metadata}

    def _read(self, op: int, content: bytes) -> Any:
        return self._kinds[op].read(self._stream(io.BytesIO(content)))

    def flush(self) -> None:
        """Hand every pending batch to the sink."""
        for cid in sorted(self.pending):
            ch = self.keep[cid]
            assert ch is not None
            self.sink.messages(cid, ch)
            ch.log_ns.clear()
            ch.datas.clear()
        self.pending.clear()
        self.n_pending = 0

    def discard(self) -> None:
        """Drop the pending batches (the chunk they came from failed its CRC)."""
        for cid in self.pending:
            ch = self.keep[cid]
            assert ch is not None
            ch.log_ns.clear()
            ch.datas.clear()
        self.pending.clear()
        self.n_pending = 0

    def record(self, op: int, body: bytes | memoryview, at: int) -> None:
        """A schema, channel, message or metadata record (``at``: its offset, for messages)."""
        if op == _OP_MESSAGE:
            cid, _seq, log_time, _pub = _MSG.unpack_from(body, 0)
            ch = self.keep.get(cid)
            if ch is not None:
                ch.log_ns.append(log_time)
                ch.datas.append(bytes(body[22:]))
                self.pending.add(cid)
                self.n_pending += 1
        elif op == _OP_SCHEMA:
            s = self._read(op, bytes(body))
            self.schemas[s.id] = s
        elif op == _OP_CHANNEL:
            c = self._read(op, bytes(body))
            if c.id not in self.keep:
                s = self.schemas.get(c.schema_id)
                name, enc, data = (s.name, s.encoding, s.data) if s else ("", "", b"")
                ch = RawChannel(c.topic, name, enc, data, c.message_encoding)
                self.keep[c.id] = ch if self.sink.channel(c.id, ch) else None
        elif op == _OP_METADATA:
            m = self._read(op, bytes(body))
            self.sink.metadata(m.name, dict(m.metadata))

    def chunk(self, body: bytes, at: int) -> None:
        """Decompress a chunk, check its CRC and parse the records in it."""
        start, end, size, crc, n = _CHUNK_HEAD.unpack_from(body, 0)
        compression = bytes(body[_CHUNK_HEAD.size : _CHUNK_HEAD.size + n]).decode("utf-8")
        (length,) = struct.unpack_from("<Q", body, _CHUNK_HEAD.size + n)
        data_at = _CHUNK_HEAD.size + n + 8
        if data_at + length > len(body):
            raise _Damaged(f"damaged chunk at byte {at}: its records overrun the chunk")
        if size > MAX_CHUNK_BYTES:
            raise _Damaged(f"the chunk at byte {at} holds {size / 2**20:.0f} MiB, more than the reader holds")
        try:
            raw = _decompress(compression, body[data_at : data_at + length], size)
        except ValueError as err:
            raise _Damaged(f"unreadable chunk at byte {at}: {err}") from None
        except Exception as err:  # noqa: BLE001  (zstd/lz4 errors have no common base class)
            raise _Damaged(f"the chunk at byte {at} cannot be decompressed ({compression}: {err})") from None
        if crc and zlib.crc32(raw) != crc:
            raise _Damaged(f"CRC mismatch in the chunk at byte {at} (damaged data)")
        view, pos = memoryview(raw), 0
        while pos < len(raw):
            if pos + _REC.size > len(raw):
                raise _Damaged(f"damaged record inside the chunk at byte {at}")
            op, rec_len = _REC.unpack_from(view, pos)
            nxt = pos + _REC.size + rec_len
            if nxt > len(raw):
                raise _Damaged(f"damaged record inside the chunk at byte {at}")
            if op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL):
                self.record(op, view[pos + _REC.size : nxt], at)
            pos = nxt


def _scan_records(f: BinaryIO, size: int, scan: _Scan) -> str:
    """Walk the file's records from after the magic; returns the damage ("" for a complete file)."""
    pos = len(MCAP_MAGIC)
    f.seek(pos)
    while True:
        if pos == size:
            return "it ends without an end record (the writer did not finish)"
        head = f.read(_REC.size)
        if len(head) < _REC.size:
            return f"truncated inside the record header at byte {pos}"
        op, length = _REC.unpack(head)
        end = pos + _REC.size + length
        if end > size:
            return f"truncated: the record at byte {pos} ends past the end of the file"
        if op == 0:
            return f"invalid record (opcode 0x00) at byte {pos}"
        if op in (_OP_DATA_END, _OP_FOOTER):
            return ""
        wanted = op in (_OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL, _OP_METADATA, _OP_CHUNK)
        limit = MAX_CHUNK_BYTES if op == _OP_CHUNK else MAX_RECORD_BYTES
        if wanted and length > limit:
            if op != _OP_MESSAGE:
                return f"the record at byte {pos} is {length / 2**20:.0f} MiB, more than the reader holds"
            scan.skipped += 1
            wanted = False
        if not wanted:  # attachments, indexes, statistics, unknown records: skipped without reading
            f.seek(end)
        elif op == _OP_CHUNK:
            scan.flush()  # messages before the chunk go first
            try:
                scan.chunk(f.read(length), pos)
            except _Damaged as err:
                if str(err).startswith("CRC") or "decompress" in str(err) or "holds" in str(err):
                    scan.discard()
                scan.flush()
                return str(err)
            scan.flush()
        else:
            scan.record(op, f.read(length), pos)
            if scan.n_pending >= FLUSH_MESSAGES:
                scan.flush()
        pos = end


def scan_file(path: Path, sink: RecordSink) -> tuple[str, int]:
    """Stream the records of an MCAP file into ``sink``.

    Returns:
        (damage, skipped): why reading stopped early ("" when the file is complete: a DataEnd or Footer
        record was met), and how many messages were too large to read.

    Raises:
        OSError: the file cannot be read.
    """
    scan = _Scan(sink)
    with path.open("rb", buffering=2**20) as f:
        size = os.fstat(f.fileno()).st_size
        try:
            damage = _scan_records(f, size, scan)
        except (struct.error, ValueError, UnicodeDecodeError, KeyError) as err:
            damage = f"damaged record ({type(err).__name__}: {err})"
        scan.flush()
    return damage, scan.skipped


def probe_mcap(path: str | Path) -> str | None:
    """Why ``path`` cannot be an MCAP file ("zero bytes", "not an MCAP file", ...), or None if it starts
    like one. Reads 8 bytes: for skipping hopeless files before decoding anything."""
    path = Path(path)
    try:
        if not path.is_file():
            return "not a regular file"
        if path.stat().st_size == 0:
            return "zero bytes"
        with path.open("rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as err:
        return f"unreadable: {err.strerror or err}"
    return None if head == MCAP_MAGIC else "not an MCAP file"


__all__ = ["MCAP_MAGIC", "RawChannel", "RecordSink", "probe_mcap", "scan_file"]
