"""The paper's claims checked against a run: one :class:`ClaimCheck` per claim of
:data:`branchbench.report.paper_data.CLAIMS`, each with its verdict, the measured figures and the rule."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from branchbench.report import paper_data
from branchbench.report.paper_data import PAPER_SUCCESSES, PAPER_TRIALS
from branchbench.report.wilson import wilson_interval


@dataclass(frozen=True)
class ClaimCheck:
    """One paper claim against this run.

    Attributes:
        key: :class:`~branchbench.report.paper_data.PaperClaim` key.
        claim: The claim's text.
        source: Where in the paper.
        verdict: "agrees", "partly", "disagrees" or "not tested".
        measured: The measured figures, one sentence or more.
        rule: The rule that gave the verdict.
    """

    key: str
    claim: str
    source: str
    verdict: str
    measured: str
    rule: str


def peak_column(trials: pd.DataFrame, threshold_mode: str) -> pd.Series:
    """Per trial peak force under the run's threshold test: max |F_i| (per_axis) or max |F| (norm) [N];
    NaN when an axis's peak is not known."""
    if threshold_mode == "norm":
        return pd.to_numeric(trials["peak_force_norm_n"], errors="coerce")
    axes = trials[["peak_fx_n", "peak_fy_n", "peak_fz_n"]].apply(pd.to_numeric, errors="coerce")
    return axes.max(axis=1, skipna=False)  # a NaN axis leaves the peak unknown, never the other two's


def check_claims(
    trials: pd.DataFrame,
    threshold_n: float,
    slip_force_n: float,
    threshold_mode: str,
) -> list[ClaimCheck]:
    """Check each claim of :data:`branchbench.report.paper_data.CLAIMS` against the trials.

    What the reading is a load of (the absolute load on a branch at rest, or the change since a preloaded
    start) the summary states once, in its header: a verdict names the peak only (issue 18).

    Args:
        trials: One row per trial.
        threshold_n: The run's force bound [N].
        slip_force_n: The run's slip force [N].
        threshold_mode: "per_axis" or "norm" (which peak the force claims use).
    """
    peak = peak_column(trials, threshold_mode)
    what = "peak max-axis |F_i|" if threshold_mode != "norm" else "peak |F|"
    checks = []
    for claim in paper_data.CLAIMS:
        sel = trials["variant"] == claim.variant
        judged = sel & judged_mask(trials, peak, force=claim.key in FORCE_CLAIMS)
        n, total = int(judged.sum()), int(sel.sum())
        if n == 0:
            measured = f"no {claim.variant} trials" if total == 0 else f"none of the {total} {claim.variant} "
            if total:
                measured += "trials can be judged (unjudged, or a NaN or Inf peak force)"
            checks.append(ClaimCheck(claim.key, claim.text, claim.source, "not tested", measured, ""))
            continue
        tv, pk = trials[judged], peak[judged]
        check = _CHECKERS[claim.key](claim, tv, pk, n, what, threshold_n, slip_force_n)
        if total > n:
            left = (
                f" Judged on {n} of {total} {claim.variant} trials: {total - n} left out (outcome unjudged"
                + (", or a NaN or Inf peak force)." if claim.key in FORCE_CLAIMS else ").")
            )
            check = replace(check, measured=check.measured + left)
        checks.append(check)
    return checks


FORCE_CLAIMS = ("baseline_slip", "informed_below_60", "force_aware_within_40")
"""Claims about the force: judged only on trials with a finite peak."""


def judged_mask(trials: pd.DataFrame, peak: pd.Series, force: bool) -> pd.Series:
    """Trials a claim can be judged on: outcome not ``unjudged`` and, for a claim about the force
    (``force``), a finite peak."""
    ok = trials["outcome"].astype(str) != "unjudged"
    if force:
        ok &= pd.Series(np.isfinite(peak.to_numpy(dtype=float)), index=trials.index)
    return ok


def _c_baseline(claim, tv, pk, n, what, thr, slip_n) -> ClaimCheck:
    slips = int(tv["slip"].astype(bool).sum())
    over = int((pk >= slip_n).sum())
    measured = (
        f"{slips}/{n} baseline trials slipped; {over}/{n} reached {slip_n:.0f} N; median {what} "
        f"{pk.median():.1f} N, max {pk.max():.1f} N."
    )
    if "post_slip_force_n" in tv.columns:
        after = pd.to_numeric(tv["post_slip_force_n"], errors="coerce").dropna()
        if len(after):
            measured += (
                f" After the slip the force reading settles at median |F| {after.median():.1f} N "
                f"(max {after.max():.1f} N, {len(after)} logged slips)"
                + (
                    "; it drops to about zero, as the paper's does."
                    if after.median() < 5.0
                    else "; the paper's trace drops to zero."
                )
            )
    verdict = "agrees" if slips >= n / 2 else ("partly" if slips > 0 else "disagrees")
    return ClaimCheck(
        claim.key, claim.text, claim.source, verdict, measured, "agrees: >= half slip; partly: some"
    )


def _c_informed(claim, tv, pk, n, what, thr, slip_n) -> ClaimCheck:
    limit = paper_data.INFORMED_MAX_FORCE_N
    below = int((pk < limit).sum())
    slips = int(tv["slip"].astype(bool).sum())
    measured = (
        f"{below}/{n} informed trials stayed below {limit:.0f} N ({what} median {pk.median():.1f} N, "
        f"max {pk.max():.1f} N); {slips} slipped."
    )
    verdict = "agrees" if below == n else ("partly" if below >= n / 2 else "disagrees")
    return ClaimCheck(claim.key, claim.text, claim.source, verdict, measured, "agrees: all; partly: >= half")


def _c_force_aware(claim, tv, pk, n, what, thr, slip_n) -> ClaimCheck:
    within = int((pk <= thr).sum())
    tol = 1.1 * thr
    within_tol = int((pk <= tol).sum())
    over = pk[pk > thr] - thr
    above = pd.to_numeric(tv["time_above_threshold_s"], errors="coerce")
    overshoot = (
        f"; the {len(over)} that exceeded it overshot by median {over.median():.1f} N, "
        f"max {over.max():.1f} N before the replan took hold, "
        f"{above[pk > thr].mean():.2f} s above the bound per trial on average"
        if len(over)
        else ""
    )
    measured = f"{within}/{n} force-aware trials stayed within ±{thr:.0f} N ({what}){overshoot}."
    verdict = "agrees" if within_tol >= 0.9 * n else ("partly" if within_tol >= n / 2 else "disagrees")
    rule = f"agrees: >= 90 % of trials within {tol:.0f} N (bound + 10 %, a replan needs the bound exceeded)"
    return ClaimCheck(claim.key, claim.text, claim.source, verdict, measured, rule + "; partly: >= half")


def _c_success(claim, tv, pk, n, what, thr, slip_n) -> ClaimCheck:
    k = int(tv["success"].astype(bool).sum())
    lo, hi = wilson_interval(k, n)
    p_paper = PAPER_SUCCESSES / PAPER_TRIALS
    per_start = ", ".join(
        f"start {s}: {int(g['success'].astype(bool).sum())}/{len(g)}" for s, g in tv.groupby("start")
    )
    outcomes = ", ".join(f"{o}: {c}" for o, c in tv["outcome"].astype(str).value_counts().items())
    measured = (
        f"{k}/{n} = {100 * k / n:.0f} % (Wilson 95 % [{100 * lo:.0f}, {100 * hi:.0f}] %) against "
        f"{PAPER_SUCCESSES}/{PAPER_TRIALS} = {100 * p_paper:.0f} %; {per_start}; outcomes: {outcomes}."
    )
    verdict = "agrees" if lo <= p_paper <= hi else "disagrees"
    return ClaimCheck(
        claim.key, claim.text, claim.source, verdict, measured, "agrees: 78 % inside the interval"
    )


def _c_replans(claim, tv, pk, n, what, thr, slip_n) -> ClaimCheck:
    r = pd.to_numeric(tv["replans"], errors="coerce")
    per_start = tv.assign(r=r).groupby("start")["r"].mean()
    lo, hi = paper_data.PAPER_REPLANS_RANGE
    inside = int(((per_start >= lo) & (per_start <= hi)).sum())
    listing = ", ".join(f"start {s}: {v:.1f}" for s, v in per_start.items())
    measured = (
        f"mean {r.mean():.1f} replans per trial (sd {r.std(ddof=1) if n > 1 else 0.0:.1f}, "
        f"max {r.max():.0f}) against the paper's {paper_data.PAPER_MEAN_REPLANS:.0f}; per start {listing}."
    )
    if inside == len(per_start):
        verdict = "agrees"
    elif lo <= r.mean() <= hi or inside > 0:
        verdict = "partly"
    else:
        verdict = "disagrees"
    return ClaimCheck(
        claim.key,
        claim.text,
        claim.source,
        verdict,
        measured,
        f"agrees: every start's mean in {lo:.0f}-{hi:.0f}",
    )


_CHECKERS = {
    "baseline_slip": _c_baseline,
    "informed_below_60": _c_informed,
    "force_aware_within_40": _c_force_aware,
    "success_rate": _c_success,
    "replans": _c_replans,
}
