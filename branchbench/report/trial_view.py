"""``branchbench show``: one trial in one figure, for people without Foxglove.

Given a trial's MCAP (``RUN/mcap/force-aware-s1-t3.mcap``, or a robot's bag), or a run directory and a
trial key (``force-aware-s1-t3``), it writes ``<trial>.png``:

- (a) the force at the wrist sensor (F_x, F_y, F_z, |F|) against time, the +-bound band, the slip force
  line and the events (plans, replans, force stops, slip, goal);
- (b) the torque (T_x, T_y, T_z);
- (c) and (d) the executed grasp-point path from above (x-y) and from the side (x-z), every planned path
  (/plan) in plan order, the start, the goal and its radius;
- the title: variant, start, trial and outcome (the MCAP's ``trial`` metadata, else its file name), the
  bound and where it comes from, and the predictive planner's final EI estimate when the run's
  ``trials.csv`` records one (the MCAP does not carry EI; a bag alone shows none, and says so).

The bound, slip force and goal come from the run's ``run.json`` (the directory above ``mcap/``), else from
the paper's defaults, and the title says which. Nothing is re-simulated: everything drawn is in the MCAP.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from branchbench.errors import InputFileError
from branchbench.io.atomic import save_figure
from branchbench.io.log_reader import TrialRecord, read_log
from branchbench.report.bags import executed_path_in_base
from branchbench.report.context import RunContext, load_context
from branchbench.report.figures import AXIS_COLOURS, DPI

EVENT_STYLE = {
    "replan": ("0.45", "-."),
    "force_limit": ("tab:orange", ":"),
    "slip": ("tab:red", "-"),
    "goal_reached": ("tab:green", "-"),
}
TORQUE_COLOURS = {"tx": "tab:red", "ty": "tab:purple", "tz": "tab:blue"}


def resolve_trial(target: Path, key: str | None) -> tuple[Path, Path | None]:
    """(the MCAP, its run directory or None) of ``show TARGET [KEY]``.

    Raises:
        InputFileError: no such file, a directory without the key, or no MCAP of that key in it.
    """
    if key is None:
        if target.is_dir():
            raise InputFileError(
                f"{target}: a run directory; name a trial too, e.g. `show {target} force-aware-s1-t1`"
            )
        if not target.is_file():
            raise InputFileError(f"{target}: no such file")
        run = target.parent.parent if target.parent.name == "mcap" else None
        return target, run if run is not None and (run / "run.json").is_file() else None
    mcap = target / "mcap" / f"{key}.mcap"
    if not mcap.is_file():
        have = sorted(p.stem for p in (target / "mcap").glob("*.mcap"))[:5]
        hint = f" (it has e.g. {', '.join(have)})" if have else ""
        raise InputFileError(f"{mcap}: no such trial log{hint}")
    return mcap, target


def _trial_row(run: Path | None, key: str) -> dict[str, Any] | None:
    if run is None or not (run / "trials.csv").is_file():
        return None
    df = pd.read_csv(run / "trials.csv", keep_default_na=False)
    keys = df["variant"].astype(str) + "-s" + df["start"].astype(str) + "-t" + df["trial"].astype(str)
    hit = df[keys == key]
    return None if hit.empty else hit.iloc[0].to_dict()


def _ei_text(row: dict[str, Any] | None) -> str:
    if row is None:
        return "no EI estimate (the MCAP carries none; a run's trials.csv does, for a predictive trial)"
    try:
        ei = float(row.get("ei_estimate_n_m2", math.nan))
    except (TypeError, ValueError):
        ei = math.nan
    return (
        f"final EI estimate {ei:.3g} N m^2"
        if math.isfinite(ei)
        else "no EI estimate (not a predictive trial)"
    )


def show_trial(mcap: Path, run: Path | None, out: Path) -> Path:
    """Write the figure of the module docstring for ``mcap`` to ``out``; returns ``out``."""
    save_figure(trial_figure(mcap, run), out, dpi=DPI)
    return out


def trial_figure(mcap: Path, run: Path | None) -> Figure:
    """The figure of the module docstring for ``mcap`` (of the run directory ``run``, if any)."""
    rec = read_log(mcap)
    ctx = load_context(run) if run is not None else load_context(mcap.parent)
    key = mcap.stem
    named = re.fullmatch(r"(.+)-s(\d+)-t(\d+)", key)  # run-trials' file naming
    meta = {**(dict(zip(("variant", "start", "trial"), named.groups(), strict=True)) if named else {}),
            **rec.metadata.get("trial", {})}  # fmt: skip
    title = f"{meta.get('variant', key)}, start {meta.get('start', '?')}, trial {meta.get('trial', '?')}"
    row = _trial_row(run, key)
    outcome = next((ev.value for _t, ev in rec.parsed_events() if ev.kind == "outcome"), "")
    fig = Figure(figsize=(12, 8), layout="constrained")
    ax_f, ax_t, ax_xy, ax_xz = fig.subplots(2, 2).ravel()
    _traces(ax_f, ax_t, rec, ctx)
    _paths(ax_xy, ax_xz, rec, ctx)
    where = "run.json" if ctx.config is not None and run is not None else "the paper's defaults"
    fig.suptitle(
        f"{title}: {outcome or 'no outcome event'}\nbound ±{ctx.threshold_n:g} N, slip "
        f"{ctx.slip_force_n:g} N (from {where}); {_ei_text(row)}",
        fontsize=10,
    )
    return fig


def _traces(ax_f: Any, ax_t: Any, rec: TrialRecord, ctx: RunContext) -> None:
    w = rec.wrench
    t0 = rec.start_time_s
    t = w["t_s"].to_numpy() - t0 if len(w) else np.zeros(0)
    ax_f.axhspan(-ctx.threshold_n, ctx.threshold_n, color="tab:green", alpha=0.12, lw=0, label="±bound")
    for sign in (1, -1):
        ax_f.axhline(
            sign * ctx.slip_force_n,
            color="tab:red",
            lw=0.8,
            ls="--",
            label="slip force" if sign > 0 else None,
        )
    for name, colour in AXIS_COLOURS.items():
        if len(w):
            ax_f.plot(t, w[name].to_numpy(), color=colour, lw=1.0, label=name.replace("f", "F_"))
    if len(w):
        ax_f.plot(
            t,
            np.linalg.norm(w[["fx", "fy", "fz"]].to_numpy(), axis=1),
            color="0.3",
            ls=":",
            lw=0.8,
            label="|F|",
        )
        for name, colour in TORQUE_COLOURS.items():
            ax_t.plot(t, w[name].to_numpy(), color=colour, lw=1.0, label=name.replace("t", "T_"))
    else:
        ax_f.text(0.5, 0.5, "no wrench messages", ha="center", transform=ax_f.transAxes)
    seen: set[str] = set()
    for te, ev in rec.parsed_events():
        kind = "replan" if ev.kind == "plan" and ev.value not in ("", "0") else ev.kind
        if kind in EVENT_STYLE:
            colour, ls = EVENT_STYLE[kind]
            for ax in (ax_f, ax_t):
                ax.axvline(
                    te - t0,
                    color=colour,
                    ls=ls,
                    lw=0.8,
                    label=kind.replace("_", " ") if kind not in seen and ax is ax_f else None,
                )
            seen.add(kind)
    ax_f.set_ylabel("force at the wrist sensor [N]")
    ax_t.set_ylabel("torque at the wrist sensor [N m]")
    for ax, letter in ((ax_f, "a"), (ax_t, "b")):
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", ncols=2)
        ax.set_title(f"({letter}) {'force' if ax is ax_f else 'torque'}", fontsize=9)


def _paths(ax_xy: Any, ax_xz: Any, rec: TrialRecord, ctx: RunContext) -> None:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    n = len(rec.paths)
    for k, (_t, plan) in enumerate(rec.paths):
        p = plan[["x", "y", "z"]].to_numpy()
        label = "first plan" if k == 0 else (f"replan {k}" if n <= 8 or k == n - 1 else None)
        colour = cmap(k / max(1, n - 1))
        ax_xy.plot(p[:, 0], p[:, 1], color=colour, lw=1.1, label=label)
        ax_xz.plot(p[:, 0], p[:, 2], color=colour, lw=1.1)
    ex = executed_path_in_base(rec, ctx)[1]
    if len(ex):
        ax_xy.plot(ex[:, 0], ex[:, 1], color="black", ls=":", lw=2, label="executed")
        ax_xz.plot(ex[:, 0], ex[:, 2], color="black", ls=":", lw=2)
        ax_xy.scatter(ex[0, 0], ex[0, 1], color="black", marker="^", s=40, label="start", zorder=4)
        ax_xz.scatter(ex[0, 0], ex[0, 2], color="black", marker="^", s=40, zorder=4)
    g, r = ctx.goal_m, ctx.goal_radius_m
    c = np.linspace(0, 2 * np.pi, 100)
    for ax, (i, j), letter in ((ax_xy, (0, 1), "c"), (ax_xz, (0, 2), "d")):
        ax.scatter(
            g[i], g[j], color="tab:green", marker="*", s=120, zorder=4, label="goal" if ax is ax_xy else None
        )
        ax.plot(g[i] + r * np.cos(c), g[j] + r * np.sin(c), color="tab:green", lw=0.8)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]" if j == 1 else "z [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_title(f"({letter}) grasp point, {'top' if j == 1 else 'side'} view (base frame)", fontsize=9)
    if not n and not len(ex):
        ax_xy.text(0.5, 0.5, "no path in the log", ha="center", transform=ax_xy.transAxes)
    ax_xy.legend(fontsize=7, loc="best")
