"""Benchmark the command line as a user meets it: whole processes, start-up and imports included.

Times, each as a subprocess, (a) ``branchbench --help``, (b) ``branchbench safety-map --samples 200 --out
NEW`` and (c) ``branchbench plan --out NEW/plan.json``, every run into a directory that does not exist yet,
on a warm user cache (``BRANCHBENCH_CACHE_DIR`` set to a temporary cache that one untimed run of each fills),
and prints the median and range of the repeats next to the targets (--help <= 0.5 s, issue 11; safety-map
and the first plan into a new directory <= 3 s on a warm cache, issue 18). Then (d) times the two
safety-map figures in this process (matplotlib already imported), the part of (b) that drawing costs.

``--vs CMD`` times the same commands of another installation (e.g. a checkout of the code before a change:
``--vs /path/to/other/.venv/bin/branchbench``) interleaved with this one's, A B A B ..., on the same cache
directory, and prints the ratio this / other pair by pair (median and range): the figure to compare, since
the machine's speed drifts.

    .venv/bin/python scripts/bench_cli.py [--repeats 5] [--config paper] [--vs OTHER_BRANCHBENCH]

Run it from the repository root (the in-process part (d) reuses results/cache). The machine is shared: the
script prints the 1-minute load average before and after, to read the numbers by.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path("results")  # the dense-map cache of the repository: results/cache

TARGETS_S = {"--help": 0.5, "safety-map --out NEW": 3.0, "plan --out NEW": 3.0}


def branchbench_command() -> list[str]:
    """The ``branchbench`` console script of this interpreter's environment (else ``python -m``)."""
    script = Path(sys.executable).with_name("branchbench")
    return [str(script)] if script.exists() else [sys.executable, "-m", "branchbench"]


def run_once(argv: list[str], env: dict[str, str]) -> float:
    """Wall time [s] of one run of ``argv``; raises if it fails."""
    start = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    return time.perf_counter() - start


def commands(cmd: list[str], config: str, out: Path) -> dict[str, list[str]]:
    """The timed command lines of one installation ``cmd``, writing into the new directory ``out``."""
    return {
        "--help": [*cmd, "--help"],
        "safety-map --out NEW": [
            *cmd,
            "safety-map",
            "--config",
            config,
            "--samples",
            "200",
            "--out",
            f"{out}",
        ],
        "plan --out NEW": [*cmd, "plan", "--config", config, "--out", str(out / "plan.json")],
    }


def report(name: str, times: list[float], peer: list[float] | None) -> None:
    med = statistics.median(times)
    target = TARGETS_S[name]
    verdict = "meets" if med <= target else "misses"
    line = (
        f"branchbench {name:<22} median {med:.2f} s (min {min(times):.2f}, max {max(times):.2f}, "
        f"n = {len(times)}); target <= {target:g} s: {verdict}"
    )
    if peer:
        ratios = [a / b for a, b in zip(times, peer, strict=True)]
        line += (
            f"; other {statistics.median(peer):.2f} s, ratio this/other {statistics.median(ratios):.2f} "
            f"({min(ratios):.2f}-{max(ratios):.2f})"
        )
    print(line)


def time_commands(
    installs: list[list[str]], config: str, repeats: int, root: Path
) -> dict[str, list[list[float]]]:
    """{command: [times of installation 0, of installation 1, ...]}: each run into a new directory under
    ``root``, installations interleaved, after one untimed run of each that warms the user cache."""
    env = {**os.environ, "BRANCHBENCH_CACHE_DIR": str(root / "cache")}
    names = list(TARGETS_S)
    for k, cmd in enumerate(installs):  # warm the cache (maps, compiled solver) and the OS file cache
        for argv in commands(cmd, config, root / f"warm-{k}").values():
            run_once(argv, env)
    times: dict[str, list[list[float]]] = {n: [[] for _ in installs] for n in names}
    for r in range(repeats):
        for name in names:
            for k, cmd in enumerate(installs):
                times[name][k].append(run_once(commands(cmd, config, root / f"run-{r}-{k}")[name], env))
    return times


def time_figures(config: str, repeats: int) -> None:
    """In-process medians of Fig. 4 (safety_map.png) and Fig. 2a (branch_shapes.png), 200 samples."""
    from branchbench.config.load import load_config
    from branchbench.config.overrides import with_default_cache
    from branchbench.model.branch_model import BranchModel
    from branchbench.model.safety_map import load_or_build_dense_map, sample_safety_map
    from branchbench.report.safety_map_figures import plot_branch_shapes, plot_safety_map

    cfg = with_default_cache(load_config(config), RESULTS)
    model = BranchModel(cfg.model)
    dense = load_or_build_dense_map(model)
    L = cfg.branch.grasp_arc_length_m
    sampled = sample_safety_map(model, dense, L, 200, np.random.default_rng(0), 0)
    with tempfile.TemporaryDirectory() as tmp:
        for name, draw in (
            ("safety_map.png", lambda p: plot_safety_map(sampled, dense, p)),
            ("branch_shapes.png", lambda p: plot_branch_shapes(sampled, p)),
        ):
            path = Path(tmp) / name
            draw(path)  # first draw imports matplotlib and loads fonts (not timed)
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                draw(path)
                times.append(time.perf_counter() - start)
            print(f"figure {name:<19} median {statistics.median(times):.3f} s in process (n = {repeats})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--config", default="paper", help="packaged config name or TOML path (default: paper)")
    ap.add_argument("--vs", default=None, help="another installation's branchbench command, timed beside")
    args = ap.parse_args()
    installs = [branchbench_command()] + ([args.vs.split()] if args.vs else [])
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    root = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        times = time_commands(installs, args.config, args.repeats, root)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    for name, per_install in times.items():
        report(name, per_install[0], per_install[1] if len(per_install) > 1 else None)
    time_figures(args.config, args.repeats)
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
