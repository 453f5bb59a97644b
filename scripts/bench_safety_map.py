"""Benchmark the geometric model and safety map (not a test): wall time, solves/s, lookup time.

Targets (issue 2, 2-core machine): 200-sample map <= 1 s, dense map of 10,000 end-points <= 10 s on its
first build (cached after), lookup <= 50 us per point. Issue 18 halved the cold dense-map build by running
the NLP compiled to C (branchbench.model.compiled_nlp) and classifying the zones a block at a time: the
cold build is measured side by side with its peer, the same build in CasADi's virtual machine
(BRANCHBENCH_COMPILE=0), and the ratio printed. The compiled library goes to the user cache
($BRANCHBENCH_CACHE_DIR, else the platform's).

    .venv/bin/python scripts/bench_safety_map.py [--config configs/paper.toml] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from branchbench.config.load import load_config
from branchbench.config.overrides import with_default_cache
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import SafetyMap, build_dense_map, sample_safety_map

RESULTS = Path("results")  # unused by the cache now (the user cache), kept for with_default_cache's signature


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/paper.toml")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cfg = with_default_cache(load_config(args.config), RESULTS)
    model = BranchModel(cfg.model)
    L = cfg.branch.grasp_arc_length_m
    model.solve(0.3, 0.8, L)  # build the solvers once (not timed: build once, then solve)
    os.environ["BRANCHBENCH_COMPILE"] = "0"  # the peer: the same NLP in CasADi's virtual machine
    vm_model = BranchModel(cfg.model)
    vm_model.solve(0.3, 0.8, L)
    os.environ.pop("BRANCHBENCH_COMPILE")

    dense_t, vm_t = [], []
    for _ in range(args.repeats):  # interleaved, so that a change of the machine's load hits both
        t0 = time.perf_counter()
        dense = build_dense_map(model)
        dense_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        vm_dense = build_dense_map(vm_model)
        vm_t.append(time.perf_counter() - t0)
    same = np.array_equal(dense.zones, vm_dense.zones) and np.array_equal(
        dense.force_hat, vm_dense.force_hat, equal_nan=True
    )
    n_nodes = dense.zones.size
    n_reach = int((np.add.outer(dense.r_hat**2, dense.z_hat**2) <= 1.0).sum())

    sample_t = []
    n = cfg.safety_map.samples
    for seed in range(args.repeats * 2):
        t0 = time.perf_counter()
        sample_safety_map(model, dense, L, n, np.random.default_rng(seed), seed)
        sample_t.append(time.perf_counter() - t0)

    smap = SafetyMap(dense, np.array(cfg.scene.branch_base_in_base_m), L)
    rng = np.random.default_rng(0)
    pts = np.array(cfg.scene.branch_base_in_base_m) + rng.uniform(-L, L, size=(10_000, 3))
    scalar = []
    for _ in range(5):
        t0 = time.perf_counter()
        for p in pts:
            smap.zone_code(p)
        scalar.append((time.perf_counter() - t0) / len(pts))
    one = []
    for _ in range(5):
        t0 = time.perf_counter()
        for p in pts[:2000]:
            smap.zone_of(p[None])
        one.append((time.perf_counter() - t0) / 2000)
    vec = []
    for _ in range(5):
        t0 = time.perf_counter()
        smap.zone_of(pts)
        vec.append((time.perf_counter() - t0) / len(pts))

    med = statistics.median
    print(f"machine: {os.cpu_count()} cores; config {args.config}; medians of {args.repeats}+ runs")
    print(f"{'item':44s} {'median':>12s} {'target':>10s}")
    print(
        f"{'dense map build (' + str(n_nodes) + ' nodes, ' + str(n_reach) + ' solved)':44s} "
        f"{med(dense_t):10.2f} s {'<= 10 s':>10s}   ({n_reach / med(dense_t):,.0f} end-points/s)"
    )
    print(
        f"{'  peer: same build, virtual machine':44s} {med(vm_t):10.2f} s {'':>10s}   "
        f"(compiled is {med(vm_t) / med(dense_t):.2f}x faster; maps bitwise equal: {same})"
    )
    print(
        f"{str(n) + '-sample map':44s} {med(sample_t):10.3f} s {'<= 1 s':>10s}   "
        f"({n / med(sample_t):,.0f} end-points/s)"
    )
    print(f"{'lookup, scalar zone_code':44s} {med(scalar) * 1e6:9.2f} us {'<= 50 us':>10s}")
    print(f"{'lookup, zone_of one point':44s} {med(one) * 1e6:9.2f} us {'<= 50 us':>10s}")
    print(f"{'lookup, zone_of 10,000 points (per point)':44s} {med(vec) * 1e6:9.3f} us {'<= 50 us':>10s}")


if __name__ == "__main__":
    main()
