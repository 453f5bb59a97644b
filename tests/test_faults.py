"""Adversarial faults (issue 10): resume of a damaged run, a full disk, a killed parent, two writers, Ctrl-C
during start-up, Dask schedulers that answer garbage or nothing, damaged caches, leftovers of a crash.

The data-loss cases assert that no finished row was lost or duplicated and that nothing outside --out
changed. Campaigns are the smallest that show the behaviour (configs/smoke.toml, one variant or two, one
trial per start).
"""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from bad_input_helpers import assert_one_line, invoke, lines_of, make_outside, smoke_config, tree_state

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.errors import OutputPathError, RunLockedError, SchedulerError
from branchbench.experiment import dask_connect
from branchbench.experiment.campaign import run_campaign, trial_specs
from branchbench.experiment.run_dir import open_run_dir, write_rows
from branchbench.experiment.trial_result import TrialResult
from branchbench.experiment.worker import error_row
from branchbench.io import atomic
from branchbench.io.log_writer import _DirectFile
from branchbench.io.run_lock import RunLock
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import _cache_path, load_dense_map, load_or_build_dense_map

TIMING = ["compute_time_s", "planning_time_s", "trial_time_s"]  # machine, not experiment
LAST_COLUMN = list(TrialResult.__dataclass_fields__)[-1]


@pytest.fixture(scope="module")
def mod_tmp(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("faults")


@pytest.fixture(scope="module")
def cfg_file(mod_tmp: Path) -> Path:
    """The smoke config with a dense-map cache shared by this module (built once, here)."""
    path = smoke_config(mod_tmp)
    load_or_build_dense_map(BranchModel(load_config(path).model))
    return path


def table(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "trials.csv").drop(columns=TIMING)


def _run(
    cfg_file: Path, out: Path, variants: str = "baseline", starts: str = "1", trials: int = 2, *extra: str
):
    return invoke(
        "run-trials", "--config", cfg_file, "--out", out, "--variants", variants, "--starts", starts,
        "--trials", trials, "--workers", "1", *extra,
    )  # fmt: skip


# --- resume validates -------------------------------------------------------------------------------


@pytest.fixture
def synthetic_run(cfg_file: Path, tmp_path: Path) -> tuple[ExperimentConfig, Path]:
    """A run directory as run-trials leaves it (run.json, two rows), without running trials: the rows are
    ``error`` rows (empty metrics), the hardest kind for a validator to accept."""
    cfg = load_config(cfg_file)
    out = tmp_path / "run"
    lock, _ = open_run_dir(cfg, out, fresh=False)
    lock.release()
    specs = trial_specs(cfg, variants=["baseline"], starts=[1], trials=2)
    write_rows(out, [error_row(cfg, s, "synthetic (for the validator)") for s in specs])
    return cfg, out


def test_a_valid_run_resumes_with_nothing_to_do(cfg_file: Path, synthetic_run) -> None:
    _, out = synthetic_run
    res = _run(cfg_file, out)
    assert res.exit_code == 0, res.output
    assert "2 trials (2 already done, 0 run)" in res.output


def _replace_cell(out: Path, line: int, column: str, value: str) -> None:
    rows = (out / "trials.csv").read_text().splitlines(keepends=True)
    header = rows[0].rstrip("\n").split(",")
    cells = rows[line - 1].rstrip("\n").split(",")
    cells[header.index(column)] = value
    rows[line - 1] = ",".join(cells) + "\n"
    (out / "trials.csv").write_text("".join(rows))


RESUME_CASES = {
    "wrong-seed": (
        lambda o: _replace_cell(o, 2, "seed", "12345"),
        "line 2: seed 12345 is not the seed of start 1",
    ),
    "unknown-variant": (lambda o: _replace_cell(o, 3, "variant", "magic"), "line 3: unknown variant 'magic'"),
    "unknown-start": (
        lambda o: _replace_cell(o, 2, "start", "9"),
        "start 9 is not one of this config's starts",
    ),
    "trial-zero": (lambda o: _replace_cell(o, 2, "trial", "0"), "trial 0 is not a trial number"),
    "unknown-outcome": (lambda o: _replace_cell(o, 2, "outcome", "great"), "unknown outcome 'great'"),
    "success-contradicts-outcome": (lambda o: _replace_cell(o, 2, "success", "True"), "contradicts outcome"),
    "text-in-a-number": (
        lambda o: _replace_cell(o, 3, "peak_fx_n", "high"),
        "peak_fx_n is 'high', not a number",
    ),
    "duplicated-row": (
        lambda o: (o / "trials.csv").write_text(
            (t := (o / "trials.csv").read_text()) + t.splitlines()[1] + "\n"
        ),
        "line 4: trial baseline-s1-t1 also on line 2",
    ),
    "half-written-row": (
        lambda o: (o / "trials.csv").write_text((o / "trials.csv").read_text()[:-40]),
        "line 3:",
    ),
    "unknown-column": (
        lambda o: (o / "trials.csv").write_text(
            "".join(ln.rstrip("\n") + ",x\n" for ln in (o / "trials.csv").read_text().splitlines())
        ),
        "unknown column 'x'",
    ),
    "missing-column": (
        lambda o: (o / "trials.csv").write_text(
            "".join(ln.split(",", 1)[1] for ln in (o / "trials.csv").read_text().splitlines(keepends=True))
        ),
        "missing columns: variant",
    ),
    "older-version-table": (
        lambda o: (o / "trials.csv").write_text(
            "".join(ln.rsplit(",", 1)[0] + "\n" for ln in (o / "trials.csv").read_text().splitlines())
        ),
        f"missing columns: {LAST_COLUMN}: not a trials table of this branchbench version",
    ),
    "not-utf8": (lambda o: (o / "trials.csv").write_bytes(b"\xff\xfe\x00garbage"), "not UTF-8"),
    "run-json-missing": (lambda o: (o / "run.json").unlink(), "holds 2 rows but run.json is missing"),
    "run-json-not-json": (lambda o: (o / "run.json").write_text("{oops"), "run.json: damaged run record"),
    "run-json-no-config": (lambda o: (o / "run.json").write_text("[]"), "no 'config' object"),
    "run-json-bad-config": (
        lambda o: (o / "run.json").write_text(json.dumps({"config": {"branch": {"radius_m": -1}}})),
        "branch.radius_m: Input should be greater than 0",
    ),
    "run-json-other-config": (
        lambda o: (o / "run.json").write_text(json.dumps({"config": {"campaign": {"seed": 7}}})),
        "holds a run of a different config",
    ),
}


@pytest.mark.parametrize("damage, needle", RESUME_CASES.values(), ids=RESUME_CASES.keys())
def test_resume_refuses_a_damaged_run(cfg_file: Path, synthetic_run, damage, needle: str) -> None:
    """Refused before anything runs: the table is left exactly as found (no row lost or duplicated)."""
    _, out = synthetic_run
    damage(out)
    before = tree_state(out)
    res = _run(cfg_file, out, trials=3)  # trial 3 would run if the damage went unnoticed
    assert_one_line(res, 2, needle)
    assert tree_state(out) == before


def test_rows_without_run_json_are_accepted_with_fresh(cfg_file: Path, synthetic_run) -> None:
    _, out = synthetic_run
    (out / "run.json").unlink()
    lock, rows = open_run_dir(load_config(cfg_file), out, fresh=True)
    lock.release()
    assert rows == {} and (out / "run.json").is_file() and not (out / "trials.csv").exists()


def test_leftovers_of_a_crash_are_removed_at_start(cfg_file: Path, synthetic_run) -> None:
    cfg, out = synthetic_run
    ours = [
        out / ".trials.csv.k3j2.tmp",
        out / "mcap" / ".baseline-s1-t1.mcap.x8f.part",
        out / "mcap" / "a.mcap.part",
    ]
    theirs = [out / "mcap" / "keep.part", out / ".my-notes.tmp", out / "mcap" / ".hidden.mcap"]
    for p in [*ours, *theirs]:
        p.write_text("x")
    lock, rows = open_run_dir(cfg, out, fresh=False)
    lock.release()
    assert len(rows) == 2 and not any(p.exists() for p in ours) and all(p.exists() for p in theirs)


# --- one writer per run directory -------------------------------------------------------------------


def test_a_locked_run_dir_is_refused_naming_the_holder(cfg_file: Path, synthetic_run) -> None:
    _, out = synthetic_run
    code = (
        f"import time; from branchbench.io.run_lock import RunLock; lock = RunLock({str(out)!r}).acquire(); "
        "print('locked', flush=True); time.sleep(60)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        before = tree_state(out)
        t0 = time.monotonic()
        res = _run(cfg_file, out, trials=3)
        assert time.monotonic() - t0 < 5.0  # at once, not after waiting for the holder
        assert_one_line(res, 2, f"another branchbench run (PID {holder.pid}) is writing this directory")
        assert tree_state(out) == before
    finally:
        holder.kill()
        holder.wait()
    # The kernel released the lock with its holder: no stale lock to clean.
    assert _run(cfg_file, out).exit_code == 0


def test_lock_in_this_process_blocks_a_second_campaign(cfg_file: Path, synthetic_run) -> None:
    cfg, out = synthetic_run
    with RunLock(out):
        with pytest.raises(RunLockedError, match=f"PID {os.getpid()}"):
            run_campaign(cfg, out, trial_specs(cfg, variants=["baseline"], starts=[1], trials=2), workers=1)


# --- a full disk ------------------------------------------------------------------------------------


def test_disk_full_writing_the_table_keeps_finished_rows(cfg_file: Path, tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "run"
    real = atomic._write_all
    tables = []

    def write_all(fd: int, data: bytes) -> None:
        if data.startswith(b"variant,"):
            tables.append(data)
            if len(tables) == 2:  # the table after the second trial: the disk is full now
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd, data)

    monkeypatch.setattr(atomic, "_write_all", write_all)
    res = _run(cfg_file, out)
    # A trial may take longer than the progress interval on a busy machine: progress lines may come first.
    assert_one_line(
        res, 5, f"{out / 'trials.csv'}: cannot write: No space left on device (disk full", progress_ok=True
    )
    kept = pd.read_csv(out / "trials.csv")
    assert list(kept["trial"]) == [1]  # the finished row is kept, whole
    assert not [p for p in out.rglob(".*") if p.name != ".branchbench.lock"]  # no temp file left
    monkeypatch.setattr(atomic, "_write_all", real)
    res = _run(cfg_file, out)
    assert res.exit_code == 0 and "1 already done, 1 run" in res.output
    done = table(out)
    assert list(done["trial"]) == [1, 2]  # nothing lost, nothing duplicated
    pd.testing.assert_frame_equal(done.iloc[:1], kept.drop(columns=TIMING), check_dtype=False)


def test_disk_full_writing_a_log_is_not_anerror_row(cfg_file: Path, tmp_path: Path, monkeypatch) -> None:
    """The second trial's MCAP meets ENOSPC: the campaign stops (exit 5); it does not record the trial as
    an `error` row, which a resume would then take as done."""
    out = tmp_path / "run"
    real = _DirectFile.write
    files: list[object] = []

    def write(self, data: bytes) -> int:
        if self not in files:
            files.append(self)
        if len(files) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data)

    monkeypatch.setattr(_DirectFile, "write", write)
    res = _run(cfg_file, out)
    assert_one_line(res, 5, "baseline-s1-t2.mcap", "disk full", progress_ok=True)
    rows = pd.read_csv(out / "trials.csv", keep_default_na=False)
    assert list(rows["trial"]) == [1] and "error" not in set(rows["outcome"])
    assert sorted(p.name for p in (out / "mcap").iterdir()) == ["baseline-s1-t1.mcap"]  # no .part left


# --- workers die with their parent ------------------------------------------------------------------


def _workers_of(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmd:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")  # a zombie has exited and only waits to be reaped


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
def test_killing_only_the_parent_kills_its_workers_and_resume_matches(cfg_file: Path, mod_tmp: Path) -> None:
    """SIGKILL the campaign process alone (not its group): its workers must die with it, and a resume
    started at once must give the table of an uninterrupted run."""
    cfg = load_config(cfg_file)
    variants, starts = ["baseline", "informed", "force-aware"], [1, 2]
    ref = mod_tmp / "reference"
    run_campaign(cfg, ref, trial_specs(cfg, variants=variants, starts=starts, trials=1), workers=1)
    out = mod_tmp / "killed"
    cmd = [
        sys.executable, "-m", "branchbench", "run-trials", "--config", str(cfg_file), "--out", str(out),
        "--variants", ",".join(variants), "--starts", "1,2", "--trials", "1",
    ]  # fmt: skip
    proc = subprocess.Popen(
        [*cmd, "--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 120
    workers: list[int] = []
    while time.time() < deadline:
        workers = _workers_of(proc.pid) or workers
        if workers and (out / "trials.csv").is_file():
            break
        time.sleep(0.02)
    assert workers, "no worker seen"
    os.kill(proc.pid, signal.SIGKILL)  # the parent only
    proc.wait()
    n_before = len(pd.read_csv(out / "trials.csv"))
    assert 1 <= n_before < 6
    t0 = time.time()
    while time.time() - t0 < 3.0 and any(_alive(w) for w in workers):
        time.sleep(0.02)
    assert not any(_alive(w) for w in workers), "workers outlived their parent"
    done = subprocess.run([*cmd, "--workers", "1"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{n_before} already done" in done.stdout
    pd.testing.assert_frame_equal(table(out), table(ref), check_dtype=False)


# --- Ctrl-C during start-up -------------------------------------------------------------------------


def _default_sigint() -> None:
    """A terminal's foreground job: SIGINT at its default. A suite run as a background job of a
    non-interactive shell inherits SIGINT ignored, and Python then never raises KeyboardInterrupt."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("hold, delay_s", [(True, 0.0), (False, 0.0), (False, 0.2), (False, 0.6)])
def test_ctrl_c_during_start_up_is_one_line(
    cfg_file: Path, tmp_path: Path, hold: bool, delay_s: float
) -> None:
    """The first ~0.5 s are imports (typer, pydantic, numpy, mujoco, casadi): a KeyboardInterrupt there used
    to print a traceback, or 'ImportError: initialization failed' from inside a C extension.

    The SIGINT is sent once the package says its handler is installed (branchbench.startup's test window),
    never at a fixed time after the process started, which on a busy machine can still be inside Python's
    own start-up. ``hold``: the process waits inside the package's import until the signal comes, so it
    lands mid-import however fast or slow the machine; otherwise it lands ``delay_s`` later, wherever the
    command then is (imports, the run directory's checks, the trial): every moment gives the same line."""
    ready_r, ready_w = os.pipe()
    env = {
        **os.environ,
        "BRANCHBENCH_STARTUP_FD": str(ready_w),
        "BRANCHBENCH_STARTUP_HOLD": "1" if hold else "",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "branchbench", "run-trials", "--config", str(cfg_file),
         "--out", str(tmp_path / "o"), "--variants", "baseline", "--starts", "1", "--trials", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, pass_fds=(ready_w,),
        preexec_fn=_default_sigint,
    )  # fmt: skip
    os.close(ready_w)
    try:
        assert os.read(ready_r, 1) == b"r", "the process ended before installing its handler"
    finally:
        os.close(ready_r)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert lines_of(err) == ["branchbench: interrupted"] and out == ""


# --- Dask schedulers that do not behave -------------------------------------------------------------


@pytest.fixture
def fake_scheduler(request) -> Iterator[str]:
    """A local TCP server that accepts connections and sends garbage, or never answers."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    conns: list[socket.socket] = []
    stop = threading.Event()

    def serve() -> None:
        srv.settimeout(0.1)
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            conns.append(conn)
            if request.param == "garbage":
                conn.sendall(b"\xff" * 64 + b"HTTP/1.1 200 OK\r\n\r\n<html>not dask</html>")

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    stop.set()
    thread.join()
    for c in conns:
        c.close()
    srv.close()


@pytest.mark.parametrize("fake_scheduler", ["garbage", "silent"], indirect=True)
def test_dask_scheduler_that_misbehaves(
    cfg_file: Path, tmp_path: Path, fake_scheduler: str, monkeypatch
) -> None:
    pytest.importorskip("distributed")
    monkeypatch.setattr(dask_connect, "CONNECT_TIMEOUT_S", 1.5)
    out = tmp_path / "run"
    t0 = time.monotonic()
    res = _run(cfg_file, out, "baseline", "1", 1, "--executor", "dask", "--address", fake_scheduler)
    elapsed = time.monotonic() - t0
    assert_one_line(res, 2, f"--address {fake_scheduler}")
    assert elapsed < 1.5 + 4.0  # the timeout holds (plus config load and a cached dense map)
    assert not (out / "trials.csv").exists()  # no trial recorded as an error


def test_dask_connect_deadline_and_refusal() -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SchedulerError, match="cannot connect"):
        dask_connect.connect(f"tcp://127.0.0.1:{port}", timeout_s=1.0)
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    t0 = time.monotonic()
    with pytest.raises(SchedulerError, match="no Dask handshake within 0.5 s"):
        dask_connect.probe(f"127.0.0.1:{srv.getsockname()[1]}", timeout_s=0.5)
    assert time.monotonic() - t0 < 1.5
    srv.close()


# --- caches -----------------------------------------------------------------------------------------


@pytest.fixture
def cache(cfg_file: Path, tmp_path: Path) -> tuple[BranchModel, Path, bytes]:
    """A private copy of the module's dense-map cache: (model, path, original bytes)."""
    cfg = load_config(cfg_file)
    src = _cache_path(cfg.model)
    model = BranchModel(cfg.model.model_copy(update={"cache_dir": tmp_path / "cache"}))
    path = _cache_path(model.cfg)
    path.parent.mkdir()
    path.write_bytes(src.read_bytes())
    return model, path, src.read_bytes()


@pytest.mark.parametrize(
    "damage",
    [lambda b: b[: len(b) // 2], lambda b: b"", lambda b: b"PK\x03\x04" + b"\0" * 100, lambda b: b[:-30]],
    ids=["truncated-half", "zero-bytes", "not-a-zip", "cut-end"],
)
def test_a_damaged_cache_is_rebuilt(cache, damage) -> None:
    model, path, original = cache
    ref = load_dense_map(path)
    path.write_bytes(damage(original))
    dense = load_or_build_dense_map(model)  # rebuilt: the build is deterministic
    np.testing.assert_array_equal(dense.zones, ref.zones)
    np.testing.assert_array_equal(load_dense_map(path).zones, ref.zones)  # and the cache replaced


def test_a_cache_of_inconsistent_arrays_is_rebuilt(cache) -> None:
    model, path, _ = cache
    good = load_dense_map(path)
    np.savez_compressed(
        path, r_hat=good.r_hat, z_hat=good.z_hat, zones=good.zones[:-1], force_hat=good.force_hat,
        energy_hat=good.energy_hat, coeffs=good.coeffs, key=np.array(good.key),
    )  # fmt: skip
    dense = load_or_build_dense_map(model)
    np.testing.assert_array_equal(dense.zones, good.zones)


def _crafted(path: Path, good, **arrays) -> None:
    """Save a cache whose key and shapes are right (it passes the old checks) with some arrays replaced."""
    fields = {k: getattr(good, k) for k in ("r_hat", "z_hat", "zones", "force_hat", "energy_hat", "coeffs")}
    np.savez_compressed(path, **{**fields, **arrays}, key=np.array(good.key))


def _nan_where_solved(good) -> dict:
    force = np.array(good.force_hat)
    force[good.zones == 0] = np.nan  # the safe zone's forces gone, zones and energies left as they were
    return {"force_hat": force}


def _reversed_axes(good) -> dict:
    return {
        k: np.array(getattr(good, k))[::-1] for k in ("r_hat", "zones", "force_hat", "energy_hat", "coeffs")
    }


@pytest.mark.parametrize(
    "craft",
    [
        _nan_where_solved,
        _reversed_axes,
        lambda g: {"energy_hat": np.where(np.isfinite(g.energy_hat), np.inf, np.nan)},
        lambda g: {"zones": np.zeros_like(g.zones)},  # every node safe, the unsolved ones too
    ],
    ids=["nan-forces", "reversed-axes", "inf-energy", "unsolved-called-safe"],
)
def test_a_crafted_cache_is_refused_and_rebuilt(cache, craft) -> None:
    """A self-consistent cache (right key, right shapes) with values no build makes was used unchecked."""
    model, path, _ = cache
    good = load_dense_map(path)
    _crafted(path, good, **craft(good))
    with pytest.raises(ValueError, match="dense-map cache refused"):
        load_dense_map(path)
    dense = load_or_build_dense_map(model)
    np.testing.assert_array_equal(dense.zones, good.zones)
    np.testing.assert_array_equal(dense.r_hat, good.r_hat)
    assert np.isfinite(dense.force_hat[dense.zones == 0]).all()


def test_a_cache_declaring_an_8_tib_array_is_refused_before_allocating(cache) -> None:
    """np.load allocates what a member's header declares before reading it: a 40-byte header declaring
    an 8 TiB array was a MemoryError (a traceback)."""
    import io
    import zipfile

    from numpy.lib import format as npy

    model, path, original = cache
    good = load_dense_map(path)
    head = io.BytesIO()
    npy.write_array_header_1_0(head, {"descr": "<f8", "fortran_order": False, "shape": (2**20, 2**20)})
    with zipfile.ZipFile(io.BytesIO(original)) as src, zipfile.ZipFile(path, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, head.getvalue() + b"\0" * 64 if name == "force_hat.npy" else src.read(name))
    with pytest.raises(ValueError, match="force_hat declares"):
        load_dense_map(path)
    dense = load_or_build_dense_map(model)
    np.testing.assert_array_equal(dense.zones, good.zones)


def test_a_directory_at_the_cache_path_is_refused_before_building(cache) -> None:
    model, path, _ = cache
    path.unlink()
    path.mkdir()
    t0 = time.monotonic()
    with pytest.raises(OutputPathError, match="it is a directory"):
        load_or_build_dense_map(model)
    assert time.monotonic() - t0 < 0.5  # refused up front, not after a build


def test_nothing_outside_out_changes_in_a_campaign(cfg_file: Path, tmp_path: Path) -> None:
    """A whole (tiny) campaign and its report write only inside --out and the cache directory."""
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "run"
    assert _run(cfg_file, out, trials=1).exit_code == 0
    assert invoke("report", out).exit_code == 0
    assert tree_state(outside) == before
    assert sorted(p.name for p in out.iterdir()) == [
        ".branchbench.lock",
        "mcap",
        "report",
        "run.json",
        "trials.csv",
    ]


# --- the run lock cannot be turned into a weapon or removed from under a run (issue 17) -------------


def test_a_file_hard_linked_at_the_lock_is_never_written(cfg_file: Path, tmp_path: Path) -> None:
    """The old lock opened the path for writing and truncated it: a victim file became '24002 vm'."""
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "run"
    out.mkdir()
    os.link(outside / "precious.txt", out / ".branchbench.lock")
    res = _run(cfg_file, out, trials=1)
    assert_one_line(res, 2, str(out / ".branchbench.lock"), "2 hard links")
    assert tree_state(outside) == before and not (out / "trials.csv").exists()


def test_a_fifo_at_the_lock_is_one_line(cfg_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    os.mkfifo(out / ".branchbench.lock")
    res = _run(cfg_file, out, trials=1)
    assert_one_line(res, 2, "it is a FIFO, not a regular file")


def test_disk_full_writing_the_lock_is_exit_5(cfg_file: Path, tmp_path: Path, monkeypatch) -> None:
    def full(fd: int, data: bytes, offset: int) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "pwrite", full)
    res = _run(cfg_file, tmp_path / "run", trials=1)
    assert_one_line(res, 5, ".branchbench.lock", "disk full")


_HOLDER = """
import os, sys, time
from pathlib import Path
from branchbench.io.run_lock import RunLock
out = Path(sys.argv[1])
lock = RunLock(out).acquire()
part = out / "mcap" / f".baseline-s1-t1.mcap.{os.getpid()}.abcdefgh.part"  # as atomic.temp_prefix names it
part.write_bytes(b"an MCAP being written")
print("locked", flush=True)
time.sleep(60)
"""


def test_deleting_the_lock_file_lets_no_second_writer_in(cfg_file: Path, synthetic_run) -> None:
    """The old lock was on the file: deleting it let a second run-trials in, which removed the first run's
    temporary MCAP (the first run then died with exit 2)."""
    _, out = synthetic_run
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        (out / ".branchbench.lock").unlink()
        before = tree_state(out)
        res = _run(cfg_file, out, trials=3)
        assert_one_line(res, 2, "another branchbench run", "is writing this directory")
        assert tree_state(out) == before  # the holder's .part file included
    finally:
        holder.kill()
        holder.wait()


def test_without_directory_locks_a_replaced_lock_file_stops_the_run(tmp_path: Path, monkeypatch) -> None:
    """Where the filesystem cannot lock a directory (NFS), the lock file is checked after every trial."""
    import fcntl

    real = fcntl.flock

    def flock(fd: int, op: int) -> None:
        if os.path.isdir(f"/proc/self/fd/{fd}"):
            raise OSError(errno.EBADF, "directories cannot be locked here")
        real(fd, op)

    monkeypatch.setattr(fcntl, "flock", flock)
    lock = RunLock(tmp_path).acquire()
    try:
        lock.verify()  # still ours
        (tmp_path / ".branchbench.lock").unlink()
        (tmp_path / ".branchbench.lock").write_text("another run\n")
        with pytest.raises(RunLockedError, match="removed or replaced while this run held it"):
            lock.verify()
    finally:
        lock.release()


def test_stale_temp_files_of_live_writers_are_kept(tmp_path: Path) -> None:
    """A writer never removes another live writer's temporary file; a dead writer's (or an untagged one
    from an older version) goes."""
    from branchbench.io.atomic import remove_stale_temps

    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        kept = tmp_path / f".trials.csv.{live.pid}.abcdefgh.tmp"
        gone = [tmp_path / f".trials.csv.{dead.pid}.abcdefgh.tmp", tmp_path / ".trials.csv.k3j2abcd.tmp"]
        for p in [kept, *gone]:
            p.write_text("x")
        assert sorted(remove_stale_temps(tmp_path, (".trials.csv.*.tmp",))) == sorted(gone)
        assert kept.exists()
    finally:
        live.kill()
        live.wait()


# --- nothing left behind (issue 17) ------------------------------------------------------------------


def test_config_init_on_a_full_disk_leaves_nothing_and_the_retry_works(tmp_path: Path, monkeypatch) -> None:
    """It used to leave a partial copy, and the retry then refused to overwrite it."""
    real = atomic._write_all
    calls = []

    def write_all(fd: int, data: bytes) -> None:
        calls.append(1)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd, data)

    monkeypatch.setattr(atomic, "_write_all", write_all)
    target = tmp_path / "mine"
    assert_one_line(invoke("config", "init", target), 5, "disk full")
    assert not target.exists()  # made by the call, removed with what it wrote
    monkeypatch.setattr(atomic, "_write_all", real)
    res = invoke("config", "init", target)
    assert res.exit_code == 0, res.output
    assert (target / "paper.toml").is_file() and (target / "smoke.toml").is_file()


def test_config_init_completes_a_copy_that_a_kill_cut_short(tmp_path: Path) -> None:
    target = tmp_path / "mine"
    assert invoke("config", "init", target).exit_code == 0
    names = sorted(p.name for p in target.iterdir())
    (target / "smoke.toml").unlink()
    (target / ".smoke.toml.k3j2abcd.tmp").write_text("half a copy")  # what a SIGKILL mid-write leaves
    res = invoke("config", "init", target)
    assert res.exit_code == 0, res.output
    assert f"wrote {target / 'smoke.toml'}" in res.output and "paper.toml" not in res.output
    assert sorted(p.name for p in target.iterdir()) == names  # complete, and the leftover is gone


def test_execute_removes_the_temp_file_a_killed_execute_left(cfg_file: Path, tmp_path: Path) -> None:
    """A re-run of execute after a kill left the old hidden temporary MCAP beside the new log."""
    from branchbench.io.plan_file import PlanFile, save_plan

    p = np.array([[0.66, 0.046, 0.52], [0.45, -0.43, 0.36]])
    q = np.array([[0.0, 0.70710678, 0.0, 0.70710678]] * 2)
    plan = save_plan(tmp_path / "plan.json", PlanFile("base_link", "baseline", p, q))
    out = tmp_path / "ex"
    out.mkdir()
    (out / ".trial.mcap.x8f2k3j2.tmp").write_bytes(b"\0" * 480_000)  # left by a killed execute
    res = invoke("execute", "--plan", plan, "--config", cfg_file, "--out", out)
    assert res.exit_code == 0, res.output
    assert sorted(x.name for x in out.iterdir()) == [".branchbench.lock", "summary.json", "trial.mcap"]
