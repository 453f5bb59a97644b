"""Campaigns on a Dask cluster without a shared filesystem: a scheduler and workers started as separate
processes (`dask scheduler`, `dask worker`, on 127.0.0.1, random ports), each in its own temporary working
directory, never a LocalCluster. The client writes every MCAP into --out; mismatched workers are refused.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest
from bad_input_helpers import assert_one_line, invoke, smoke_config

pytest.importorskip("distributed")

import branchbench  # noqa: E402
from branchbench.config.load import load_config
from branchbench.experiment import campaign_dask
from branchbench.experiment.campaign import TRIALS_CSV, run_campaign, trial_specs
from branchbench.experiment.campaign_dask import WorkerMismatchError, remote_trial, worker_cache_dir
from branchbench.experiment.trial_spec import TrialSpec, trial_seed

TIMING = ["compute_time_s", "planning_time_s", "trial_time_s"]
DASK = shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"
#: The campaign on the cluster: every variant, 2 starts, 1 trial (6 trials).
SPEC_ARGS = ["--variants", "baseline,informed,force-aware,predictive", "--starts", "1,2", "--trials", "1"]


class Cluster:
    """A scheduler and workers as processes, each in its own process group; :meth:`stop` ends them all."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.procs: list[subprocess.Popen[bytes]] = []
        self.scheduler_file = root / "scheduler" / "scheduler.json"

    def _start(self, name: str, argv: list[str]) -> Path:
        cwd = self.root / name
        cwd.mkdir(parents=True)
        log = open(cwd / "log.txt", "wb")  # noqa: SIM115  (closed with the process)
        self.procs.append(
            subprocess.Popen(argv, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        )
        return cwd

    def start_scheduler(self) -> str:
        self._start("scheduler", [
            DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
            "--scheduler-file", str(self.scheduler_file), "--idle-timeout", "600",
        ])  # fmt: skip
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.scheduler_file.is_file():
                try:
                    return str(json.loads(self.scheduler_file.read_text())["address"])
                except (ValueError, KeyError):
                    pass  # being written
            if self.procs[0].poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError(
            f"the scheduler did not start: {(self.root / 'scheduler' / 'log.txt').read_text()}"
        )

    def start_worker(self, name: str, preload: str | None = None) -> Path:
        cwd = self.root / name
        argv = [
            DASK, "worker", "--scheduler-file", str(self.scheduler_file), "--host", "127.0.0.1",
            "--nthreads", "1", "--no-nanny", "--no-dashboard", "--death-timeout", "60",
            "--local-directory", str(cwd / "scratch"),
        ]  # fmt: skip
        if preload:
            (self.root / f"{name}_preload.py").write_text(preload)
            argv += ["--preload", str(self.root / f"{name}_preload.py")]
        return self._start(name, argv)

    def wait_for_workers(self, address: str, n: int) -> None:
        from distributed import Client

        with Client(address, timeout="20s") as client:
            client.wait_for_workers(n, timeout=90)

    def stop(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)


@pytest.fixture(scope="module")
def mod_tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("dask")


@pytest.fixture(scope="module")
def cfg_file(mod_tmp: Path) -> Path:
    return smoke_config(mod_tmp)


@pytest.fixture(scope="module")
def cluster(mod_tmp: Path, request: pytest.FixtureRequest) -> Iterator[tuple[Cluster, str]]:
    """A scheduler and two workers, each process in its own temporary working directory."""
    c = Cluster(mod_tmp / "cluster")
    request.addfinalizer(c.stop)  # registered first: the processes end even if starting them fails
    address = c.start_scheduler()
    c.start_worker("worker1")
    c.start_worker("worker2")
    c.wait_for_workers(address, 2)
    yield c, address


def test_campaign_through_separate_processes_equals_a_local_run(
    cluster: tuple[Cluster, str], cfg_file: Path, mod_tmp: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A relative --out (the workers run elsewhere): every MCAP arrives in --out from the client, and the
    table is the local run's (timing columns aside)."""
    c, address = cluster
    cfg = load_config(cfg_file)
    local = mod_tmp / "local"
    run_campaign(cfg, local, trial_specs(cfg, starts=[1, 2], trials=1), workers=1)
    client_dir = mod_tmp / "client"
    client_dir.mkdir()
    monkeypatch.chdir(client_dir)
    res = invoke(
        "run-trials", "--config", cfg_file, *SPEC_ARGS, "--executor", "dask", "--address", address,
        "--out", "remote",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    remote = client_dir / "remote"
    pd.testing.assert_frame_equal(
        pd.read_csv(remote / TRIALS_CSV).drop(columns=TIMING),
        pd.read_csv(local / TRIALS_CSV).drop(columns=TIMING),
        check_dtype=False,
    )
    names = sorted(p.name for p in (remote / "mcap").iterdir())
    assert names == sorted(p.name for p in (local / "mcap").iterdir()) and len(names) == 8
    from branchbench.io.log_reader import read_log

    run_digest = json.loads((remote / "run.json").read_text())["config_digest"]
    for name in names:
        rec = read_log(remote / "mcap" / name)
        assert not rec.truncated and len(rec.wrench) > 100, name
        assert rec.metadata["trial"]["config_digest"] == run_digest  # the client's, not the worker's
    for worker in ("worker1", "worker2"):  # nothing written where the workers run but their own logs
        assert sorted(p.name for p in (c.root / worker).iterdir()) in (["log.txt"], ["log.txt", "scratch"])
        assert not list((c.root / worker).rglob("*.mcap")) and not list((c.root / worker).rglob("*.npz"))
    res = invoke("report", remote)  # the report reads what the client wrote
    assert res.exit_code == 0, res.output


def test_resume_through_the_cluster_runs_only_what_is_missing(
    cluster: tuple[Cluster, str], cfg_file: Path, mod_tmp: Path
) -> None:
    _, address = cluster
    out = mod_tmp / "resumed"
    base = ["run-trials", "--config", cfg_file, "--executor", "dask", "--address", address, "--out", out]
    assert invoke(*base, "--variants", "informed", "--starts", "1", "--trials", "1").exit_code == 0
    res = invoke(*base, "--variants", "informed", "--starts", "1,2", "--trials", "1")
    assert res.exit_code == 0 and "(1 already done, 1 run)" in res.output, res.output
    assert len(pd.read_csv(out / TRIALS_CSV)) == 2 and len(list((out / "mcap").glob("*.mcap"))) == 2


@pytest.mark.parametrize(
    "preload, needle",
    [
        ("import branchbench\nbranchbench.__version__ = '0.0.0+other'\n", "runs branchbench 0.0.0+other"),
        (
            "from branchbench.config.experiment import ExperimentConfig as C\n"
            "C.digest = lambda self: 64 * '0'\n",
            "reads the campaign's config differently (digest 000000000000",
        ),
    ],
    ids=["version", "digest"],
)
def test_a_worker_with_other_code_is_refused_with_one_line(
    mod_tmp: Path, cfg_file: Path, request: pytest.FixtureRequest, preload: str, needle: str
) -> None:
    c = Cluster(mod_tmp / f"mismatch-{request.node.callspec.id}")
    request.addfinalizer(c.stop)
    address = c.start_scheduler()
    c.start_worker("worker", preload=preload)
    c.wait_for_workers(address, 1)
    out = mod_tmp / f"refused-{request.node.callspec.id}"
    res = invoke(
        "run-trials", "--config", cfg_file, "--variants", "informed", "--starts", "1", "--trials", "1",
        "--executor", "dask", "--address", address, "--out", out,
    )  # fmt: skip
    assert_one_line(res, 2, needle, "install")
    assert not list((out / "mcap").glob("*.mcap"))


# --- in process: the worker's side ------------------------------------------------------------------


def test_a_trial_checks_its_worker_too(cfg_file: Path) -> None:
    """A worker that joins after the campaign's check still refuses to run another version's trials."""
    cfg = load_config(cfg_file)
    spec = TrialSpec("informed", 1, 1, trial_seed(cfg.campaign.seed, 1, 1))
    with pytest.raises(
        WorkerMismatchError, match=f"runs branchbench {branchbench.__version__}, the client 9.9"
    ):
        remote_trial(cfg.to_dict(), "9.9", cfg.digest(), spec, {}, ("informed",))
    with pytest.raises(WorkerMismatchError, match="reads the campaign's config differently"):
        remote_trial(cfg.to_dict(), branchbench.__version__, "f" * 64, spec, {}, ("informed",))


def test_shipped_maps_are_read_not_rebuilt(mod_tmp: Path, cfg_file: Path, monkeypatch) -> None:
    """The bytes the client ships are the worker's cache: loading the map there builds nothing."""
    from branchbench.experiment.campaign import _prebuild_cache
    from branchbench.model import safety_map
    from branchbench.model.branch_model import BranchModel

    cfg = load_config(cfg_file)
    files = campaign_dask.dense_map_files(cfg, _prebuild_cache(cfg, ("informed",)))
    assert files and all(name.startswith("dense_map_") for name in files)
    cache = worker_cache_dir(files)
    assert cache != Path(cfg.model.cache_dir) and sorted(p.name for p in cache.iterdir()) == sorted(files)

    def no_build(*args: object, **kwargs: object) -> None:
        raise AssertionError("the worker rebuilt a dense map")

    monkeypatch.setattr(safety_map, "build_dense_map", no_build)
    from branchbench.config.overrides import with_overrides

    worker_cfg = with_overrides(cfg, {"model.cache_dir": str(cache)})
    dense = safety_map.load_or_build_dense_map(BranchModel(worker_cfg.model))
    assert f"dense_map_{dense.key}.npz" in files
