"""The Wilson interval of branchbench.report_tables against its closed form, written out independently."""

from __future__ import annotations

import math

import pytest

from branchbench.report_tables import WILSON_Z, wilson_interval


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
