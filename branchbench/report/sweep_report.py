"""The report of a sweep directory (``branchbench report DIR`` where ``DIR/sweep.json`` exists).

Reads ``sweep.json`` (:mod:`branchbench.sweep`) and each point's ``trials.csv`` and ``run.json``, and writes
into ``DIR/report`` (or ``--out``):

- ``sweep.csv``: one row per (point, variant): the swept values, trials, successes, success rate and its
  Wilson 95 % interval, slips, peak force median / max over the trials, trials over the force bound, the
  bound, replans mean;
- ``sweep.md``: the same as a table, with the sweep's definition;
- ``sweep.png``: success rate (Wilson interval as error bars), peak force (median, bar from min to max,
  the bound dashed) and replans (mean) against the first swept value, one line per variant (and one column
  of panels per combination of the other swept keys).

Peak force is what the bound tests (the point's ``sensing.threshold_mode``): the largest per-axis
``|F_i|`` of the tared wrist reading over a trial (``per_axis``), or ``|F|`` (``norm``). Variants are
those found in the tables (nothing is assumed about their names or number). A point not run yet, or cut
short, is reported with what it has and named in a note.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench.config.overrides import parse_value
from branchbench.errors import InputFileError
from branchbench.io.atomic import ensure_dir, save_figure, write_text

DPI = 120
_NUMERIC = ("success_rate", "wilson_low", "wilson_high", "peak_force_median_n", "peak_force_min_n",
            "peak_force_max_n", "replans_mean")  # fmt: skip
_YLABELS = ("success [%] (Wilson 95 %)", "peak force [N] (median, min-max)", "replans (mean)")
_TAB10 = tuple(f"tab:{c}" for c in "blue orange green red purple brown pink gray olive cyan".split())


def _peak(trials: pd.DataFrame, mode: str) -> pd.Series:
    if mode == "norm":
        return pd.to_numeric(trials["peak_force_norm_n"], errors="coerce")
    axes = trials[["peak_fx_n", "peak_fy_n", "peak_fz_n"]].apply(pd.to_numeric, errors="coerce")
    return axes.abs().max(axis=1, skipna=False)


def _point_sensing(point_dir: Path) -> tuple[float, str]:
    """(threshold [N], mode) of a point from its run.json (the paper's 40 N per axis if absent)."""
    try:
        sensing = json.loads((point_dir / "run.json").read_text(encoding="utf-8"))["config"]["sensing"]
        return float(sensing["threshold_n"]), str(sensing["threshold_mode"])
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return 40.0, "per_axis"


def point_rows(point_dir: Path, texts: dict[str, str]) -> list[dict[str, Any]]:
    """One summary row per variant of a point's trials.csv (none when it has no table yet).

    Raises:
        InputFileError: a damaged trials.csv (named with its line).
    """
    from branchbench.report.table_i import ordered_variants
    from branchbench.report.trials_csv import check_trials_csv
    from branchbench.report.wilson import wilson_interval

    csv = point_dir / "trials.csv"
    if not csv.is_file():
        return []
    check_trials_csv(csv)
    trials = pd.read_csv(csv, keep_default_na=False, dtype={"variant": str, "outcome": str})
    threshold, mode = _point_sensing(point_dir)
    rows = []
    for variant in ordered_variants(list(trials["variant"].unique())):
        t = trials[trials["variant"] == variant]
        n, k = len(t), int((t["outcome"] == "success").sum())
        lo, hi = wilson_interval(k, n)
        peak = _peak(t, mode).dropna()
        replans = pd.to_numeric(t["replans"], errors="coerce")
        rows.append(
            {
                **texts,
                "variant": variant,
                "trials": n,
                "successes": k,
                "success_rate": k / n,
                "wilson_low": lo,
                "wilson_high": hi,
                "slips": int((t["outcome"] == "slip").sum()),
                "peak_force_median_n": float(peak.median()) if len(peak) else math.nan,
                "peak_force_min_n": float(peak.min()) if len(peak) else math.nan,
                "peak_force_max_n": float(peak.max()) if len(peak) else math.nan,
                "over_bound": int((peak > threshold).sum()),
                "threshold_n": threshold,
                "threshold_mode": mode,
                "replans_mean": float(replans.mean()) if replans.notna().any() else math.nan,
                "point": point_dir.name,
            }
        )
    return rows


def sweep_table(run_dir: Path) -> tuple[pd.DataFrame, dict[str, Any], list[str]]:
    """(table, sweep definition, notes) of a sweep directory."""
    from branchbench.experiment.sweep import SWEEP_JSON, read_sweep_json

    meta = read_sweep_json(run_dir / SWEEP_JSON)
    sweep = meta["sweep"]
    rows, notes = [], []
    for p in sweep["points"]:
        got = point_rows(run_dir / p["dir"], p["texts"])
        if not got:
            notes.append(f"point {p['dir']}: no trials yet (run the sweep again to finish it)")
        rows += got
    if not rows:
        raise InputFileError(f"{run_dir}: a sweep with no trials yet (no point has a trials.csv)")
    table = pd.DataFrame(rows)
    expected = _expected_trials(meta, table)
    for name, n in table.groupby("point", sort=False)["trials"].sum().items():
        if expected and n < expected:
            notes.append(f"point {name}: {n} of {expected} trials (cut short; run the sweep again)")
    return table, sweep, notes


def _expected_trials(meta: dict[str, Any], table: pd.DataFrame) -> int | None:
    """Trials per point the definition asks for (None when it cannot be told)."""
    sweep, cfg = meta["sweep"], meta.get("config", {})
    try:
        c = cfg["campaign"]
        variants = sweep.get("variants") or c["variants"]
        starts = sweep.get("starts") or range(1, len(c["starts_m"]) + 1)
        return len(variants) * len(starts) * int(sweep.get("trials") or c["trials_per_start"])
    except (KeyError, TypeError, ValueError):
        return None


# -------------------------------------------------------------------------------------------- output
def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100 * x:.0f}"


def _num(x: float, digits: int = 1) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def sweep_markdown(table: pd.DataFrame, sweep: dict[str, Any], notes: list[str], where: str) -> str:
    """sweep.md: the definition, then one table row per (point, variant)."""
    keys = [a["key"] for a in sweep["axes"]]
    lines = [f"# Sweep of {', '.join(keys)}", "", f"Source: `{where}`.", ""]
    for a in sweep["axes"]:
        lines.append(f"- `{a['key']}` = {', '.join(a['values'])}")
    for f in sweep.get("fixed", []):
        lines.append(f"- `{f['key']}` = {f['value']} (every point)")
    lines += [
        "",
        "Success: Wilson 95 % interval. Peak force: the largest |F_i| of the tared wrist reading over a "
        "trial (|F| for a norm bound), median and max over the trials; over bound: trials whose peak "
        "passed it.",
        "",
        "| " + " | ".join([*keys, "variant", "successes", "rate [%] (95 % CI)", "slips",
                          "peak median / max [N]", "over bound", "replans (mean)"]) + " |",
        "|" + "---|" * (len(keys) + 7),
    ]  # fmt: skip
    for d in table.to_dict("records"):
        lines.append(
            "| "
            + " | ".join(
                [
                    *(str(d.get(k, "")) for k in keys),
                    str(d["variant"]),
                    f"{d['successes']}/{d['trials']}",
                    f"{_pct(d['success_rate'])} ({_pct(d['wilson_low'])}–{_pct(d['wilson_high'])})",
                    str(d["slips"]),
                    f"{_num(d['peak_force_median_n'])} / {_num(d['peak_force_max_n'])}",
                    f"{d['over_bound']}/{d['trials']} (> {d['threshold_n']:g} N)",
                    _num(d["replans_mean"]),
                ]
            )
            + " |"
        )
    if notes:
        lines += ["", "Notes:", "", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"


def _axis_values(texts: list[str]) -> tuple[list[float] | None, bool]:
    """Numeric x positions of swept values (None: categorical), and whether a log axis suits them."""
    try:
        values = [parse_value(str(t)) for t in texts]
    except ValueError:  # a value sweep.json holds that is not one TOML value (a damaged record)
        return None, False
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return None, False
    xs = [float(v) for v in values]
    log = all(x > 0 for x in xs) and max(xs) / min(xs) >= 3.0
    return xs, log


def _colours(variants: list[str]) -> dict[str, Any]:
    """The report's colour of each known variant, then unused colours of the tab10 cycle, in order."""
    from branchbench.config import variants as registry

    reg = registry.registry()
    known = {v: reg[v].colour for v in variants if v in reg}
    free = (c for c in _TAB10 if c not in known.values())
    return {v: known.get(v) or next(free, "0.3") for v in variants}


def sweep_figure(table: pd.DataFrame, sweep: dict[str, Any], path: Path) -> Path:
    """sweep.png: see the module docstring."""
    from matplotlib.figure import Figure

    from branchbench.config.keys import key_label
    from branchbench.report.table_i import ordered_variants

    axes_def = sweep["axes"]
    xkey, others = axes_def[0]["key"], [a["key"] for a in axes_def[1:]]
    combos = list(itertools.product(*(a["values"] for a in axes_def[1:]))) or [()]
    xs, log = _axis_values(list(axes_def[0]["values"]))
    position = dict(zip(axes_def[0]["values"], xs or range(len(axes_def[0]["values"])), strict=True))
    variants = ordered_variants(list(table["variant"].unique()))
    colour = _colours(variants)
    fig = Figure(figsize=(max(5.6, 4.2 * len(combos)), 8.4), layout="constrained")
    grid = fig.subplots(3, len(combos), squeeze=False, sharex=True)
    # Variants side by side, 1.5 % of the axis apart, so that their error bars do not hide each other.
    offsets = 0.015 * (np.arange(len(variants)) - (len(variants) - 1) / 2)
    spots = np.array(list(position.values()), dtype=float)
    span = np.log10(spots.max() / spots.min()) if log else float(np.ptp(spots)) or 1.0
    for col, combo in enumerate(combos):
        sel = np.ones(len(table), dtype=bool)
        for k, v in zip(others, combo, strict=True):
            sel &= table[k].astype(str).to_numpy() == v
        for variant, off in zip(variants, offsets, strict=True):
            t = table[sel & (table["variant"] == variant).to_numpy()]
            t = t.assign(_x=[position.get(v, math.nan) for v in t[xkey]]).sort_values("_x")
            x = t["_x"].to_numpy(dtype=float)
            x = x * 10 ** (off * span) if log else x + off * span
            style = {"color": colour[variant], "marker": "o", "ms": 4, "lw": 1.2, "label": variant}
            col_of = {c: t[c].to_numpy(dtype=float) for c in _NUMERIC}
            rate, med = col_of["success_rate"], col_of["peak_force_median_n"]
            err = np.array([rate - col_of["wilson_low"], col_of["wilson_high"] - rate])
            grid[0, col].errorbar(x, 100 * rate, yerr=100 * err, capsize=3, **style)
            perr = np.array([med - col_of["peak_force_min_n"], col_of["peak_force_max_n"] - med])
            grid[1, col].errorbar(x, med, yerr=perr, capsize=3, **style)
            grid[2, col].plot(x, col_of["replans_mean"], **style)
        for thr in sorted(set(table.loc[sel, "threshold_n"])):
            grid[1, col].axhline(thr, color="0.3", ls="--", lw=0.9, label=f"bound {thr:g} N")
        title = ", ".join(f"{k} = {v}" for k, v in zip(others, combo, strict=True))
        grid[0, col].set_title(title, fontsize=9)
        grid[0, col].set_ylim(-3, 103)
        for row, label in enumerate(_YLABELS):
            ax = grid[row, col]
            ax.set_ylabel(label if col == 0 else "")
            ax.grid(alpha=0.3)
            if log:
                ax.set_xscale("log")
        ax = grid[2, col]
        ticks = list(position.values())
        ax.set_xticks(ticks, labels=list(position), rotation=30 if len(ticks) > 4 else 0, fontsize=8)
        ax.minorticks_off()
        ax.set_xlabel(f"{key_label(xkey)}\n({xkey})", fontsize=9)
    handles, labels = grid[1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 6), fontsize=8)
    save_figure(fig, path, dpi=DPI)
    return path


def build_sweep_report(run_dir: Path, out_dir: str | Path | None = None) -> Any:
    """Write sweep.csv, sweep.md and sweep.png of a sweep directory; returns a
    :class:`~branchbench.report.ReportResult`.

    Raises:
        InputFileError: a damaged sweep.json or trials.csv, or no trials at all.
        OutputPathError: the report directory or a file in it cannot be written safely.
    """
    from branchbench.report.context import ReportResult

    out = Path(out_dir) if out_dir is not None else run_dir / "report"
    ensure_dir(out, follow_symlink=out_dir is not None, what="report directory")
    table, sweep, notes = sweep_table(run_dir)
    csv, md, png = out / "sweep.csv", out / "sweep.md", out / "sweep.png"
    write_text(csv, table.to_csv(index=False, float_format="%.6g"))
    write_text(md, sweep_markdown(table, sweep, notes, str(run_dir)))
    sweep_figure(table, sweep, png)
    return ReportResult(out, (csv, md, png), int(table["trials"].sum()), "sweep.json", tuple(notes))
