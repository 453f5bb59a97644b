"""Check that a regenerated trials.csv reproduces the committed one (issue 8, item 9; issue 18, item 1).

Compares, row by row (variant, start, trial), what a trial decided exactly (outcome, replans, route changes,
success, slip, seed) and every other number to a relative tolerance, leaving out the columns that measure
the machine (planning and compute wall time, and the trial time, which counts planning time). By default it
compares start 1 of the campaign against the file committed at git HEAD. It always prints the largest
difference it found, and where.

    .venv/bin/python scripts/check_reproduction.py results/paper/trials.csv [--starts 1] [--rtol 0.1]
        [--committed FILE]

Why the default tolerance is 10 % and not 1e-6: RRT* is chaotic in its floating point. Two 2-core x86-64 VMs
with the same platform string, Python 3.11.7 and the locked versions (the committing machine, and this
project's 2-core AMD EPYC VM, 2026-12-16) ran configs/paper.toml at the same commit (f253a8d): all 200
outcomes and replan counts agreed, 182 rows agreed to 1e-12, and 18 rows (one in 11) took a different path
whose numbers differed by up to 7.9 % (peak_fy_n; 3.3 % in path length, 2.0 % in peak force). A run on one
machine repeats itself exactly: pass ``--rtol 1e-12`` there. Decisions are never given a tolerance.

Exit status 0 when every compared row agrees, 1 otherwise (the differing cells are printed).
"""

from __future__ import annotations

import argparse
import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

#: Columns that measure the machine, not the experiment.
TIMING = ("compute_time_s", "planning_time_s", "trial_time_s")
KEY = ("variant", "start", "trial")
EXACT = ("outcome", "replans", "route_changes", "success", "slip", "seed")
#: The relative tolerance measured between two machines (see above), rounded up [-].
CROSS_MACHINE_RTOL = 0.1


def committed_table(path: Path) -> pd.DataFrame:
    """The file as committed at git HEAD."""
    top = subprocess.run(
        ["git", "-C", str(path.parent), "rev-parse", "--show-toplevel"], capture_output=True, text=True
    )
    if top.returncode != 0:
        raise SystemExit(f"{path}: not in a git checkout; pass --committed FILE")
    rel = path.resolve().relative_to(Path(top.stdout.strip()).resolve())
    shown = subprocess.run(
        ["git", "-C", top.stdout.strip(), "show", f"HEAD:{rel.as_posix()}"], capture_output=True, text=True
    )
    if shown.returncode != 0:
        raise SystemExit(f"{rel}: not committed at HEAD ({shown.stderr.strip()})")
    return pd.read_csv(io.StringIO(shown.stdout))


def differences(new: pd.DataFrame, old: pd.DataFrame, rtol: float) -> list[str]:
    """Cells that differ (one line each), or the rows that only one table has."""
    a, b = new.set_index(list(KEY)).sort_index(), old.set_index(list(KEY)).sort_index()
    out = [f"row {k} only in the new table" for k in a.index.difference(b.index)]
    out += [f"row {k} only in the committed table" for k in b.index.difference(a.index)]
    for key in a.index.intersection(b.index):
        for col in a.columns:
            if col in TIMING or col not in b.columns:
                continue
            x, y = a.at[key, col], b.at[key, col]
            if not _same(x, y, rtol, exact=col in EXACT):
                out.append(f"{key} {col}: {x!r} now, {y!r} committed")
    return out


def largest_difference(new: pd.DataFrame, old: pd.DataFrame) -> str:
    """The largest relative difference between the tables' compared numbers, and where it is."""
    a, b = new.set_index(list(KEY)).sort_index(), old.set_index(list(KEY)).sort_index()
    rows = a.index.intersection(b.index)
    best, where = 0.0, "no number differs"
    for col in a.columns:
        if col in TIMING or col in EXACT or col not in b.columns:
            continue
        x = pd.to_numeric(a.loc[rows, col], errors="coerce").to_numpy(dtype=float)
        y = pd.to_numeric(b.loc[rows, col], errors="coerce").to_numpy(dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.abs(x - y) / np.maximum(np.abs(y), 1e-12)
        rel[np.isnan(x) & np.isnan(y)] = 0.0
        if np.isfinite(rel).any() and np.nanmax(rel) > best:
            i = int(np.nanargmax(rel))
            key = "/".join(map(str, rows[i]))
            best, where = float(rel[i]), f"{col} at {key}: {x[i]:.9g} now, {y[i]:.9g} committed"
    return f"largest relative difference: {best:.3g} ({where})"


def _same(x: object, y: object, rtol: float, exact: bool) -> bool:
    if isinstance(x, float) and isinstance(y, float):
        if math.isnan(x) or math.isnan(y):
            return math.isnan(x) and math.isnan(y)
        return x == y if exact else math.isclose(x, y, rel_tol=rtol, abs_tol=1e-12)
    return str(x) == str(y)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trials", type=Path, help="the regenerated trials.csv")
    ap.add_argument("--committed", type=Path, default=None, help="compare with this file (default: git HEAD)")
    ap.add_argument("--starts", default="1", help="comma-separated starts to compare, or 'all'")
    ap.add_argument("--rtol", type=float, default=CROSS_MACHINE_RTOL)
    args = ap.parse_args()
    new = pd.read_csv(args.trials)
    old = pd.read_csv(args.committed) if args.committed else committed_table(args.trials)
    if args.starts != "all":
        keep = [int(s) for s in args.starts.split(",")]
        new, old = new[new["start"].isin(keep)], old[old["start"].isin(keep)]
    diff = differences(new, old, args.rtol)
    print(largest_difference(new, old))
    for line in diff[:40]:
        print(line)
    n = len(new)
    if diff:
        print(f"{args.trials}: {len(diff)} differences in {n} rows (rtol {args.rtol:g})")
        sys.exit(1)
    print(
        f"{args.trials}: {n} rows reproduce the committed ones (outcomes, replans, route changes exactly; "
        f"numbers to {args.rtol:g})"
    )


if __name__ == "__main__":
    main()
