"""The orchard report (report/orchard.py, report/orchard_figures.py, the hook in report/build.py): branch
descriptors against hand-built branches, the variant-against-baseline table against known ratios, the
per-variant table, and the outputs with and without issue 19's new trials.csv columns."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from branchbench.config import family as family_module
from branchbench.config.branch_file import BranchFile, branch_from_dict
from branchbench.config.branch_generator import family_texts, generate_family, write_family
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.family import family_files
from branchbench.experiment.trial_result import METRIC_COLUMNS
from branchbench.report.orchard import (
    describe_branch,
    orchard_json,
    orchard_markdown,
    orchard_report,
    paired_change,
    variant_summary,
    write_orchard,
)
from branchbench.report.orchard_figures import write_orchard_figures
from branchbench.report.wilson import wilson_interval

VARIANTS = ("baseline", "informed", "force-aware", "predictive")
NEW_COLUMNS = METRIC_COLUMNS  # the per-trial metrics an older trials.csv lacks
PNG = b"\x89PNG\r\n\x1a\n"


def _branch(points: list[list[float]], base_m: float = 0.008, tip_m: float = 0.004) -> BranchFile:
    return branch_from_dict(
        {
            "name": "hand",
            "species": "apple",
            "centreline": {"points_in_base_m": points},
            "radius": {"base_m": base_m, "tip_m": tip_m, "exponent": 1.0},
            "wood": {"youngs_modulus_pa": 7e9, "shear_modulus_pa": 5.6e8, "density_kg_m3": 800.0},
        }
    )


@pytest.fixture(scope="module")
def family(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("family")
    write_family(family_texts(generate_family(4, np.random.default_rng(19)), 19), out)
    return sorted(out.glob("branch-*.toml"))


def _trials(energy_factor: dict[str, float] | None = None, trials_per_branch: int = 2) -> pd.DataFrame:
    """Every variant on 4 branches; a variant's peak energy is its factor times the baseline's, which
    varies over branches and trials (so that only pairing gives the factor back)."""
    factor = {
        "baseline": 1.0,
        "informed": 0.8,
        "force-aware": 0.7,
        "predictive": 0.5,
        **(energy_factor or {}),
    }
    rows = []
    for v in VARIANTS:
        for s in range(1, 5):
            for t in range(1, trials_per_branch + 1):
                ok = v != "baseline" or s % 2 == 0
                rows.append(
                    {
                        "variant": v, "start": s, "trial": t, "seed": 100 * s + t, "success": ok,
                        "outcome": "success" if ok else "slip", "slip": not ok,
                        "path_length_m": (0.5 + 0.1 * s) * (1.2 if v == "informed" else 1.0),
                        "peak_fx_n": 30.0 + 3 * s, "peak_fy_n": 5.0, "peak_fz_n": 5.0,
                        "peak_force_norm_n": 31.0 + 3 * s, "peak_torque_norm_nm": 1.0 + 0.1 * s,
                        "replans": s - 1, "route_changes": 0,
                        "start_deformation_energy_j": 0.0,
                        "peak_deformation_energy_j": factor[v] * (0.02 * s + 0.005 * t),
                        "final_deformation_energy_j": 0.01,
                        "model_error_median_n": 1.0 * s, "model_error_p90_n": 2.0 * s,
                        "model_error_median_pct": 5.0 * s, "model_error_p90_pct": 10.0 * s,
                    }
                )  # fmt: skip
    return pd.DataFrame(rows)


# --- descriptors ----------------------------------------------------------------------------------


def test_straight_in_plane_branch_has_no_out_of_plane_and_linear_taper_two() -> None:
    d = describe_branch(_branch([[0.0, 0.0, 0.0], [-0.4, 0.2, 0.2], [-0.8, 0.4, 0.4]]), tip_length_m=0.0)
    assert d.length_m == pytest.approx(math.sqrt(0.96), rel=1e-9)  # a straight spline: its chord
    assert d.grasp_arc_length_m == pytest.approx(d.length_m, abs=1e-12)
    assert d.taper_ratio == pytest.approx(2.0, rel=1e-9)  # 8 mm / 4 mm, grasp at the tip
    assert d.out_of_plane_max_m == pytest.approx(0.0, abs=1e-12)  # on the chord: in the plane
    assert d.out_of_plane_turn_deg == pytest.approx(0.0, abs=1e-6)


def test_curved_branch_in_a_vertical_plane_is_in_plane() -> None:
    heading = np.array([math.cos(0.5), math.sin(0.5), 0.0])  # a plane at 29 deg to x: not an axis plane
    pts = [list(a * heading + [0.0, 0.0, z]) for a, z in ((0.0, 0.0), (0.3, 0.25), (0.6, 0.3), (0.8, 0.2))]
    d = describe_branch(_branch(pts), tip_length_m=0.1)
    assert d.out_of_plane_max_m == pytest.approx(0.0, abs=1e-12)  # the spline stays in the points' plane
    assert d.out_of_plane_turn_deg == pytest.approx(0.0, abs=1e-6)


def test_a_planar_branch_in_a_tilted_plane_is_in_the_models_plane() -> None:
    # A quadratic through base, a midpoint 5 cm to the side and the tip is planar, in a tilted plane that
    # holds its base tangent: the model clamped along that tangent lives in it (the vertical plane through
    # the base and the tip would put the midpoint 5 cm out of it).
    d = describe_branch(_branch([[0.0, 0.0, 0.0], [-0.3, 0.05, 0.1], [-0.6, 0.0, 0.2]]), tip_length_m=0.0)
    assert d.out_of_plane_max_m == pytest.approx(0.0, abs=1e-9)  # float error of the spline's points only
    assert d.out_of_plane_turn_deg == pytest.approx(0.0, abs=1e-6)
    tip = 0.1
    g = describe_branch(_branch([[0.0, 0.0, 0.0], [-0.8, 0.0, 0.0]]), tip_length_m=tip)
    assert g.taper_ratio == pytest.approx(8.0 / (4.0 + 4.0 * tip / 0.8), rel=1e-9)  # r linear in s


def test_out_of_plane_is_the_branchs_own_turned_with_it() -> None:
    """A twisted cubic (four points not in a plane) is out of the model's plane, by the same amount however
    the whole branch is turned about its base (the plane turns with the base direction and the chord)."""
    pts = np.array([[0.0, 0.0, 0.0], [-0.2, 0.05, 0.15], [-0.45, -0.04, 0.25], [-0.7, 0.03, 0.3]])
    d = describe_branch(_branch(pts.tolist()), tip_length_m=0.05)
    assert d.out_of_plane_max_m > 1e-3 and d.out_of_plane_turn_deg > 1.0
    a, b = 0.7, -0.4  # a turn about z, then about x
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(b), -math.sin(b)], [0.0, math.sin(b), math.cos(b)]])
    turned = describe_branch(_branch((pts @ (rx @ rz).T).tolist()), tip_length_m=0.05)
    # The same spline, turned: equal up to float rounding and the 1 mm sampling of the largest distance.
    assert turned.out_of_plane_max_m == pytest.approx(d.out_of_plane_max_m, rel=1e-6)
    assert turned.out_of_plane_turn_deg == pytest.approx(d.out_of_plane_turn_deg, rel=1e-6)


def test_family_files_sorted_and_empty_without_family(family: list[Path]) -> None:
    assert family_files(ExperimentConfig()) == []
    cfg = SimpleNamespace(branch=SimpleNamespace(family=family[0].parent))
    assert family_files(cfg) == family  # type: ignore[arg-type]
    assert [p.name for p in family] == [f"branch-00{i}.toml" for i in range(4)]


# --- variant against baseline ---------------------------------------------------------------------


def test_halved_energy_is_minus_fifty_percent_with_a_narrow_interval() -> None:
    c = paired_change(_trials(), "predictive", "peak_deformation_energy_j")
    assert (c.n_pairs, c.n_used, c.n_branches) == (8, 8, 4)
    assert c.change_pct == pytest.approx(-50.0, abs=1e-9)  # every ratio is 0.5 (float rounding only)
    assert c.ci_low_pct <= -50.0 + 1e-9 and c.ci_high_pct >= -50.0 - 1e-9
    assert c.ci_high_pct - c.ci_low_pct < 1e-6


def test_change_is_the_geometric_mean_over_branches() -> None:
    t = _trials()
    sel = (t["variant"] == "predictive") & (t["start"] > 2)
    t.loc[sel, "peak_deformation_energy_j"] *= 4.0  # ratio 0.5 on branches 1-2, 2 on 3-4
    c = paired_change(t, "predictive", "peak_deformation_energy_j")
    assert c.change_pct == pytest.approx(0.0, abs=1e-9)  # geometric mean of 0.5 and 2; arithmetic: +25 %
    # The 95 % t-interval of the four per-branch log-ratios (-ln 2, -ln 2, ln 2, ln 2), by hand:
    sd = float(np.std(np.log([0.5, 0.5, 2.0, 2.0]), ddof=1))
    half = 3.182446305284263 * sd / 2.0  # t(0.975, 3) * sd / sqrt(4)
    assert c.ci_low_pct == pytest.approx(100 * math.expm1(-half), rel=1e-9)
    assert c.ci_high_pct == pytest.approx(100 * math.expm1(half), rel=1e-9)


def test_dropped_pairs_are_counted_and_said() -> None:
    t = _trials()
    t.loc[
        (t["variant"] == "baseline") & (t["start"] == 1) & (t["trial"] == 1), "peak_deformation_energy_j"
    ] = math.nan
    t.loc[
        (t["variant"] == "predictive") & (t["start"] == 2) & (t["trial"] == 1), "peak_deformation_energy_j"
    ] = 0
    c = paired_change(t, "predictive", "peak_deformation_energy_j")
    assert (c.n_pairs, c.n_used, c.n_nonfinite, c.n_nonpositive) == (8, 6, 1, 1)
    assert c.change_pct == pytest.approx(-50.0, abs=1e-9)


def test_path_length_change_of_informed() -> None:
    c = paired_change(_trials(), "informed", "path_length_m")
    assert c.change_pct == pytest.approx(20.0, abs=1e-9)  # every informed path is 1.2 x the baseline's


# --- per variant ----------------------------------------------------------------------------------


def test_variant_summary_counts_feasible_goals_and_tolerance() -> None:
    t = _trials()
    tv = t[t["variant"] == "baseline"].copy()
    tv["goal_least_load_n"] = [30.0, 30.0, 50.0, 50.0, math.nan, math.nan, 10.0, 10.0]  # starts 1,1,2,2,...
    s = variant_summary(tv, threshold_n=40.0, threshold_mode="per_axis")
    assert (s.trials, s.successes, s.slips) == (8, 4, 4)  # baseline succeeds on even starts
    assert (s.wilson_low, s.wilson_high) == wilson_interval(4, 8)
    assert (s.feasible_known, s.feasible_trials, s.feasible_successes) == (6, 4, 2)  # starts 1 and 4
    # peak max-axis 33, 36, 39, 42 N: all within 44 N; the 4th start is above the bound, not the tolerance
    assert s.within_tolerance == 8
    assert s.peak_force_median_n == pytest.approx(37.5, abs=1e-12)
    assert s.model_error_median_n == pytest.approx(2.5, abs=1e-12)
    assert s.model_error_p90_n == pytest.approx(np.quantile([1, 1, 2, 2, 3, 3, 4, 4], 0.9), abs=1e-12)
    assert s.model_error_p90_pct == pytest.approx(5 * s.model_error_p90_n, abs=1e-12)
    assert s.mean_replans == pytest.approx(1.5, abs=1e-12)


# --- outputs --------------------------------------------------------------------------------------


def test_report_files_with_every_column(family: list[Path], tmp_path: Path) -> None:
    report = orchard_report(_trials(), ExperimentConfig(), family)
    paths = write_orchard(report, tmp_path)
    assert [p.name for p in paths] == ["orchard.md", "orchard.json"]
    md = (tmp_path / "orchard.md").read_text(encoding="utf-8")
    assert "| predictive | peak deformation energy | -50.0 | [-50.0, -50.0] | 4 | 8/8 | 0 / 0 |" in md
    data = json.loads((tmp_path / "orchard.json").read_text(encoding="utf-8"))
    assert len(data["branches"]) == 4 and [b["start"] for b in data["branches"]] == [1, 2, 3, 4]
    pred = [c for c in data["changes"] if c["variant"] == "predictive" and c["column"].startswith("peak")]
    assert pred[0]["change_pct"] == pytest.approx(-50.0, abs=1e-9)
    assert "NaN" not in (tmp_path / "orchard.json").read_text(encoding="utf-8")  # strict JSON: null
    figures = write_orchard_figures(_trials(), report, tmp_path)
    assert [p.name for p in figures] == [
        "orchard_strip.png",
        "orchard_energy_path.png",
        "orchard_model_error.png",
    ]
    assert all(p.read_bytes().startswith(PNG) for p in figures)


def test_report_without_the_new_columns_says_so(family: list[Path], tmp_path: Path) -> None:
    old = _trials().drop(columns=list(NEW_COLUMNS))
    report = orchard_report(old, ExperimentConfig(), family)
    md = orchard_markdown(report)
    assert "trials.csv has no peak_deformation_energy_j (an older run)" in md
    assert "trials.csv has no model_error_median_n (an older run)" in md
    assert "peak deformation energy (not in trials.csv) | – | [–, –] | 0 | 0/8 |" in md
    data = json.loads(orchard_json(report))
    assert data["variants"][0]["model_error_median_n"] is None
    figures = write_orchard_figures(old, report, tmp_path)
    assert all(p.read_bytes().startswith(PNG) for p in figures)


def test_build_report_writes_orchard_outputs_with_a_family(
    family: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from branchbench.report.build import build_report

    run = tmp_path / "run"
    run.mkdir()
    t = _trials().assign(
        goal_offset_m=0.01, euclidean_distance_m=0.5, trial_time_s=10.0, compute_time_s=1.0,
        time_above_threshold_s=0.0,
    )  # fmt: skip
    t.drop(columns=list(NEW_COLUMNS)).to_csv(run / "trials.csv", index=False)
    plain = build_report(run, tmp_path / "plain", config=ExperimentConfig())
    assert not any(p.name.startswith("orchard") for p in plain.paths)  # no family: no orchard outputs
    monkeypatch.setattr(family_module, "family_files", lambda cfg: family)
    result = build_report(run, tmp_path / "orchard", config=ExperimentConfig())
    names = {p.name for p in result.paths}
    assert {"orchard.md", "orchard.json", "orchard_strip.png", "orchard_model_error.png"} <= names
    assert "an older run" in (tmp_path / "orchard" / "orchard.md").read_text(encoding="utf-8")
