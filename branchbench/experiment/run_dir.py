"""A campaign's run directory: its layout, its lock, ``--fresh``, and the checks a resume makes.

Layout::

    .branchbench.lock                the one-writer lock (:mod:`branchbench.run_lock`)
    run.json                         resolved config, its digest, campaign seed, versions, git, machine
    trials.csv                       one row per finished trial (rewritten atomically after each trial)
    mcap/<variant>-s<start>-t<trial>.mcap

A resume trusts nothing it finds: ``run.json`` must parse and hold the same trials digest; ``trials.csv``
must have exactly this version's columns (:class:`~branchbench.trial.TrialResult`'s fields), one field per
column on every line, known variants and starts, the seed each (start, trial) derives from the campaign
seed, a known outcome and no trial twice. A damaged file is refused with one line naming it and the line
(nothing is rerun or rewritten behind the user's back); rows without ``run.json`` are refused unless
``--fresh``.
"""

from __future__ import annotations

import json
import os
import re
import stat
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import config_from_dict
from branchbench.errors import ConfigError, InputFileError, OutputPathError
from branchbench.experiment.trial_result import OUTCOMES, TrialResult
from branchbench.experiment.trial_spec import TrialSpec, trial_seed
from branchbench.io.atomic import check_output_path, ensure_dir, remove_stale_temps, write_bytes
from branchbench.io.csv_strict import read_csv_lines
from branchbench.io.provenance import provenance
from branchbench.io.run_lock import RunLock

TRIALS_CSV = "trials.csv"
RUN_JSON = "run.json"
MCAP_DIR = "mcap"
MCAP_TEMP_SUFFIX = ".part"
"""Ending of an MCAP being written (``mcap/.<name>.<pid>.<random>.part``), removed when a run starts."""

_MCAP_NAME = re.compile(r"^(?P<variant>.+)-s\d+-t\d+\.mcap$")


def _own_mcap(name: str) -> bool:
    """A trial log's file name of a registered variant (``<variant>-s<start>-t<trial>.mcap``)."""
    m = _MCAP_NAME.match(name)
    return m is not None and m.group("variant") in variants.registry()


_BOOLS = ("True", "False")


FLOAT_FORMAT = "%.9g"
"""Numbers in trials.csv: 9 significant digits, so a rerun can be compared to 1e-8 relative."""


def mcap_path(out_dir: Path, spec: TrialSpec) -> Path:
    """Where a trial's MCAP goes."""
    return out_dir / MCAP_DIR / f"{spec.key}.mcap"


def _sort_key(row: dict[str, Any]) -> tuple[int, int, int]:
    return variants.names().index(row["variant"]), int(row["start"]), int(row["trial"])


def row_key(row: dict[str, Any]) -> str:
    """The spec key of a row (``<variant>-s<start>-t<trial>``)."""
    return TrialSpec(row["variant"], int(row["start"]), int(row["trial"]), int(row["seed"])).key


def write_rows(out_dir: Path, rows: Iterable[dict[str, Any]]) -> None:
    """Rewrite ``trials.csv`` atomically, sorted canonically (so worker count and order do not matter)."""
    import pandas as pd

    ordered = sorted(rows, key=_sort_key)
    df = pd.DataFrame(ordered, columns=list(TrialResult.__dataclass_fields__))
    # Rows read back from the file (strings) and rows just run (numbers) share columns: make every number
    # a number again, so that all are written alike (an empty cell, as NaN is written, stays empty).
    for name in df.columns:
        if _field_kind(name) in ("float", "int"):
            df[name] = pd.to_numeric(df[name].replace("", float("nan")))
    write_bytes(out_dir / TRIALS_CSV, df.to_csv(index=False, float_format=FLOAT_FORMAT).encode())


# ----------------------------------------------------------------------------------- reading tables
_IDENTITY = ("variant", "start", "trial", "seed", "outcome", "success")
"""Columns every row must fill; the others may be empty (an ``error`` row has no metrics)."""


def _field_kind(name: str) -> str:
    t = TrialResult.__dataclass_fields__[name].type
    text = t if isinstance(t, str) else getattr(t, "__name__", str(t))
    return next((kind for kind in ("bool", "float", "int") if re.search(rf"\b{kind}\b", text)), "str")


def _as_int(value: str) -> int | None:
    try:
        x = float(value)
    except ValueError:
        return None
    return int(x) if x.is_integer() else None


def _value_problem(name: str, value: str) -> str | None:
    kind = _field_kind(name)
    if kind == "str" or (value == "" and name not in _IDENTITY):
        return None
    if kind == "bool" and value not in _BOOLS:
        return f"{name} is {value!r}, not True or False"
    if kind == "int" and _as_int(value) is None:
        return f"{name} is {value!r}, not an integer"
    if kind == "float":
        try:
            float(value)
        except ValueError:
            return f"{name} is {value!r}, not a number"
    return None


def _row_problem(row: dict[str, str], cfg: ExperimentConfig) -> str | None:
    """What is wrong with one trials.csv row of a run of ``cfg`` (None if nothing)."""
    variant = row["variant"]
    if variant not in variants.registry():
        return f"unknown variant {variant!r} (valid: {', '.join(variants.names())})"
    for name, value in row.items():
        problem = _value_problem(name, value)
        if problem:
            return problem
    start, trial, n_starts = _as_int(row["start"]), _as_int(row["trial"]), len(cfg.campaign.starts_m)
    assert start is not None and trial is not None  # checked by _value_problem
    if not 1 <= start <= n_starts:
        return f"start {start} is not one of this config's starts 1..{n_starts}"
    if trial < 1:
        return f"trial {trial} is not a trial number (1, 2, ...)"
    if _as_int(row["seed"]) != trial_seed(cfg.campaign.seed, start, trial):
        return f"seed {row['seed']} is not the seed of start {start}, trial {trial} in this campaign"
    if row["outcome"] not in OUTCOMES:
        return f"unknown outcome {row['outcome']!r} (valid: {', '.join(OUTCOMES)})"
    if (row["success"] == "True") != (row["outcome"] == "success"):
        return f"success {row['success']} contradicts outcome {row['outcome']!r}"
    return None


def load_rows(out_dir: Path, cfg: ExperimentConfig) -> dict[str, dict[str, Any]]:
    """Finished rows of ``out_dir/trials.csv`` by spec key, validated for a resume of ``cfg``.

    Raises:
        InputFileError: a damaged file or row (named by file and line; nothing is rerun silently).
    """
    import pandas as pd

    path = out_dir / TRIALS_CSV
    if not path.exists():
        return {}
    fields = list(TrialResult.__dataclass_fields__)
    header, lines = read_csv_lines(path, _IDENTITY)
    missing = [c for c in fields if c not in header]
    unknown = [c for c in header if c not in fields]
    if missing or unknown:
        what = f"missing columns: {', '.join(missing)}" if missing else f"unknown column {unknown[0]!r}"
        raise InputFileError(
            f"{path}: {what}: not a trials table of this branchbench version; use --fresh or another --out"
        )
    seen: dict[str, int] = {}
    for line, values in lines:
        row = dict(zip(header, values, strict=True))
        problem = _row_problem(row, cfg)
        key = f"{row['variant']}-s{_as_int(row['start'])}-t{_as_int(row['trial'])}"
        if problem is None and key in seen:
            problem = f"trial {key} also on line {seen[key]}"
        if problem:
            raise InputFileError(
                f"{path} line {line}: {problem}; fix or delete the row, or start over with --fresh"
            )
        seen[key] = line
    df = pd.read_csv(path, keep_default_na=False)  # typed values, as the rows were written
    return {row_key(r): r for r in df.to_dict("records")}


def count_rows(out_dir: Path) -> int:
    """Data lines of ``trials.csv`` (0 when absent), read without trusting the file."""
    path = out_dir / TRIALS_CSV
    if not path.exists():
        return 0
    return len(read_csv_lines(path, ())[1])


# ------------------------------------------------------------------------------- preparing the dir
def _check_layout(out_dir: Path) -> None:
    """Refuse planted non-files at our paths, and a linked ``mcap`` directory (writes would leave --out)."""
    for name in (TRIALS_CSV, RUN_JSON):
        check_output_path(out_dir / name)
    mcap = out_dir / MCAP_DIR
    try:
        st = os.lstat(mcap)
    except FileNotFoundError:
        return
    if not stat.S_ISDIR(st.st_mode):
        kind = "a symbolic link" if stat.S_ISLNK(st.st_mode) else "not a directory"
        raise OutputPathError(f"{mcap}: refusing to write MCAP logs here: it is {kind}")


def _remove_regular(path: Path) -> None:
    """Unlink ``path`` if it is a regular file (never a link's target, never a directory)."""
    try:
        if stat.S_ISREG(os.lstat(path).st_mode):
            path.unlink()
    except FileNotFoundError:
        pass


def _remove_fresh(out_dir: Path) -> None:
    """``--fresh``: remove the files a campaign writes (run.json, trials.csv, mcap/<trial>.mcap) only."""
    for name in (TRIALS_CSV, RUN_JSON):
        _remove_regular(out_dir / name)
    mcap = out_dir / MCAP_DIR
    if mcap.is_dir() and not mcap.is_symlink():
        for entry in os.scandir(mcap):
            if _own_mcap(entry.name):
                _remove_regular(Path(entry.path))


def _remove_temp_files(out_dir: Path) -> None:
    """Temporary files of writers cut short (a crash, SIGKILL), removed under the lock; a file whose
    writer still runs (by the PID in its name) is left alone."""
    remove_stale_temps(out_dir, (f".{TRIALS_CSV}.*.tmp", f".{RUN_JSON}.*.tmp"))
    remove_stale_temps(out_dir / MCAP_DIR, (f".*.mcap.*{MCAP_TEMP_SUFFIX}", f"*.mcap{MCAP_TEMP_SUFFIX}"))


def _check_run_json(cfg: ExperimentConfig, out_dir: Path, fresh: bool) -> None:
    run = out_dir / RUN_JSON
    if not run.exists():
        n = count_rows(out_dir)
        if n and not fresh:
            raise ConfigError(
                f"{out_dir}: {TRIALS_CSV} holds {n} rows but {RUN_JSON} is missing, so the config behind "
                "them cannot be checked; restore run.json, or use --fresh to start over"
            )
        meta = provenance(cfg, cfg.campaign.seed, campaign_seed=cfg.campaign.seed)
        write_bytes(run, (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode())
        return
    try:
        old = json.loads(run.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise InputFileError(
            f"{run}: damaged run record: {err.msg} (line {err.lineno}, column {err.colno}); "
            "restore it or use --fresh"
        ) from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f"{run}: unreadable run record ({err}); restore it or use --fresh") from None
    except RecursionError:
        raise InputFileError(
            f"{run}: damaged run record: nested too deeply; restore it or use --fresh"
        ) from None
    if not isinstance(old, dict) or not isinstance(old.get("config"), dict):
        raise InputFileError(f"{run}: damaged run record: no 'config' object; restore it or use --fresh")
    try:
        old_cfg = config_from_dict(old["config"], source=str(run))
    except ConfigError as err:
        raise InputFileError(f"{err}; restore it or use --fresh") from None
    if old_cfg.trials_digest() != cfg.trials_digest():
        raise ConfigError(
            f"{out_dir}: holds a run of a different config (digest {old_cfg.trials_digest()[:12]} vs "
            f"{cfg.trials_digest()[:12]}); use --fresh to start over or another --out"
        )


def open_run_dir(
    cfg: ExperimentConfig, out_dir: Path, fresh: bool, specs: Sequence[TrialSpec] = ()
) -> tuple[RunLock, dict[str, dict[str, Any]]]:
    """Lock ``out_dir`` and make it ready for ``specs``: returns the held lock and the finished rows.

    Everything that can be refused is refused here, before a trial runs and (but for ``--fresh``, which
    removes the campaign's own files) before anything is written.

    Raises:
        RunLockedError: another run holds the directory.
        OutputPathError: an output path is a link, directory, device or FIFO; or not writable.
        ConfigError, InputFileError: a mismatched, damaged or config-less previous run.
    """
    out_dir = ensure_dir(out_dir)
    lock = RunLock(out_dir).acquire()
    try:
        _check_layout(out_dir)
        if fresh:
            _remove_fresh(out_dir)
        ensure_dir(out_dir / MCAP_DIR, follow_symlink=False, what="the MCAP directory")
        lock.verify()
        _remove_temp_files(out_dir)
        _check_run_json(cfg, out_dir, fresh)
        rows = load_rows(out_dir, cfg)
        for spec in specs:
            if spec.key not in rows:
                check_output_path(mcap_path(out_dir, spec))
    except BaseException:
        lock.release()
        raise
    return lock, rows
