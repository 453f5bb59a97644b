"""``branchbench compare A B``: two runs side by side (two run directories, or a run and a robot's bags).

Writes into the output directory:

- ``compare.csv`` and ``compare.md``: per variant present in both, Table I's metrics for A and for B with
  their 95 % intervals, and the difference B - A: the success rate (Wilson interval; the difference's
  interval is Newcombe's hybrid score interval, built from the two Wilson intervals), and the means of
  the peak force under A's threshold test, replans, goal offset of the successes, path length, trial
  time and the wrist torque's norm at the end (mean +- 1.96 standard errors; the difference's from the two
  standard errors; a dash where a run has no such column, as a bag has no final torque);
- ``compare_forces.png``: the force norm against time of the first :data:`MAX_PAIRS` matching trials
  (same variant, start and trial number, both with a log), A solid, B dashed, one panel each, with A's
  bound.

A variant in only one of the two runs is listed in compare.md as unmatched. The runs are read as
``branchbench report`` reads them (:func:`branchbench.report.build.trials_of_run`).

Paired (``--paired``): both runs are first cut to the (variant, start, trial) keys they share, as two
campaigns of one seed share their trials' seeds, and each metric's difference is the mean of the per-pair
differences B - A, +- 1.96 of its standard error (over the pairs where both values exist; for the goal
offset, where both trials succeeded). That cancels what the pair shares (start, seed, RRT* draws) and
leaves what the two configs change. The success rate's difference keeps Newcombe's interval, which
ignores the pairing and so is the wider one.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import InputFileError
from branchbench.io.atomic import ensure_dir, save_figure, write_text
from branchbench.io.log_reader import read_log
from branchbench.io.topics import WRENCH_TOPIC
from branchbench.report.build import trials_of_run
from branchbench.report.claims import peak_column
from branchbench.report.table_i import ordered_variants
from branchbench.report.wilson import WILSON_Z, wilson_interval

MAX_PAIRS = 6
KEY = ["variant", "start", "trial"]
#: (column, label, unit, over the successes only)
METRICS = (
    ("_peak", "peak force", "N", False),
    ("replans", "replans", "", False),
    ("goal_offset_m", "goal offset (successes)", "m", True),
    ("path_length_m", "path length", "m", False),
    ("trial_time_s", "trial time", "s", False),
    ("final_torque_norm_nm", "wrist torque at the end", "N m", False),
)


def _mean_ci(x: pd.Series) -> tuple[float, float, int]:
    v = pd.to_numeric(x, errors="coerce").dropna().to_numpy(dtype=float)
    if not len(v):
        return math.nan, math.nan, 0
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
    return float(v.mean()), se, len(v)


def _rate_diff(ka: int, na: int, kb: int, nb: int) -> tuple[float, float, float]:
    """B - A success rate and Newcombe's hybrid score interval (method 10) [-]."""
    pa, pb = ka / na, kb / nb
    la, ua = wilson_interval(ka, na)
    lb, ub = wilson_interval(kb, nb)
    d = pb - pa
    return d, d - math.sqrt((pb - lb) ** 2 + (ua - pa) ** 2), d + math.sqrt((ub - pb) ** 2 + (pa - la) ** 2)


def matched_trials(a: pd.DataFrame, b: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A and B cut to the (variant, start, trial) keys both have."""
    common = a[KEY].merge(b[KEY]).drop_duplicates()
    return a.merge(common, on=KEY), b.merge(common, on=KEY)


def _with_column(t: pd.DataFrame, col: str) -> pd.DataFrame:
    """``t`` with ``col`` empty (NaN) where it has none: a bag, or a table from before the column."""
    return t if col in t.columns else t.assign(**{col: math.nan})


def _paired_diff(xa: pd.DataFrame, xb: pd.DataFrame, col: str) -> tuple[float, float, float]:
    """Mean of the per-pair differences B - A of ``col`` and its 95 % interval."""
    m = xa[[*KEY, col]].merge(xb[[*KEY, col]], on=KEY, suffixes=("_a", "_b"))
    d = pd.to_numeric(m[f"{col}_b"], errors="coerce") - pd.to_numeric(m[f"{col}_a"], errors="coerce")
    mean, se, _ = _mean_ci(d)
    return mean, mean - WILSON_Z * se, mean + WILSON_Z * se


def compare_table(a: pd.DataFrame, b: pd.DataFrame, paired: bool = False) -> pd.DataFrame:
    """One row per (variant in both, metric): A, its interval, B, its interval, B - A, its interval
    (paired: the mean per-pair difference; see the module docstring)."""
    rows = []
    for v in ordered_variants([x for x in a["variant"].unique() if x in set(b["variant"])]):
        ta, tb = a[a["variant"] == v], b[b["variant"] == v]
        ka, kb = int(ta["success"].astype(bool).sum()), int(tb["success"].astype(bool).sum())
        la, ua = wilson_interval(ka, len(ta))
        lb, ub = wilson_interval(kb, len(tb))
        d, dl, du = _rate_diff(ka, len(ta), kb, len(tb))
        pct = [100 * x for x in (ka / len(ta), la, ua)], [100 * x for x in (kb / len(tb), lb, ub, d, dl, du)]
        rows.append([v, "success rate", "%", len(ta), *pct[0], len(tb), *pct[1]])
        for col, label, unit, successes in METRICS:
            xa = ta[ta["success"].astype(bool)] if successes else ta
            xb = tb[tb["success"].astype(bool)] if successes else tb
            xa, xb = _with_column(xa, col), _with_column(xb, col)
            ma, sa, na = _mean_ci(xa[col])
            mb, sb, nb = _mean_ci(xb[col])
            sd = math.hypot(sa, sb)
            if paired:
                diff = _paired_diff(xa, xb, col)
            else:
                diff = (mb - ma, mb - ma - WILSON_Z * sd, mb - ma + WILSON_Z * sd)
            rows.append([v, label, unit, na, ma, ma - WILSON_Z * sa, ma + WILSON_Z * sa, nb, mb,
                         mb - WILSON_Z * sb, mb + WILSON_Z * sb, *diff])  # fmt: skip
    cols = ["variant", "metric", "unit", "n_a", "a", "a_low", "a_high", "n_b", "b", "b_low", "b_high",
            "b_minus_a", "diff_low", "diff_high"]  # fmt: skip
    return pd.DataFrame(rows, columns=cols)


def _cell(x: float, lo: float, hi: float) -> str:
    if not math.isfinite(x):
        return "–"
    return f"{x:.3g} [{lo:.3g}, {hi:.3g}]" if math.isfinite(lo) and math.isfinite(hi) else f"{x:.3g}"


def compare_markdown(
    table: pd.DataFrame, a: Path, b: Path, unmatched: list[str], pairs: int, paired: bool = False
) -> str:
    """compare.md: the table, then what could not be matched."""
    how = ""
    if paired:
        how = (
            "Paired: both runs cut to their shared (variant, start, trial) trials; B - A is the mean of "
            "the per-pair differences +- 1.96 standard errors (success rate: Newcombe's interval). "
        )
    lines = [f"# {a} (A) against {b} (B)", "",
             how + "95 % intervals: Wilson for success rates, Newcombe's hybrid score interval for their "
             "difference; mean +- 1.96 standard errors otherwise. A dash: no value.", "",
             "| variant | metric | A | n | B | n | B - A |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in table.itertuples():
        unit = f" [{r.unit}]" if r.unit else ""
        lines.append(
            f"| {r.variant} | {r.metric}{unit} | {_cell(r.a, r.a_low, r.a_high)} | {r.n_a} | "
            f"{_cell(r.b, r.b_low, r.b_high)} | {r.n_b} | {_cell(r.b_minus_a, r.diff_low, r.diff_high)} |"
        )
    lines += ["", f"Force traces of {pairs} matching (variant, start, trial) pairs: `compare_forces.png`."]
    if unmatched:
        lines += ["", "Unmatched (in one run only): " + ", ".join(unmatched) + "."]
    return "\n".join(lines) + "\n"


def _pairs(a: pd.DataFrame, b: pd.DataFrame) -> list[tuple[str, Any, Any, str, str]]:
    la = a[a["log_path"] != ""][[*KEY, "log_path"]]
    lb = b[b["log_path"] != ""][[*KEY, "log_path"]]
    m = la.merge(lb, on=KEY, suffixes=("_a", "_b")).sort_values(KEY, kind="stable")
    return [(r.variant, r.start, r.trial, r.log_path_a, r.log_path_b) for r in m.head(MAX_PAIRS).itertuples()]


def _force_norm(path: str) -> tuple[np.ndarray, np.ndarray]:
    rec = read_log(path, topics=[WRENCH_TOPIC])
    w = rec.wrench
    if not len(w):
        return np.zeros(0), np.zeros(0)
    return w["t_s"].to_numpy() - rec.start_time_s, np.linalg.norm(w[["fx", "fy", "fz"]].to_numpy(), axis=1)


def forces_figure(pairs: list[tuple[str, Any, Any, str, str]], threshold_n: float, path: Path) -> Path:
    """compare_forces.png: see the module docstring."""
    from matplotlib.figure import Figure

    from branchbench.report.figures import DPI, variant_colour

    n = max(1, len(pairs))
    ncols = min(3, n)
    fig = Figure(figsize=(4.2 * ncols, 3.2 * math.ceil(n / ncols) + 0.4), layout="constrained")
    axes = fig.subplots(math.ceil(n / ncols), ncols, squeeze=False).ravel()
    for ax in axes[len(pairs) :]:
        ax.set_axis_off()
    if not pairs:
        axes[0].set_axis_on()
        axes[0].text(0.5, 0.5, "no matching trials with logs", ha="center", transform=axes[0].transAxes)
    for ax, (variant, start, trial, pa, pb) in zip(axes, pairs, strict=False):
        colour = variant_colour(variant)
        for p, ls, label in ((pa, "-", "A"), (pb, "--", "B")):
            t, f = _force_norm(p)
            ax.plot(t, f, color=colour, ls=ls, lw=1.0, label=label)
        ax.axhline(threshold_n, color="tab:green", lw=0.8, label=f"{threshold_n:g} N bound")
        ax.set_title(f"{variant}, start {start}, trial {trial}", fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("|F| at the wrist [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(fig, path, dpi=DPI)
    return path


def compare_runs(
    a: Path,
    b: Path,
    out: Path,
    config: ExperimentConfig | None = None,
    default_variant: str = "unknown",
    paired: bool = False,
) -> list[Path]:
    """Write the files of the module docstring into ``out``; returns their paths.

    Raises:
        InputFileError: either input cannot be read, the two share no variant, or (paired) no trial.
    """
    ta, ctx, _ = trials_of_run(a, config, default_variant)
    tb, _, _ = trials_of_run(b, config, default_variant)
    unmatched = sorted(set(map(str, ta["variant"])) ^ set(map(str, tb["variant"])))
    if paired:
        ta, tb = matched_trials(ta, tb)
    ta = ta.assign(_peak=peak_column(ta, ctx.threshold_mode))
    tb = tb.assign(_peak=peak_column(tb, ctx.threshold_mode))
    table = compare_table(ta, tb, paired)
    if table.empty:
        what = "(variant, start, trial)" if paired else "variant"
        raise InputFileError(
            f"{a} and {b} share no {what} (A: {', '.join(sorted(map(str, ta['variant'].unique())))}; "
            f"B: {', '.join(sorted(map(str, tb['variant'].unique())))}); label bags with --variant"
        )
    pairs = _pairs(ta, tb)
    ensure_dir(out, what="compare directory")
    return [
        write_text(out / "compare.csv", table.to_csv(index=False)),
        write_text(out / "compare.md", compare_markdown(table, a, b, unmatched, len(pairs), paired)),
        forces_figure(pairs, ctx.threshold_n, out / "compare_forces.png"),
    ]
