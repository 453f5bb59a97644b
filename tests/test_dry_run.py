"""`run-trials --dry-run` and `sweep --dry-run`: what would run, the maps, the outputs and a time estimate
from the run history in the user cache; nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
from bad_input_helpers import invoke, lines_of, smoke_config, tree_state

from branchbench.config.load import load_config
from branchbench.experiment.campaign import trial_specs
from branchbench.experiment.run_dir import open_run_dir, write_rows
from branchbench.experiment.worker import error_row
from branchbench.io.run_history import append_record, map_seconds, read_records, trial_seconds
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import load_or_build_dense_map


@pytest.fixture
def cfg_file(tmp_path: Path) -> Path:
    return smoke_config(tmp_path)


def test_dry_run_writes_nothing_and_says_what_is_missing(cfg_file: Path, tmp_path: Path) -> None:
    before = tree_state(tmp_path)
    out = tmp_path / "run"
    args = ["--config", cfg_file, "--variants", "baseline,informed", "--starts", "1", "--trials", "2"]
    res = invoke("run-trials", *args, "--out", out, "--dry-run")
    assert res.exit_code == 0, res.output
    lines = lines_of(res.output)
    assert lines[0] == f"{out}: 4 trials, 0 already done, 4 to run (baseline 2, informed 2)"
    assert any(ln.startswith("  dense map ") and "to solve" in ln for ln in lines)  # informed reads one
    assert f"  writes: {out / 'trials.csv'}, {out / 'run.json'}, {out / 'mcap'}" in lines
    assert any(ln.startswith("  time: no estimate (no campaign in the run history") for ln in lines)
    assert tree_state(tmp_path) == before and not out.exists()


def test_dry_run_counts_done_trials_and_estimates_from_history(cfg_file: Path, tmp_path: Path) -> None:
    cfg = load_config(cfg_file)
    cache = Path(str(cfg.model.cache_dir))
    load_or_build_dense_map(BranchModel(cfg.model))  # cached now, and its build recorded
    assert map_seconds(cache) is not None
    append_record(cache, {"kind": "campaign", "ran": 4, "wall_s": 20.0, "workers": 2})  # 10 s a trial
    append_record(cache, {"kind": "campaign", "ran": 1, "wall_s": 12.0, "workers": 2})  # 12 s a trial
    append_record(cache, {"kind": "campaign", "ran": 2, "wall_s": 6.0, "workers": 1})  # 3 s a trial
    (cache / "history.jsonl").write_text((cache / "history.jsonl").read_text() + "not json\n")
    assert trial_seconds(cache) == 10.0 and len(read_records(cache, "campaign")) == 3
    out = tmp_path / "run"
    lock, _ = open_run_dir(cfg, out, fresh=False)
    lock.release()
    specs = trial_specs(cfg, variants=["informed"], starts=[1], trials=4)
    write_rows(out, [error_row(cfg, s, "synthetic") for s in specs[:2]])
    before = tree_state(tmp_path)
    args = [
        "--config",
        cfg_file,
        "--variants",
        "informed",
        "--starts",
        "1",
        "--trials",
        "4",
        "--workers",
        "2",
    ]
    res = invoke("run-trials", *args, "--out", out, "--dry-run")
    assert res.exit_code == 0, res.output
    lines = lines_of(res.output)
    assert lines[0] == f"{out}: 4 trials, 2 already done, 2 to run (informed 2)"
    assert any(ln.startswith("  dense map ") and ": cached (" in ln for ln in lines)
    # 2 trials of 10 worker-seconds on 2 workers, no map to solve
    assert any(ln.startswith("  time: about 0:00:10 on 2 workers (median times") for ln in lines), lines
    res = invoke("run-trials", *args, "--out", out, "--dry-run", "--fresh")
    assert lines_of(res.output)[0] == f"{out}: 4 trials, 0 already done, 4 to run (informed 4)"
    assert tree_state(tmp_path) == before  # --fresh in a dry run deletes nothing


def test_sweep_dry_run_lists_every_point(cfg_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    res = invoke(
        "sweep", "--config", cfg_file, "--set", "branch.youngs_modulus_pa=4.8e9,6.8e9", "--variants",
        "baseline", "--starts", "1", "--trials", "1", "--out", out, "--dry-run",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    heads = [ln for ln in lines_of(res.output) if not ln.startswith(" ")]
    assert heads[:2] == [
        f"{out / 'branch.youngs_modulus_pa=4.8e9'}: 1 trials, 0 already done, 1 to run (baseline 1)",
        f"{out / 'branch.youngs_modulus_pa=6.8e9'}: 1 trials, 0 already done, 1 to run (baseline 1)",
    ]
    assert heads[-1] == "dry run: nothing was written" and not out.exists()


def test_a_campaign_adds_itself_to_the_history(cfg_file: Path, tmp_path: Path) -> None:
    cache = Path(str(load_config(cfg_file).model.cache_dir))
    res = invoke(
        "run-trials", "--config", cfg_file, "--variants", "baseline", "--starts", "1", "--trials", "1",
        "--workers", "1", "--out", tmp_path / "run",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    (rec,) = read_records(cache, "campaign")
    assert rec["ran"] == 1 and rec["workers"] == 1 and rec["wall_s"] > 0
