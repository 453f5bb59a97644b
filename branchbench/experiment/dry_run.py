"""``run-trials --dry-run`` and ``sweep --dry-run``: what a campaign would do, and cost, without doing it.

Reads, never writes: the run directory's ``trials.csv`` (the trials already done, validated as a resume
would), the user cache (which dense maps are cached) and its run history (:mod:`branchbench.io.run_history`:
the median trial and map-build wall times of the last runs on this machine). The estimate is those medians
times what is left, the trials divided among the workers; with no history it says so instead of guessing.
A dry run takes no lock and solves nothing; a real run still checks the directory (run.json) when it starts.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.overrides import with_default_cache
from branchbench.experiment.rig import TrialRig, map_rests
from branchbench.experiment.run_dir import MCAP_DIR, load_rows
from branchbench.experiment.trial_spec import TrialSpec
from branchbench.io.run_history import map_seconds, trial_seconds
from branchbench.io.user_cache import cache_root
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import dense_map_path, model_key


@dataclass(frozen=True)
class DryRun:
    """What a campaign would do.

    Attributes:
        out_dir: Its directory.
        total: Trials it names.
        done: Those already in ``trials.csv`` (kept by a resume).
        todo: Trials to run, per variant.
        maps: (key, cached, path) of every dense map its trials read.
        outputs: The files and directories it would write.
        workers: Worker processes.
        estimate_s: Wall time estimate [s]; None without history for some variant.
        basis: Where the estimate comes from, in words.
    """

    out_dir: Path
    total: int
    done: int
    todo: dict[str, int]
    maps: list[tuple[str, bool, Path]]
    outputs: list[Path]
    workers: int
    estimate_s: float | None
    basis: str

    def lines(self) -> list[str]:
        """The plan as lines for the terminal."""
        n_todo = sum(self.todo.values())
        per = ", ".join(f"{v} {n}" for v, n in self.todo.items() if n) or "none"
        out = [f"{self.out_dir}: {self.total} trials, {self.done} already done, {n_todo} to run ({per})"]
        for key, cached, path in self.maps:
            out.append(f"  dense map {key}: {'cached' if cached else 'to solve'} ({path})")
        out.append("  writes: " + ", ".join(str(p) for p in self.outputs))
        if self.estimate_s is None:
            out.append(f"  time: no estimate ({self.basis})")
        else:
            out.append(f"  time: about {_clock(self.estimate_s)} on {self.workers} workers ({self.basis})")
        return out


def _clock(seconds: float) -> str:
    s = int(math.ceil(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def dry_run(
    cfg: ExperimentConfig, out_dir: Path, specs: Sequence[TrialSpec], fresh: bool, workers: int | None
) -> DryRun:
    """What ``run_campaign(cfg, out_dir, specs, ...)`` would do (module docstring)."""
    cfg = with_default_cache(cfg, out_dir)
    out_dir = Path(out_dir)
    rows = {} if fresh or not out_dir.is_dir() else load_rows(out_dir, cfg)
    todo_specs = [s for s in specs if s.key not in rows]
    todo: dict[str, int] = {}
    for s in todo_specs:
        todo[s.variant] = todo.get(s.variant, 0) + 1
    names = tuple(dict.fromkeys(s.variant for s in specs))
    rig = TrialRig(cfg, model=BranchModel(cfg.model, compiled=False), variant_names=names)  # compiles nothing
    maps: dict[str, tuple[str, bool, Path]] = {}
    if rig.task_error is None:
        for rest in map_rests(cfg, rig.model, rig.task, names):
            path = dense_map_path(cfg.model, rest)
            maps.setdefault(model_key(cfg.model, rest), (model_key(cfg.model, rest), path.is_file(), path))
    workers = workers or os.cpu_count() or 1
    estimate, basis = _estimate(cache_root(cfg.model.cache_dir), todo, list(maps.values()), workers)
    outputs = [out_dir / "trials.csv", out_dir / "run.json", out_dir / MCAP_DIR]
    return DryRun(out_dir, len(specs), len(specs) - len(todo_specs), todo, list(maps.values()), outputs,
                  workers, estimate, basis)  # fmt: skip


def _estimate(
    cache: Path, todo: dict[str, int], maps: list[tuple[str, bool, Path]], workers: int
) -> tuple[float | None, str]:
    n = sum(todo.values())
    per_trial = trial_seconds(cache) if n else 0.0
    to_solve = sum(not cached for _, cached, _ in maps)
    map_s = map_seconds(cache) if to_solve else 0.0
    where = f"the run history in {cache}"
    if per_trial is None:
        return None, f"no campaign in {where} yet"
    if map_s is None:
        return None, f"{to_solve} maps to solve and no map build in {where} yet"
    trials_s = n * per_trial / max(1, min(workers, n))
    return trials_s + to_solve * map_s, f"median times of the last runs on this machine, {where}"


def record_campaign(ran: int, wall_s: float, workers: int | None, cache: Path) -> None:
    """Add a campaign that ran ``ran`` trials in ``wall_s`` seconds to the run history (nothing when it ran
    none)."""
    from branchbench.io.run_history import append_record

    if ran > 0:
        append_record(
            cache,
            {
                "kind": "campaign",
                "ran": ran,
                "wall_s": round(wall_s, 3),
                "workers": workers or os.cpu_count() or 1,
            },
        )
