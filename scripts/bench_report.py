"""Benchmark ``branchbench report``'s peak memory on a 1 GB bag, beside a small bag of the same trial.

Four bags, in a temporary directory under /tmp that is deleted after. Three of one 60 s trial (/wrench
and /grasp_pose at 500 Hz, an outcome event):

- ``small``: the trial alone (about 6 MB);
- ``camera``: the trial plus 1 GiB of 1 MiB messages on a /camera topic the report does not read;
- ``sparse``: the trial after a 1 GiB attachment record that is a hole in the file (no disk used);

and ``samples``: 1 GiB of the topics the report reads, /wrench and /grasp_pose at 500 Hz and /joint_states
(the six arm joints) at 125 Hz, about 1.9 hours of one trial, about 7.8 million messages. Its records are
written with numpy from one template message per topic (:func:`write_samples_bag`), unchunked.

Each ``report`` runs in a fresh process (``python -m branchbench report BAGDIR --out ...``); its peak
resident memory is that process's ``ru_maxrss``. ``--peer DIR`` also runs the code of another checkout (say
``git worktree add /tmp/rel-main main``) through PYTHONPATH, side by side. Prints the median of
``--repeats`` runs per bag and code, and the ratio of each bag's peak to the small bag's.

Run: .venv/bin/python scripts/bench_report.py [--repeats 3] [--size-gib 1] [--peer /tmp/rel-main]
[--kinds small,camera,sparse,samples]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from branchbench.io.mcap_records import MCAP_MAGIC
from branchbench.io.msgdefs import msgdef
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATE_TYPE,
    JOINT_STATES_TOPIC,
    POSE_TYPE,
    STRING_TYPE,
    WRENCH_TOPIC,
    WRENCH_TYPE,
)
from branchbench.sim.kinematics import ARM_JOINTS

RATE_HZ = 500.0
SECONDS = 60.0
BLOB = 2**20  # one /camera message [bytes]
JOINT_EVERY = 4  # /joint_states at RATE_HZ / JOINT_EVERY in the samples bag
BLOCK = 65_536  # ticks written at once by write_samples_bag
START_M = np.array([0.66, 0.05, 0.60])
GOAL_M = np.array([0.52, 0.03, 0.70])


def _stamped(t: float, frame: str, values: np.ndarray) -> bytes:
    """A WrenchStamped or PoseStamped in little-endian CDR: the stamp, the frame, then the doubles."""
    name = frame.encode() + b"\x00"
    body = struct.pack("<iII", int(t), int(round((t - int(t)) * 1e9)), len(name)) + name
    body += b"\x00" * (-len(body) % 8)
    return b"\x00\x01\x00\x00" + body + values.astype("<f8").tobytes()


def _string(text: str) -> bytes:
    data = text.encode() + b"\x00"
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(data)) + data


def _cdr_string(text: str, body: bytes) -> bytes:
    """``body`` with a CDR string appended (aligned to 4 from the payload start, after the 4-byte
    encapsulation header)."""
    data = text.encode() + b"\x00"
    return body + b"\x00" * (-len(body) % 4) + struct.pack("<I", len(data)) + data


def _joint_state(names: tuple[str, ...]) -> tuple[bytes, list[int]]:
    """A JointState template in CDR (stamp 0, no frame) and the offsets of its position, velocity and
    effort doubles in the message."""
    body = _cdr_string("", struct.pack("<iI", 0, 0))
    body += b"\x00" * (-len(body) % 4) + struct.pack("<I", len(names))
    for name in names:
        body = _cdr_string(name, body)
    offsets = []
    for _ in range(3):
        body += b"\x00" * (-len(body) % 4) + struct.pack("<I", len(names))
        body += b"\x00" * (-len(body) % 8)
        offsets.append(4 + len(body))
        body += bytes(8 * len(names))
    return b"\x00\x01\x00\x00" + body, offsets


_MSG_HEAD = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)


def _messages(cid: int, template: bytes, ns: np.ndarray, blocks: list[tuple[int, np.ndarray]]) -> bytes:
    """Message records of channel ``cid``: ``template`` with the stamp ``ns`` [ns] and the doubles of each
    (offset, values (n, k)) of ``blocks`` written in."""
    n, length = len(ns), len(template)
    head = np.zeros(n, _MSG_HEAD)
    head["op"], head["len"], head["ch"] = 0x05, 22 + length, cid
    head["seq"], head["log"], head["pub"] = np.arange(n) % 2**32, ns, ns
    data = np.tile(np.frombuffer(template, np.uint8), (n, 1))
    data[:, 4:8] = (ns // 10**9).astype("<i4").view(np.uint8).reshape(n, 4)
    data[:, 8:12] = (ns % 10**9).astype("<u4").view(np.uint8).reshape(n, 4)
    for off, v in blocks:
        data[:, off : off + 8 * v.shape[1]] = np.ascontiguousarray(v, dtype="<f8").view(np.uint8)
    return np.hstack([head.view(np.uint8).reshape(n, _MSG_HEAD.itemsize), data]).tobytes()


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _mcap_string(text: str) -> bytes:
    return struct.pack("<I", len(text.encode())) + text.encode()


def write_samples_bag(path: Path, size: int) -> int:
    """The ``samples`` bag of about ``size`` bytes (see the module docstring); returns its message count."""
    wrench_t = _stamped(0.0, "tool0", np.zeros(6))
    pose_t = _stamped(0.0, "base_link", np.zeros(7))
    joint_t, joint_off = _joint_state(ARM_JOINTS)
    head = _MSG_HEAD.itemsize
    per_tick = len(wrench_t) + len(pose_t) + 2 * head + (len(joint_t) + head) / JOINT_EVERY  # [bytes]
    n = int(size // per_tick) // BLOCK * BLOCK
    types = [
        (WRENCH_TOPIC, WRENCH_TYPE),
        (GRASP_POSE_TOPIC, POSE_TYPE),
        (JOINT_STATES_TOPIC, JOINT_STATE_TYPE),
    ]
    types.append((EVENTS_TOPIC, STRING_TYPE))
    q_down = np.array([0.0, 0.70710678, 0.0, 0.70710678])
    with path.open("wb") as fh:
        fh.write(MCAP_MAGIC + _record(0x01, _mcap_string("ros2") + _mcap_string("bench_report")))
        for k, (topic, type_name) in enumerate(types, start=1):
            data = msgdef(type_name).encode()
            schema = struct.pack("<H", k) + _mcap_string(type_name) + _mcap_string("ros2msg")
            fh.write(_record(0x03, schema + struct.pack("<I", len(data)) + data))
            channel = struct.pack("<HH", k, k) + _mcap_string(topic) + _mcap_string("cdr")
            fh.write(_record(0x04, channel + struct.pack("<I", 0)))
        for lo in range(0, n, BLOCK):
            i = np.arange(lo, lo + BLOCK)
            ns, s = i * int(1e9 / RATE_HZ), (i / (n - 1))[:, None]
            f = np.column_stack([30.0 * s[:, 0], 5.0 * np.sin(i / RATE_HZ), np.zeros((BLOCK, 4))])
            p = np.column_stack([START_M + s * (GOAL_M - START_M), np.tile(q_down, (BLOCK, 1))])
            fh.write(_messages(1, wrench_t, ns, [(len(wrench_t) - 48, f)]))
            fh.write(_messages(2, pose_t, ns, [(len(pose_t) - 56, p)]))
            j = i % JOINT_EVERY == 0
            q = np.tile(0.1 * np.sin(i[j] / RATE_HZ / 60.0)[:, None], (1, len(ARM_JOINTS)))
            fh.write(_messages(3, joint_t, ns[j], [(off, q) for off in joint_off]))
        end = int(n * 1e9 / RATE_HZ)
        fh.write(_record(0x05, struct.pack("<HIQQ", 4, 0, end, end) + _string("outcome: success")))
        fh.write(
            _record(0x0F, struct.pack("<I", 0)) + _record(0x02, struct.pack("<QQI", 0, 0, 0)) + MCAP_MAGIC
        )
    return 2 * n + n // JOINT_EVERY + 1


def write_bag(path: Path, kind: str, size: int) -> None:
    """A bag of one trial (see the module docstring); ``kind``: small, camera or sparse."""
    n = int(SECONDS * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    goal = np.array([0.52, 0.03, 0.70])
    p = np.array([0.66, 0.05, 0.60]) + (t / t[-1])[:, None] * (goal - [0.66, 0.05, 0.60])
    f = np.stack([30.0 * t / t[-1], 5.0 * np.sin(t), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)], 1)
    with path.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start()
        if kind == "sparse":  # an attachment record whose body is a hole
            fh.write(struct.pack("<BQ", 0x09, size))
            fh.seek(size, os.SEEK_CUR)
        ws = w.register_channel(
            WRENCH_TOPIC, "cdr", w.register_schema(WRENCH_TYPE, "ros2msg", msgdef(WRENCH_TYPE).encode())
        )
        ps = w.register_channel(
            GRASP_POSE_TOPIC, "cdr", w.register_schema(POSE_TYPE, "ros2msg", msgdef(POSE_TYPE).encode())
        )
        es = w.register_channel(
            EVENTS_TOPIC, "cdr", w.register_schema(STRING_TYPE, "ros2msg", msgdef(STRING_TYPE).encode())
        )
        cam = w.register_channel(
            "/camera", "cdr", w.register_schema("bench/msg/Blob", "ros2msg", b"uint8[] data")
        )
        blob = b"\x00\x01\x00\x00" + struct.pack("<I", BLOB - 8) + bytes(BLOB - 8)
        n_blobs = size // BLOB if kind == "camera" else 0
        every = max(1, n // max(n_blobs, 1))
        q = np.array([0.0, 0.70710678, 0.0, 0.70710678])
        for i in range(n):
            ns = int(round(t[i] * 1e9))
            w.add_message(ws, log_time=ns, data=_stamped(t[i], "tool0", f[i]), publish_time=ns)
            w.add_message(ps, log_time=ns, data=_stamped(t[i], "base_link", np.r_[p[i], q]), publish_time=ns)
            if n_blobs and i % every == 0 and i // every < n_blobs:
                w.add_message(cam, log_time=ns, data=blob, publish_time=ns)
        end = int(SECONDS * 1e9)
        w.add_message(es, log_time=end, data=_string("outcome: success"), publish_time=end)
        w.finish()


_RUN = """
import resource, subprocess, sys
subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)
print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def peak_rss_mib(bag_dir: Path, out: Path, pythonpath: str | None) -> tuple[float, float]:
    """(peak resident memory [MiB], wall time [s]) of one ``report`` in a fresh process."""
    env = dict(os.environ)
    if pythonpath:  # another checkout's code, read only: no __pycache__ written into it
        env["PYTHONPATH"], env["PYTHONDONTWRITEBYTECODE"] = pythonpath, "1"
    cmd = [
        sys.executable,
        "-c",
        _RUN,
        sys.executable,
        "-m",
        "branchbench",
        "report",
        str(bag_dir),
        "--out",
        str(out),
    ]
    start = time.perf_counter()
    # cwd: not a checkout (``python -m`` puts the working directory first on sys.path)
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, cwd=out.parent)
    wall = time.perf_counter() - start
    if res.returncode != 0:
        raise SystemExit(f"report failed on {bag_dir}: {res.stderr.strip()[-400:]}")
    return int(res.stdout.split()[-1]) / 1024, wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--size-gib", type=float, default=1.0, help="Size of the camera and sparse bags [GiB].")
    ap.add_argument("--peer", type=Path, default=None, help="Another checkout to run side by side.")
    ap.add_argument("--kinds", default="small,camera,sparse,samples", help="Bags to run, comma-separated.")
    args = ap.parse_args()
    kinds = [k for k in args.kinds.split(",") if k]
    size = int(args.size_gib * 2**30)
    codes = {"this checkout": None} | ({f"peer {args.peer}": str(args.peer)} if args.peer else {})
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {platform.processor() or platform.machine()}")
    with tempfile.TemporaryDirectory(dir="/tmp", prefix="bench-report-") as tmp:
        bags = {}
        for kind in ["small", *[k for k in kinds if k != "small"]]:
            d = Path(tmp) / kind
            d.mkdir()
            bag = d / "force-aware-s1-t0.mcap"
            messages = write_samples_bag(bag, size) if kind == "samples" else None
            if kind != "samples":
                write_bag(bag, kind, size)
            bags[kind] = d
            count = f", {messages} messages" if messages else ""
            print(f"{kind}: {bag.stat().st_size / 2**20:.0f} MiB{count}", flush=True)
        med_by_code: dict[str, dict[str, float]] = {}
        for code, pythonpath in codes.items():
            med = med_by_code[code] = {}
            for kind, d in bags.items():
                runs = [peak_rss_mib(d, Path(tmp) / "out", pythonpath) for _ in range(args.repeats)]
                med[kind] = statistics.median(r[0] for r in runs)
                wall = statistics.median(r[1] for r in runs)
                ratio = med[kind] / med["small"]
                print(
                    f"{code}: {kind}: peak RSS {med[kind]:.0f} MiB ({ratio:.2f} x small), {wall:.1f} s "
                    f"(runs: {', '.join(f'{r[0]:.0f}' for r in runs)} MiB)",
                    flush=True,
                )
        if len(med_by_code) == 2:
            (a, ma), (b, mb) = med_by_code.items()
            for kind in bags:
                print(f"{kind}: {a} {ma[kind]:.0f} MiB, {b} {mb[kind]:.0f} MiB: {ma[kind] / mb[kind]:.2f} x")


if __name__ == "__main__":
    main()
