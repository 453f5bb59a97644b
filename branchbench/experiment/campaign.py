"""Many trials: the (variant, start, trial) grid, executors (local processes or Dask), resume.

The run directory (layout, lock, ``--fresh``, resume checks) is :mod:`branchbench.run_dir`; Dask clusters
without a shared filesystem are :mod:`branchbench.campaign_dask`.

Every trial is a pure function of (config, spec): its seeds derive from the campaign seed and its
(start, trial) numbers, so results do not depend on the worker count or the completion order, and
rows are written sorted. Re-running the same command finishes only the missing trials.

Workers die with the campaign process (:mod:`branchbench.lifeline`), so a killed campaign leaves nothing
running that could write into a directory a resumed campaign now owns.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from branchbench.config import variants as variant_registry
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.family import n_branches
from branchbench.config.overrides import with_default_cache
from branchbench.errors import ConfigError
from branchbench.experiment.run_dir import (
    MCAP_DIR,
    MCAP_TEMP_SUFFIX,
    RUN_JSON,
    TRIALS_CSV,
    mcap_path,
    open_run_dir,
    row_key,
    write_rows,
)
from branchbench.experiment.trial_result import OUTCOMES
from branchbench.experiment.trial_spec import TrialSpec, trial_seed
from branchbench.experiment.worker import error_row, run_one_safe
from branchbench.io.atomic import atomic_path

if TYPE_CHECKING:
    from branchbench.experiment.family_rig import FamilyRig
    from branchbench.experiment.rig import TrialRig

__all__ = ["MCAP_DIR", "RUN_JSON", "TRIALS_CSV", "CampaignSummary", "run_campaign", "trial_specs"]

#: Progress callback: (done, total, successes per variant, {variant: finished}).
CampaignProgress = Callable[[int, int, dict[str, int], dict[str, int]], None]


def trial_specs(
    cfg: ExperimentConfig,
    variants: Sequence[str] | None = None,
    starts: Sequence[int] | None = None,
    trials: int | None = None,
) -> list[TrialSpec]:
    """Every (variant, start, trial) of the campaign, in the canonical order.

    Raises:
        ConfigError: an unknown variant or start, or one given twice (a list of them is a set: a trial
            listed twice would run twice and be counted once).
    """
    c = cfg.campaign
    _refuse_repeats(variants, "--variants", "variant")
    _refuse_repeats(starts, "--starts", "start")
    variants = list(variants or c.variants)
    _refuse_repeats(variants, "campaign.variants", "variant")
    for v in variants:
        if v not in variant_registry.registry():
            names = ", ".join(variant_registry.names())
            raise ConfigError(f"--variants: unknown variant {v!r} (valid: {names})")
    n_starts = n_branches(cfg)  # a branch file's one start is its grasp point; a family's, one per branch
    starts = list(starts or range(1, n_starts + 1))
    for s in starts:
        if not 1 <= s <= n_starts:
            raise ConfigError(f"--starts: start {s} is not in 1..{n_starts}")
    n = trials or c.trials_per_start
    specs = [
        TrialSpec(v, s, t, trial_seed(c.seed, s, t))
        for v in variants
        for s in starts
        for t in range(1, n + 1)
    ]
    if cfg.branch.family is not None:  # branch by branch: a worker's rig of a branch serves its trials
        specs.sort(key=lambda sp: (starts.index(sp.start), sp.trial))
    return specs


def _refuse_repeats(items: Sequence[Any] | None, where: str, what: str) -> None:
    twice = [x for i, x in enumerate(items or ()) if x in list(items or ())[:i]]
    if twice:
        raise ConfigError(f"{where}: {what} {twice[0]} is given twice (each may appear once)")


# ------------------------------------------------------------------------------------------- workers
def _init_worker(parent_pid: int) -> None:
    # Workers ignore Ctrl-C (the parent handles it and cancels the pool) and die with the parent.
    import signal

    from branchbench.experiment.lifeline import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)


@dataclass(frozen=True)
class CampaignSummary:
    """What a call to :func:`run_campaign` did."""

    out_dir: Path
    total: int
    skipped: int
    ran: int
    wall_time_s: float
    outcomes: dict[str, int]

    def describe(self) -> str:
        """One line: ``12 trials (0 already done, 12 run) in 34.5 s: success 11, slip 1``."""
        counts = ", ".join(f"{k} {v}" for k, v in self.outcomes.items() if v)
        return (
            f"{self.total} trials ({self.skipped} already done, {self.ran} run) in "
            f"{self.wall_time_s:.1f} s: {counts}"
        )


def run_campaign(
    cfg: ExperimentConfig,
    out_dir: Path,
    specs: Sequence[TrialSpec],
    *,
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    fresh: bool = False,
    progress: CampaignProgress | None = None,
) -> CampaignSummary:
    """Run every spec not already in ``out_dir/trials.csv``; resumable after Ctrl-C or SIGKILL.

    The directory is locked for the whole call (a second campaign on it is refused at once) and checked
    before any trial runs (:func:`branchbench.run_dir.open_run_dir`).
    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    cfg = with_default_cache(cfg, out_dir)  # the dense maps go to out_dir/cache unless the config says
    if (out_dir / "sweep.json").exists():  # branchbench.sweep.SWEEP_JSON
        raise ConfigError(f"{out_dir}: holds a sweep (sweep.json), not a campaign; give another --out")
    lock, rows = open_run_dir(cfg, out_dir, fresh, specs)
    try:
        return _run_locked(cfg, out_dir, specs, rows, workers, executor, address, progress, t0, lock.verify)
    finally:
        lock.release()


def _run_locked(
    cfg: ExperimentConfig,
    out_dir: Path,
    specs: Sequence[TrialSpec],
    rows: dict[str, dict[str, Any]],
    workers: int | None,
    executor: str,
    address: str | None,
    progress: CampaignProgress | None,
    t0: float,
    verify_lock: Callable[[], None],
) -> CampaignSummary:
    todo = [s for s in specs if s.key not in rows]
    skipped = len(specs) - len(todo)
    wanted = {s.key for s in specs}
    succ: dict[str, int] = {}
    done_v: dict[str, int] = {}
    for key, r in rows.items():
        if key in wanted:
            done_v[r["variant"]] = done_v.get(r["variant"], 0) + 1
            succ[r["variant"]] = succ.get(r["variant"], 0) + bool(r["success"] in (True, "True", 1))
    done = skipped
    if progress:
        progress(done, len(specs), succ, done_v)

    def record(row: dict[str, Any]) -> None:
        nonlocal done
        verify_lock()  # the lock file still ours (filesystems that cannot lock the directory itself)
        rows[row_key(row)] = row
        write_rows(out_dir, rows.values())
        done += 1
        v = row["variant"]
        done_v[v] = done_v.get(v, 0) + 1
        succ[v] = succ.get(v, 0) + bool(row["success"])
        if progress:
            progress(done, len(specs), succ, done_v)

    workers = workers or os.cpu_count() or 1
    names = _names(todo)  # the variants the workers' rigs build
    if todo:
        starts = [spec.start for spec in todo]
        rig = _prebuild_cache(cfg, names, executor, starts)  # the dense maps once here; workers read them
        if executor == "dask":
            from branchbench.experiment.campaign_dask import run_dask

            run_dask(
                cfg,
                todo,
                workers,
                address,
                rig,
                lambda spec, row, mcap: _store(out_dir, spec, row, mcap, record),
            )
        elif workers == 1:
            for spec in todo:
                record(run_one_safe(cfg, spec, out_dir, names))
        else:
            _run_pool(cfg, out_dir, todo, workers, record)
    counts = {o: 0 for o in OUTCOMES}
    for key, r in rows.items():
        if key in wanted:
            counts[str(r["outcome"])] = counts.get(str(r["outcome"]), 0) + 1
    return CampaignSummary(out_dir, len(specs), skipped, len(todo), time.perf_counter() - t0, counts)


def _prebuild_cache(
    cfg: ExperimentConfig,
    variant_names: tuple[str, ...],
    executor: str = "local",
    starts: Sequence[int] | None = None,
) -> TrialRig | FamilyRig:
    """Build the dense safety map(s) once in the parent so workers only read the cache; returns the rig.

    A family's branches each have their own maps: local workers build them as they reach each branch (in
    parallel), and only Dask workers, which share no cache with the parent, get those of the branches of
    ``starts`` (None: all) built here first.
    """
    from branchbench.experiment.family_rig import make_rig, prebuild_maps

    rig = make_rig(cfg, variant_names)
    if cfg.branch.family is None or executor == "dask":
        prebuild_maps(rig, starts)
    return rig


def _store(
    out_dir: Path,
    spec: TrialSpec,
    row: dict[str, Any],
    mcap: bytes | None,
    record: Callable[[dict[str, Any]], None],
) -> None:
    """Write a remote trial's MCAP into ``out_dir/mcap/`` atomically (as a local worker does), then record
    its row: a row is never recorded before its log is in place."""
    if mcap is not None:
        with atomic_path(mcap_path(out_dir, spec), suffix=MCAP_TEMP_SUFFIX) as tmp:
            with open(tmp, "wb") as f:
                f.write(mcap)
    record(row)


def _new_pool(workers: int) -> ProcessPoolExecutor:
    import multiprocessing as mp

    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=mp.get_context("spawn"),
        initializer=_init_worker,
        initargs=(os.getpid(),),
    )


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    procs = getattr(pool, "_processes", None) or {}  # private, but the only handle on the workers
    for proc in list(procs.values()):
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def _names(specs: Sequence[TrialSpec]) -> tuple[str, ...]:
    """The variants of ``specs``, in order: what a worker's rig builds planners for."""
    return tuple(dict.fromkeys(s.variant for s in specs))


def _run_pool(
    cfg: ExperimentConfig,
    out_dir: Path,
    todo: list[TrialSpec],
    workers: int,
    record: Callable[[dict[str, Any]], None],
) -> None:
    """Process pool. A worker that dies (segfault, OOM kill) breaks the pool: its in-flight trials are then
    re-run one at a time in a fresh process, so that only the trial that kills its process again becomes
    an ``error`` row, and the campaign goes on with a new pool."""
    queue = list(todo)
    while queue:
        suspects = _run_pool_until_broken(cfg, out_dir, queue, workers, record)
        for spec in suspects:  # isolate: one trial per fresh process
            solo = _new_pool(1)
            try:
                record(solo.submit(run_one_safe, cfg, spec, out_dir, _names(todo)).result())
            except BrokenProcessPool:
                record(error_row(cfg, spec, "the worker process died (killed or crashed) running this trial"))
            finally:
                _kill_pool(solo)


def _run_pool_until_broken(
    cfg: ExperimentConfig,
    out_dir: Path,
    queue: list[TrialSpec],
    workers: int,
    record: Callable[[dict[str, Any]], None],
) -> list[TrialSpec]:
    """Run ``queue`` (consumed in place) until done or the pool breaks; returns the trials in flight then."""
    pool = _new_pool(workers)
    names = _names(queue)
    pending: dict[Future[dict[str, Any]], TrialSpec] = {}
    try:
        # Keep at most 2 trials per worker in flight so Ctrl-C has little to cancel.
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                spec = queue.pop(0)
                try:
                    pending[pool.submit(run_one_safe, cfg, spec, out_dir, names)] = spec
                except BrokenProcessPool:  # the pool broke since the last wait(): spec never ran
                    queue.insert(0, spec)
                    _kill_pool(pool)
                    return list(pending.values())
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                spec = pending.pop(fut)
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    suspects = [spec, *pending.values()]
                    _kill_pool(pool)
                    return suspects
                record(row)
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown(wait=True)
    return []
