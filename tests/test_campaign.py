"""Campaigns: smoke run through the report, resume after SIGKILL, worker-count independence, Dask,
and outcome accounting with purpose-built configs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import ConfigError
from branchbench.experiment.campaign import TRIALS_CSV, run_campaign, trial_specs

SMOKE = Path("configs/smoke.toml")
#: Columns that measure the machine, not the experiment.
TIMING = ["compute_time_s", "planning_time_s", "trial_time_s"]


def smoke_cfg(tmp: Path, **overrides: object) -> ExperimentConfig:
    cfg = load_config(SMOKE)
    return with_overrides(cfg, {"model.cache_dir": str(tmp / "cache"), **overrides})


def table(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / TRIALS_CSV).drop(columns=TIMING)


def first_trials(run_dir: Path) -> pd.DataFrame:
    """The rows of trial 1 (every variant and start: 8 of the smoke campaign's 16), in the table's order.
    The fault tests run these 8 (``--trials 1``) and compare them with the smoke run's: every variant,
    both starts and the replanning trials are in it, at half the cost of the whole campaign."""
    t = table(run_dir)
    return t[t["trial"] == 1].reset_index(drop=True)


@pytest.fixture(scope="module")
def tmp_module(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("campaign")


@pytest.fixture(scope="module")
def smoke_run(tmp_module: Path) -> Path:
    """The smoke campaign (4 variants x 2 starts x 2 trials), one worker, run once for the module.

    It runs as a user runs it, in a fresh process. Run in this pytest process after test_fidelity and
    test_predictive, one of its 16 trials came out different (one goal offset, once one success) from the
    same campaign in any fresh process, whatever the worker count, cache or rig history; the cause was not
    found (README, Known limitations)."""
    out = tmp_module / "one"
    cfg_file = tmp_module / "smoke_one.toml"
    cfg_file.write_text(f'extends = "{SMOKE.resolve()}"\n[model]\ncache_dir = "{tmp_module / "cache"}"\n')
    cmd = [sys.executable, "-m", "branchbench", "run-trials", "--config", str(cfg_file), "--out", str(out)]
    done = subprocess.run([*cmd, "--workers", "1"], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    assert len(pd.read_csv(out / TRIALS_CSV)) == 16
    return out


def test_smoke_campaign_rows_and_files(smoke_run: Path) -> None:
    df = table(smoke_run)
    assert len(df) == 16
    assert list(df.groupby("variant").size().sort_index()) == [4, 4, 4, 4]
    assert set(df["outcome"]) <= {
        "success",
        "slip",
        "timeout",
        "no-plan",
        "stuck",
        "missed",
        "replan-limit",
        "error",
    }
    assert (df["euclidean_distance_m"] > 0.5).all()  # both smoke starts are > 0.5 m from the goal (Table I)
    assert df.loc[df.success.astype(str) == "True", "goal_offset_m"].le(0.05).all()
    mcaps = sorted(p.name for p in (smoke_run / "mcap").glob("*.mcap"))
    assert len(mcaps) == 16 and "predictive-s2-t2.mcap" in mcaps
    assert not list((smoke_run / "mcap").glob("*.part"))
    assert (smoke_run / "run.json").is_file()


def test_report_on_smoke_campaign(smoke_run: Path) -> None:
    res = CliRunner().invoke(app, ["report", str(smoke_run)])
    assert res.exit_code == 0, res.output
    for name in ("table.md", "table.csv", "table.tex", "summary.md", "forces.png"):
        assert (smoke_run / "report" / name).is_file()


def _tight_limit_run(tmp_module: Path, name: str) -> pd.DataFrame:
    """Start 1's force-aware trials of the smoke config with a 6 s time limit and 8,000 refining RRT*
    iterations (2 s of counted planning, seconds of wall time), in a fresh process."""
    cfg_file = tmp_module / "smoke_tight.toml"
    cfg_file.write_text(
        f'extends = "{SMOKE.resolve()}"\n[model]\ncache_dir = "{tmp_module / "cache"}"\n'
        "[planner]\nrefine_iterations = 8000\n[campaign]\ntime_limit_s = 6.0\n"
    )
    out = tmp_module / name
    cmd = [sys.executable, "-m", "branchbench", "run-trials", "--config", str(cfg_file), "--out", str(out),
           "--starts", "1", "--variants", "force-aware", "--trials", "2", "--workers", "1"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    return pd.read_csv(out / TRIALS_CSV).drop(columns=["compute_time_s", "planning_time_s"])


def test_a_busy_machine_gives_the_same_rows(smoke_run: Path, tmp_module: Path) -> None:
    """Issue 18, item 1: the same trials, once alone and once beside 2 busy loops per core, give the same
    rows to 1e-9, the trial time included. The 6 s limit binds in the middle of the motion, so a limit
    that read the wall clock (planning runs 2-3x slower beside the loops) would stop them elsewhere."""
    quiet = _tight_limit_run(tmp_module, "quiet")
    loops = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2 * (os.cpu_count() or 1))
    ]
    try:
        busy = _tight_limit_run(tmp_module, "busy")
    finally:
        for p in loops:
            p.kill()
            p.wait()
    assert (quiet["outcome"] == "timeout").all() and len(quiet) == 2
    pd.testing.assert_frame_equal(quiet, busy, check_exact=False, rtol=1e-9)


def test_two_workers_give_the_same_table(smoke_run: Path, tmp_module: Path) -> None:
    cfg = smoke_cfg(tmp_module)
    out = tmp_module / "two"
    run_campaign(cfg, out, trial_specs(cfg, trials=1), workers=2)
    pd.testing.assert_frame_equal(table(out), first_trials(smoke_run), check_dtype=False)


def test_rerun_skips_finished_trials(smoke_run: Path, tmp_module: Path) -> None:
    cfg = smoke_cfg(tmp_module)
    summary = run_campaign(cfg, smoke_run, trial_specs(cfg), workers=1)
    assert summary.ran == 0 and summary.skipped == 16


def test_other_config_is_refused(smoke_run: Path, tmp_module: Path) -> None:
    cfg = smoke_cfg(tmp_module, **{"campaign.seed": 99})
    with pytest.raises(ConfigError, match="different config"):
        run_campaign(cfg, smoke_run, trial_specs(cfg), workers=1)


def test_resume_after_sigkill_matches_uninterrupted(smoke_run: Path, tmp_module: Path) -> None:
    out = tmp_module / "killed"
    cfg_file = tmp_module / "smoke_cached.toml"
    cfg_file.write_text(f'extends = "{SMOKE.resolve()}"\n[model]\ncache_dir = "{tmp_module / "cache"}"\n')
    cmd = [sys.executable, "-m", "branchbench", "run-trials", "--config", str(cfg_file), "--out", str(out)]
    cmd += ["--trials", "1"]
    proc = subprocess.Popen(
        [*cmd, "--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 300
    while time.time() < deadline:
        if (out / TRIALS_CSV).is_file() and len(pd.read_csv(out / TRIALS_CSV)) >= 3:
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = len(pd.read_csv(out / TRIALS_CSV))
    assert 3 <= n_before < 8
    done = subprocess.run([*cmd, "--workers", "2"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert f"{n_before} already done" in done.stdout
    pd.testing.assert_frame_equal(table(out), first_trials(smoke_run), check_dtype=False)


def test_dask_local_cluster(smoke_run: Path, tmp_module: Path) -> None:
    pytest.importorskip("distributed")
    cfg = smoke_cfg(tmp_module)
    specs = trial_specs(cfg, variants=["force-aware"], starts=[1])
    out = tmp_module / "dask"
    summary = run_campaign(cfg, out, specs, workers=2, executor="dask")
    assert summary.ran == 2
    ref = table(smoke_run)
    ref = ref[(ref.variant == "force-aware") & (ref.start == 1)].reset_index(drop=True)
    pd.testing.assert_frame_equal(table(out), ref, check_dtype=False)  # 0.0 reads back as int


@pytest.mark.parametrize(
    "overrides, variant, expected",
    [
        ({}, "informed", "success"),
        ({"branch.slip_force_n": 3.0}, "baseline", "slip"),
        ({"campaign.time_limit_s": 1.5}, "informed", "timeout"),
        (
            {"campaign.goal_m": (1.6, 0.2, 0.3), "planner.workspace_max_m": (1.8, 0.5, 0.9)},
            "informed",
            "no-plan",
        ),
        (
            {"campaign.starts_m": [(0.33, 0.2, 1.5)], "planner.workspace_max_m": (1.0, 0.5, 1.6)},
            "baseline",
            "error",
        ),
    ],
)
def test_outcome_accounting(tmp_module: Path, overrides: dict, variant: str, expected: str) -> None:
    """Each outcome is produced by a config built for it: a slip force far below the load, a time limit
    shorter than the path, a goal beyond the branch's reach, a start the branch cannot reach."""
    cfg = smoke_cfg(tmp_module, **overrides)
    out = tmp_module / f"outcome-{expected}"
    run_campaign(cfg, out, trial_specs(cfg, variants=[variant], starts=[1], trials=1), workers=1)
    row = pd.read_csv(out / TRIALS_CSV, keep_default_na=False).iloc[0]
    assert row["outcome"] == expected, row["reason"]
    assert (str(row["success"]) == "True") == (expected == "success")


def test_cli_run_trials_and_bad_flags(tmp_module: Path) -> None:
    runner = CliRunner()
    cfg_file = tmp_module / "cli.toml"
    cfg_file.write_text(f'extends = "{SMOKE.resolve()}"\n[model]\ncache_dir = "{tmp_module / "cache"}"\n')
    out = tmp_module / "cli"
    base = ["run-trials", "--config", str(cfg_file), "--out", str(out)]
    res = runner.invoke(
        app, [*base, "--variants", "informed", "--starts", "2", "--trials", "1", "--workers", "1"]
    )
    assert res.exit_code == 0, res.output
    assert len(pd.read_csv(out / TRIALS_CSV)) == 1
    for bad in (["--variants", "magic"], ["--starts", "9"], ["--starts", "a,b"], ["--executor", "slurm"]):
        res = runner.invoke(app, [*base, *bad])
        assert res.exit_code == 2, (bad, res.output)
        assert "branchbench: error:" in res.output


def test_ctrl_c_stops_within_seconds_and_keeps_finished_trials(tmp_module: Path) -> None:
    out = tmp_module / "interrupted"
    cfg_file = tmp_module / "smoke_ctrlc.toml"
    cfg_file.write_text(f'extends = "{SMOKE.resolve()}"\n[model]\ncache_dir = "{tmp_module / "cache"}"\n')
    cmd = [sys.executable, "-m", "branchbench", "run-trials", "--config", str(cfg_file), "--out", str(out)]
    cmd += ["--trials", "1"]  # 8 trials: every variant and start

    def default_sigint() -> None:  # a terminal's foreground job: SIGINT not ignored, own process group
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.setsid()

    proc = subprocess.Popen(
        [*cmd, "--workers", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=default_sigint,
    )
    deadline = time.time() + 300
    while time.time() < deadline and not (
        (out / TRIALS_CSV).is_file() and len(pd.read_csv(out / TRIALS_CSV)) >= 2
    ):
        time.sleep(0.1)
    t0 = time.time()
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the whole foreground group
    output, _ = proc.communicate(timeout=60)
    assert time.time() - t0 < 10.0  # "stops within a few seconds"
    assert proc.returncode == 130 and "interrupted" in output
    kept = pd.read_csv(out / TRIALS_CSV)
    assert 2 <= len(kept) < 8
    done = subprocess.run([*cmd, "--workers", "1"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert not list((out / "mcap").glob("*.part"))  # trials cut short are removed and rerun
    assert len(pd.read_csv(out / TRIALS_CSV)) == 8


def test_resume_accepts_the_same_run_under_another_spelling(smoke_run: Path, tmp_module: Path) -> None:
    """Output and cache locations and the sampled-map settings do not change trials: resume is allowed."""
    cfg = smoke_cfg(tmp_module, **{"campaign.out_dir": str(smoke_run.resolve()), "safety_map.samples": 7})
    summary = run_campaign(cfg, smoke_run, trial_specs(cfg), workers=1)
    assert summary.ran == 0 and summary.skipped == 16


def _spawned_children() -> list[int]:
    """PIDs of this process's multiprocessing 'spawn' workers (read from /proc)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmd = (stat.parent / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == os.getpid() and b"spawn_main" in cmd:
            pids.append(int(stat.parent.name))
    return pids


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
def test_a_killed_worker_does_not_stop_the_campaign(smoke_run: Path, tmp_module: Path) -> None:
    """SIGKILL one pool worker mid-campaign (as the OOM killer would): its in-flight trials are re-run in
    a fresh process and the campaign finishes with the same table as an undisturbed run."""
    import threading

    cfg = smoke_cfg(tmp_module)
    out = tmp_module / "worker-killed"
    result: dict[str, object] = {}
    thread = threading.Thread(
        target=lambda: result.update(s=run_campaign(cfg, out, trial_specs(cfg, trials=1), workers=2)),
        daemon=True,
    )
    thread.start()
    deadline = time.time() + 300
    while time.time() < deadline and not ((out / TRIALS_CSV).is_file() and _spawned_children()):
        time.sleep(0.05)
    victims = _spawned_children()
    assert victims, "no pool worker found"
    os.kill(victims[0], signal.SIGKILL)
    thread.join(timeout=600)
    assert "s" in result
    pd.testing.assert_frame_equal(table(out), first_trials(smoke_run), check_dtype=False)
