"""summary.md: the run in brief, the claim checks, every variant beside the paper's force-aware planner
with what a force-predicting variant adds (its targets, met or not), and the flower-camera angle."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import pandas as pd

from branchbench.report import paper_data
from branchbench.report.claims import ClaimCheck, peak_column
from branchbench.report.paper_data import PAPER_SUCCESSES, PAPER_TRIALS
from branchbench.report.table_i import ordered_variants
from branchbench.report.wilson import wilson_interval


def summary_markdown(
    checks: Sequence[ClaimCheck],
    trials: pd.DataFrame,
    run_info: dict[str, Any],
    notes: Sequence[str] = (),
    sections: Sequence[str] = (),
) -> str:
    """summary.md: the run in brief, then each claim with its verdict and measured figures."""
    counts = {v: (int(g["success"].astype(bool).sum()), len(g)) for v, g in trials.groupby("variant")}
    unjudged = trials["outcome"].astype(str).eq("unjudged").groupby(trials["variant"]).sum()
    lines = ["# Paper claims checked against this run", ""]
    for key, value in run_info.items():
        lines.append(f"- {key}: {value}")
    for v in ordered_variants(list(counts)):
        k, n = counts[v]
        u = int(unjudged.get(v, 0))
        lines.append(f"- {v}: {n} trials, {k} successes" + (f", {u} unjudged" if u else ""))
    lines += unreadable_lines(trials)
    few = _too_few(checks, counts)
    if few:
        lines.append(
            f"- **Too few trials to judge** a claim on fewer than {MIN_TRIALS_TO_JUDGE} trials of its "
            "variant: such verdicts below are the rule's output only, not a judgement."
        )
    lines += ["", "| claim | paper | verdict |", "|---|---|---|"]
    for c in checks:
        lines.append(f"| {c.claim} | {c.source} | **{few.get(c.key, c.verdict)}** |")
    lines.append("")
    for c in checks:
        lines += [
            f"## {c.key}: {few.get(c.key, c.verdict)}",
            "",
            f"*Paper ({c.source}):* {c.claim}",
            "",
            f"*This run:* {c.measured}",
        ]
        if c.rule:
            lines += ["", f"*Rule:* {c.rule}."]
        lines.append("")
    lines += list(sections)
    lines += flower_markdown(trials)
    if notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
    return "\n".join(lines)


def unreadable_lines(trials: pd.DataFrame) -> list[str]:
    """The run-in-brief lines that count what could not be read: unreadable force samples of bags, and
    NaN or Inf values written in a trials table (``trials.attrs["nonfinite"]``)."""
    lines = []
    if "unreadable_force_samples" in trials:
        bad = pd.to_numeric(trials["unreadable_force_samples"], errors="coerce").fillna(0)
        if bad.sum():
            lines.append(
                f"- unreadable force samples (NaN, Inf or implausible): {int(bad.sum())} in "
                f"{int((bad > 0).sum())} of {len(trials)} bags"
            )
    nonfinite = trials.attrs.get("nonfinite") or {}
    if nonfinite:
        cols = ", ".join(f"{c} {k}" for c, k in sorted(nonfinite.items()))
        lines.append(f"- NaN or Inf values in the trials table: {sum(nonfinite.values())} ({cols})")
    return lines


MIN_TRIALS_TO_JUDGE = 10
"""Fewer trials of a claim's variant than this: the verdict reads "too few trials to judge"."""


def _too_few(checks: Sequence[ClaimCheck], counts: dict[str, tuple[int, int]]) -> dict[str, str]:
    """Verdict text of the claims whose variant has too few trials, by claim key."""
    variant_of = {c.key: c.variant for c in paper_data.CLAIMS}
    out = {}
    for c in checks:
        n = counts.get(variant_of.get(c.key, ""), (0, 0))[1]
        if 0 < n < MIN_TRIALS_TO_JUDGE and c.verdict != "not tested":
            out[c.key] = (
                f"too few trials to judge: {n} of {variant_of[c.key]}; the rule alone says {c.verdict}"
            )
    return out


#: Targets of a force-predicting variant (issue 9): in the calibrated config, where the planner is told the
#: branch's stiffness, and where it is not (E drawn per trial, ``campaign.youngs_modulus_jitter`` > 0; the
#: issue's campaign uses +-30 %). None: no target on that figure.
PREDICTIVE_TARGETS: dict[str, float | None] = {"success": 0.90, "mean_replans": 3.0, "within_tolerance": 0.90}
PREDICTIVE_TARGETS_UNKNOWN_STIFFNESS: dict[str, float | None] = {
    "success": 0.85,
    "mean_replans": None,
    "within_tolerance": 0.90,
}


def comparison_markdown(
    trials: pd.DataFrame, threshold_n: float, threshold_mode: str, stiffness_jitter: float = 0.0
) -> list[str]:
    """Every variant of the run against the paper's force-aware figures (Table I and V-C), and what a
    force-predicting variant adds (beyond the paper): success with its interval, replans, peaks.

    ``stiffness_jitter`` (the run's ``campaign.youngs_modulus_jitter``) picks the targets: the planner knows
    the branch's stiffness when it is 0, and does not otherwise."""
    peak = peak_column(trials, threshold_mode)
    tol = 1.1 * threshold_n
    lines = [
        "## Every planner beside the paper's force-aware planner (beyond the paper)",
        "",
        f"Same seeds for every variant (a paired comparison). Peak: max-axis |F_i| ({threshold_mode}); "
        f"'within {tol:.0f} N' is the bound plus 10 %.",
        "",
        "| planner | successes | Wilson 95 % | mean replans | short replans | within "
        f"{threshold_n:.0f} N | within {tol:.0f} N | peak median / max [N] | slips |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| force-aware, the paper's robot | {PAPER_SUCCESSES}/{PAPER_TRIALS} "
        f"({100 * PAPER_SUCCESSES / PAPER_TRIALS:.0f} %) | "
        f"{_percent_interval(PAPER_SUCCESSES, PAPER_TRIALS)} | {paper_data.PAPER_MEAN_REPLANS:.0f} | – | – | "
        "– | – | – |",
    ]
    stats = {}
    for v in ordered_variants(list(trials["variant"].unique())):
        sel = trials["variant"] == v
        stats[v] = st = _variant_stats(trials[sel], peak[sel], threshold_n, tol)
        lines.append(
            f"| {v} | {st['k']}/{st['n']} ({100 * st['k'] / st['n']:.0f} %) | "
            f"{_percent_interval(st['k'], st['n'])} | {st['replans']:.1f} | {_one(st['short'])} | "
            f"{st['within']}/{st['n']} | {st['within_tol']}/{st['n']} | {st['median']:.1f} / "
            f"{st['max']:.1f} | {st['slips']} |"
        )
    lines.append("")
    return lines + _predictive_lines(stats, tol, stiffness_jitter)


def _percent_interval(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"[{100 * lo:.0f}, {100 * hi:.0f}] %"


def _one(x: float) -> str:
    return f"{x:.1f}" if math.isfinite(x) else "–"


def _variant_stats(tv: pd.DataFrame, pk: pd.Series, thr: float, tol: float) -> dict[str, Any]:
    n, k = len(tv), int(tv["success"].astype(bool).sum())
    short = pd.to_numeric(tv.get("short_replans", pd.Series(dtype=float)), errors="coerce")
    return {
        "n": n,
        "k": k,
        "replans": float(pd.to_numeric(tv["replans"], errors="coerce").mean()),
        "short": float(short.mean()) if short.notna().any() else math.nan,
        "within": int((pk <= thr).sum()),
        "within_tol": int((pk <= tol).sum()),
        "median": float(pk.median()),
        "max": float(pk.max()),
        "slips": int(tv["slip"].astype(bool).sum()),
    }


def _predictive_lines(stats: dict[str, dict[str, Any]], tol: float, stiffness_jitter: float) -> list[str]:
    """For each force-predicting variant: its targets met or not, and the gain over force-aware."""
    from branchbench.config import variants

    lines: list[str] = []
    reg = variants.registry()
    for v, st in stats.items():
        if v not in reg or not reg[v].predicts_force:
            continue
        lines += [f"### What `{v}` adds", "", _targets_basis(stiffness_jitter), ""]
        checks = _target_checks(st, tol, stiffness_jitter)
        lines += [f"- {'met' if ok else '**not met**'}: {what}" for what, ok in checks]
        fa = stats.get(variants.paper_table_variant())
        if fa is not None:
            lines.append(
                f"- against {variants.paper_table_variant()} on the same seeds: {st['k']} vs {fa['k']} "
                f"successes of {st['n']}, {st['replans']:.1f} vs {fa['replans']:.1f} replans per trial, "
                f"peak median {st['median']:.1f} vs {fa['median']:.1f} N, {st['within_tol']} vs "
                f"{fa['within_tol']} trials within {tol:.0f} N; the paper's robot: {PAPER_SUCCESSES}/"
                f"{PAPER_TRIALS} successes, about {paper_data.PAPER_MEAN_REPLANS:.0f} replans per trial."
            )
        lines.append("")
    return lines


def _targets_basis(stiffness_jitter: float) -> str:
    if stiffness_jitter > 0:
        return (
            "Targets for a branch of unknown stiffness (E varies "
            f"+-{100 * stiffness_jitter:.0f} % per trial; the planner is told the nominal E):"
        )
    return "Targets for a branch of known stiffness (the calibrated config):"


def _target_checks(st: dict[str, Any], tol: float, stiffness_jitter: float) -> list[tuple[str, bool]]:
    t = PREDICTIVE_TARGETS_UNKNOWN_STIFFNESS if stiffness_jitter > 0 else PREDICTIVE_TARGETS
    checks = []
    if t["success"] is not None:
        checks.append((f"success >= {100 * t['success']:.0f} %", st["k"] >= t["success"] * st["n"]))
    if t["mean_replans"] is not None:
        checks.append(
            (f"mean replans <= {t['mean_replans']:.0f} (paper: 20)", st["replans"] <= t["mean_replans"])
        )
    if t["within_tolerance"] is not None:
        checks.append(
            (
                f">= {100 * t['within_tolerance']:.0f} % of trials within {tol:.0f} N",
                st["within_tol"] >= t["within_tolerance"] * st["n"],
            )
        )
    return checks


def flower_markdown(trials: pd.DataFrame) -> list[str]:
    """The flower-camera angle at the end of the trials, per variant (beyond the paper)."""
    if "flower_camera_angle_deg" not in trials:
        return []
    lines = [
        "## The flower and the camera (beyond the paper)",
        "",
        "Angle between the flower's facing direction and its line of sight to the camera at the end of each "
        "trial [deg]. The paper's task is to turn the flower towards the camera; its success rule (and ours) "
        "is about the grasp point's position only, so this is reported beside it.",
        "",
        "| variant | trials | median | 25-75 % | max | successes within 10 deg |",
        "|---|---|---|---|---|---|",
    ]
    for v in ordered_variants(list(trials["variant"].unique())):
        tv = trials[trials["variant"] == v]
        a = pd.to_numeric(tv["flower_camera_angle_deg"], errors="coerce")
        ok = tv["success"].astype(bool)
        if a.dropna().empty:
            lines.append(f"| {v} | {len(tv)} | – | – | – | – |")
            continue
        q1, q2, q3 = a.quantile([0.25, 0.5, 0.75])
        within = int(((a <= 10.0) & ok).sum())
        lines.append(
            f"| {v} | {len(tv)} | {q2:.1f} | {q1:.1f}-{q3:.1f} | {a.max():.1f} | {within}/{int(ok.sum())} |"
        )
    return lines + [""]
