"""The report of a family campaign ("orchard", issue 19): the branches, each variant against the baseline,
and each variant's outcomes, forces and model error over the family. Written as ``orchard.md`` and
``orchard.json`` (the same numbers).

A family campaign's start s (1-based) is the s-th branch file of the family in sorted order
(:func:`branchbench.config.family.family_files`); every variant runs the same (start, trial) seeds, so the
variants are paired by branch and trial.

**Branch descriptors** (:func:`describe_branch`), from the branch file's rest centreline (the spline the
simulation compiles, :class:`branchbench.geometry.centreline.Centreline`) and its r(s):

* ``length_m``: arc length of the centreline, base to free tip [m].
* ``grasp_arc_length_m``: ``length_m - branch.tip_length_m``, where the simulation grasps it [m].
* ``taper_ratio``: r(0) / r(s_grasp) [-]: how much thinner the branch is at the grasp than at its base.
* ``out_of_plane_max_m``: the planar model, clamped along the branch's direction at its base
  (:mod:`branchbench.model.base_frame`), lives in the plane through the base (the first centreline point)
  spanned by that direction and the chord to the grasp point; the largest distance of the centreline, base
  to grasp, from that plane [m] (0 for a straight branch). The true rest tangent is used: the planners'
  scan estimates it within its noise.
* ``out_of_plane_turn_deg``: the total variation of the tangent's angle out of that plane,
  ``∫ |d/ds asin(t(s) · n)| ds`` base to grasp [deg] (t the unit tangent, n the plane's normal): 0 for a
  branch in the plane, about the heading turn times cos(elevation) for the generator's shoots.

**Variant against baseline** (:func:`paired_change`): for each (start, trial) run by both, the log-ratio
``ln(x_variant / x_baseline)`` of peak deformation energy and of path length; the log-ratios of a branch's
trials are averaged, and the change is ``100 (exp(m) - 1)`` % of the mean m over branches (a geometric-mean
ratio), with the 95 % t-interval of m over branches mapped the same way. Why a t-interval of the log-ratio
rather than a bootstrap: a family has few branches (4-30), where a percentile bootstrap undercovers and
collapses to a point for identical ratios, while the mean of per-branch log-ratios is close to normal (the
log makes a ratio's halving and doubling symmetric); the interval needs no random numbers, so the same
trials give the same table. Pairs where either value is not finite are dropped and counted; so are pairs
where either is not positive (no log-ratio: e.g. a trial that never moved, path length 0).

**Per variant** (:func:`variant_summary`): successes with the Wilson 95 % interval; success among the trials
whose goal is feasible at the bound (``goal_least_load_n`` < ``sensing.threshold_n``; NaN: unknown, left
out); slips; median and 90th percentile of the peak force (the bound's test: max-axis or norm) and of the
peak torque norm; trials within the bound plus 10 % (44 N at 40 N, as summary.md); the median and 90th
percentile over trials of each trial's median model force error (N and %); mean replans and route changes.

Columns that an older run's trials.csv lacks (the deformation energies, the model errors,
``goal_least_load_n``) give NaN figures and a note saying so; nothing fails for their absence.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench.config.branch_file import BranchFile, load_branch_file
from branchbench.config.experiment import ExperimentConfig
from branchbench.io.atomic import write_text
from branchbench.report.claims import peak_column
from branchbench.report.table_i import ordered_variants
from branchbench.report.wilson import wilson_interval

BASELINE = "baseline"  # the variant the others are compared with
#: (trials.csv column, words) of the variant-against-baseline table.
PAIRED_METRICS = (("peak_deformation_energy_j", "peak deformation energy"), ("path_length_m", "path length"))
TOLERANCE_FACTOR = 1.1  # 'within tolerance': within the bound plus 10 % (44 N at 40 N), as summary.md
CONFIDENCE = 0.95  # of every interval
MM = 1e-3  # descriptor sampling step along the centreline [m]


@dataclass(frozen=True)
class BranchDescriptor:
    """What a branch file is like (definitions: module docstring). Lengths [m], angles [deg]."""

    start: int
    file: str
    name: str
    species: str
    length_m: float
    grasp_arc_length_m: float
    taper_ratio: float
    out_of_plane_max_m: float
    out_of_plane_turn_deg: float


@dataclass(frozen=True)
class PairedChange:
    """A variant's change against the baseline in one trials.csv column (method: module docstring)."""

    variant: str
    column: str
    present: bool  # trials.csv has the column
    n_pairs: int  # (start, trial) run by both
    n_used: int  # pairs with both values finite and positive
    n_nonfinite: int  # pairs dropped: a value NaN or Inf
    n_nonpositive: int  # pairs dropped: a value <= 0 (no log-ratio)
    n_branches: int  # branches with a used pair: the interval's sample
    change_pct: float  # 100 (geometric-mean ratio - 1) [%]
    ci_low_pct: float  # its 95 % t-interval over branches [%] (NaN below 2 branches)
    ci_high_pct: float


@dataclass(frozen=True)
class VariantSummary:
    """One variant over the family (definitions: module docstring). Forces [N], torques [N m]."""

    variant: str
    trials: int
    successes: int
    wilson_low: float
    wilson_high: float
    feasible_known: int  # trials with a finite goal_least_load_n
    feasible_trials: int
    feasible_successes: int
    feasible_wilson_low: float
    feasible_wilson_high: float
    slips: int
    peak_force_median_n: float
    peak_force_p90_n: float
    peak_torque_median_nm: float
    peak_torque_p90_nm: float
    within_tolerance: int
    model_error_known: int  # trials with a finite model_error_median_n
    model_error_median_n: float
    model_error_p90_n: float
    model_error_median_pct: float
    model_error_p90_pct: float
    mean_replans: float
    mean_route_changes: float


@dataclass(frozen=True)
class OrchardReport:
    """The orchard tables of one campaign, and how they were made."""

    family: str
    threshold_n: float
    threshold_mode: str
    tolerance_n: float
    branches: tuple[BranchDescriptor, ...]
    changes: tuple[PairedChange, ...]
    variants: tuple[VariantSummary, ...]
    notes: tuple[str, ...]


# --- branch descriptors ---------------------------------------------------------------------------


def describe_branch(
    branch: BranchFile, tip_length_m: float, start: int = 1, file: str = ""
) -> BranchDescriptor:
    """The descriptors of one branch file grasped ``tip_length_m`` [m] short of its free tip."""
    curve = branch.curve()
    length = curve.length_m
    grasp = length - tip_length_m
    taper, off_max, turn = math.nan, math.nan, math.nan
    if grasp > 0.0:
        r = branch.radius_at(np.array([0.0, grasp]), length)
        taper = float(r[0] / r[1])
        s = np.linspace(0.0, grasp, max(201, math.ceil(grasp / MM) + 1))  # (n,) [m]
        off_max, turn = _out_of_plane(curve.points_at(s), curve.tangents_at(s))
    return BranchDescriptor(start, file, branch.name, branch.species, length, grasp, taper, off_max, turn)


def _out_of_plane(p_in_base: np.ndarray, t_in_base: np.ndarray) -> tuple[float, float]:
    """(largest distance [m], total turn [deg]) of points (n, 3) and unit tangents (n, 3), base to grasp,
    from the model's plane: through the first point, spanned by the first tangent and the chord (0 and 0
    for a straight branch, which lies in every such plane)."""
    cross = np.cross(t_in_base[0], p_in_base[-1] - p_in_base[0])
    if float(np.linalg.norm(cross)) < 1e-12:
        return 0.0, 0.0
    normal = cross / np.linalg.norm(cross)
    distance = (p_in_base - p_in_base[0]) @ normal  # (n,) [m]
    angle = np.arcsin(np.clip(t_in_base @ normal, -1.0, 1.0))  # (n,) [rad]
    return float(np.abs(distance).max()), float(np.degrees(np.abs(np.diff(angle)).sum()))


def describe_family(files: Sequence[Path], tip_length_m: float) -> tuple[BranchDescriptor, ...]:
    """One descriptor per branch file, start s for the s-th file (ConfigError: a file that does not load)."""
    return tuple(
        describe_branch(load_branch_file(f), tip_length_m, start=i + 1, file=Path(f).name)
        for i, f in enumerate(files)
    )


# --- variant against baseline ---------------------------------------------------------------------


def _numeric(trials: pd.DataFrame, column: str) -> pd.Series:
    """A column as floats (all NaN when absent)."""
    if column not in trials.columns:
        return pd.Series(math.nan, index=trials.index, dtype=float)
    return pd.to_numeric(trials[column], errors="coerce").astype(float)


def t_interval(x: np.ndarray, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """(mean, low, high) of the two-sided t-interval of the mean of ``x`` (NaN bounds below 2 values)."""
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    m = float(np.mean(x))
    if len(x) < 2:
        return m, math.nan, math.nan
    from scipy.stats import t

    half = float(t.ppf(0.5 + confidence / 2.0, len(x) - 1)) * float(np.std(x, ddof=1)) / math.sqrt(len(x))
    return m, m - half, m + half


def paired_change(trials: pd.DataFrame, variant: str, column: str, baseline: str = BASELINE) -> PairedChange:
    """``variant`` against ``baseline`` in ``column``, paired by (start, trial) (module docstring)."""
    present = column in trials.columns
    key = ["start", "trial"]
    sides = [
        trials.loc[trials["variant"] == v, key].assign(x=_numeric(trials, column)[trials["variant"] == v])
        for v in (variant, baseline)
    ]
    pairs = sides[0].merge(sides[1], on=key, suffixes=("_v", "_b"))
    xv, xb = pairs["x_v"].to_numpy(float), pairs["x_b"].to_numpy(float)
    finite = np.isfinite(xv) & np.isfinite(xb)
    used = finite & (xv > 0) & (xb > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = pd.Series(np.log(xv / xb)[used], index=pairs["start"].to_numpy()[used])
    per_branch = log_ratio.groupby(level=0).mean().to_numpy()  # (branches,) [-]
    m, lo, hi = t_interval(per_branch)
    pct = [100.0 * math.expm1(v) if math.isfinite(v) else math.nan for v in (m, lo, hi)]
    return PairedChange(
        variant=variant,
        column=column,
        present=present,
        n_pairs=len(pairs),
        n_used=int(used.sum()),
        n_nonfinite=int((~finite).sum()),
        n_nonpositive=int((finite & ~used).sum()),
        n_branches=len(per_branch),
        change_pct=pct[0],
        ci_low_pct=pct[1],
        ci_high_pct=pct[2],
    )


# --- per variant ----------------------------------------------------------------------------------


def _quantiles(x: pd.Series) -> tuple[float, float]:
    """(median, 90th percentile) of the finite values (NaN when none)."""
    v = x.to_numpy(float)
    v = v[np.isfinite(v)]
    if not v.size:
        return math.nan, math.nan
    return float(np.median(v)), float(np.quantile(v, 0.9))


def variant_summary(tv: pd.DataFrame, threshold_n: float, threshold_mode: str) -> VariantSummary:
    """One variant's trials ``tv`` over the family (module docstring)."""
    n, k = len(tv), int(tv["success"].astype(bool).sum())
    least = _numeric(tv, "goal_least_load_n")
    known = least.notna() & np.isfinite(least)
    feasible = known & (least < threshold_n)
    kf = int((feasible & tv["success"].astype(bool)).sum())
    peak = peak_column(tv, threshold_mode)
    err_n, err_pct = _numeric(tv, "model_error_median_n"), _numeric(tv, "model_error_median_pct")
    wl, wh = wilson_interval(k, n)
    fl, fh = wilson_interval(kf, int(feasible.sum()))
    f50, f90 = _quantiles(peak)
    t50, t90 = _quantiles(_numeric(tv, "peak_torque_norm_nm"))
    e50, e90 = _quantiles(err_n)
    p50, p90 = _quantiles(err_pct)
    return VariantSummary(
        variant=str(tv["variant"].iloc[0]),
        trials=n,
        successes=k,
        wilson_low=wl,
        wilson_high=wh,
        feasible_known=int(known.sum()),
        feasible_trials=int(feasible.sum()),
        feasible_successes=kf,
        feasible_wilson_low=fl,
        feasible_wilson_high=fh,
        slips=int(tv["slip"].astype(bool).sum()),
        peak_force_median_n=f50,
        peak_force_p90_n=f90,
        peak_torque_median_nm=t50,
        peak_torque_p90_nm=t90,
        within_tolerance=int((peak <= TOLERANCE_FACTOR * threshold_n).sum()),
        model_error_known=int(np.isfinite(err_n.to_numpy(float)).sum()),
        model_error_median_n=e50,
        model_error_p90_n=e90,
        model_error_median_pct=p50,
        model_error_p90_pct=p90,
        mean_replans=float(_numeric(tv, "replans").mean()),
        mean_route_changes=float(_numeric(tv, "route_changes").mean()),
    )


# --- the report -----------------------------------------------------------------------------------


def _absent_notes(trials: pd.DataFrame) -> list[str]:
    """What the tables cannot say because trials.csv lacks a column or holds no finite value in it."""
    wanted = {
        "peak_deformation_energy_j": "the energy change against the baseline and the energy figure",
        "model_error_median_n": "the model's force error [N] and its figure",
        "model_error_median_pct": "the model's force error [%]",
        "goal_least_load_n": "success among feasible goals (run with campaign.goal_oracle)",
    }
    notes = []
    for column, what in wanted.items():
        if column not in trials.columns:
            notes.append(f"trials.csv has no {column} (an older run): {what} not known.")
        elif not np.isfinite(_numeric(trials, column).to_numpy(float)).any():
            notes.append(f"{column} is NaN in every trial: {what} not known.")
    return notes


def _drop_notes(changes: Sequence[PairedChange]) -> list[str]:
    out = []
    for c in changes:
        if c.present and (c.n_nonfinite or c.n_nonpositive):
            out.append(
                f"{c.variant} vs {BASELINE}, {c.column}: {c.n_nonfinite} of {c.n_pairs} pairs dropped "
                f"(a value NaN or Inf), {c.n_nonpositive} dropped (a value <= 0, no log-ratio)."
            )
    return out


def orchard_report(trials: pd.DataFrame, cfg: ExperimentConfig, files: Sequence[Path]) -> OrchardReport:
    """The orchard tables of ``trials`` on the family ``files`` (start s: the s-th file).

    Raises:
        ConfigError: a branch file that does not load.
    """
    branches = describe_family(files, cfg.branch.tip_length_m)
    variants = ordered_variants(list(trials["variant"].unique()))
    changes = tuple(
        paired_change(trials, v, column) for v in variants if v != BASELINE for column, _ in PAIRED_METRICS
    )
    summaries = tuple(
        variant_summary(trials[trials["variant"] == v], cfg.sensing.threshold_n, cfg.sensing.threshold_mode)
        for v in variants
    )
    notes = _absent_notes(trials) + _drop_notes(changes)
    if BASELINE not in variants:
        notes.append(f"no {BASELINE} trials: no variant-against-baseline figures.")
    beyond = trials[(trials["start"] < 1) | (trials["start"] > len(files))]
    if len(beyond):
        notes.append(
            f"{len(beyond)} trials have a start beyond the family's {len(files)} branch files: no descriptor."
        )
    # the config's name for it (a shipped family's name, or the path given): not this machine's directory
    family = str(getattr(cfg.branch, "family", None) or (Path(files[0]).parent if files else ""))
    thr = float(cfg.sensing.threshold_n)
    return OrchardReport(
        family=family,
        threshold_n=thr,
        threshold_mode=str(cfg.sensing.threshold_mode),
        tolerance_n=TOLERANCE_FACTOR * thr,
        branches=branches,
        changes=changes,
        variants=summaries,
        notes=tuple(notes),
    )


def _row(item: Any) -> dict[str, Any]:
    """A dataclass as a JSON object, NaN as null."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in asdict(item).items()}


def orchard_json(report: OrchardReport) -> str:
    """The report as JSON text (NaN written as null)."""
    data = {
        "family": report.family,
        "threshold_n": report.threshold_n,
        "threshold_mode": report.threshold_mode,
        "tolerance_n": report.tolerance_n,
        "interval": f"{100 * CONFIDENCE:.0f} % t-interval over branches of the mean per-branch log-ratio",
        "branches": [_row(b) for b in report.branches],
        "changes": [_row(c) for c in report.changes],
        "variants": [_row(v) for v in report.variants],
        "notes": list(report.notes),
    }
    return json.dumps(data, indent=1, allow_nan=False) + "\n"


def write_orchard(report: OrchardReport, out_dir: Path) -> list[Path]:
    """Write ``orchard.md`` and ``orchard.json`` into ``out_dir``, each atomically; returns their paths."""
    return [
        write_text(out_dir / "orchard.md", orchard_markdown(report)),
        write_text(out_dir / "orchard.json", orchard_json(report)),
    ]


# --- orchard.md -----------------------------------------------------------------------------------


def _f(x: float, spec: str = ".3g") -> str:
    """A number, or a dash when it is not known."""
    return format(x, spec) if math.isfinite(x) else "–"


def _rate(k: int, n: int, low: float, high: float) -> str:
    return f"{k}/{n} ({100 * k / n:.0f} %, [{100 * low:.0f}, {100 * high:.0f}] %)" if n else "–"


def _branch_lines(report: OrchardReport) -> list[str]:
    lines = [
        "## Branches",
        "",
        "Start s is the s-th branch file. Taper: r(0) / r(s_grasp). Out of plane: of the rest centreline, "
        "base to grasp, from the model's plane (through the base, spanned by the branch's direction there "
        "and the grasp point; largest distance, total turn of the tangent's angle out of it).",
        "",
        "| start | file | name | species | length [m] | grasp arc [m] | taper [-] | out of plane [mm] "
        "| out-of-plane turn [deg] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for b in report.branches:
        lines.append(
            f"| {b.start} | {b.file} | {b.name} | {b.species} | {_f(b.length_m)} | "
            f"{_f(b.grasp_arc_length_m)} | {_f(b.taper_ratio)} | {_f(1e3 * b.out_of_plane_max_m, '.1f')} | "
            f"{_f(b.out_of_plane_turn_deg, '.1f')} |"
        )
    return [*lines, ""]


def _change_lines(report: OrchardReport) -> list[str]:
    words = dict(PAIRED_METRICS)
    lines = [
        f"## Each variant against {BASELINE}",
        "",
        "Paired by (start, trial): the same seed. Change: the geometric-mean ratio over branches minus 1; "
        f"{100 * CONFIDENCE:.0f} % t-interval over branches of the mean per-branch log-ratio.",
        "",
        "| variant | metric | change [%] | 95 % interval [%] | branches | pairs used / run by both "
        "| dropped: NaN / <= 0 |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in report.changes:
        what = words.get(c.column, c.column) + ("" if c.present else " (not in trials.csv)")
        lines.append(
            f"| {c.variant} | {what} | {_f(c.change_pct, '+.1f')} | [{_f(c.ci_low_pct, '+.1f')}, "
            f"{_f(c.ci_high_pct, '+.1f')}] | {c.n_branches} | {c.n_used}/{c.n_pairs} | "
            f"{c.n_nonfinite} / {c.n_nonpositive} |"
        )
    return [*lines, ""]


def _variant_lines(report: OrchardReport) -> list[str]:
    tol = report.tolerance_n
    lines = [
        "## Each variant over the family",
        "",
        f"Successes with the Wilson 95 % interval. Feasible: goal_least_load_n < {report.threshold_n:g} N "
        f"(trials with it known in brackets). Peak force: {report.threshold_mode}.",
        "",
        f"| variant | successes | feasible: successes (known) | slips | within {tol:.0f} N | mean replans "
        "| mean route changes |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in report.variants:
        lines.append(
            f"| {v.variant} | {_rate(v.successes, v.trials, v.wilson_low, v.wilson_high)} | "
            f"{_rate(v.feasible_successes, v.feasible_trials, v.feasible_wilson_low, v.feasible_wilson_high)}"
            f" ({v.feasible_known}) | {v.slips} | {v.within_tolerance}/{v.trials} | "
            f"{_f(v.mean_replans, '.2f')} | {_f(v.mean_route_changes, '.2f')} |"
        )
    lines += [
        "",
        "Median / 90th percentile over trials. Model error: each trial's median force error of the model.",
        "",
        "| variant | peak force [N] | peak torque [N m] | model error [N] | model error [%] | trials with "
        "a model error |",
        "|---|---|---|---|---|---|",
    ]
    for v in report.variants:
        lines.append(
            f"| {v.variant} | {_f(v.peak_force_median_n, '.1f')} / {_f(v.peak_force_p90_n, '.1f')} | "
            f"{_f(v.peak_torque_median_nm, '.2f')} / {_f(v.peak_torque_p90_nm, '.2f')} | "
            f"{_f(v.model_error_median_n, '.2f')} / {_f(v.model_error_p90_n, '.2f')} | "
            f"{_f(v.model_error_median_pct, '.1f')} / {_f(v.model_error_p90_pct, '.1f')} | "
            f"{v.model_error_known}/{v.trials} |"
        )
    return [*lines, ""]


def orchard_markdown(report: OrchardReport) -> str:
    """orchard.md: the branches, each variant against the baseline, each variant over the family."""
    lines = [
        "# Orchard: the campaign over a family of branches",
        "",
        f"Family: {report.family or '–'} ({len(report.branches)} branch files). Force bound "
        f"{report.threshold_n:g} N ({report.threshold_mode}).",
        "",
        *_branch_lines(report),
        *_change_lines(report),
        *_variant_lines(report),
    ]
    if report.notes:
        lines += ["## Notes", "", *[f"- {n}" for n in report.notes], ""]
    return "\n".join(lines)
