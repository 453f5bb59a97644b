"""Table I: the paper's table per variant and start, this run beside the paper's values, and its writers
(table.md, table.csv, table.tex).

Input is the per-trial table of :mod:`branchbench.report` (the columns of ``trials.csv``). Aggregation rules,
stated in the caption: Euclidean distance, path length, trial ("planning") time and replans are averaged over
all trials of a start; the goal offset over the successful trials (the paper's offsets, 1.7 to 2.6 cm, are
below its 5 cm success radius, so they can only be over successes). Sections follow the registry's variant
order (:func:`ordered_variants`), which the figures and summary.md follow too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench.io.atomic import write_text
from branchbench.report import paper_data
from branchbench.report.paper_data import PAPER_SUCCESSES, PAPER_TRIALS
from branchbench.report.wilson import wilson_interval


def ordered_variants(names: Sequence[str]) -> list[str]:
    """Variants in the registry's order (the paper's three, predictive, plugins), others (a robot's bags)
    after, alphabetically."""
    from branchbench.config import variants

    return variants.ordered(names)


def _mean_sd(x: pd.Series) -> tuple[float, float]:
    x = pd.to_numeric(x, errors="coerce").dropna()
    if x.empty:
        return (math.nan, math.nan)
    return (float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0)


def table_i(trials: pd.DataFrame, goal_m: np.ndarray | Sequence[float]) -> pd.DataFrame:
    """Table I per variant and start, plus a total row per variant, with the paper's values beside.

    Args:
        trials: One row per trial (columns of trials.csv; ``success`` boolean).
        goal_m: Goal used for the Euclidean distance when a start has no ``euclidean_distance_m`` [m].

    Returns:
        Tidy table: one row per (variant, start) and one ``start == "total"`` row per variant. Columns:
        variant, start, x, y, z, trials, successes, success_rate, wilson_low, wilson_high,
        euclidean_distance_m, path_length_m, path_length_sd_m, goal_offset_m, trial_time_s, trial_time_sd_s,
        replans, replans_sd, route_changes, route_changes_sd, final_torque_nm, final_torque_sd_nm (NaN
        where the trials have no such column), flower_angle_deg, flower_angle_sd_deg, and ``paper_*``
        counterparts (NaN where the paper has no value).
    """
    rows: list[dict[str, Any]] = []
    goal = np.asarray(goal_m, dtype=float)
    for variant in ordered_variants(list(trials["variant"].unique())):
        tv = trials[trials["variant"] == variant]
        for start in sorted(tv["start"].unique()):
            ts = tv[tv["start"] == start]
            xyz = ts[["start_x", "start_y", "start_z"]].astype(float).mean().to_numpy()
            dist = pd.to_numeric(ts["euclidean_distance_m"], errors="coerce").mean()
            if not np.isfinite(dist) and np.isfinite(xyz).all():
                dist = float(np.linalg.norm(xyz - goal))
            rows.append(_row(variant, int(start), xyz, dist, ts))
        rows.append(_row(variant, "total", np.full(3, math.nan), math.nan, tv))
    return pd.DataFrame(rows)


def _optional(ts: pd.DataFrame, column: str) -> tuple[float, float]:
    """Mean and sd of a column that older tables (and a robot's bags) may not have: NaN then."""
    return _mean_sd(ts[column]) if column in ts else (math.nan, math.nan)


def _row(variant: str, start: Any, xyz: np.ndarray, dist: float, ts: pd.DataFrame) -> dict[str, Any]:
    n = len(ts)
    ok = ts["success"].astype(bool)
    k = int(ok.sum())
    lo, hi = wilson_interval(k, n)
    pl, pl_sd = _mean_sd(ts["path_length_m"])
    tt, tt_sd = _mean_sd(ts["trial_time_s"])
    rp, rp_sd = _mean_sd(ts["replans"])
    go, _ = _mean_sd(ts.loc[ok, "goal_offset_m"])
    fa, fa_sd = _optional(ts, "flower_camera_angle_deg")
    rc, rc_sd = _optional(ts, "route_changes")
    tq, tq_sd = _optional(ts, "final_torque_norm_nm")
    row: dict[str, Any] = {
        "variant": variant,
        "start": start,
        "x": xyz[0],
        "y": xyz[1],
        "z": xyz[2],
        "trials": n,
        "successes": k,
        "success_rate": k / n if n else math.nan,
        "wilson_low": lo,
        "wilson_high": hi,
        "euclidean_distance_m": dist,
        "path_length_m": pl,
        "path_length_sd_m": pl_sd,
        "goal_offset_m": go,
        "trial_time_s": tt,
        "trial_time_sd_s": tt_sd,
        "replans": rp,
        "replans_sd": rp_sd,
        "route_changes": rc,
        "route_changes_sd": rc_sd,
        "final_torque_nm": tq,
        "final_torque_sd_nm": tq_sd,
        "flower_angle_deg": fa,
        "flower_angle_sd_deg": fa_sd,
    }
    row.update(_paper_cells(variant, start, xyz))
    return row


def _paper_cells(variant: str, start: Any, xyz: np.ndarray) -> dict[str, float]:
    cells = dict.fromkeys(
        (
            "paper_euclidean_distance_m",
            "paper_path_length_m",
            "paper_goal_offset_m",
            "paper_trial_time_s",
            "paper_trial_time_sd_s",
            "paper_replans",
            "paper_replans_sd",
            "paper_successes",
            "paper_trials",
            "paper_success_rate",
            "paper_start",
        ),
        math.nan,
    )
    from branchbench.config import variants

    reg = variants.registry()
    if variant not in reg or not reg[variant].paper_table:
        return cells
    if start == "total":
        cells.update(
            paper_successes=PAPER_SUCCESSES,
            paper_trials=PAPER_TRIALS,
            paper_success_rate=PAPER_SUCCESSES / PAPER_TRIALS,
            paper_replans=paper_data.PAPER_MEAN_REPLANS,
        )
        return cells
    # Match the paper's row by position: a config may use a subset of the starts, renumbered from 1.
    pr = paper_data.paper_row_at(xyz) if np.isfinite(xyz).all() else paper_data.paper_row(int(start))
    if pr is None:
        return cells
    cells.update(
        paper_start=pr.start,
        paper_euclidean_distance_m=pr.euclidean_distance_m,
        paper_path_length_m=pr.path_length_m,
        paper_goal_offset_m=pr.goal_offset_m,
        paper_trial_time_s=pr.planning_time_s,
        paper_trial_time_sd_s=pr.planning_time_sd_s,
        paper_replans=pr.replans,
        paper_replans_sd=pr.replans_sd,
        paper_successes=pr.successes,
        paper_trials=pr.trials,
        paper_success_rate=pr.successes / pr.trials,
    )
    return cells


# --- formatting -----------------------------------------------------------------------------------


def _f(x: float, digits: int = 3) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _pm(mean: float, sd: float, digits: int) -> str:
    if not np.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f} ± {sd:.{digits}f}" if np.isfinite(sd) else f"{mean:.{digits}f}"


def _xyz(r: pd.Series) -> str:
    if not np.isfinite([r["x"], r["y"], r["z"]]).all():
        return ""
    return "[" + ", ".join(f"{v:.3g}" for v in (r["x"], r["y"], r["z"])) + "]"


def _success_cell(r: pd.Series) -> str:
    s = f"{int(r['successes'])}/{int(r['trials'])}"
    if r["start"] == "total":
        s += f" = {100 * r['success_rate']:.0f} % [{100 * r['wilson_low']:.0f}, {100 * r['wilson_high']:.0f}]"
    return s


def _paper_success_cell(r: pd.Series) -> str:
    if not np.isfinite(r["paper_successes"]):
        return "–"
    k, n = int(r["paper_successes"]), int(r["paper_trials"])
    s = f"{k}/{n}"
    if r["start"] == "total":
        lo, hi = wilson_interval(k, n)
        s += f" = {100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"
    return s


_HEADERS = (
    "Start",
    "xyz (m)",
    "Euclidean distance (m)",
    "Path length (m)",
    "Goal offset (m)",
    "Planning time (s)",
    "Replanning attempts",
    "Route changes",
    "Success",
    "Flower-camera angle (deg)",
    "Wrist torque at the end (N m)",
)


def _cells(r: pd.Series) -> list[tuple[str, str]]:
    """(sim, paper) pairs for each column of a Table I row."""
    label = "Total" if r["start"] == "total" else f"Start-{r['start']}"
    if r["start"] != "total" and np.isfinite(r["paper_start"]) and int(r["paper_start"]) != int(r["start"]):
        label += f" (paper Start-{int(r['paper_start'])})"
    return [
        (label, ""),
        (_xyz(r), ""),
        (_f(r["euclidean_distance_m"]), _f(r["paper_euclidean_distance_m"])),
        (_pm(r["path_length_m"], r["path_length_sd_m"], 3), _f(r["paper_path_length_m"])),
        (_f(r["goal_offset_m"]), _f(r["paper_goal_offset_m"])),
        (
            _pm(r["trial_time_s"], r["trial_time_sd_s"], 1),
            _pm(r["paper_trial_time_s"], r["paper_trial_time_sd_s"], 2),
        ),
        (_pm(r["replans"], r["replans_sd"], 1), _pm(r["paper_replans"], r["paper_replans_sd"], 2)),
        (_pm(r["route_changes"], r["route_changes_sd"], 1), "–"),
        (_success_cell(r), _paper_success_cell(r)),
        (_pm(r["flower_angle_deg"], r["flower_angle_sd_deg"], 1), "–"),
        (_pm(r["final_torque_nm"], r["final_torque_sd_nm"], 2), "–"),
    ]


CAPTION = (
    "Per start: mean ± sd over all trials (path length of the executed grasp-point path, planning time = "
    "trial time from start to end, simulated motion plus planning compute as the 400 s limit counts it, "
    "replans, route changes: replans whose new path leaves the stopped plan's remainder by 5 cm or more), "
    "goal offset over the successful trials; success = the settled grasp point within the goal radius at "
    "the end of the last plan, with the branch held, in time. Total: success rate with its Wilson 95 % "
    "interval. Flower-camera angle: between the flower's facing direction and its line of sight to the "
    "camera at the end of the trial (beyond the paper, which reports no angle; success stays its rule, about "
    "position only). Wrist torque at the end: the norm of the settled F/T torque, what the flower's turn "
    "costs the grasp (beyond the paper). Paper values: the paper's Table I (force-aware planner only), "
    "matched to a start by its position."
)


def table_markdown(table: pd.DataFrame) -> str:
    """Markdown: one section per variant, each metric as a `run | paper` pair of columns."""
    out = ["# Table I: planner performance per start, this run beside the paper", "", CAPTION, ""]
    for variant in ordered_variants(list(table["variant"].unique())):
        tv = table[table["variant"] == variant]
        out += [f"## {variant}", ""]
        head = ["Start", "xyz (m)"]
        for h in _HEADERS[2:]:
            head += [h, "paper"]
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "|".join(["---"] * len(head)) + "|")
        for _, r in tv.iterrows():
            cells = _cells(r)
            line = [cells[0][0], cells[1][0]]
            for sim, paper in cells[2:]:
                line += [sim, paper]
            out.append("| " + " | ".join(line) + " |")
        out.append("")
    return "\n".join(out)


_TEX = {
    "\\": r"\textbackslash{}",
    "{": r"\{",
    "}": r"\}",
    "$": r"\$",
    "&": r"\&",
    "#": r"\#",
    "%": r"\%",
    "_": r"\_",
    "^": r"\textasciicircum{}",
    "~": r"\textasciitilde{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
    "±": r"$\pm$",
    "–": "--",
    "—": "---",
    "≤": r"$\leq$",
    "≥": r"$\geq$",
    "×": r"$\times$",
    "°": r"$^\circ$",
}
"""Every character LaTeX treats specially, and the typographic ones the tables use, as LaTeX text."""


def _tex_escape(s: str) -> str:
    """``s`` as LaTeX text: one pass over the characters, so a replacement is never escaped again."""
    return "".join(_TEX.get(ch, ch) for ch in str(s))


def table_latex(table: pd.DataFrame) -> str:
    """LaTeX: Table I's layout per variant; each cell is ``run (paper)`` where the paper has a value."""
    lines = [
        "% Generated by branchbench report. Cells: this run (paper's Table I value).",
        r"\begin{table}[h!]",
        r"\centering",
        r"\caption{" + _tex_escape(CAPTION) + " Cells: this run (paper).}",
        r"\resizebox{\textwidth}{!}{",
        r"\begin{tabular}{|" + "l|" * len(_HEADERS) + "}",
        r"\hline",
    ]
    lines.append(" & ".join(rf"\textbf{{{_tex_escape(h)}}}" for h in _HEADERS) + r" \\ \hline")
    for variant in ordered_variants(list(table["variant"].unique())):
        lines.append(
            rf"\multicolumn{{{len(_HEADERS)}}}{{|l|}}{{\textbf{{{_tex_escape(variant)}}}}} \\ \hline"
        )
        for _, r in table[table["variant"] == variant].iterrows():
            cells = [sim if paper in ("", "–") else f"{sim} ({paper})" for sim, paper in _cells(r)]
            lines.append(" & ".join(_tex_escape(c) for c in cells) + r" \\ \hline")
    lines += [r"\end{tabular}", "}", r"\label{table:branchbench}", r"\end{table}", ""]
    return "\n".join(lines)


def write_tables(table: pd.DataFrame, out_dir: Path) -> list[Path]:
    """Write table.md, table.csv and table.tex into ``out_dir``; returns their paths."""
    paths = [out_dir / "table.md", out_dir / "table.csv", out_dir / "table.tex"]
    write_text(paths[0], table_markdown(table))
    write_text(paths[1], table.to_csv(index=False, float_format="%.6g"))
    write_text(paths[2], table_latex(table))
    return paths
