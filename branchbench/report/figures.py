"""Report figures (matplotlib, object API on the Agg canvas: no pyplot, no display).

- ``forces.png``: the paper's Fig. 3 a/b/c, force against time of one trial per variant, picked to show the
  variant's behaviour: among a replanning variant's trials with replans (Fig. 3c), among a branch-blind
  variant's slipped trials (Fig. 3a), else among all its trials, the one whose peak force is the median;
  each panel's title says which rule picked it. The +-threshold band and the slip force lines.
- ``peak_force.png``: peak force of every trial per variant and start (box and points in the variant's
  colour, the point's marker its outcome), at most :data:`PAGE_WIDTH_IN` wide.
- ``replanned_paths.png``: the paper's Fig. 5b, every planned and replanned path (/plan) of the force-aware
  trial with the most plans (successful ones first), the followed grasp-point path dotted.
- ``paths.png``: executed grasp-point paths of all trials per start, in the variant's colour and line style,
  the outcome as the marker at the path's end.

Every figure takes a variant's colour, line style and marker from the registry; outcomes are markers.

MCAP logs are streamed through :func:`branchbench.report.bag_reduce.reduce_bag` (force traces and executed
paths of bounded size, whatever the log's length) and, for the /plan messages only,
:func:`branchbench.io.log_reader.read_log`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from branchbench.io.atomic import save_figure
from branchbench.io.log_reader import TrialRecord, read_log
from branchbench.io.topics import (
    EVENTS_TOPIC,
    GRASP_POSE_TOPIC,
    JOINT_STATES_TOPIC,
    PLAN_TOPIC,
    TOOL_POSE_TOPIC,
    WRENCH_TOPIC,
)
from branchbench.report import paper_data
from branchbench.report.bag_reduce import reduce_bag
from branchbench.report.table_i import ordered_variants

OUTCOME_MARKERS = {
    "success": "o",
    "slip": "X",
    "timeout": "s",
    "missed": "v",
    "stuck": "P",
    "replan-limit": "D",
    "no-plan": "^",
    "error": "*",
}
OTHER_OUTCOME_MARKER = "h"
PAGE_WIDTH_IN = 8.0
"""Widest figure that fits a printed page at its size [in] (peak_force.png)."""


def _outcome_marker(outcome: str) -> str:
    return OUTCOME_MARKERS.get(str(outcome), OTHER_OUTCOME_MARKER)


def _replans(name: str) -> bool:
    from branchbench.config import variants

    reg = variants.registry()
    return name in reg and reg[name].replans


def _knows_no_branch(name: str) -> bool:
    from branchbench.config import variants

    reg = variants.registry()
    return name in reg and not reg[name].zone_aware


def _in_paper_table(name: str) -> bool:
    from branchbench.config import variants

    reg = variants.registry()
    return name in reg and reg[name].paper_table


def variant_colour(name: str) -> str:
    """The registry's colour of a variant; an unknown one (a robot's bag label) is purple."""
    from branchbench.config import variants

    reg = variants.registry()
    return reg[name].colour if name in reg else "tab:purple"


def variant_style(name: str) -> str:
    """The registry's line style of a variant; dash-dotted for an unknown one."""
    from branchbench.config import variants

    reg = variants.registry()
    return reg[name].linestyle if name in reg else "-."


AXIS_COLOURS = {"fx": "tab:red", "fy": "tab:purple", "fz": "tab:blue"}
MAX_PATH_POINTS = 400
"""Executed paths are drawn with at most this many points (plots of 40 000-sample paths look the same)."""
DPI = 120


def _peak(trials: pd.DataFrame, threshold_mode: str) -> pd.Series:
    if threshold_mode == "norm":
        return pd.to_numeric(trials["peak_force_norm_n"], errors="coerce")
    return trials[["peak_fx_n", "peak_fy_n", "peak_fz_n"]].apply(pd.to_numeric, errors="coerce").max(axis=1)


def _trials(n: int) -> str:
    return f"{n} trial" if n == 1 else f"{n} trials"


def representative_trial(trials: pd.DataFrame, variant: str, threshold_mode: str) -> pd.Series | None:
    """The trial of ``variant`` with a log that shows its behaviour (module docstring)."""
    return representative_pick(trials, variant, threshold_mode)[0]


def representative_pick(
    trials: pd.DataFrame, variant: str, threshold_mode: str
) -> tuple[pd.Series | None, str]:
    """:func:`representative_trial` and why it was picked, in words (for the figure's caption)."""
    cand = trials[(trials["variant"] == variant) & (trials["log_path"] != "")]
    if cand.empty:
        return None, ""
    why = f"median peak force of its {_trials(len(cand))} with a log"
    if _replans(variant) and (pd.to_numeric(cand["replans"], errors="coerce") > 0).any():
        cand = cand[pd.to_numeric(cand["replans"], errors="coerce") > 0]  # Fig. 3c: a replanning trial
        why = f"median peak force of its {_trials(len(cand))} with replans"
    elif _knows_no_branch(variant) and cand["slip"].astype(bool).any():
        cand = cand[cand["slip"].astype(bool)]  # as the paper shows it (Fig. 3a): a trial that slipped
        why = f"median peak force of its {_trials(len(cand))} that slipped"
    peak = _peak(cand, threshold_mode)
    order = (peak - peak.median()).abs().fillna(np.inf)
    return cand.loc[order.sort_values(kind="stable").index[0]], why


def _placeholder(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
    ax.set_xticks([])
    ax.set_yticks([])


def forces_figure(trials: pd.DataFrame, ctx: Any, path: Path) -> Path:
    """forces.png (Fig. 3): see the module docstring."""
    variants = ordered_variants(list(trials["variant"].unique()))
    ncols = min(2, len(variants))  # two panels a row: four variants fit a page (was 18 in wide)
    nrows = -(-len(variants) // ncols)
    fig = Figure(figsize=(4.8 * ncols, 3.9 * nrows + 0.5), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[len(variants) :]:
        ax.set_axis_off()
    letters = "abcdefghij"
    for i, (ax, variant) in enumerate(zip(axes, variants, strict=False)):
        row, why = representative_pick(trials, variant, ctx.threshold_mode)
        if row is None:
            ax.set_title(f"({letters[i % 10]}) {variant}")
            _placeholder(ax, "no MCAP log")
            continue
        bag = reduce_bag(row["log_path"], ctx, topics=[WRENCH_TOPIC, EVENTS_TOPIC], trace=True)
        t0 = bag.start_time_s
        t_s, f, norm = bag.force.trace or (np.zeros(0), np.zeros((0, 3)), np.zeros(0))
        t = t_s - t0
        ax.axhspan(-ctx.threshold_n, ctx.threshold_n, color="tab:green", alpha=0.12, lw=0)
        for sign in (1, -1):
            ax.axhline(sign * ctx.threshold_n, color="tab:green", lw=0.8)
            ax.axhline(sign * ctx.slip_force_n, color="tab:red", lw=0.8, ls="--")
        for j, name in enumerate(("fx", "fy", "fz")):
            ax.plot(t, f[:, j], color=AXIS_COLOURS[name], lw=1.0, label=name.replace("f", "F_"))
        if len(f):
            ax.plot(t, norm, color="0.3", lw=0.8, ls=":", label="|F|")
        for te, kind in bag.events.marks:
            ax.axvline(te - t0, color="tab:red" if kind == "slip" else "0.6", lw=0.6, ls="-.")
        peak = _peak(pd.DataFrame([row]), ctx.threshold_mode).iloc[0]
        ax.set_title(
            f"({letters[i % 10]}) {variant}: start {row['start']}, trial {row['trial']}\n"
            f"{row['outcome']}, peak {peak:.0f} N, {int(row['replans'])} replans\npicked: {why}",
            fontsize=8,
        )
        lim = max(1.15 * ctx.slip_force_n, 1.05 * float(np.abs(f).max()) if len(f) else 0.0)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("force at the wrist sensor [N]")
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color=AXIS_COLOURS[k], label=k.replace("f", "F")) for k in AXIS_COLOURS]
    handles += [
        Line2D([], [], color="0.3", ls=":", label="|F|"),
        Line2D([], [], color="tab:green", label=f"±{ctx.threshold_n:g} N bound"),
        Line2D([], [], color="tab:red", ls="--", label=f"±{ctx.slip_force_n:g} N slip force"),
        Line2D([], [], color="0.6", ls="-.", label="replan / slip event"),
    ]
    # As many columns as the figure's width holds (a one-variant figure is 4.6 in wide: 2 columns).
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 3 * ncols), fontsize=8)
    save_figure(fig, path, dpi=DPI)
    return path


def peak_force_figure(trials: pd.DataFrame, ctx: Any, path: Path) -> Path:
    """peak_force.png: peak force of every trial per variant and start."""
    variants = ordered_variants(list(trials["variant"].unique()))
    starts = sorted(trials["start"].unique())
    peak = _peak(trials, ctx.threshold_mode)
    fig = Figure(figsize=(PAGE_WIDTH_IN, 4.8), layout="constrained")
    ax = fig.subplots()
    width = 0.8 / max(1, len(variants))
    for k, variant in enumerate(variants):
        colour = variant_colour(variant)
        for i, s in enumerate(starts):
            sel = (trials["variant"] == variant) & (trials["start"] == s)
            finite = np.isfinite(peak[sel].to_numpy())  # NaN and Inf peaks are counted elsewhere, not drawn
            vals = peak[sel].to_numpy()[finite]
            if not vals.size:
                continue
            x = i + (k - (len(variants) - 1) / 2) * width
            line = {"color": colour}
            ax.boxplot(
                [vals],
                positions=[x],
                widths=width * 0.8,
                showfliers=False,
                manage_ticks=False,
                boxprops=line,
                whiskerprops=line,
                capprops=line,
                medianprops={"color": colour, "lw": 2},
            )
            # Deterministic spread (no random jitter): points in rank order across the box width.
            spread = np.linspace(-0.3, 0.3, vals.size) * width if vals.size > 1 else np.zeros(1)
            outs = trials.loc[sel, "outcome"].to_numpy()[finite]
            xs = x + spread[np.argsort(np.argsort(vals))]
            for o in dict.fromkeys(outs):
                m = outs == o
                ax.scatter(xs[m], vals[m], s=22, color=colour, marker=_outcome_marker(o),
                           edgecolors="white", linewidths=0.4, zorder=3)  # fmt: skip
    ax.axhline(ctx.threshold_n, color="tab:green", lw=1, label=f"{ctx.threshold_n:g} N bound")
    ax.axhline(
        paper_data.INFORMED_MAX_FORCE_N, color="tab:orange", lw=1, ls=":", label="60 N (paper, informed)"
    )
    ax.axhline(ctx.slip_force_n, color="tab:red", lw=1, ls="--", label=f"{ctx.slip_force_n:g} N slip force")
    ax.set_xticks(range(len(starts)), [f"start {s}" for s in starts])
    what = "peak |F|" if ctx.threshold_mode == "norm" else "peak max-axis |F_i|"
    ax.set_ylabel(f"{what} per trial [N]")
    handles: list[Any] = [Line2D([], [], color=variant_colour(v), lw=6, alpha=0.5, label=v) for v in variants]
    outcomes = sorted(trials["outcome"].astype(str).unique())
    handles += [Line2D([], [], marker=_outcome_marker(o), ls="", color="0.3", label=o) for o in outcomes]
    handles += ax.get_legend_handles_labels()[0]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 5), fontsize=7)
    ax.set_title("Peak force per trial (colour: variant; marker: outcome)", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    save_figure(fig, path, dpi=DPI)
    return path


def _downsample(p: np.ndarray) -> np.ndarray:
    if len(p) <= MAX_PATH_POINTS:
        return p
    idx = np.unique(np.linspace(0, len(p) - 1, MAX_PATH_POINTS).astype(int))
    return p[idx]


def _executed_path(log: str | Path, ctx: Any) -> np.ndarray:
    """The executed grasp-point path of a log, evenly thinned to at most
    :data:`~branchbench.report.bounded.TRACE_BUCKETS` + 1 points while it streams (k, 3) [m]."""
    points = reduce_bag(log, ctx, topics=_PATH_TOPICS, trace=True).pose.points
    return points if points is not None else np.zeros((0, 3))


_PATH_TOPICS = [GRASP_POSE_TOPIC, TOOL_POSE_TOPIC, JOINT_STATES_TOPIC]


def _pick_replanned(trials: pd.DataFrame) -> tuple[pd.Series, TrialRecord] | None:
    fa = trials[(trials["log_path"] != "")]
    pref = fa[fa["variant"].map(_in_paper_table)]
    fa = pref if not pref.empty else fa
    fa = fa.assign(_ok=fa["success"].astype(bool), _r=pd.to_numeric(fa["replans"], errors="coerce").fillna(0))
    for _, row in fa.sort_values(["_ok", "_r"], ascending=[False, False], kind="stable").iterrows():
        rec = read_log(row["log_path"], topics=[PLAN_TOPIC])
        if rec.paths:
            return row, rec
    return None


def replanned_paths_figure(trials: pd.DataFrame, ctx: Any, path: Path) -> Path:
    """replanned_paths.png (Fig. 5b): planned and replanned paths of one trial, the followed path dotted; a
    third panel zooms into the goal region, where the replans are."""
    fig = Figure(figsize=(14, 4.8), layout="constrained")
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax2, axz = fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)
    picked = _pick_replanned(trials)
    if picked is None:
        _placeholder(ax2, "no /plan messages in any log")
        save_figure(fig, path, dpi=DPI)
        return path
    row, rec = picked
    cmap = colormaps["viridis"]
    n = len(rec.paths)
    for k, (_t, plan) in enumerate(rec.paths):
        p = plan[["x", "y", "z"]].to_numpy()
        colour = cmap(k / max(1, n - 1))
        # Every plan is named while the legend stays short; beyond 8 the colour bar numbers them.
        label = ("first plan" if k == 0 else f"replan {k}") if n <= 8 or k in (0, n - 1) else None
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=1.2, marker=".", ms=3, label=label)
        for ax in (ax2, axz):
            ax.plot(p[:, 0], p[:, 2], color=colour, lw=1.2, marker=".", ms=3)
    ex = _downsample(_executed_path(row["log_path"], ctx))
    g = ctx.goal_m
    circle = np.linspace(0, 2 * np.pi, 100)
    for ax in (ax2, axz):
        if len(ex):
            ax.plot(ex[:, 0], ex[:, 2], color="black", lw=2.0, ls=":")
        ax.scatter(g[0], g[2], color="tab:green", marker="*", s=120, zorder=4)
        ax.plot(
            g[0] + ctx.goal_radius_m * np.cos(circle),
            g[2] + ctx.goal_radius_m * np.sin(circle),
            color="tab:green",
        )
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]")
        # The zoom keeps its fixed limits (so its title's width holds): the box, not the data, adjusts.
        ax.set_aspect("equal", adjustable="datalim" if ax is ax2 else "box")
        ax.grid(alpha=0.3)
    if len(ex):
        ax3.plot(ex[:, 0], ex[:, 1], ex[:, 2], color="black", lw=2.0, ls=":", label="followed path")
        ax3.scatter(*ex[0], color="black", marker="^", s=40, label="start")
        ax2.scatter(ex[0, 0], ex[0, 2], color="black", marker="^", s=40)
    ax3.scatter(*g, color="tab:green", marker="*", s=120, label="goal")
    half = 1.6 * ctx.goal_radius_m
    axz.set_xlim(g[0] - half, g[0] + half)
    axz.set_ylim(g[2] - half, g[2] + half)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax2.set_title("side view (x-z), goal radius circle", fontsize=9)
    axz.set_title(f"goal region (x-z, {2 * half * 100:.0f} cm across): the replans", fontsize=9)
    fig.legend(*ax3.get_legend_handles_labels(), loc="outside lower center", ncols=min(8, n + 3), fontsize=7)
    if n > 8:
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        bar = fig.colorbar(ScalarMappable(Normalize(0, n - 1), cmap), ax=axz, fraction=0.05)
        bar.set_label("plan (0: first, k: replan k)", fontsize=8)
    fig.suptitle(
        f"{row['variant']}, start {row['start']}, trial {row['trial']}: {n} plans ({n - 1} replans), "
        f"{row['outcome']}",
        fontsize=10,
    )
    save_figure(fig, path, dpi=DPI)
    return path


def paths_figure(trials: pd.DataFrame, ctx: Any, path: Path) -> Path:
    """paths.png: executed grasp-point paths of all trials per start, in the variant's colour, the outcome
    as the marker at each path's end."""
    starts = sorted(trials["start"].unique())
    ncols = min(3, len(starts))
    nrows = int(np.ceil(len(starts) / ncols))
    fig = Figure(figsize=(4.6 * ncols, 4.2 * nrows + 0.6), layout="constrained")
    with_logs = trials[trials["log_path"] != ""]
    for i, s in enumerate(starts):
        ax = fig.add_subplot(nrows, ncols, i + 1, projection="3d")
        rows = with_logs[with_logs["start"] == s]
        # One collection per panel (not one Line3D per trial): 150 trials draw as 5 artists.
        lines, colours, styles = [], [], []
        for _, row in rows.iterrows():
            p = _downsample(_executed_path(row["log_path"], ctx))  # (k, 3) [m]
            if len(p) > 1:
                lines.append(p)
                colours.append(variant_colour(row["variant"]))
                styles.append(variant_style(row["variant"]))
                ax.scatter(*p[-1], color=colours[-1], marker=_outcome_marker(row["outcome"]), s=22, zorder=4)
        if lines:
            ax.add_collection3d(
                Line3DCollection(lines, colors=colours, linestyles=styles, linewidths=0.9, alpha=0.8)
            )
            ax.auto_scale_xyz(*np.vstack(lines).T, had_data=True)
        ax.scatter(*ctx.goal_m, color="tab:green", marker="*", s=80)
        if 1 <= s <= len(ctx.starts_m):
            ax.scatter(*ctx.starts_m[s - 1], color="black", marker="^", s=30)
        ax.set_title(f"start {s}: {len(rows)} trials with logs", fontsize=9)
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.set_zlabel("z [m]", fontsize=8)
        ax.tick_params(labelsize=7)
    outcomes = sorted(trials["outcome"].astype(str).unique())
    handles = [
        Line2D([], [], color=variant_colour(v), ls=variant_style(v), label=v)
        for v in ordered_variants(list(trials["variant"].unique()))
    ]
    handles += [
        Line2D([], [], color="0.3", marker=_outcome_marker(o), ls="", label=f"end: {o}") for o in outcomes
    ]
    handles += [
        Line2D([], [], color="tab:green", marker="*", ls="", label="goal"),
        Line2D([], [], color="black", marker="^", ls="", label="start"),
    ]
    # As many legend columns as the figure's width holds (~1.4 in each), so that no entry is clipped.
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=max(2, min(len(handles), int(3.3 * ncols))),
        fontsize=8,
    )
    fig.suptitle("Executed grasp-point paths (base frame)", fontsize=10)
    save_figure(fig, path, dpi=DPI)
    return path


def write_figures(trials: pd.DataFrame, ctx: Any, out_dir: Path) -> list[Path]:
    """Write the four figures into ``out_dir``; returns their paths."""
    makers: Sequence[tuple[str, Any]] = (
        ("forces.png", forces_figure),
        ("peak_force.png", peak_force_figure),
        ("replanned_paths.png", replanned_paths_figure),
        ("paths.png", paths_figure),
    )
    return [make(trials, ctx, out_dir / name) for name, make in makers]
