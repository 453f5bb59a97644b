"""Benchmark the MCAP trial log: write and read a 60 s trial at 100 Hz (wrench, two poses, joint states).

Run: .venv/bin/python scripts/bench_log.py [--seconds 60] [--rate 100] [--repeats 5]
Prints the median of the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from branchbench import log
from branchbench.kinematics import ARM_JOINTS

JOINTS = list(ARM_JOINTS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="Simulated trial length [s].")
    ap.add_argument("--rate", type=float, default=100.0, help="Logging rate [Hz].")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = int(args.seconds * args.rate)
    t = np.arange(n) / args.rate
    f, tq, p = (rng.normal(size=(n, 3)) for _ in range(3))
    q = rng.normal(size=(n, 4))
    j = rng.normal(size=(n, 6))
    writes, reads = [], []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        for _ in range(args.repeats):
            start = time.perf_counter()
            with log.TrialLog(path) as lg:
                lg.write_wrenches(t, f, tq, "ft300_sensor")
                lg.write_poses(log.TOOL_POSE_TOPIC, t, p, q, "base_link")
                lg.write_poses(log.GRASP_POSE_TOPIC, t, p, q, "base_link")
                lg.write_joint_states(t, JOINTS, j, j, j)
            writes.append(time.perf_counter() - start)
            start = time.perf_counter()
            log.read_log(path)
            reads.append(time.perf_counter() - start)
        size = path.stat().st_size
    msgs = 4 * n
    w, r = statistics.median(writes), statistics.median(reads)
    print(f"{args.seconds:g} s at {args.rate:g} Hz, 4 topics: {msgs} messages, {size / 1e6:.2f} MB")
    print(f"write: {w * 1e3:.1f} ms ({w / msgs * 1e6:.2f} us/message), median of {args.repeats}")
    print(f"read:  {r * 1e3:.1f} ms ({r / msgs * 1e6:.2f} us/message), median of {args.repeats}")


if __name__ == "__main__":
    main()
