"""The closed-loop trial: force-aware replanning, its log, and ``execute --replan``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config import ExperimentConfig, load_config, with_overrides
from branchbench.log import PLAN_TOPIC, TrialLog, read_log
from branchbench.planner import Planner
from branchbench.safety_map import load_or_build_safety_map
from branchbench.simulation import Simulation
from branchbench.trial import TrialSpec, run_trial_detailed, trial_seed, trial_streams


@pytest.fixture(scope="module")
def low_bound_cfg(tmp_path_factory: pytest.TempPathFactory) -> ExperimentConfig:
    """Smoke config with a 25 N bound: the smoke starts' paths pass it, so replanning has work to do."""
    cfg = load_config("configs/smoke.toml")
    cache = tmp_path_factory.mktemp("cache")
    return with_overrides(cfg, {"sensing.threshold_n": 25.0, "model.cache_dir": str(cache)})


def _parts(cfg: ExperimentConfig) -> tuple[Simulation, Planner]:
    smap = load_or_build_safety_map(
        cfg.model, cfg.branch.grasp_arc_length_m, np.array(cfg.scene.branch_base_in_base_m)
    )
    return Simulation.build(cfg, np.random.default_rng(0)), Planner.from_config(
        cfg, smap, variant="force-aware"
    )


def test_force_aware_trial_replans_and_logs_every_plan(
    low_bound_cfg: ExperimentConfig, tmp_path: Path
) -> None:
    sim, planner = _parts(low_bound_cfg)
    spec = TrialSpec("force-aware", 1, 1, trial_seed(low_bound_cfg.campaign.seed, 1, 1))
    with TrialLog(tmp_path / "t.mcap") as log:
        result, follows = run_trial_detailed(low_bound_cfg, spec, sim, planner, log)
    assert result.replans >= 1, result.reason
    # Every follow but the last ended on the force test (that is what a replan is).
    assert [f.status for f in follows[:-1]] == ["force"] * (len(follows) - 1)
    assert len(follows) == result.replans + 1
    rec = read_log(tmp_path / "t.mcap")
    assert len(rec.paths) == result.replans + 1  # the first plan and every replan on /plan
    texts = list(rec.events["text"])
    assert "replan 1" in texts and texts[-1] == f"outcome: {result.outcome}"
    assert PLAN_TOPIC in rec.topics
    # Samples are streamed to the log during each follow(): every sample once, in time order.
    assert len(rec.wrench) == sum(len(f.force_t_s) for f in follows)
    assert np.all(np.diff(rec.wrench["t_s"].to_numpy()) > 0)


def test_same_seed_same_trial(low_bound_cfg: ExperimentConfig) -> None:
    sim, planner = _parts(low_bound_cfg)
    spec = TrialSpec("force-aware", 2, 1, 12345)
    a, _ = run_trial_detailed(low_bound_cfg, spec, sim, planner)
    b, _ = run_trial_detailed(low_bound_cfg, spec, sim, planner)
    ra, rb = a.row(), b.row()
    for timing in ("compute_time_s", "planning_time_s"):
        ra.pop(timing), rb.pop(timing)
    assert ra == rb


def test_streams_are_paired_across_variants() -> None:
    """Branch and sensor streams are shared by the variants of one (start, trial); the planner's is not."""
    a = trial_streams(TrialSpec("baseline", 1, 1, 7))
    b = trial_streams(TrialSpec("force-aware", 1, 1, 7))
    assert a[0].random() == b[0].random() and a[1].random() == b[1].random()
    assert a[2].random() != b[2].random()


def test_execute_replan_cli(low_bound_cfg: ExperimentConfig, tmp_path: Path) -> None:
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text(
        f'extends = "{Path("configs/smoke.toml").resolve()}"\n[sensing]\nthreshold_n = 25.0\n'
        f'[model]\ncache_dir = "{low_bound_cfg.model.cache_dir}"\n'
    )
    runner = CliRunner()
    plan = tmp_path / "plan.json"
    res = runner.invoke(
        app, ["plan", "--config", str(cfg_file), "--start", "1", "--variant", "informed", "--out", str(plan)]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(
        app,
        [
            "execute",
            "--config",
            str(cfg_file),
            "--plan",
            str(plan),
            "--start",
            "1",
            "--replan",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "replans" in res.output
    import json

    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["replans"] >= 1 and summary["variant"] == "force-aware"
