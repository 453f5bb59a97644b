"""One figure of a family of branch files (``branchbench branches show``): each branch's rest shape from
above and from the side, its radius along s, and its masses.

Matplotlib's object API with the Agg canvas (no pyplot state, no window), as the other figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from branchbench.config.branch_file import BranchFile, load_branch_file
from branchbench.errors import InputFileError
from branchbench.io.atomic import save_figure

#: Marker of each kind of lumped mass.
_MARKERS = {"leaf": ".", "flower": "*", "fruit": "o", "other": "s"}
#: Samples along each branch for its curves.
_SAMPLES = 200


def branch_files_in(path: Path) -> list[Path]:
    """The branch files a ``branches show`` argument names: the ``*.toml`` of a directory, sorted, or one
    file.

    Raises:
        InputFileError: nothing there, or a directory without ``.toml`` files.
    """
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise InputFileError(f"{path}: no such branch file or directory")
    files = sorted(p for p in path.glob("*.toml") if p.is_file())
    if not files:
        raise InputFileError(f"{path}: no branch files (*.toml) in it")
    return files


def _mass_size(mass_kg: float) -> float:
    """Marker area [pt²] growing with the cube root of mass (a leaf small, an apple large)."""
    return float(12.0 + 400.0 * (mass_kg / 0.25) ** (2.0 / 3.0))


def branch_family_figure(branches: Sequence[BranchFile]) -> Figure:
    """Top view (x-y), side view (x-z) in the base frame [m], r(s) [mm], and masses along s/L (one row per
    branch, marker area with mass): every branch in one colour across the four panels."""
    fig = Figure(figsize=(13.0, 9.0), layout="constrained")
    FigureCanvasAgg(fig)
    top, side, radius, masses = fig.subplots(2, 2).ravel()
    colours = colormaps["viridis"](np.linspace(0.0, 0.9, max(1, len(branches))))
    for i, b in enumerate(branches):
        _draw_branch(b, i, colours[i], (top, side, radius, masses))
    for ax, (x, y) in ((top, ("x [m]", "y [m]")), (side, ("x [m]", "z [m]"))):
        ax.set(xlabel=x, ylabel=y, aspect="equal")
        ax.grid(alpha=0.3)
    top.set_title("rest centreline from above (base frame; o: base)")
    side.set_title("from the side")
    radius.set(xlabel="s [m]", ylabel="r [mm]", title="radius profile")
    radius.grid(alpha=0.3)
    masses.set(
        xlabel="s / L", ylabel="branch", title="masses (. leaf, * flower, o fruit; area ~ mass), knots (bars)"
    )
    masses.set_yticks(range(len(branches)), [b.name or str(k) for k, b in enumerate(branches)], fontsize=6)
    masses.set_xlim(0.0, 1.02)
    return fig


def _draw_branch(b: BranchFile, i: int, colour: np.ndarray, axes: tuple[Axes, Axes, Axes, Axes]) -> None:
    """Branch ``b`` (row ``i`` of the masses panel) on the four panels."""
    top, side, radius, masses = axes
    curve = b.curve()
    L = curve.length_m
    s = np.linspace(0.0, L, _SAMPLES)
    p = curve.points_at(s)
    for ax, k in ((top, 1), (side, 2)):
        ax.plot(p[:, 0], p[:, k], color=colour, lw=1.0)
        ax.plot(p[0, 0], p[0, k], "o", color=colour, ms=3)
    radius.plot(s, 1e3 * b.radius_at(s, L), color=colour, lw=1.0)
    for m in b.masses:
        at = curve.points_at(np.array([m.s_m]))[0]
        size = _mass_size(m.mass_kg)
        for ax, k in ((top, 1), (side, 2)):
            ax.scatter(at[0], at[k], s=size / 4, marker=_MARKERS[m.kind], color=colour, alpha=0.6)
        masses.scatter(m.s_m / L, i, s=size, marker=_MARKERS[m.kind], color=colour, alpha=0.7)
    for knot in b.knots:
        masses.plot([knot.start_m / L, knot.end_m / L], [i, i], color="k", lw=3, alpha=0.5)


def write_branch_figure(path: Path, out: Path) -> tuple[Path, int]:
    """Read the branch files at ``path`` (a directory or one file), draw them, write the figure to ``out``.

    Returns:
        The figure's path and how many branches it draws.

    Raises:
        InputFileError: no branch files there. ConfigError: a file is not a valid branch.
    """
    branches = [load_branch_file(p) for p in branch_files_in(path)]
    return save_figure(branch_family_figure(branches), out, dpi=120), len(branches)
