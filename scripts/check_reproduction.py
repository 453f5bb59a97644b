"""Check that a regenerated trials.csv reproduces the committed one (issue 8, item 9).

Compares, row by row (variant, start, trial), the outcome and the replans exactly and every other number to
a relative tolerance, leaving out the columns that measure the machine (planning and compute wall time, and
the trial time, which counts planning time). By default it compares start 1 of the campaign against the
file committed at git HEAD.

    .venv/bin/python scripts/check_reproduction.py results/paper/trials.csv [--starts 1] [--rtol 1e-6]
        [--committed FILE]

Exit status 0 when every compared row agrees, 1 otherwise (the differing cells are printed).
"""

from __future__ import annotations

import argparse
import io
import math
import subprocess
import sys
from pathlib import Path

import pandas as pd

#: Columns that measure the machine, not the experiment.
TIMING = ("compute_time_s", "planning_time_s", "trial_time_s")
KEY = ("variant", "start", "trial")
EXACT = ("outcome", "replans", "success", "slip", "seed")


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
    ap.add_argument("--rtol", type=float, default=1e-6)
    args = ap.parse_args()
    new = pd.read_csv(args.trials)
    old = pd.read_csv(args.committed) if args.committed else committed_table(args.trials)
    if args.starts != "all":
        keep = [int(s) for s in args.starts.split(",")]
        new, old = new[new["start"].isin(keep)], old[old["start"].isin(keep)]
    diff = differences(new, old, args.rtol)
    for line in diff[:40]:
        print(line)
    n = len(new)
    if diff:
        print(f"{args.trials}: {len(diff)} differences in {n} rows (rtol {args.rtol:g})")
        sys.exit(1)
    print(
        f"{args.trials}: {n} rows reproduce the committed ones (outcomes, replans; numbers to {args.rtol:g})"
    )


if __name__ == "__main__":
    main()
