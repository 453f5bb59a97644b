"""trials.csv as the report reads it: strict columns, one row per (variant, start, trial), refused
with its line number when damaged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from branchbench.errors import InputFileError
from branchbench.io.mcap_records import probe_mcap
from branchbench.report.bags import log_path
from branchbench.report.context import RunContext

TRIAL_COLUMNS = (
    "variant",
    "start",
    "trial",
    "seed",
    "success",
    "outcome",
    "goal_offset_m",
    "euclidean_distance_m",
    "path_length_m",
    "trial_time_s",
    "compute_time_s",
    "replans",
    "peak_fx_n",
    "peak_fy_n",
    "peak_fz_n",
    "peak_force_norm_n",
    "time_above_threshold_s",
    "slip",
    "start_x",
    "start_y",
    "start_z",
)
"""Columns of ``trials.csv`` (``start_x/y/z`` may be absent: the config's starts fill them in)."""


REQUIRED_COLUMNS = TRIAL_COLUMNS[:18]


EXTRA_OUTCOMES = ("failure", "unjudged")
"""Outcomes a trials table may hold besides run-trials' own: "failure" (a bag's, inferred as neither) and
"unjudged" (a bag without what the outcome needs; see :func:`branchbench.report.bags.unjudged_reason`)."""


_BOOL_TEXT = ("true", "false", "1", "0", "1.0", "0.0", "yes", "no")


_NUMERIC_COLUMNS = REQUIRED_COLUMNS[6:17]


def _csv_row_problem(row: dict[str, str], outcomes: Sequence[str]) -> str | None:
    """What is wrong with one row of a (possibly hand-written) trials.csv, or None."""
    if not row["variant"].strip():
        return "empty variant"
    for name in ("start", "trial"):
        try:
            if not float(row[name]).is_integer():
                raise ValueError
        except ValueError:
            return f"{name} is {row[name]!r}, not an integer"
    if row["outcome"] not in outcomes:
        return f"unknown outcome {row['outcome']!r} (valid: {', '.join(outcomes)})"
    for name in ("success", "slip"):
        if row[name].strip().lower() not in _BOOL_TEXT:
            return f"{name} is {row[name]!r}, not True or False"
    for name in (*_NUMERIC_COLUMNS, *(c for c in _metric_columns() if c in row)):
        try:
            if row[name].strip():
                float(row[name])
        except ValueError:
            return f"{name} is {row[name]!r}, not a number"
    return None


def _metric_columns() -> tuple[str, ...]:
    """The per-trial metrics a table may lack (written before they existed): read as NaN when absent,
    checked as numbers when present (``TrialResult``'s ``METRIC_COLUMNS``)."""
    from branchbench.experiment.trial_result import METRIC_COLUMNS

    return METRIC_COLUMNS


def _count_nonfinite(row: dict[str, str], counts: dict[str, int]) -> None:
    for name in _NUMERIC_COLUMNS:
        text = row[name].strip()
        if text and not math.isfinite(float(text)):
            counts[name] = counts.get(name, 0) + 1


def check_trials_csv(path: Path) -> dict[str, int]:
    """Refuse a damaged or duplicated row of a trials table with one line naming the file and the line.

    Returns:
        How many values of each numeric column are written NaN or Inf (an empty cell is not counted).

    Raises:
        InputFileError: missing columns, a line with the wrong number of fields, a value of the wrong kind,
            an unknown outcome, or a (variant, start, trial) that appears twice.
    """
    from branchbench.experiment.trial_result import OUTCOMES
    from branchbench.io.csv_strict import read_csv_lines

    header, lines = read_csv_lines(path, REQUIRED_COLUMNS)
    seen: dict[tuple[str, int, int], int] = {}
    nonfinite: dict[str, int] = {}
    for line, values in lines:
        row = dict(zip(header, values, strict=True))
        problem = _csv_row_problem(row, (*OUTCOMES, *EXTRA_OUTCOMES))
        if problem is None:
            key = (row["variant"], int(float(row["start"])), int(float(row["trial"])))
            if key in seen:
                problem = f"trial {key[0]}-s{key[1]}-t{key[2]} also on line {seen[key]} (duplicated row)"
            seen[key] = line
        if problem:
            raise InputFileError(f"{path} line {line}: {problem}")
        _count_nonfinite(row, nonfinite)
    return nonfinite


def _truthy(s: pd.Series) -> pd.Series:
    return s.map(lambda v: str(v).strip().lower() in ("true", "1", "yes", "1.0"))


def load_trials_csv(path: Path, ctx: RunContext) -> pd.DataFrame:
    """Read and check ``trials.csv``; adds ``log_path`` (the trial's MCAP or ""), and start_x/y/z and the
    per-trial metrics (NaN) if absent.
    ``attrs["nonfinite"]``: the NaN and Inf values written in each numeric column (see
    :func:`check_trials_csv`).

    Raises:
        InputFileError: unreadable file, missing columns, a damaged or duplicated row (names them).
    """
    nonfinite = check_trials_csv(path)
    try:
        df = pd.read_csv(path)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        raise InputFileError(f"{path}: cannot read trials table: {' '.join(str(err).split())}") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise InputFileError(f"{path}: missing columns: {', '.join(missing)}")
    df["variant"] = df["variant"].astype(str)
    df["outcome"] = df["outcome"].astype(str)
    df["success"] = _truthy(df["success"])
    df["slip"] = _truthy(df["slip"])
    for c in ("start", "trial"):
        df[c] = pd.to_numeric(df[c], errors="coerce").fillna(0).astype(int)
    for col in _metric_columns():
        if col not in df.columns:
            df[col] = math.nan
    for i, axis in enumerate("xyz"):
        col = f"start_{axis}"
        if col not in df.columns:
            df[col] = [
                ctx.starts_m[s - 1, i] if 1 <= s <= len(ctx.starts_m) else math.nan for s in df["start"]
            ]
    run_dir = path.parent
    logs = [
        log_path(run_dir, v, s, t) for v, s, t in zip(df["variant"], df["start"], df["trial"], strict=True)
    ]
    problems = [probe_mcap(p) if p.exists() or p.is_symlink() else "missing" for p in logs]
    df["log_path"] = [str(p) if problem is None else "" for p, problem in zip(logs, problems, strict=True)]
    df["log_problem"] = [problem or "" for problem in problems]
    df = df.sort_values(["variant", "start", "trial"], kind="stable").reset_index(drop=True)
    df.attrs["nonfinite"] = nonfinite
    return df
