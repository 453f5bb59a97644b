"""branchbench.report.wilson and report.summary: the Wilson interval against its closed form, written out
independently; the planner comparison of summary.md."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from branchbench.report.summary import comparison_markdown
from branchbench.report.table_i import _HEADERS, table_i, table_latex, table_markdown
from branchbench.report.wilson import WILSON_Z, wilson_interval


def _wilson_closed_form(k: int, n: int, z: float) -> tuple[float, float]:
    """Wilson (1927): (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)."""
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@pytest.mark.parametrize("z", [WILSON_Z, 1.0, 2.575829])
def test_wilson_equals_closed_form(z: float) -> None:
    for n in range(1, 61):
        for k in range(n + 1):
            # Both are double-precision evaluations of one formula; they differ by float rounding only.
            assert wilson_interval(k, n, z) == pytest.approx(_wilson_closed_form(k, n, z), abs=1e-12)


def test_wilson_paper_total_and_empty() -> None:
    # The paper's 39/50 successes: 95 % Wilson interval [0.648, 0.872] (rounded to 1e-3).
    assert wilson_interval(39, 50) == pytest.approx((0.648, 0.872), abs=5e-4)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def _trials(variant: str, n: int, successes: int, replans: float, peaks: list[float]) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "variant": variant,
            "start": [1 + i % 5 for i in range(n)],
            "success": [i < successes for i in range(n)],
            "replans": replans,
            "short_replans": 0,
            "slip": False,
            "peak_fx_n": peaks,
            "peak_fy_n": 0.0,
            "peak_fz_n": 0.0,
        }
    )


def test_comparison_states_the_predictive_targets_as_they_come_out() -> None:
    """The targets are computed from the rows: met when they hold, 'not met' when one fails."""
    fa = _trials("force-aware", 10, 8, 4.0, [41.0] * 10)
    good = _trials("predictive", 10, 9, 1.0, [30.0] * 9 + [45.0])  # 90 %, 1 replan, 9/10 within 44 N
    text = "\n".join(comparison_markdown(pd.concat([fa, good]), 40.0, "per_axis"))
    assert "| predictive | 9/10 (90 %) |" in text and "| force-aware | 8/10 (80 %) |" in text
    assert "- met: success >= 90 %" in text and "- met: mean replans <= 3" in text
    assert "- met: >= 90 % of trials within 44 N" in text
    assert "9 vs 8 successes of 10, 1.0 vs 4.0 replans per trial" in text
    bad = _trials("predictive", 10, 8, 3.5, [30.0] * 8 + [45.0] * 2)
    text = "\n".join(comparison_markdown(pd.concat([fa, bad]), 40.0, "per_axis"))
    assert text.count("**not met**") == 3
    # No force-predicting variant, no targets.
    assert "What `" not in "\n".join(comparison_markdown(fa, 40.0, "per_axis"))


def test_unknown_stiffness_has_its_own_targets() -> None:
    """With E jittered per trial the issue's targets are success >= 85 % and 90 % within 44 N (no replan
    target): 86 % passes there and fails the 90 % of the known-stiffness campaign."""
    fa = _trials("force-aware", 50, 40, 4.0, [41.0] * 50)
    pred = _trials("predictive", 50, 43, 5.0, [30.0] * 50)  # 86 %, 5 replans per trial
    known = "\n".join(comparison_markdown(pd.concat([fa, pred]), 40.0, "per_axis"))
    assert "known stiffness" in known and "- **not met**: success >= 90 %" in known
    assert "- **not met**: mean replans <= 3" in known
    unknown = "\n".join(comparison_markdown(pd.concat([fa, pred]), 40.0, "per_axis", stiffness_jitter=0.3))
    assert "unknown stiffness (E varies +-30 % per trial" in unknown
    assert "- met: success >= 85 %" in unknown and "mean replans <=" not in unknown
    assert "- met: >= 90 % of trials within 44 N" in unknown


def _campaign_rows(route_changes: list[int] | None) -> pd.DataFrame:
    n = 4
    data = {
        "variant": "force-aware",
        "start": 1,
        "start_x": 0.66,
        "start_y": 0.046,
        "start_z": 0.52,
        "euclidean_distance_m": 0.5,
        "success": [True, True, False, True],
        "path_length_m": [0.6, 0.7, 0.8, 0.9],
        "goal_offset_m": [0.01, 0.02, 0.0, 0.03],
        "trial_time_s": 30.0,
        "replans": [3, 0, 5, 1],
        "final_torque_norm_nm": [0.2, 0.4, 0.6, 0.8],
    }
    if route_changes is not None:
        data["route_changes"] = route_changes
    return pd.DataFrame(data, index=range(n))


def test_table_i_reports_route_changes_beside_replans() -> None:
    """Route changes and the final wrist torque are Table I columns (issue 16): their mean and sd over the
    trials; a table without the column (an older run, a robot's bags) gives an empty cell, not an error."""
    t = table_i(_campaign_rows([1, 0, 2, 1]), (0.45, -0.43, 0.36))
    row = t[t["start"] == 1].iloc[0]
    assert row["route_changes"] == pytest.approx(1.0) and row["route_changes_sd"] == pytest.approx(
        0.8165, abs=1e-4
    )
    assert row["final_torque_nm"] == pytest.approx(0.5)
    md = table_markdown(t)
    assert "Route changes" in md and "1.0 ± 0.8" in md
    tex = table_latex(t)
    assert (
        r"\begin{tabular}{|" + "l|" * len(_HEADERS) + "}" in tex and f"multicolumn{{{len(_HEADERS)}}}" in tex
    )
    old = table_i(_campaign_rows(None), (0.45, -0.43, 0.36))
    assert math.isnan(old[old["start"] == 1].iloc[0]["route_changes"])
