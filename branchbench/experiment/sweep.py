"""Parameter sweeps: a campaign per point of a grid of config values, like Hydra's multirun.

``branchbench sweep --set KEY=V1,V2 [--set KEY2=W1,W2]`` runs every combination. Layout of the sweep
directory ``DIR``::

    .branchbench.lock                one sweep writes DIR at a time (:mod:`branchbench.run_lock`)
    sweep.json                       the definition (axes, values, variants, starts, trials, each point's
                                     directory and trials digest), the base config, seed, versions
    <KEY>=<VALUE>[,<KEY2>=<VALUE2>]/ one run directory per point (:mod:`branchbench.run_dir`)

Each point is an ordinary ``run-trials`` campaign (:func:`branchbench.campaign.run_campaign`), so it has the
same lock, resume, refusal of a mismatched directory and executors. A sweep that was interrupted resumes
by running the same command: finished points are skipped trial by trial. A different definition in
``DIR`` is refused (``--fresh`` starts over, or use another ``--out``).

Directory names are the keys with the values as typed on the command line (``branch.youngs_modulus_pa=
6.8e9``); each run of characters other than letters, digits and ``._+-`` becomes one ``_``.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import stat
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.overrides import SetArg, apply_sets, with_overrides
from branchbench.errors import ConfigError, InputFileError

SWEEP_JSON = "sweep.json"
MAX_POINTS = 1000
"""Largest grid accepted (more is surely a typo in a --set)."""
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")
_MAX_NAME = 200


@dataclass(frozen=True)
class SweepPoint:
    """One point of the grid.

    Attributes:
        name: Its directory under the sweep directory (``branch.youngs_modulus_pa=6.8e9``).
        texts: Swept key -> the value as typed.
        values: Swept key -> the value (parsed TOML).
        cfg: The point's experiment (``campaign.out_dir`` is its directory).
    """

    name: str
    texts: dict[str, str]
    values: dict[str, Any]
    cfg: ExperimentConfig


@dataclass(frozen=True)
class Sweep:
    """A planned sweep: the grid, where it goes and which trials each point runs."""

    out_dir: Path
    base: ExperimentConfig
    axes: tuple[SetArg, ...]
    fixed: tuple[SetArg, ...]
    points: tuple[SweepPoint, ...]
    variants: list[str] | None
    starts: list[int] | None
    trials: int | None

    def definition(self) -> dict[str, Any]:
        """What identifies the sweep: a rerun with the same definition resumes it."""
        return {
            "axes": [{"key": a.key, "values": list(a.texts)} for a in self.axes],
            "fixed": [{"key": f.key, "value": f.texts[0]} for f in self.fixed],
            "base_trials_digest": self.base.trials_digest(),
            "variants": self.variants,
            "starts": self.starts,
            "trials": self.trials,
            "points": [
                {"dir": p.name, "texts": p.texts, "trials_digest": p.cfg.trials_digest()} for p in self.points
            ],
        }


def point_name(texts: dict[str, str]) -> str:
    """``key=value,key2=value2``, each run of unsafe characters in a value replaced by one ``_``."""
    return ",".join(f"{k}={_UNSAFE.sub('_', v)}" for k, v in texts.items())


def plan_sweep(
    cfg: ExperimentConfig,
    sets: Sequence[SetArg],
    out_dir: Path,
    *,
    variants: list[str] | None = None,
    starts: list[int] | None = None,
    trials: int | None = None,
) -> Sweep:
    """The grid of ``sets`` over ``cfg`` (single-valued sets apply to every point), every point validated.

    Raises:
        ConfigError: no swept key, a key given twice or set by the sweep itself, a bad value (named by its
            ``--set``), too many points, two points with one directory, or two points that are the same
            experiment (a key that does not change trials, such as ``model.cache_dir``).
    """
    from branchbench.experiment.campaign import trial_specs

    if not sets:
        raise ConfigError(
            "sweep: give at least one --set KEY=V1,V2,... (e.g. branch.youngs_modulus_pa=4.8e9,6.8e9)"
        )
    keys = [s.key for s in sets]
    for key in keys:
        if keys.count(key) > 1:
            raise ConfigError(f"--set {key}: given twice (list its values in one --set {key}=V1,V2)")
    if "campaign.out_dir" in keys:
        raise ConfigError("--set campaign.out_dir: set by the sweep (each point's directory under --out)")
    # The keys with several values span the grid; a "sweep" of single values is one point, named by its
    # first key. The other single-valued keys apply to every point.
    axes = tuple(s for s in sets if len(s.values) > 1) or tuple(sets[:1])
    fixed = tuple(s for s in sets if s not in axes)
    n_points = 1
    for a in axes:
        n_points *= len(a.values)
    if n_points > MAX_POINTS:
        raise ConfigError(f"sweep: {n_points} points, more than {MAX_POINTS}; sweep fewer values")
    base = apply_sets(cfg, list(fixed))
    points = []
    for combo in itertools.product(*(range(len(a.values)) for a in axes)):
        texts = {a.key: a.texts[i] for a, i in zip(axes, combo, strict=True)}
        values = {a.key: a.values[i] for a, i in zip(axes, combo, strict=True)}
        single = [SetArg(a.key, (a.texts[i],), (a.values[i],)) for a, i in zip(axes, combo, strict=True)]
        name = point_name(texts)
        point_cfg = with_overrides(apply_sets(base, single), {"campaign.out_dir": str(out_dir / name)})
        trial_specs(point_cfg, variants, starts, trials)  # bad --variants / --starts: refused before any run
        points.append(SweepPoint(name, texts, values, point_cfg))
    _check_distinct(points)
    return Sweep(Path(out_dir), base, axes, fixed, tuple(points), variants, starts, trials)


def _check_distinct(points: list[SweepPoint]) -> None:
    names: dict[str, SweepPoint] = {}
    digests: dict[str, SweepPoint] = {}
    for p in points:
        if len(p.name) > _MAX_NAME:
            raise ConfigError(f"sweep: directory name {p.name[:60]}... is longer than {_MAX_NAME} characters")
        if p.name in names:
            raise ConfigError(
                f"sweep: points {names[p.name].texts} and {p.texts} would share the directory {p.name}"
            )
        digest = p.cfg.trials_digest()
        if digest in digests:
            raise ConfigError(
                f"sweep: points {digests[digest].name} and {p.name} are the same experiment "
                "(output, cache and safety_map settings do not change trials)"
            )
        names[p.name], digests[digest] = p, p


# ------------------------------------------------------------------------------------------- running
PointProgress = Callable[[int, SweepPoint], AbstractContextManager[Any]]
PointDone = Callable[[int, SweepPoint, Any], None]


def run_sweep(
    sweep: Sweep,
    *,
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    fresh: bool = False,
    progress: PointProgress | None = None,
    on_point: PointDone | None = None,
) -> list[Any]:
    """Run every point's campaign in turn (resuming each); returns their
    :class:`~branchbench.campaign.CampaignSummary`.

    ``progress(i, point)`` gives a context manager yielding the point's campaign progress callback;
    ``on_point(i, point, summary)`` is called when a point is done (``i`` from 1).

    Raises:
        RunLockedError: another sweep holds the directory.
        ConfigError: the directory holds another sweep's definition, or a campaign.
        InputFileError: a damaged sweep.json.
        and whatever :func:`~branchbench.campaign.run_campaign` raises for a point.
    """
    from contextlib import nullcontext

    from branchbench.config.overrides import with_default_cache
    from branchbench.experiment.campaign import run_campaign, trial_specs
    from branchbench.io.atomic import ensure_dir
    from branchbench.io.run_lock import RunLock

    out_dir = ensure_dir(sweep.out_dir)
    lock = RunLock(out_dir).acquire()
    try:
        _prepare(sweep, out_dir, fresh)
        summaries = []
        for i, point in enumerate(sweep.points, start=1):
            specs = trial_specs(point.cfg, sweep.variants, sweep.starts, sweep.trials)
            _point_dir(out_dir, point)  # again: a link may have been planted while earlier points ran
            with progress(i, point) if progress else nullcontext(None) as callback:
                summary = run_campaign(
                    with_default_cache(point.cfg, out_dir),  # one cache for every point: DIR/cache
                    out_dir / point.name,
                    specs,
                    workers=workers,
                    executor=executor,
                    address=address,
                    fresh=fresh,
                    progress=callback,
                )
            summaries.append(summary)
            if on_point:
                on_point(i, point, summary)
        return summaries
    finally:
        lock.release()


_IDENTITY = ("axes", "fixed", "base_trials_digest", "points")
"""Parts of a definition that a resume must match; variants, starts and trials may change (as with
run-trials: each point's campaign runs what is missing), and sweep.json then records the new ones."""


def _point_dir(out_dir: Path, point: SweepPoint) -> Path:
    """The point's run directory inside the sweep directory, created; never a symbolic link (writing
    through one would put the point's files outside ``--out``), as for the directories a campaign makes.

    Raises:
        OutputPathError: a link or a file is in the way.
    """
    from branchbench.io.atomic import ensure_dir

    return ensure_dir(out_dir / point.name, follow_symlink=False, what="the sweep point's directory")


def _prepare(sweep: Sweep, out_dir: Path, fresh: bool) -> None:
    """Refuse a campaign directory, another sweep's, or a linked point directory (before any point runs);
    remove the temporary files of killed sweeps; write sweep.json (``fresh``: replace it)."""
    from branchbench.experiment.run_dir import RUN_JSON, TRIALS_CSV
    from branchbench.io.atomic import remove_stale_temps, write_bytes
    from branchbench.io.provenance import provenance

    for name in (RUN_JSON, TRIALS_CSV):
        if (out_dir / name).exists():
            raise ConfigError(
                f"{out_dir}: holds a campaign ({name}), not a sweep; give the sweep another --out"
            )
    for point in sweep.points:
        if (out_dir / point.name).is_symlink():
            _point_dir(out_dir, point)  # refused, naming it
    remove_stale_temps(out_dir, (f".{SWEEP_JSON}.*.tmp",))
    path = out_dir / SWEEP_JSON
    if fresh:
        _remove_regular(path)
    definition = sweep.definition()
    if path.exists() or path.is_symlink():
        old = read_sweep_json(path)["sweep"]
        differs = [k for k in _IDENTITY if old.get(k) != definition[k]]
        if differs:
            raise ConfigError(
                f"{out_dir}: holds another sweep (differs in: {', '.join(differs)}); run the same command "
                "to resume it, or use --fresh to start over or another --out"
            )
        if old == definition:
            return
    meta = {"sweep": definition, **provenance(sweep.base, sweep.base.campaign.seed)}
    write_bytes(path, (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode())


def read_sweep_json(path: Path) -> dict[str, Any]:
    """The record of a sweep directory, checked for the fields the resume and the report use.

    Raises:
        InputFileError: unreadable, not JSON, or without a sweep definition.
    """
    from branchbench.io.atomic import check_output_path

    check_output_path(path)  # a link or directory planted at sweep.json is refused
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise InputFileError(f"{path}: damaged sweep record: {err.msg} (line {err.lineno})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f"{path}: unreadable sweep record ({err})") from None
    except RecursionError:
        raise InputFileError(f"{path}: damaged sweep record: nested too deeply") from None
    sweep = data.get("sweep") if isinstance(data, dict) else None
    points = sweep.get("points") if isinstance(sweep, dict) else None
    axes = sweep.get("axes") if isinstance(sweep, dict) else None
    ok = (
        isinstance(points, list)
        and isinstance(axes, list)
        and all(isinstance(p, dict) and isinstance(p.get("dir"), str) for p in points)
        and all(isinstance(p.get("texts"), dict) for p in points)
        and all(isinstance(a, dict) and isinstance(a.get("key"), str) for a in axes)
        and all(isinstance(a.get("values"), list) for a in axes)
    )
    if not ok or not isinstance(points, list):
        raise InputFileError(f"{path}: damaged sweep record: no sweep definition with points and axes")
    for p in points:  # a point directory is a plain name inside the sweep directory
        if p["dir"] in ("", ".", "..") or "/" in p["dir"] or "\0" in p["dir"]:
            raise InputFileError(f"{path}: damaged sweep record: point directory {p['dir']!r}")
    return data


def _remove_regular(path: Path) -> None:
    try:
        if stat.S_ISREG(os.lstat(path).st_mode):
            path.unlink()
    except FileNotFoundError:
        pass
