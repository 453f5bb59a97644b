"""Safety-map outputs (paper Fig. 2a and Fig. 4): CSV table, figures, dense map, provenance.

The only place where the safety map meets matplotlib (the CSV is written without pandas: see
:func:`columns_csv`). Every file is written atomically
(:mod:`branchbench.atomic`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import BranchbenchError
from branchbench.io.atomic import save_figure, write_bytes
from branchbench.io.provenance import provenance
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import DenseMap, SampledMap, load_or_build_dense_map, save_dense_map
from branchbench.model.sampled_cache import load_or_sample_safety_map
from branchbench.model.zones import ZONE_NAMES

ZONE_COLOURS = {"safe": "#2ca02c", "caution": "#ff9f1c", "risky": "#d62728"}

#: Progress callback: (phase description, done, total).
PhaseProgress = Callable[[str, int, int], None]


def sampled_columns(sampled: SampledMap) -> dict[str, np.ndarray]:
    """One entry per sampled end-point: x, z [m], zone, energy/EI [1/m], force/EI [1/m^2], solve time [ms]."""
    shapes = sampled.shapes
    return {
        "x": sampled.points_m[:, 0],
        "z": sampled.points_m[:, 1],
        "zone": np.array([s.zone for s in shapes]),
        "energy_over_EI": np.array([s.energy_over_EI for s in shapes], dtype=float),
        "fx_over_EI": np.array([s.tip_force_over_EI[0] for s in shapes], dtype=float),
        "fz_over_EI": np.array([s.tip_force_over_EI[1] for s in shapes], dtype=float),
        "solve_ms": np.array([s.solve_time_s * 1e3 for s in shapes], dtype=float),
    }


def _cell(value: Any) -> str:
    """A CSV cell: floats as %.6g, NaN empty (as pandas writes them), anything else as text."""
    if isinstance(value, float | np.floating):
        return "" if np.isnan(value) else f"{value:.6g}"
    return str(value)


def columns_csv(columns: dict[str, np.ndarray]) -> bytes:
    """The columns as CSV text (header, then one line per row). No pandas: this runs on every
    ``branchbench safety-map``, and importing pandas would cost more than writing 200 lines."""
    lines = [",".join(columns)]
    lines += [",".join(_cell(v) for v in row) for row in zip(*columns.values(), strict=True)]
    return ("\n".join(lines) + "\n").encode()


def _zone_axes(ax: Any, L: float) -> None:
    """Square x-z axes of +-1.05 L around the clamped base."""
    ax.set_xlim(-L * 1.05, L * 1.05)
    ax.set_ylim(-L * 1.05, L * 1.05)
    ax.set_aspect("equal")


def plot_safety_map(sampled: SampledMap, dense: DenseMap, path: Path) -> None:
    """Fig. 4: sampled end-points by zone, the dense map faintly behind, the base and the reach circle.

    Drawn cheaply (this runs on every ``branchbench safety-map``): the object API on the Agg canvas, one
    rasterized image for the dense map, one scatter per zone, fixed margins (one draw, where
    ``bbox_inches="tight"`` draws twice).
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure

    L = sampled.length_m
    fig = Figure(figsize=(5.6, 5.6))
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.09, top=0.94)
    ax = fig.subplots()
    cmap = ListedColormap([ZONE_COLOURS[z] for z in ZONE_NAMES])
    zones = dense.zones.astype(float).T  # (nz, nr)
    full = np.concatenate([zones[:, :0:-1], zones], axis=1)  # mirror r -> -r for the x-z plane
    ax.imshow(
        full,
        origin="lower",
        extent=(-L, L, -L, L),
        cmap=cmap,
        vmin=-0.5,
        vmax=2.5,
        alpha=0.18,
        interpolation="nearest",
        rasterized=True,
    )
    for code, name in enumerate(ZONE_NAMES):
        sel = sampled.zones == code
        x, z = sampled.points_m[sel].T
        ax.scatter(x, z, s=16, c=ZONE_COLOURS[name], label=f"{name} ({sel.sum()})")
    t = np.linspace(0, 2 * np.pi, 300)
    ax.plot(L * np.cos(t), L * np.sin(t), "k--", lw=0.8, label="reach |p| = L")
    ax.plot([0], [0], "ks", ms=7, label="clamped base")
    ax.plot([0, 0], [0, L], "k-", lw=1.5, alpha=0.5, label="rest shape")
    _zone_axes(ax, L)
    ax.set_xlabel("x relative to base [m]")
    ax.set_ylabel("z relative to base [m]")
    ax.set_title(f"Safety map: {len(sampled.shapes)} end-points, L = {L:.2f} m, seed {sampled.seed}")
    ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    save_figure(fig, path, dpi=130)


def plot_branch_shapes(sampled: SampledMap, path: Path, per_zone: int = 5) -> None:
    """Fig. 2a: a few solved minimum-energy shapes from each zone.

    Per zone one LineCollection holds the shapes and one scatter their tips (colours from the default
    cycle), however many shapes ``per_zone`` asks for.
    """
    from matplotlib import rcParams
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    L = sampled.length_m
    cycle = rcParams["axes.prop_cycle"].by_key()["color"]
    fig = Figure(figsize=(10.0, 4.0))
    fig.subplots_adjust(left=0.085, right=0.985, bottom=0.13, top=0.84, wspace=0.16)
    axes = fig.subplots(1, 3, sharex=True, sharey=True)
    for ax, name in zip(axes, ZONE_NAMES, strict=True):
        solved = [s for s in sampled.shapes if s.zone == name and s.ok]
        shown = solved[:per_zone]
        colours = [cycle[i % len(cycle)] for i in range(len(shown))]
        if shown:
            ax.add_collection(LineCollection([s.points for s in shown], colors=colours, linewidths=1.6))
            tips = np.array([s.tip_m for s in shown])  # (k, 2) [m]
            ax.scatter(tips[:, 0], tips[:, 1], s=25, c=colours, zorder=3)
        unsolved = [s for s in sampled.shapes if s.zone == name and not s.ok][:per_zone]
        if unsolved:
            tips = np.array([s.tip_m for s in unsolved])  # (k, 2) [m]
            ax.scatter(tips[:, 0], tips[:, 1], s=36, c="k", marker="x", linewidths=1.2)
        ax.plot([0], [0], "ks", ms=6)
        ax.set_title(f"{name}: {len(solved)} solved" + (f", {len(unsolved)}+ unsolved" if unsolved else ""))
        _zone_axes(ax, L)
        ax.set_xlabel("x [m]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("z [m]")
    fig.suptitle("Minimum bending energy shapes (x: unsolved / out of reach)")
    save_figure(fig, path, dpi=130)


def write_safety_map_outputs(
    cfg: ExperimentConfig, out_dir: Path, progress: PhaseProgress | None = None
) -> list[Path]:
    """Build (or load) the dense map, sample the paper's map, and write every output to ``out_dir``.

    Returns:
        The paths written.
    """
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise BranchbenchError(f"{out_dir}: cannot create output directory: {err.strerror}") from None
    if not os.access(out_dir, os.W_OK):
        raise BranchbenchError(f"{out_dir}: output directory is not writable")
    model = BranchModel(cfg.model)
    dense = load_or_build_dense_map(
        model, progress=(lambda d, t: progress("dense map", d, t)) if progress else None
    )
    L = cfg.branch.grasp_arc_length_m
    seed = cfg.safety_map.seed
    sampled, cached = load_or_sample_safety_map(
        model,
        dense,
        L,
        cfg.safety_map.samples,
        np.random.default_rng(seed),
        seed,
        progress=(lambda d, t: progress("end-points", d, t)) if progress else None,
    )
    paths = [out_dir / n for n in ("safety_map.csv", "safety_map.png", "branch_shapes.png")]
    paths += [out_dir / "dense_map.npz", out_dir / "safety_map.json"]
    columns = sampled_columns(sampled)
    write_bytes(paths[0], columns_csv(columns))
    plot_safety_map(sampled, dense, paths[1])
    plot_branch_shapes(sampled, paths[2])
    save_dense_map(dense, paths[3])
    counts = {name: int((sampled.zones == code).sum()) for code, name in enumerate(ZONE_NAMES)}
    meta = provenance(
        cfg,
        seed,
        length_m=L,
        samples=cfg.safety_map.samples,
        zone_counts=counts,
        dense_map_key=dense.key,
        dense_map_shape=list(dense.zones.shape),
        median_solve_ms=float(np.nanmedian(columns["solve_ms"])),
        sampled_map_from_cache=cached,
    )
    write_bytes(paths[4], (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode())
    return paths
