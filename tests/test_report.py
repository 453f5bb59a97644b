"""Tests for the report (branchbench.report, table_i, claims, summary, figures, paper_data) and its CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import InputFileError
from branchbench.io.log_reader import read_log
from branchbench.io.log_writer import TrialLog
from branchbench.io.topics import (
    EVENT_SETTLED,
    EVENT_SLIP,
    GRASP_POSE_TOPIC,
    PLAN_TOPIC,
    TOOL_POSE_TOPIC,
    event_outcome,
    event_replan,
)
from branchbench.report import paper_data
from branchbench.report.bags import trial_row_from_log
from branchbench.report.build import build_report
from branchbench.report.claims import check_claims
from branchbench.report.context import load_context
from branchbench.report.table_i import table_i, table_markdown
from branchbench.report.trials_csv import TRIAL_COLUMNS
from branchbench.report.wilson import wilson_interval
from branchbench.sim.kinematics import ARM_JOINTS

GOAL = np.array(paper_data.PAPER_GOAL_M)
Q_DOWN = np.array([0.0, 0.70710678, 0.0, 0.70710678])
UR5_JOINTS = list(ARM_JOINTS)


def _force_trace(variant: str, t: np.ndarray, slip_t: float) -> tuple[np.ndarray, list[float]]:
    """Synthetic Fig. 3-like traces: baseline climbs past 100 N and drops to zero; informed peaks near 50 N;
    force-aware touches the 40 N bound, replans and falls back. Returns (forces (n, 3) [N], replan times)."""
    s = t / t[-1]
    f = np.zeros((t.size, 3))
    replans: list[float] = []
    if variant == "baseline":
        f[:, 1] = 120.0 * s / 0.8
        f[t >= slip_t, :] = 0.0
    elif variant == "informed":
        f[:, 2] = 50.0 * np.sin(np.pi * s)
    else:
        f[:, 0] = 41.5 * np.sin(2 * np.pi * s) ** 2
        replans = [float(t[np.argmax(f[:, 0])]), float(t[-1] * 0.75)]
    return f, replans


def _write_trial_log(
    path: Path,
    variant: str,
    start_p: np.ndarray,
    duration_s: float,
    success: bool,
    metadata: dict | None = None,
    with_events: bool = True,
) -> dict:
    t = np.arange(0.0, duration_s, 0.01)
    slip_t = 0.8 * duration_s
    f, replan_t = _force_trace(variant, t, slip_t)
    end = GOAL + (np.array([0.01, 0.0, 0.0]) if success else np.array([0.2, 0.1, 0.0]))
    s = (t / t[-1])[:, None]
    p = start_p + s * (end - start_p)
    q = np.tile(Q_DOWN, (t.size, 1))
    slip = variant == "baseline"
    with TrialLog(path) as lg:
        if metadata:
            lg.write_metadata("trial", metadata)
        if with_events:
            lg.write_event(0.0, EVENT_SETTLED)
        lg.write_path(PLAN_TOPIC, 0.0, np.linspace(start_p, GOAL, 10), np.tile(Q_DOWN, (10, 1)), "base_link")
        lg.write_wrenches(t, f, np.zeros_like(f), "ft300_sensor")
        lg.write_poses(GRASP_POSE_TOPIC, t, p, q, "base_link")
        lg.write_poses(TOOL_POSE_TOPIC, t, p + [0, 0, 0.15], q, "base_link")
        lg.write_joint_states(t, UR5_JOINTS, np.zeros((t.size, 6)))
        for k, tr in enumerate(replan_t, start=1):
            mid = start_p + 0.5 * (GOAL - start_p) + np.array([0.0, 0.05 * k, 0.05])
            plan = np.vstack([np.linspace(p[int(tr * 100)], mid, 5), np.linspace(mid, GOAL, 5)])
            if with_events:
                lg.write_event(tr, event_replan(k))
            lg.write_path(PLAN_TOPIC, tr, plan, np.tile(Q_DOWN, (10, 1)), "base_link")
        if with_events and slip:
            lg.write_event(slip_t, EVENT_SLIP)
        if with_events:
            outcome = "slip" if slip else ("success" if success else "timeout")
            lg.write_event(float(t[-1]), event_outcome(outcome))
    return {"t": t, "f": f, "p": p, "replans": len(replan_t), "slip": slip}


def _make_run(root: Path, starts=(1, 2), trials=3) -> Path:
    """A run directory like run-trials writes: trials.csv, run.json, mcap/<variant>-s<start>-t<trial>.mcap."""
    cfg = ExperimentConfig()
    (root / "mcap").mkdir(parents=True)
    (root / "run.json").write_text(
        json.dumps({"config": cfg.to_dict(), "config_digest": cfg.digest(), "campaign_seed": 2025})
    )
    rows = []
    for variant in ("baseline", "informed", "force-aware"):
        for s in starts:
            start_p = np.array(cfg.campaign.starts_m[s - 1])
            for k in range(trials):
                success = variant != "baseline" and k != trials - 1
                d = _write_trial_log(
                    root / "mcap" / f"{variant}-s{s}-t{k}.mcap", variant, start_p, 4.0 + k, success
                )
                peak = np.abs(d["f"]).max(axis=0)
                rows.append(
                    {
                        "variant": variant,
                        "start": s,
                        "trial": k,
                        "seed": 100 * s + k,
                        "success": success,
                        "outcome": "slip" if d["slip"] else ("success" if success else "timeout"),
                        "goal_offset_m": float(np.linalg.norm(d["p"][-1] - GOAL)),
                        "euclidean_distance_m": float(np.linalg.norm(start_p - GOAL)),
                        "path_length_m": float(np.linalg.norm(np.diff(d["p"], axis=0), axis=1).sum()),
                        "trial_time_s": float(d["t"][-1]),
                        "compute_time_s": 0.5,
                        "replans": d["replans"],
                        "peak_fx_n": peak[0],
                        "peak_fy_n": peak[1],
                        "peak_fz_n": peak[2],
                        "peak_force_norm_n": float(np.linalg.norm(d["f"], axis=1).max()),
                        "time_above_threshold_s": 0.1 if variant != "informed" else 0.5,
                        "slip": d["slip"],
                        "start_x": start_p[0],
                        "start_y": start_p[1],
                        "start_z": start_p[2],
                    }
                )
    pd.DataFrame(rows, columns=list(TRIAL_COLUMNS)).to_csv(root / "trials.csv", index=False)
    return root


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _make_run(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def report(run_dir: Path):
    return build_report(run_dir)


# --- paper data and statistics --------------------------------------------------------------------


def test_paper_table_is_consistent() -> None:
    assert sum(r.successes for r in paper_data.TABLE_I) == paper_data.PAPER_SUCCESSES == 39
    assert sum(r.trials for r in paper_data.TABLE_I) == paper_data.PAPER_TRIALS == 50
    for r in paper_data.TABLE_I:
        # The published Euclidean distances are |start - goal| rounded to 1 mm.
        assert math.dist(r.xyz_m, paper_data.PAPER_GOAL_M) == pytest.approx(r.euclidean_distance_m, abs=6e-4)
    means = [r.replans for r in paper_data.TABLE_I]
    assert (min(means), max(means)) == paper_data.PAPER_REPLANS_RANGE
    # "The average number of re-planning attempts across all scenarios is 20": 19.8 over the five starts.
    assert np.mean(means) == pytest.approx(paper_data.PAPER_MEAN_REPLANS, abs=0.5)
    assert ExperimentConfig().campaign.starts_m == [r.xyz_m for r in paper_data.TABLE_I]


def test_wilson_interval() -> None:
    from scipy.stats import binomtest

    for k, n in ((39, 50), (8, 10), (1, 7)):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        # Same closed form as scipy's; only float rounding differs.
        assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    # At k = 0 and k = n the interval touches 0 and 1 (to rounding).
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0, abs=1e-15)
    assert wilson_interval(10, 10)[1] == pytest.approx(1.0, abs=1e-15)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


# --- report from a run-trials directory -----------------------------------------------------------


def test_report_writes_every_output(report, run_dir: Path) -> None:
    names = {p.name for p in report.paths}
    assert names == {
        "table.md",
        "table.csv",
        "table.tex",
        "forces.png",
        "peak_force.png",
        "replanned_paths.png",
        "paths.png",
        "model_vs_sim.png",
        "summary.md",
    }
    assert report.source == "trials.csv" and report.n_trials == 18 and report.notes == ()
    for p in report.paths:
        assert p.parent == run_dir / "report" and p.stat().st_size > 0
    for name in ("forces.png", "peak_force.png", "replanned_paths.png", "paths.png"):
        assert (run_dir / "report" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table_values(report, run_dir: Path) -> None:
    table = pd.read_csv(run_dir / "report" / "table.csv")
    trials = pd.read_csv(run_dir / "trials.csv")
    fa1 = table[(table["variant"] == "force-aware") & (table["start"] == "1")].iloc[0]
    ref = trials[(trials["variant"] == "force-aware") & (trials["start"] == 1)]
    assert fa1["trials"] == 3 and fa1["successes"] == 2
    # Aggregates are plain means / sample sds of the rows; 6 significant digits in the CSV.
    assert fa1["path_length_m"] == pytest.approx(ref["path_length_m"].mean(), rel=1e-5)
    assert fa1["trial_time_sd_s"] == pytest.approx(ref["trial_time_s"].std(ddof=1), rel=1e-5)
    assert fa1["goal_offset_m"] == pytest.approx(ref[ref["success"]]["goal_offset_m"].mean(), rel=1e-5)
    # Paper values sit beside the force-aware rows only.
    assert fa1["paper_path_length_m"] == 0.829 and fa1["paper_successes"] == 8
    base1 = table[(table["variant"] == "baseline") & (table["start"] == "1")].iloc[0]
    assert math.isnan(base1["paper_path_length_m"])
    total = table[(table["variant"] == "force-aware") & (table["start"] == "total")].iloc[0]
    assert total["successes"] == 4 and total["trials"] == 6 and total["paper_successes"] == 39
    assert (total["wilson_low"], total["wilson_high"]) == pytest.approx(wilson_interval(4, 6), abs=1e-6)


def test_paper_rows_matched_by_position(run_dir: Path) -> None:
    """A config with a subset of the starts (smoke.toml: paper starts 1 and 3, numbered 1 and 2)."""
    trials = pd.read_csv(run_dir / "trials.csv")
    trials = trials[trials["variant"] == "force-aware"].copy()
    s2 = trials["start"] == 2
    trials.loc[s2, ["start_x", "start_y", "start_z"]] = paper_data.TABLE_I[2].xyz_m
    table = table_i(trials.assign(success=trials["success"].astype(bool)), GOAL)
    row2 = table[table["start"] == 2].iloc[0]
    assert row2["paper_start"] == 3 and row2["paper_path_length_m"] == 0.743
    assert "| Start-2 (paper Start-3) |" in table_markdown(table)
    trials.loc[s2, "start_x"] = 0.9  # a start the paper does not have: no paper values
    table = table_i(trials.assign(success=trials["success"].astype(bool)), GOAL)
    assert math.isnan(table[table["start"] == 2].iloc[0]["paper_path_length_m"])


def test_markdown_and_latex(report, run_dir: Path) -> None:
    md = (run_dir / "report" / "table.md").read_text()
    assert "## baseline" in md and "## force-aware" in md
    assert "| Start-1 | [0.66, 0.046, 0.52] |" in md
    assert "39/50 = 78 % [65, 87]" in md  # the paper's total with its Wilson interval
    tex = (run_dir / "report" / "table.tex").read_text()
    assert r"\begin{tabular}" in tex and "(0.829)" in tex and r"$\pm$" in tex and "78 \\%" in tex


def test_summary_checks_claims(report, run_dir: Path) -> None:
    text = (run_dir / "report" / "summary.md").read_text()
    # The synthetic run was built so: all baseline slip, informed peaks at 50 N, force-aware peaks at
    # 41.5 N (within bound + 10 %), 4/6 successes (78 % inside Wilson [30, 90] %), 2 replans (not 16-25).
    # 6 trials per variant are under 10: each verdict says it is too few to judge, then what the rule says.
    few = "too few trials to judge: 6 of"
    assert f"## baseline_slip: {few} baseline; the rule alone says agrees" in text
    assert "settles at median |F| 0.0 N" in text  # the synthetic baseline trace is exactly 0 after the slip
    assert f"## informed_below_60: {few} informed; the rule alone says agrees" in text
    assert f"## force_aware_within_40: {few} force-aware; the rule alone says agrees" in text
    assert "overshot by median 1.5 N" in text
    assert f"## success_rate: {few} force-aware; the rule alone says agrees" in text
    assert (
        f"## replans: {few} force-aware; the rule alone says disagrees" in text and "mean 2.0 replans" in text
    )
    assert "**Too few trials to judge**" in text
    assert "config_digest" in text


def test_ten_trials_per_variant_are_judged() -> None:
    from branchbench.report.claims import ClaimCheck
    from branchbench.report.summary import summary_markdown

    checks = [ClaimCheck("baseline_slip", "c", "s", "agrees", "m", "")]
    for n, judged in ((9, False), (10, True)):
        trials = pd.DataFrame({"variant": ["baseline"] * n, "success": [False] * n, "outcome": ["slip"] * n})
        text = summary_markdown(checks, trials, {})
        assert ("## baseline_slip: agrees" in text) is judged
        assert ("Too few trials to judge" in text) is not judged


def test_force_aware_panel_shows_a_trial_with_replans() -> None:
    from branchbench.report.figures import representative_pick

    trials = pd.DataFrame(
        {
            "variant": ["force-aware"] * 5,
            "log_path": ["a", "b", "c", "d", "e"],
            "replans": [0, 3, 1, 0, 2],
            "slip": [False] * 5,
            "peak_fx_n": [39.0, 44.0, 41.0, 38.0, 43.0],
            "peak_fy_n": [0.0] * 5,
            "peak_fz_n": [0.0] * 5,
        }
    )
    row, why = representative_pick(trials, "force-aware", "per_axis")
    assert row is not None and row["log_path"] == "e"  # median peak (43 N) of the 3 trials with replans
    assert why == "median peak force of its 3 trials with replans"
    row, why = representative_pick(trials.assign(replans=0), "force-aware", "per_axis")
    assert row["log_path"] == "c" and why == "median peak force of its 5 trials with a log"


def test_claims_verdicts_follow_the_numbers(run_dir: Path) -> None:
    trials = pd.read_csv(run_dir / "trials.csv")
    trials.loc[trials["variant"] == "informed", "peak_fz_n"] = 75.0  # informed now above 60 N
    trials.loc[trials["variant"] == "baseline", "slip"] = False
    checks = {c.key: c for c in check_claims(trials, 40.0, 100.0, "per_axis")}
    assert checks["informed_below_60"].verdict == "disagrees"
    assert checks["baseline_slip"].verdict == "disagrees"
    only_fa = trials[trials["variant"] == "force-aware"]
    checks = {c.key: c for c in check_claims(only_fa, 40.0, 100.0, "per_axis")}
    assert checks["baseline_slip"].verdict == "not tested"


def test_representative_baseline_trial_is_a_slip(run_dir: Path) -> None:
    from branchbench.report.figures import representative_trial
    from branchbench.report.trials_csv import load_trials_csv

    trials = load_trials_csv(run_dir / "trials.csv", load_context(run_dir))
    row = representative_trial(trials, "baseline", "per_axis")
    assert row is not None and bool(row["slip"])


def test_missing_logs_are_noted(tmp_path: Path) -> None:
    run = _make_run(tmp_path / "run", starts=(1,), trials=2)
    (run / "mcap" / "informed-s1-t0.mcap").unlink()
    result = build_report(run, tmp_path / "out")
    assert result.notes == ("1 of 6 trials have no MCAP log; figures omit them.",)


def test_error_rows_with_nan_metrics(tmp_path: Path) -> None:
    """A trial that raised is a row with outcome 'error', NaN metrics and no log: counted, not fatal."""
    run = _make_run(tmp_path / "run", starts=(1,), trials=2)
    trials = pd.read_csv(run / "trials.csv")
    err = dict.fromkeys(trials.columns, float("nan"))
    err.update(
        variant="force-aware",
        start=1,
        trial=9,
        seed=1,
        success=False,
        outcome="error",
        replans=0,
        slip=False,
        start_x=0.66,
        start_y=0.046,
        start_z=0.52,
    )
    pd.concat([trials, pd.DataFrame([err])]).to_csv(run / "trials.csv", index=False)
    result = build_report(run)
    table = pd.read_csv(run / "report" / "table.csv")
    fa = table[(table["variant"] == "force-aware") & (table["start"] == "total")].iloc[0]
    assert (fa["trials"], fa["successes"]) == (3, 1)
    assert "error: 1" in (run / "report" / "summary.md").read_text()
    assert result.n_trials == 7


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="run directory not found"):
        build_report(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputFileError, match="neither trials.csv nor any .mcap"):
        build_report(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    pd.DataFrame({"variant": ["x"], "start": [1]}).to_csv(bad / "trials.csv", index=False)
    with pytest.raises(InputFileError, match="missing columns: trial, seed, success"):
        build_report(bad)
    (bad / "run.json").write_text("{not json")
    with pytest.raises(InputFileError, match="run.json: cannot read run record"):
        build_report(bad)


# --- report from real-robot bags (no trials.csv) --------------------------------------------------


def test_report_on_real_robot_bags(tmp_path: Path) -> None:
    """Bags named like a ros2 bag (no variant/start/trial in the name), with only the real robot's topics
    (wrench, joint states, tool/grasp pose) and an outcome given as an event in one bag, none in the other."""
    bags = tmp_path / "bags"
    cfg = ExperimentConfig()
    for i, (start, success, events) in enumerate([(1, True, True), (3, False, False)]):
        d = bags / f"rosbag2_2025_01_0{i + 1}"
        d.mkdir(parents=True)
        _write_trial_log(
            d / f"rosbag2_2025_01_0{i + 1}_0.mcap",
            "force-aware",
            np.array(cfg.campaign.starts_m[start - 1]),
            5.0,
            success,
            with_events=events,
        )
    result = build_report(bags, default_variant="force-aware")
    assert result.source == "mcap" and result.n_trials == 2
    derived = pd.read_csv(bags / "report" / "trials_derived.csv")
    assert derived["start"].tolist() == [1, 3]  # matched to the configured starts by the first grasp pose
    assert derived["outcome"].tolist() == ["success", "failure"]
    assert derived["outcome_source"].tolist() == ["event", "inferred"]
    assert derived["replans"].tolist() == [2, 0]  # replans counted from /events; none without events
    # Peak force of the synthetic force-aware trace: 41.5 N on x (sampling at 100 Hz hits the crest to 0.1 N).
    assert derived["peak_fx_n"].iloc[0] == pytest.approx(41.5, abs=0.1)
    # Goal offset from the last grasp pose: the successful trace ends 1 cm from the goal.
    assert derived["goal_offset_m"].iloc[0] == pytest.approx(0.01, abs=1e-9)
    assert any("inferred" in n for n in result.notes) and any("No run.json" in n for n in result.notes)
    assert (bags / "report" / "summary.md").is_file() and (bags / "report" / "forces.png").is_file()


def test_bag_with_only_wrench_and_joint_states(tmp_path: Path) -> None:
    """What the real UR5 driver records by default: the wrench and /joint_states (in the driver's order, not
    the URDF's). The grasp point path comes from forward kinematics; checked against the UR5's published DH
    geometry: at q = 0 tool0 is at (a2 + a3, d4 + d6, d1 - d5) = (0.81725, 0.19145, -0.005491) m in base_link
    with its z axis along +y, and turning the shoulder pan by theta moves the grasp point on a circle."""
    cfg = ExperimentConfig()
    off = cfg.scene.grasp_offset_m
    n, theta = 201, 0.6
    t = np.linspace(0.0, 2.0, n)
    driver_order = [
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
        "shoulder_pan_joint",
    ]
    q = np.zeros((n, 6))
    q[:, 5] = np.linspace(0.0, theta, n)
    path = tmp_path / "ur5.mcap"
    with TrialLog(path) as lg:
        lg.write_wrenches(t, np.zeros((n, 3)), np.zeros((n, 3)), "tool0")
        lg.write_joint_states(t, driver_order, q)
    row = trial_row_from_log(read_log(path), load_context(tmp_path), "robot")
    assert row["pose_topic"] == "joint_states"
    # DH numbers are given to 1e-6 m; pinocchio reproduces them to rounding.
    np.testing.assert_allclose(
        [row["start_x"], row["start_y"], row["start_z"]], [0.81725, 0.19145 + off, -0.005491], atol=1e-6
    )
    r = math.hypot(0.81725, 0.19145 + off)
    # Chords of a circle: the sum falls short of r * theta by r theta^3 / (24 n^2) ~ 1e-7 m.
    assert row["path_length_m"] == pytest.approx(r * theta, abs=1e-6)
    assert row["outcome"] == "failure" and row["outcome_source"] == "inferred"


def test_bag_slip_inferred_from_force_collapse(tmp_path: Path) -> None:
    path = tmp_path / "bag.mcap"
    _write_trial_log(path, "baseline", np.array(paper_data.TABLE_I[0].xyz_m), 5.0, False, with_events=False)
    ctx = load_context(tmp_path)
    row = trial_row_from_log(read_log(path), ctx, "baseline")
    assert row["slip"] and row["outcome"] == "slip" and row["outcome_source"] == "inferred"
    # Baseline trace: 120 N * s / 0.8 at s = 0.8 just before the drop, sampled every 0.01 s of 5 s.
    assert row["peak_fy_n"] == pytest.approx(120.0, abs=0.5)


def test_metadata_names_the_trial(tmp_path: Path) -> None:
    path = tmp_path / "anything.mcap"
    _write_trial_log(
        path,
        "informed",
        np.array(paper_data.TABLE_I[1].xyz_m),
        3.0,
        True,
        metadata={"variant": "informed", "start": 2, "trial": 7, "seed": 11},
    )
    row = trial_row_from_log(read_log(path), load_context(tmp_path), "unknown")
    assert (row["variant"], row["start"], row["trial"], row["seed"]) == ("informed", 2, 7, "11")


# --- CLI ------------------------------------------------------------------------------------------


def test_cli_report(tmp_path: Path) -> None:
    run = _make_run(tmp_path / "run", starts=(2,), trials=2)
    res = CliRunner().invoke(app, ["report", str(run), "--out", str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output
    assert "report of 6 trials (from trials.csv)" in res.output
    assert (tmp_path / "rep" / "summary.md").is_file()
    res = CliRunner().invoke(app, ["report", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "run directory not found" in res.output
