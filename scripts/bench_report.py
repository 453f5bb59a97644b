"""Benchmark ``branchbench report``'s peak memory on a 1 GB bag, beside a small bag of the same trial.

Three bags of one 60 s trial (/wrench and /grasp_pose at 500 Hz, an outcome event), in a temporary
directory under /tmp that is deleted after:

- ``small``: the trial alone (about 6 MB);
- ``camera``: the trial plus 1 GiB of 1 MiB messages on a /camera topic the report does not read;
- ``sparse``: the trial after a 1 GiB attachment record that is a hole in the file (no disk used).

Each ``report`` runs in a fresh process (``python -m branchbench report BAGDIR --out ...``); its peak
resident memory is that process's ``ru_maxrss``. ``--peer DIR`` also runs the code of another checkout (say
``git worktree add /tmp/rel-main main``) through PYTHONPATH, side by side. Prints the median of
``--repeats`` runs per bag and code, and the ratio of each bag's peak to the small bag's.

Run: .venv/bin/python scripts/bench_report.py [--repeats 3] [--size-gib 1] [--peer /tmp/rel-main]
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

from branchbench.io.msgdefs import msgdef
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    POSE_TYPE,
    STRING_TYPE,
    WRENCH_TOPIC,
    WRENCH_TYPE,
)

RATE_HZ = 500.0
SECONDS = 60.0
BLOB = 2**20  # one /camera message [bytes]


def _stamped(t: float, frame: str, values: np.ndarray) -> bytes:
    """A WrenchStamped or PoseStamped in little-endian CDR: the stamp, the frame, then the doubles."""
    name = frame.encode() + b"\x00"
    body = struct.pack("<iII", int(t), int(round((t - int(t)) * 1e9)), len(name)) + name
    body += b"\x00" * (-len(body) % 8)
    return b"\x00\x01\x00\x00" + body + values.astype("<f8").tobytes()


def _string(text: str) -> bytes:
    data = text.encode() + b"\x00"
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(data)) + data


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
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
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
    args = ap.parse_args()
    size = int(args.size_gib * 2**30)
    codes = {"this checkout": None} | ({f"peer {args.peer}": str(args.peer)} if args.peer else {})
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {platform.processor() or platform.machine()}")
    with tempfile.TemporaryDirectory(dir="/tmp", prefix="bench-report-") as tmp:
        bags = {}
        for kind in ("small", "camera", "sparse"):
            d = Path(tmp) / kind
            d.mkdir()
            write_bag(d / "force-aware-s1-t0.mcap", kind, size)
            bags[kind] = d
            print(f"{kind}: {(d / 'force-aware-s1-t0.mcap').stat().st_size / 2**20:.0f} MiB")
        for code, pythonpath in codes.items():
            med = {}
            for kind, d in bags.items():
                runs = [peak_rss_mib(d, Path(tmp) / "out", pythonpath) for _ in range(args.repeats)]
                med[kind] = statistics.median(r[0] for r in runs)
                wall = statistics.median(r[1] for r in runs)
                ratio = med[kind] / med["small"]
                print(f"{code}: {kind}: peak RSS {med[kind]:.0f} MiB ({ratio:.2f} x small), {wall:.1f} s")


if __name__ == "__main__":
    main()
