"""Campaigns on a Dask cluster, with no filesystem shared between the client and the workers.

``run-trials --executor dask --address tcp://HOST:8786`` (or a LocalCluster without ``--address``):

- **The client owns ``--out``.** A worker runs a trial into a temporary directory of its own and returns
  the trial's row and the bytes of its MCAP; the client writes the MCAP into ``OUT/mcap/`` atomically (the
  same ``.part`` temporary name as the local pool) and then records the row. So resume, the one-writer lock
  and the report work as for a local run, and nothing is written on the workers' disks but their temporary
  files (removed when the worker process exits).
- **The dense map is shipped once.** The client builds (or loads) the dense safety map(s) into its cache,
  scatters the files' bytes to every worker once (``client.scatter(..., broadcast=True)``), and each worker
  process writes them into a temporary cache directory that its trials read; no worker rebuilds a map.
- **Every worker runs the client's branchbench.** Before the first trial, each worker reports its
  ``branchbench.__version__`` and the digest it computes for the client's config (its own
  :class:`~branchbench.config.ExperimentConfig` re-validating the client's values): a worker whose version
  or digest differs stops the campaign with one line (:class:`WorkerMismatchError`, exit 2). Each trial
  checks again on its worker, for workers that join later.

The config travels as plain JSON-ready data, not as pickled pydantic objects, so that a worker with another
branchbench fails that check rather than somewhere in unpickling.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import BranchbenchError, ConfigError, SchedulerError
from branchbench.experiment.trial_spec import TrialSpec

if TYPE_CHECKING:
    from branchbench.experiment.family_rig import FamilyRig
    from branchbench.experiment.rig import TrialRig

WORKER_WAIT_S = 60.0
"""How long the client waits for a first worker to join the scheduler [s]."""


class WorkerMismatchError(SchedulerError):
    """A Dask worker runs another branchbench version, or reads the campaign's config differently."""


# --------------------------------------------------------------------------------------- the worker
def worker_identity(cfg_data: dict[str, Any]) -> dict[str, str]:
    """On a worker: its branchbench version and the digest its code gives the client's config data."""
    import branchbench
    from branchbench.config.load import config_from_dict

    try:
        digest = config_from_dict(cfg_data, source="the client's config").digest()
    except ConfigError as err:
        digest = f"invalid ({err})"
    return {"version": branchbench.__version__, "digest": digest}


def mismatch(identity: dict[str, str], version: str, digest: str, worker: str) -> str | None:
    """Why ``worker`` (its :func:`worker_identity`) cannot run the client's trials, or None."""
    if identity.get("version") != version:
        return (
            f"Dask worker {worker} runs branchbench {identity.get('version')}, the client {version}; "
            "install the client's branchbench on every worker"
        )
    if identity.get("digest") != digest:
        got = str(identity.get("digest"))
        return (
            f"Dask worker {worker} reads the campaign's config differently (digest {got[:12]}, the client "
            f"{digest[:12]}): its branchbench code differs from the client's; install the same everywhere"
        )
    return None


_DIRS: dict[str, Path] = {}
_ONE_TRIAL = threading.Lock()
"""A worker process runs one trial at a time: its trials share one rig (compiled MuJoCo models, solvers),
which is not thread-safe. So a worker started with several threads queues them; use processes
(``dask worker --nworkers N --nthreads 1``) for parallel trials."""


def _worker_dir(kind: str) -> Path:
    """A temporary directory of this worker process (``kind``: maps, out), removed when it exits."""
    if kind not in _DIRS:
        path = Path(tempfile.mkdtemp(prefix=f"branchbench-{kind}-"))
        atexit.register(shutil.rmtree, path, ignore_errors=True)
        _DIRS[kind] = path
    return _DIRS[kind]


def worker_cache_dir(maps: dict[str, bytes]) -> Path:
    """This worker's dense-map cache, holding the shipped files (written once per process; a file's name
    carries the hash of the model settings that made it, so an existing name is the same map)."""
    from branchbench.io.atomic import write_bytes

    cache = _worker_dir("maps")
    for name, data in maps.items():
        if Path(name).name != name or not name.endswith(".npz"):
            raise ValueError(f"not a dense-map file name: {name!r}")
        if not (cache / name).is_file():
            write_bytes(cache / name, data)
    return cache


def remote_trial(
    cfg_data: dict[str, Any],
    version: str,
    digest: str,
    spec: TrialSpec,
    maps: dict[str, bytes],
    variant_names: tuple[str, ...],
    parent_pid: int | None = None,
) -> tuple[dict[str, Any], bytes | None]:
    """On a worker: run one trial; returns its row and its MCAP's bytes (None for an ``error`` row).

    ``variant_names``: the campaign's variants, whose planners the worker's rig builds once.

    Raises:
        WorkerMismatchError: this worker's branchbench is not the client's.
    """
    problem = mismatch(worker_identity(cfg_data), version, digest, _worker_name())
    if problem:
        raise WorkerMismatchError(problem)
    with _ONE_TRIAL:
        return _run_here(cfg_data, digest, spec, maps, variant_names, parent_pid)


def _run_here(
    cfg_data: dict[str, Any],
    digest: str,
    spec: TrialSpec,
    maps: dict[str, bytes],
    variant_names: tuple[str, ...],
    parent_pid: int | None,
) -> tuple[dict[str, Any], bytes | None]:
    from branchbench.config.load import config_from_dict
    from branchbench.config.overrides import with_overrides
    from branchbench.experiment.run_dir import MCAP_DIR, mcap_path
    from branchbench.experiment.worker import run_one_safe

    cfg = config_from_dict(cfg_data, source="the client's config")
    # Where caches live does not change trials (trials_digest); the MCAP records the client's digest.
    cfg = with_overrides(cfg, {"model.cache_dir": str(worker_cache_dir(maps))})
    out = _worker_dir("out")
    (out / MCAP_DIR).mkdir(exist_ok=True)
    row = run_one_safe(cfg, spec, out, variant_names, parent_pid, config_digest=digest)
    path = mcap_path(out, spec)
    try:
        return row, path.read_bytes()
    except FileNotFoundError:
        return row, None
    finally:
        path.unlink(missing_ok=True)


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"pid {os.getpid()}"


# --------------------------------------------------------------------------------------- the client
def dense_map_files(
    cfg: ExperimentConfig, rig: TrialRig | FamilyRig, starts: Sequence[int] | None = None
) -> dict[str, bytes]:
    """The dense-map cache files the trials of ``rig`` at ``starts`` (None: all) read, by file name (built
    when missing)."""
    from branchbench.experiment.family_rig import prebuild_maps

    keys = prebuild_maps(rig, starts)
    if keys and cfg.model.cache_dir is None:  # run_campaign sets it (config.with_default_cache)
        raise ValueError("dense_map_files: model.cache_dir is unset, so there are no cache files to ship")
    files = {}
    for key in keys:
        path = Path(str(cfg.model.cache_dir)) / f"dense_map_{key}.npz"  # safety_map's cache naming
        files[path.name] = path.read_bytes()
    return files


def _connect(address: str | None, workers: int) -> tuple[Any, Any]:
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise BranchbenchError(
            "the Dask executor needs dask.distributed: pip install 'branchbench[dask]'"
        ) from None
    if address:
        from branchbench.experiment.dask_connect import connect

        return connect(address), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def check_workers(client: Any, cfg_data: dict[str, Any], version: str, digest: str, where: str) -> None:
    """Wait for a first worker, then refuse any worker that is not the client's branchbench.

    Raises:
        SchedulerError: no worker within :data:`WORKER_WAIT_S`.
        WorkerMismatchError: a worker with another version or digest, or one that cannot run branchbench.
    """
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        raise SchedulerError(f"{where}: no Dask worker joined within {WORKER_WAIT_S:g} s") from None
    for worker, identity in sorted(client.run(worker_identity, cfg_data, on_error="return").items()):
        if isinstance(identity, BaseException):
            text = " ".join(str(identity).split())[:160]
            raise WorkerMismatchError(
                f"Dask worker {worker} cannot run branchbench ({type(identity).__name__}: {text}); "
                f"install the client's branchbench {version} on every worker"
            )
        problem = mismatch(identity, version, digest, worker)
        if problem:
            raise WorkerMismatchError(problem)


def run_dask(
    cfg: ExperimentConfig,
    todo: list[TrialSpec],
    workers: int,
    address: str | None,
    rig: TrialRig | FamilyRig,
    store: Callable[[TrialSpec, dict[str, Any], bytes | None], None],
) -> None:
    """Run ``todo`` on Dask; ``store(spec, row, mcap_bytes)`` is called on the client as each finishes.

    A worker that dies running a trial (Dask gives up on it as ``KilledWorker``) makes that trial an
    ``error`` row, as in the local pool; any other failure on the cluster stops the campaign (finished rows
    are kept).
    """
    import branchbench
    from branchbench.experiment.worker import error_row

    client, cluster = _connect(address, workers)
    futures: list[Any] = []
    try:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        version, digest, data = branchbench.__version__, cfg.digest(), cfg.to_dict()
        check_workers(client, data, version, digest, f"--address {address}" if address else "LocalCluster")
        starts = [spec.start for spec in todo]
        [maps] = client.scatter([dense_map_files(cfg, rig, starts)], broadcast=True, hash=False)
        parent = None if address else os.getpid()  # LocalCluster workers are our children
        run = uuid.uuid4().hex[:8]  # task keys unique on a scheduler shared by several campaigns
        spec_of = {}
        for spec in todo:
            fut = client.submit(
                remote_trial,
                data,
                version,
                digest,
                spec,
                maps,
                rig.variant_names,
                parent,
                pure=False,
                key=f"{spec.key}-{run}",
            )
            futures.append(fut)
            spec_of[fut.key] = spec
        for fut in as_completed(futures):
            spec = spec_of[fut.key]
            try:
                row, mcap = fut.result()
            except KilledWorker:
                row, mcap = error_row(cfg, spec, "the Dask worker died (killed or crashed) running it"), None
            except (BranchbenchError, KeyboardInterrupt):
                raise
            except Exception as err:  # noqa: BLE001  (the cluster's failure, as one line)
                text = " ".join(str(err).split())[:200]
                raise SchedulerError(
                    f"trial {spec.key} failed on the cluster: {type(err).__name__}: {text}"
                ) from None
            store(spec, row, mcap)
            fut.release()  # the MCAP's bytes (MBs) need not stay in memory till the end
    finally:
        for fut in futures:
            fut.cancel()
        client.close()
        if cluster is not None:
            cluster.close()
