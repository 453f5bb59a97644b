"""Calibrate the weight of the paper's Eq. 8 penalty (issue 16, item 2) by a stated rule, on other seeds.

The penalty exists so that a replan takes another route instead of approaching the same force bound again.
Its success is therefore measured by what the force-aware planner does with it, never by the paper's replan
count:

* **The rule.** Among the weights w (``planner.penalty_weight_m2``) and replan refinements tried, take the
  one with the most successes; among those, the fewest replans (force stops followed by a new plan) per
  trial; on a tie (replans within 10 %), the paper's code (w = 1, no refinement).
* **The seeds.** The force-aware variant only, at every start, with a campaign seed other than the
  campaign's (default 7001, the seed of calibrate.py's plans; the campaign's is 2025).

Each point of the grid is a ``branchbench sweep`` point, so its trials, resume and provenance are a
campaign's. The script runs the sweep (or reuses its finished points), then writes OUT/penalty.json and
OUT/penalty.md: per point the successes, replans, route changes and the ratchet share (the replans that are
not route changes), the median goal offset and trial time, and the choice.

    .venv/bin/python scripts/calibrate_penalty.py --sweep /tmp/penalty-sweep --out results/calibration
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

PAPER = {"planner.penalty_weight_m2": 1.0, "planner.replan_refine_iterations": 0}
TIE = 0.10  # replans within 10 % are a tie


def run_sweep(args: argparse.Namespace) -> None:
    """The grid as one ``branchbench sweep`` (finished points are kept: it resumes)."""
    cmd = [
        sys.executable, "-m", "branchbench", "sweep", "--config", args.config, "--variants", "force-aware",
        "--trials", str(args.trials), "--workers", str(args.workers), "--out", str(args.sweep),
        "--set", f"planner.penalty_weight_m2={args.weights}",
        "--set", f"planner.replan_refine_iterations={args.refine}",
        "--set", f"campaign.seed={args.seed}",
    ]  # fmt: skip
    subprocess.run(cmd, check=True)


def summarise(sweep_dir: Path) -> pd.DataFrame:
    """One row per grid point: its axes' values and what the force-aware trials did."""
    points = json.loads((sweep_dir / "sweep.json").read_text())["sweep"]["points"]
    rows = []
    for point in points:
        t = pd.read_csv(sweep_dir / point["dir"] / "trials.csv")
        replans, routes = int(t.replans.sum()), int(t.route_changes.sum())
        ok = t[t.success.astype(bool)]
        peak = t[["peak_fx_n", "peak_fy_n", "peak_fz_n"]].max(axis=1)
        rows.append(
            {
                **{k: float(v) for k, v in point["texts"].items()},
                "trials": len(t),
                "successes": int(ok.shape[0]),
                "replans_mean": replans / len(t),
                "route_changes": routes,
                "ratchet_share": (replans - routes) / replans if replans else float("nan"),
                "goal_offset_median_cm": 100 * float(ok.goal_offset_m.median()),
                "trial_time_median_s": float(t.trial_time_s.median()),
                "peak_max_n": float(peak.max()),
                "outcomes": t.outcome.value_counts().to_dict(),
            }
        )
    return pd.DataFrame(rows)


def choose(table: pd.DataFrame) -> pd.Series:
    """The rule of the module docstring."""
    best = table[table.successes == table.successes.max()]
    best = best[best.replans_mean <= best.replans_mean.min() * (1 + TIE) + 1e-12]
    paper = best
    for key, value in PAPER.items():
        if key in paper:
            paper = paper[paper[key] == value]
    return (paper if len(paper) else best.sort_values("replans_mean")).iloc[0]


def write(table: pd.DataFrame, pick: pd.Series, out: Path, sweep_dir: Path, seed: int) -> None:
    """OUT/penalty.json (with the sweep's provenance: revision, versions, machine, config digest) and .md."""
    out.mkdir(parents=True, exist_ok=True)
    rows = table.to_dict(orient="records")
    sweep = json.loads((sweep_dir / "sweep.json").read_text())
    keys = ("git_revision", "versions", "machine", "created_utc", "config_digest")
    record = {"seed": seed, "points": rows, "choice": pick.to_dict(), **{k: sweep.get(k) for k in keys}}
    (out / "penalty.json").write_text(json.dumps(record, indent=1, default=str) + "\n")
    cols = [c for c in table.columns if c != "outcomes"]
    lines = ["| " + " | ".join(cols) + " | outcomes |", "|" + "---|" * (len(cols) + 1)]
    for r in rows:
        cells = [f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols]
        lines.append(
            "| " + " | ".join(cells) + " | " + ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()) + " |"
        )
    choice = ", ".join(f"{k} = {pick[k]:g}" for k in PAPER if k in pick)
    text = f"# Eq. 8 penalty calibration (campaign seed {seed}, force-aware)\n\n" + "\n".join(lines)
    (out / "penalty.md").write_text(
        text + f"\n\nChosen by the rule (scripts/calibrate_penalty.py): {choice}.\n"
    )
    print(text + f"\n\nchosen: {choice}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/paper.toml")
    ap.add_argument("--weights", default="0,0.01,0.1,1", help="planner.penalty_weight_m2 values [m^2]")
    ap.add_argument("--refine", default="0,300", help="planner.replan_refine_iterations values")
    ap.add_argument("--seed", type=int, default=7001, help="campaign seed (not the campaign's 2025)")
    ap.add_argument("--trials", type=int, default=4, help="trials per start")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sweep", type=Path, required=True, help="the sweep's directory")
    ap.add_argument("--out", type=Path, default=Path("results/calibration"))
    args = ap.parse_args()
    run_sweep(args)
    table = summarise(args.sweep)
    write(table, choose(table), args.out, args.sweep, args.seed)


if __name__ == "__main__":
    main()
