"""`branchbench compare A B`: Table I's metrics side by side with intervals and the difference, overlaid
force traces of matching trials, compare.md."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest
from bad_input_helpers import assert_one_line, invoke
from test_report import _make_run

from branchbench.report.compare import _rate_diff, compare_runs


def test_newcombe_interval_of_a_published_example() -> None:
    """Newcombe (1998), Stat. Med. 17:873, example (a): 56/70 against 48/80, difference 0.2000, hybrid
    score interval 0.0524 to 0.3339."""
    d, lo, hi = _rate_diff(48, 80, 56, 70)
    assert (
        d == pytest.approx(0.2)
        and lo == pytest.approx(0.0524, abs=1e-4)
        and hi == pytest.approx(0.3339, abs=1e-4)
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("compare")
    a = _make_run(root / "a", starts=(1,), trials=3)
    b = root / "b"
    shutil.copytree(a, b)
    df = pd.read_csv(b / "trials.csv")
    fa = df["variant"] == "force-aware"
    df.loc[fa, "peak_fx_n"] += 5.0  # B's force-aware peaks 5 N higher
    df.loc[fa & (df["trial"] == 0), ["success", "outcome"]] = [False, "timeout"]  # and one success fewer
    df = df[df["variant"] != "informed"]  # B has no informed trials
    df.to_csv(b / "trials.csv", index=False)
    return a, b


def test_table_has_both_sides_and_the_difference(runs: tuple[Path, Path], tmp_path: Path) -> None:
    a, b = runs
    paths = compare_runs(a, b, tmp_path / "cmp")
    assert [p.name for p in paths] == ["compare.csv", "compare.md", "compare_forces.png"]
    t = pd.read_csv(tmp_path / "cmp" / "compare.csv")
    assert sorted(t["variant"].unique()) == ["baseline", "force-aware"]
    rate = t[(t["variant"] == "force-aware") & (t["metric"] == "success rate")].iloc[0]
    assert rate["a"] == pytest.approx(200 / 3) and rate["b"] == pytest.approx(100 / 3)
    assert (
        rate["b_minus_a"] == pytest.approx(-100 / 3)
        and rate["diff_low"] < rate["b_minus_a"] < rate["diff_high"]
    )
    peak = t[(t["variant"] == "force-aware") & (t["metric"] == "peak force")].iloc[0]
    assert peak["b_minus_a"] == pytest.approx(5.0, abs=1e-9)
    same = t[(t["variant"] == "baseline") & (t["metric"] == "path length")].iloc[0]
    assert same["b_minus_a"] == 0 and same["a_low"] <= same["a"] <= same["a_high"]
    torque = t[t["metric"] == "wrist torque at the end"]  # these tables have no final torque column
    assert len(torque) == 2 and torque["a"].isna().all() and torque["b_minus_a"].isna().all()
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "Unmatched (in one run only): informed." in md
    assert "Force traces of 6 matching (variant, start, trial) pairs" in md  # 2 shared variants x 3 trials


def test_cli_and_a_run_without_shared_variants(runs: tuple[Path, Path], tmp_path: Path) -> None:
    a, b = runs
    res = invoke("compare", a, b, "--out", tmp_path / "o")
    assert res.exit_code == 0 and (tmp_path / "o" / "compare.md").is_file()
    c = tmp_path / "c"
    shutil.copytree(b, c)
    df = pd.read_csv(c / "trials.csv")
    df = df[df["variant"] == "force-aware"].assign(variant="robot")
    df.to_csv(c / "trials.csv", index=False)
    assert_one_line(invoke("compare", a, c, "--out", tmp_path / "p"), 2, "share no variant", "robot")
    assert_one_line(invoke("compare", a, tmp_path / "nowhere"), 2, "run directory not found")


def test_paired_cuts_to_shared_trials_and_differences_pairs(tmp_path: Path) -> None:
    """B has trials 0 and 1 of A, each force-aware peak 5 N higher, rows shuffled; A's trial 2 peaks
    100 N higher still. Paired, B - A is exactly 5 N (every pair differs by 5, so a zero-width
    interval) over 2 pairs; unpaired, A's extra trial drags the difference of means far from it."""
    a = _make_run(tmp_path / "a", starts=(1,), trials=3)
    df = pd.read_csv(a / "trials.csv")
    df.loc[df["trial"] == 2, "peak_fx_n"] += 100.0
    df.to_csv(a / "trials.csv", index=False)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    db = df[df["trial"] < 2].copy()
    db.loc[db["variant"] == "force-aware", "peak_fx_n"] += 5.0
    db.sample(frac=1.0, random_state=0).to_csv(b / "trials.csv", index=False)
    compare_runs(a, b, tmp_path / "paired", paired=True)
    compare_runs(a, b, tmp_path / "unpaired")
    tp = pd.read_csv(tmp_path / "paired" / "compare.csv").set_index(["variant", "metric"])
    tu = pd.read_csv(tmp_path / "unpaired" / "compare.csv").set_index(["variant", "metric"])
    peak = tp.loc[("force-aware", "peak force")]
    assert peak["n_a"] == 2 and peak["n_b"] == 2
    assert peak["b_minus_a"] == pytest.approx(5.0, abs=1e-9)
    assert peak["diff_low"] == pytest.approx(5.0, abs=1e-9) and peak["diff_high"] == pytest.approx(
        5.0, abs=1e-9
    )
    assert tp.loc[("baseline", "peak force"), "b_minus_a"] == pytest.approx(0.0, abs=1e-9)
    assert tu.loc[("force-aware", "peak force"), "b_minus_a"] < -20.0
    assert "Paired: both runs cut" in (tmp_path / "paired" / "compare.md").read_text()
    res = invoke("compare", a, b, "--paired", "--out", tmp_path / "cli")
    assert res.exit_code == 0 and (tmp_path / "cli" / "compare.md").is_file()
