"""The figures of a family campaign ("orchard", issue 19), beside orchard.md (matplotlib's object API on the
Agg canvas: no pyplot, no display). One colour per variant (the registry's); a failed trial is a hollow
marker, a successful one filled.

- ``orchard_strip.png``: per branch (x: the family's branches, in start order or sorted by a descriptor),
  the share of each variant's trials that succeeded (top) and every trial's peak force with the bound
  (bottom).
- ``orchard_energy_path.png``: every trial's peak deformation energy against its path length; the energy
  axis is logarithmic when the finite positive energies span more than :data:`LOG_SPAN` times.
- ``orchard_model_error.png``: each trial's median model force error (``model_error_median_n``) against the
  branch's taper ratio and against its largest out-of-plane distance (two panels).

A figure whose column is absent or NaN in every trial says so in its panel instead of drawing points.
"""

from __future__ import annotations

from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from branchbench.io.atomic import save_figure
from branchbench.report.claims import peak_column
from branchbench.report.figures import DPI, PAGE_WIDTH_IN, variant_colour
from branchbench.report.orchard import BranchDescriptor, OrchardReport
from branchbench.report.table_i import ordered_variants

LOG_SPAN = 100.0
"""Energies spanning more than this ratio (max / min) are drawn on a log axis [-]."""
MARKER_SIZE = 26


def descriptor_frame(report: OrchardReport) -> pd.DataFrame:
    """The branch descriptors, one row per start (columns: :class:`BranchDescriptor`'s fields)."""
    names = [f.name for f in fields(BranchDescriptor)]
    return pd.DataFrame([asdict(b) for b in report.branches], columns=names)


def _numeric(trials: pd.DataFrame, column: str) -> np.ndarray:
    """A column as floats (n,) (all NaN when absent)."""
    if column not in trials.columns:
        return np.full(len(trials), np.nan)
    return pd.to_numeric(trials[column], errors="coerce").to_numpy(float)


def _note(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def _points(ax: Any, x: np.ndarray, y: np.ndarray, success: np.ndarray, colour: str) -> None:
    """Filled markers for successes, hollow ones for failures; non-finite points are not drawn."""
    ok = np.isfinite(x) & np.isfinite(y)
    for won, face in ((True, colour), (False, "none")):
        m = ok & (success == won)
        ax.scatter(x[m], y[m], s=MARKER_SIZE, facecolors=face, edgecolors=colour, linewidths=1.0, zorder=3)


def _legend(fig: Figure, variants: list[str], extra: list[Any] | None = None) -> None:
    handles: list[Any] = [
        Line2D([], [], color=variant_colour(v), marker="o", ls="", label=v) for v in variants
    ]
    handles += [
        Line2D([], [], color="0.3", marker="o", ls="", label="success"),
        Line2D([], [], color="0.3", marker="o", ls="", markerfacecolor="none", label="failure"),
        *(extra or []),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize=8)


def _branch_order(trials: pd.DataFrame, report: OrchardReport, sort_by: str | None) -> list[int]:
    """Starts in x order: by ``sort_by`` (a descriptor; NaN last), else by start."""
    starts = sorted(set(trials["start"].astype(int)) | {b.start for b in report.branches})
    if sort_by is None:
        return starts
    key = {b.start: float(getattr(b, sort_by)) for b in report.branches}
    return sorted(starts, key=lambda s: (not np.isfinite(key.get(s, np.nan)), key.get(s, 0.0), s))


def strip_figure(trials: pd.DataFrame, report: OrchardReport, path: Path, sort_by: str | None = None) -> Path:
    """orchard_strip.png: success and peak force per branch (module docstring)."""
    variants = ordered_variants(list(trials["variant"].unique()))
    order = _branch_order(trials, report, sort_by)
    x_of = {s: i for i, s in enumerate(order)}
    width = 0.7 / max(1, len(variants))
    fig = Figure(figsize=(max(PAGE_WIDTH_IN, 0.35 * len(order)), 6.0), layout="constrained")
    ax_rate, ax_peak = fig.subplots(2, 1, sharex=True, height_ratios=[1, 2])
    peak = peak_column(trials, report.threshold_mode).to_numpy(float)
    success = trials["success"].astype(bool).to_numpy()
    for k, v in enumerate(variants):
        sel = (trials["variant"] == v).to_numpy()
        offset = (k - (len(variants) - 1) / 2) * width
        x = np.array([x_of[s] for s in trials["start"].astype(int)[sel]], dtype=float) + offset
        _points(ax_peak, x, peak[sel], success[sel], variant_colour(v))
        rate = trials[sel].groupby("start")["success"].mean()
        ax_rate.scatter([x_of[int(s)] + offset for s in rate.index], rate.to_numpy(), s=MARKER_SIZE,
                        color=variant_colour(v), zorder=3)  # fmt: skip
    ax_peak.axhline(report.threshold_n, color="tab:green", lw=1)
    names = {b.start: b.name or f"start {b.start}" for b in report.branches}
    ax_peak.set_xticks(range(len(order)), [names.get(s, f"start {s}") for s in order],
                       rotation=90 if len(order) > 8 else 0, fontsize=7)  # fmt: skip
    what = "peak |F|" if report.threshold_mode == "norm" else "peak max-axis |F_i|"
    ax_peak.set_ylabel(f"{what} per trial [N]")
    ax_peak.set_xlabel("branch" + (f" (sorted by {sort_by})" if sort_by else ""))
    ax_rate.set_ylabel("successes [-]")
    ax_rate.set_ylim(-0.05, 1.05)
    for ax in (ax_rate, ax_peak):
        ax.grid(alpha=0.3, axis="y")
    bound = Line2D([], [], color="tab:green", label=f"{report.threshold_n:g} N bound")
    _legend(fig, variants, [bound])
    fig.suptitle("Success and peak force per branch of the family", fontsize=10)
    save_figure(fig, path, dpi=DPI)
    return path


def energy_path_figure(trials: pd.DataFrame, report: OrchardReport, path: Path) -> Path:
    """orchard_energy_path.png: peak deformation energy against path length (module docstring)."""
    variants = ordered_variants(list(trials["variant"].unique()))
    fig = Figure(figsize=(PAGE_WIDTH_IN * 0.75, 5.0), layout="constrained")
    ax = fig.subplots()
    energy, length = _numeric(trials, "peak_deformation_energy_j"), _numeric(trials, "path_length_m")
    success = trials["success"].astype(bool).to_numpy()
    finite = np.isfinite(energy) & np.isfinite(length)
    if not finite.any():
        why = "absent from trials.csv" if "peak_deformation_energy_j" not in trials else "NaN in every trial"
        _note(ax, f"peak_deformation_energy_j {why}: no energy to draw")
    for v in variants:
        sel = (trials["variant"] == v).to_numpy()
        _points(ax, length[sel], energy[sel], success[sel], variant_colour(v))
    drawn = energy[finite]
    if drawn.size and (drawn > 0).all() and drawn.max() > LOG_SPAN * drawn.min():
        ax.set_yscale("log")
    ax.set_xlabel("executed grasp-point path length [m]")
    ax.set_ylabel("peak deformation energy [J]")
    ax.grid(alpha=0.3)
    _legend(fig, variants)
    ax.set_title("Peak deformation energy against path length, every trial", fontsize=10)
    save_figure(fig, path, dpi=DPI)
    return path


def model_error_figure(trials: pd.DataFrame, report: OrchardReport, path: Path) -> Path:
    """orchard_model_error.png: the model's force error against taper and out-of-plane (module docstring)."""
    variants = ordered_variants(list(trials["variant"].unique()))
    desc = descriptor_frame(report).set_index("start")
    starts = trials["start"].astype(int)
    error = _numeric(trials, "model_error_median_n")
    success = trials["success"].astype(bool).to_numpy()
    fig = Figure(figsize=(PAGE_WIDTH_IN, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    panels = (("taper_ratio", 1.0, "taper ratio r(0) / r(s_grasp) [-]"),
              ("out_of_plane_max_m", 1e3, "largest out-of-plane distance [mm]"))  # fmt: skip
    for ax, (column, scale, label) in zip(axes, panels, strict=True):
        x = scale * starts.map(desc[column]).to_numpy(float)  # NaN for a start beyond the family
        for v in variants:
            sel = (trials["variant"] == v).to_numpy()
            _points(ax, x[sel], error[sel], success[sel], variant_colour(v))
        if not (np.isfinite(x) & np.isfinite(error)).any():
            why = "absent from trials.csv" if "model_error_median_n" not in trials else "not known"
            _note(ax, f"model_error_median_n {why}")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("median model force error per trial [N]")
    _legend(fig, variants)
    fig.suptitle("The model's force error against the branch's shape", fontsize=10)
    save_figure(fig, path, dpi=DPI)
    return path


def write_orchard_figures(trials: pd.DataFrame, report: OrchardReport, out_dir: Path) -> list[Path]:
    """Write the three orchard figures into ``out_dir``; returns their paths."""
    return [
        strip_figure(trials, report, out_dir / "orchard_strip.png"),
        energy_path_figure(trials, report, out_dir / "orchard_energy_path.png"),
        model_error_figure(trials, report, out_dir / "orchard_model_error.png"),
    ]
