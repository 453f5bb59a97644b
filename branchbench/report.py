"""``branchbench report``: Table I, Fig. 3-style force traces, path figures and the claims summary of a run.

Inputs, in a run directory ``DIR``:

- ``DIR/trials.csv``: one row per trial (:data:`TRIAL_COLUMNS`), written by ``run-trials``; authoritative
  for outcomes and metrics when present.
- ``DIR/mcap/<variant>-s<start>-t<trial>.mcap``: the trial logs, read only through :mod:`branchbench.log`.
- ``DIR/run.json``: the resolved config (goal, force threshold, slip force, goal radius, starts).

Without ``trials.csv`` (bags recorded on a real robot), every ``*.mcap`` under ``DIR`` is one trial and the
row is derived from the log (:func:`trial_row_from_log`): the trial's identity from the MCAP metadata record
``trial`` (keys variant, start, trial, seed) or the file name pattern, else the nearest configured start; its
outcome from an ``outcome: <outcome>`` event on ``/events``, else inferred (slip event or force collapse:
"slip"; final grasp point within the goal radius: "success"; otherwise "failure"). Without ``run.json`` the
config passed in (or the defaults, which are the paper's values) gives goal, threshold and slip force.
"""

from __future__ import annotations

import functools
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from branchbench import log
from branchbench.atomic import ensure_dir, write_text
from branchbench.config import ExperimentConfig, config_from_dict
from branchbench.errors import AmbiguousInputError, BranchbenchError, ConfigError, InputFileError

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

EXTRA_OUTCOMES = ("failure",)
"""Outcomes a trials table may hold besides run-trials' own: "failure" (a bag's, inferred as neither)."""

_BOOL_TEXT = ("true", "false", "1", "0", "1.0", "0.0", "yes", "no")
_NUMERIC_COLUMNS = REQUIRED_COLUMNS[6:17]

START_MATCH_RADIUS_M = 0.10
"""A bag's first grasp point within this of a configured start is assigned to that start [m]; else start 0."""

SLIP_COLLAPSE_FRACTION = 0.1
"""Inferred slip (bags without events): the force had reached the slip force and the last second of the
trace is below this fraction of its peak (the paper's Fig. 3a: the force drops to zero)."""

POST_SLIP_SETTLE_S = 0.2
"""The force after a slip is measured from this long after the slip event on (the rod springs free) [s]."""

_LOG_NAME = re.compile(r"^(?P<variant>.+)-s(?P<start>\d+)-t(?P<trial>\d+)$")


@dataclass(frozen=True)
class RunContext:
    """What the report needs from the run's config.

    Attributes:
        goal_m: Goal of the grasp point, base frame, (3,) [m].
        goal_radius_m: Success radius [m].
        threshold_n: Force bound [N].
        threshold_mode: "per_axis" or "norm".
        slip_force_n: Grasp slip force [N].
        starts_m: Configured starts, (k, 3) [m] (start i is row i - 1).
        grasp_offset_m: tool0 -> grasp point along tool0 z, for poses computed from joint states [m].
        info: Run facts for the summary (seed, config digest, git revision, ...).
        source: Where the config came from ("run.json", "config", "defaults").
        load_basis: What the force reading is a load of (stated in every force verdict).
        config: The run's config when it is known (run.json or --config): the model figure needs it.
    """

    goal_m: np.ndarray
    goal_radius_m: float
    threshold_n: float
    threshold_mode: str
    slip_force_n: float
    starts_m: np.ndarray
    grasp_offset_m: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    source: str = "defaults"
    load_basis: str = ""
    config: ExperimentConfig | None = None

    @classmethod
    def from_config(
        cls, cfg: ExperimentConfig, info: dict[str, Any] | None = None, source: str = "config"
    ) -> Any:
        """Context from an experiment config."""
        return cls(
            goal_m=np.array(cfg.campaign.goal_m, dtype=float),
            goal_radius_m=float(cfg.planner.goal_radius_m),
            threshold_n=float(cfg.sensing.threshold_n),
            threshold_mode=str(cfg.sensing.threshold_mode),
            slip_force_n=float(cfg.branch.slip_force_n),
            starts_m=np.array(cfg.campaign.starts_m, dtype=float).reshape(-1, 3),
            grasp_offset_m=float(cfg.scene.grasp_offset_m),
            info=dict(info or {}),
            source=source,
            load_basis=load_basis(cfg),
            config=cfg if source != "defaults" else None,
        )


def load_basis(cfg: ExperimentConfig) -> str:
    """What the wrist reading of a run measures, in words: the load the bound tests."""
    if cfg.branch.rest_shape == "start":
        return "the absolute load: the branch is at rest where it is grasped, so the reading is the load"
    if cfg.sensing.tare:
        return "the change of load since the start: the sensor is tared under the preloaded start"
    return "the absolute load, the preloaded start included (sensor not tared)"


def load_context(run_dir: Path, config: ExperimentConfig | None = None) -> RunContext:
    """Read ``run_dir/run.json`` (the resolved config under ``config``, or at the top level); else use
    ``config``; else the defaults (the paper's values).

    Raises:
        InputFileError: run.json exists but is not valid JSON or holds no usable config.
    """
    path = run_dir / "run.json"
    if not path.is_file():
        if config is not None:
            return RunContext.from_config(config, source="config")
        return RunContext.from_config(ExperimentConfig(), source="defaults")
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputFileError(f"{path}: cannot read run record: {err}") from None
    if not isinstance(run, dict):
        raise InputFileError(f"{path}: expected a JSON object")
    raw = run.get("config", run if "campaign" in run else None)
    if not isinstance(raw, dict):
        raise InputFileError(f"{path}: no 'config' object")
    try:
        cfg = config_from_dict(raw, source=str(path))
    except ConfigError as err:
        raise InputFileError(str(err)) from None
    info = {}
    for key in ("config_digest", "config_hash", "campaign_seed", "seed", "git_revision", "git", "machine"):
        if key in run and not isinstance(run[key], dict | list):
            info[key] = run[key]
    if "versions" in run and isinstance(run["versions"], dict):
        info["versions"] = ", ".join(f"{k} {v}" for k, v in sorted(run["versions"].items()))
    return RunContext.from_config(cfg, info=info, source="run.json")


# --- trials from trials.csv -----------------------------------------------------------------------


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
    for name in _NUMERIC_COLUMNS:
        try:
            if row[name].strip():
                float(row[name])
        except ValueError:
            return f"{name} is {row[name]!r}, not a number"
    return None


def check_trials_csv(path: Path) -> None:
    """Refuse a damaged or duplicated row of a trials table with one line naming the file and the line.

    Raises:
        InputFileError: missing columns, a line with the wrong number of fields, a value of the wrong kind,
            an unknown outcome, or a (variant, start, trial) that appears twice.
    """
    from branchbench.csv_strict import read_csv_lines
    from branchbench.trial import OUTCOMES

    header, lines = read_csv_lines(path, REQUIRED_COLUMNS)
    seen: dict[tuple[str, int, int], int] = {}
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


def _truthy(s: pd.Series) -> pd.Series:
    return s.map(lambda v: str(v).strip().lower() in ("true", "1", "yes", "1.0"))


def log_path(run_dir: Path, variant: str, start: int, trial: int) -> Path:
    """Where run-trials puts a trial's MCAP."""
    return run_dir / "mcap" / f"{variant}-s{int(start)}-t{int(trial)}.mcap"


def load_trials_csv(path: Path, ctx: RunContext) -> pd.DataFrame:
    """Read and check ``trials.csv``; adds ``log_path`` (the trial's MCAP or "") and start_x/y/z if absent.

    Raises:
        InputFileError: unreadable file, missing columns, a damaged or duplicated row (names them).
    """
    check_trials_csv(path)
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
    problems = [log.probe_mcap(p) if p.exists() or p.is_symlink() else "missing" for p in logs]
    df["log_path"] = [str(p) if problem is None else "" for p, problem in zip(logs, problems, strict=True)]
    df["log_problem"] = [problem or "" for problem in problems]
    return df.sort_values(["variant", "start", "trial"], kind="stable").reset_index(drop=True)


# --- trials from MCAP logs only -------------------------------------------------------------------


def _time_above(t: np.ndarray, above: np.ndarray) -> float:
    if t.size < 2:
        return 0.0
    dt = np.diff(t, append=t[-1] + np.median(np.diff(t)))
    return float(dt[above].sum())


@functools.cache
def _kinematics() -> Any:
    from branchbench.kinematics import Kinematics

    return Kinematics()


def executed_path_in_base(rec: log.TrialRecord, ctx: RunContext) -> tuple[np.ndarray, np.ndarray, str]:
    """The grasp point's executed path: from /grasp_pose; else /tool_pose (tool0) plus
    ``ctx.grasp_offset_m`` along tool0 z; else computed from /joint_states with the UR5 model (pinocchio FK
    of example-robot-data's UR5, base_link frame) plus the same offset.

    Returns:
        (t_s (n,) [s], p (n, 3) [m], source: "grasp", "tool", "joint_states" or "none").
    """
    if len(rec.grasp_pose):
        df = rec.grasp_pose
        return df["t_s"].to_numpy(dtype=float), df[["x", "y", "z"]].to_numpy(dtype=float), "grasp"
    if len(rec.tool_pose):
        t, p = grasp_from_tool_pose(rec.tool_pose, ctx.grasp_offset_m)
        return t, p, "tool"
    from branchbench.kinematics import ARM_JOINTS

    cols = [f"q_{name}" for name in ARM_JOINTS]
    js = rec.joint_states
    if len(js) and all(c in js.columns for c in cols):
        q = js[cols].to_numpy(dtype=float)
        ok = np.isfinite(q).all(axis=1)
        kin = _kinematics()
        p = np.empty((int(ok.sum()), 3))
        for i, qi in enumerate(q[ok]):
            pose = kin.fk(qi)
            p[i] = pose.p_tool_in_base + pose.R_base_tool[:, 2] * ctx.grasp_offset_m
        return js["t_s"].to_numpy(dtype=float)[ok], p, "joint_states"
    return np.zeros(0), np.zeros((0, 3)), "none"


def grasp_from_tool_pose(tool_pose: pd.DataFrame, grasp_offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Grasp points from tool0 poses: p_tool + grasp_offset_m * (tool0 z axis in base_link).

    Args:
        tool_pose: Columns t_s, x, y, z [m], qx, qy, qz, qw (as :func:`branchbench.log.read_log` gives).
        grasp_offset_m: tool0 -> grasp point along tool0 z [m].

    Returns:
        (t_s (n,) [s], p (n, 3) [m]); poses with a non-finite or zero quaternion are dropped.
    """
    xyz = tool_pose[["x", "y", "z"]].to_numpy(dtype=float)  # (n, 3) [m]
    q = tool_pose[["qx", "qy", "qz", "qw"]].to_numpy(dtype=float)  # (n, 4) x, y, z, w
    norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(q).all(axis=1) & np.isfinite(xyz).all(axis=1) & (norm > 1e-9)
    x, y, z, w = (q[ok] / norm[ok, None]).T
    z_axis = np.stack([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)], axis=1)
    return tool_pose["t_s"].to_numpy(dtype=float)[ok], xyz[ok] + grasp_offset_m * z_axis


def trial_row_from_log(rec: log.TrialRecord, ctx: RunContext, default_variant: str) -> dict[str, Any]:
    """One trials.csv row derived from a log (see the module docstring for how the outcome is found)."""
    meta = rec.metadata.get("trial", {})
    m = _LOG_NAME.match(rec.path.stem)
    variant = meta.get("variant") or (m.group("variant") if m else default_variant)
    _, p, pose_source = executed_path_in_base(rec, ctx)
    start_txt = meta.get("start") or (m.group("start") if m else None)
    start = int(start_txt) if start_txt is not None else _nearest_start(p[0] if len(p) else None, ctx)
    trial_txt = meta.get("trial") or (m.group("trial") if m else None)
    t0 = rec.start_time_s
    f = rec.wrench[["fx", "fy", "fz"]].to_numpy(dtype=float)
    tw = rec.wrench["t_s"].to_numpy(dtype=float)
    norm = np.linalg.norm(f, axis=1) if len(f) else np.zeros(0)
    above = (
        norm > ctx.threshold_n if ctx.threshold_mode == "norm" else (np.abs(f) > ctx.threshold_n).any(axis=1)
    )
    events = rec.parsed_events()
    kinds = [e.kind for _, e in events]
    outcomes = [e.value for _, e in events if e.kind == "outcome"]
    replan_idx = [int(e.value) for _, e in events if e.kind == "replan"]
    peak = float(norm.max()) if norm.size else math.nan
    slip = "slip" in kinds
    if not slip and not events and norm.size and peak >= ctx.slip_force_n:
        tail = norm[tw >= tw[-1] - 1.0]
        slip = bool(np.median(tail) < SLIP_COLLAPSE_FRACTION * peak)
    offset = float(np.linalg.norm(p[-1] - ctx.goal_m)) if len(p) else math.nan
    if outcomes:
        outcome, source = outcomes[-1], "event"
    elif slip:
        outcome, source = "slip", "inferred"
    elif np.isfinite(offset) and offset <= ctx.goal_radius_m:
        outcome, source = "success", "inferred"
    else:
        outcome, source = "failure", "inferred"
    ends = [
        df["t_s"].max() for df in (rec.wrench, rec.grasp_pose, rec.tool_pose, rec.joint_states) if len(df)
    ]
    t_out = [t for t, e in events if e.kind == "outcome"]
    t_end = t_out[-1] if t_out else (max(ends) if ends else math.nan)
    return {
        "variant": str(variant),
        "start": int(start),
        "trial": int(trial_txt) if trial_txt is not None else -1,
        "seed": meta.get("seed", ""),
        "success": outcome == "success",
        "outcome": outcome,
        "goal_offset_m": offset,
        "euclidean_distance_m": float(np.linalg.norm(p[0] - ctx.goal_m)) if len(p) else math.nan,
        "path_length_m": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else math.nan,
        "trial_time_s": float(t_end - t0) if np.isfinite(t0) else math.nan,
        "compute_time_s": math.nan,
        "replans": max(replan_idx) if replan_idx else 0,
        "peak_fx_n": float(np.abs(f[:, 0]).max()) if len(f) else math.nan,
        "peak_fy_n": float(np.abs(f[:, 1]).max()) if len(f) else math.nan,
        "peak_fz_n": float(np.abs(f[:, 2]).max()) if len(f) else math.nan,
        "peak_force_norm_n": peak,
        "time_above_threshold_s": _time_above(tw, above),
        "slip": slip,
        "start_x": p[0, 0] if len(p) else math.nan,
        "start_y": p[0, 1] if len(p) else math.nan,
        "start_z": p[0, 2] if len(p) else math.nan,
        "outcome_source": source,
        "log_path": str(rec.path),
        "pose_topic": pose_source,
        "wrench_topic": rec.wrench_topic,
        "truncated": rec.truncated,
    }


def _nearest_start(p0: np.ndarray | None, ctx: RunContext) -> int:
    if p0 is None or not len(ctx.starts_m):
        return 0
    d = np.linalg.norm(ctx.starts_m - p0, axis=1)
    i = int(np.argmin(d))
    return i + 1 if d[i] <= START_MATCH_RADIUS_M else 0


_BAG_TOPICS = (
    log.WRENCH_TOPIC,
    log.GRASP_POSE_TOPIC,
    log.TOOL_POSE_TOPIC,
    log.EVENTS_TOPIC,
    log.JOINT_STATES_TOPIC,
)


def _read_bag(path: Path) -> tuple[log.TrialRecord | None, str | None]:
    """(record, None), or (None, why the bag is skipped). Several wrench topics is not a skip: it raises."""
    problem = log.probe_mcap(path)
    if problem:
        return None, problem
    try:
        rec = log.read_log(path, topics=_BAG_TOPICS)
    except AmbiguousInputError:
        raise
    except InputFileError as err:
        return None, str(err).removeprefix(f"{path}: ")
    if all(df.empty for df in (rec.wrench, rec.grasp_pose, rec.tool_pose, rec.joint_states, rec.events)):
        return None, "no wrench, pose, joint-state or event messages" + (
            " (truncated)" if rec.truncated else ""
        )
    return rec, None


def trials_from_logs(
    files: Sequence[Path], ctx: RunContext, default_variant: str
) -> tuple[pd.DataFrame, list[str]]:
    """Rows derived from MCAP logs; trials without an index are numbered per (variant, start) by file name.

    Returns:
        (rows, skipped): unreadable, empty or zero-byte bags are skipped, each as "name (reason)".

    Raises:
        InputFileError: no bag is readable, or two bags name the same (variant, start, trial).
        AmbiguousInputError: a bag with several wrench topics and no choice made (``--wrench-topic``).
    """
    rows, skipped = [], []
    for f in sorted(files):
        rec, problem = _read_bag(f)
        if rec is None:
            skipped.append(f"{f} ({problem})")
        else:
            rows.append(trial_row_from_log(rec, ctx, default_variant))
    if not rows:
        raise InputFileError(f"no readable MCAP bag: {len(skipped)} skipped: {'; '.join(skipped)}")
    df = pd.DataFrame(rows)
    for _, idx in df.groupby(["variant", "start"]).groups.items():
        unnamed = [i for i in idx if df.at[i, "trial"] < 0]
        used = set(df.loc[idx, "trial"]) - {-1}
        k = 0
        for i in unnamed:
            while k in used:
                k += 1
            df.at[i, "trial"] = k
            used.add(k)
    twice = df[df.duplicated(["variant", "start", "trial"], keep=False)]
    if len(twice):
        r = twice.iloc[0]
        others = twice[(twice["variant"] == r["variant"]) & (twice["start"] == r["start"])]
        others = others[others["trial"] == r["trial"]]
        raise InputFileError(
            f"trial {r['variant']}-s{r['start']}-t{r['trial']} is in {len(others)} bags "
            f"({', '.join(others['log_path'])}); remove the copies or rename them"
        )
    return df.sort_values(["variant", "start", "trial"], kind="stable").reset_index(drop=True), skipped


def post_slip_force_n(rec: log.TrialRecord) -> float:
    """Median |F| of the wrench from :data:`POST_SLIP_SETTLE_S` after the first slip event on [N] (NaN when
    the log has no slip event or no samples after it). The paper's Fig. 3a shows it dropping to zero."""
    t_slip = [t for t, e in rec.parsed_events() if e.kind == "slip"]
    if not t_slip or rec.wrench.empty:
        return math.nan
    after = rec.wrench[rec.wrench["t_s"] >= t_slip[0] + POST_SLIP_SETTLE_S]
    if after.empty:
        return math.nan
    return float(np.median(np.linalg.norm(after[["fx", "fy", "fz"]].to_numpy(dtype=float), axis=1)))


def _add_post_slip_force(trials: pd.DataFrame) -> pd.DataFrame:
    values = []
    for slip, path in zip(trials["slip"].astype(bool), trials["log_path"], strict=True):
        if slip and path:
            values.append(post_slip_force_n(log.read_log(path, topics=[log.WRENCH_TOPIC, log.EVENTS_TOPIC])))
        else:
            values.append(math.nan)
    return trials.assign(post_slip_force_n=values)


# --- the report -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReportResult:
    """What :func:`build_report` wrote.

    Attributes:
        out_dir: The report directory.
        paths: Files written.
        n_trials: Trials in the report.
        source: "trials.csv" or "mcap".
        notes: Caveats also written to summary.md.
        warnings: Inputs skipped or judged without data (also in summary.md); the CLI prints them on
            stderr.
    """

    out_dir: Path
    paths: tuple[Path, ...]
    n_trials: int
    source: str
    notes: tuple[str, ...]
    warnings: tuple[str, ...] = ()


def find_logs(run_dir: Path) -> list[Path]:
    """Every ``*.mcap`` under ``run_dir`` (recursively, so rosbag2 bag directories work), sorted."""
    return sorted(p for p in run_dir.rglob("*.mcap") if p.is_file())


def _trials_from_csv(csv: Path, ctx: RunContext) -> tuple[pd.DataFrame, list[str], list[str]]:
    """(trials, notes, warnings) from a trials table."""
    trials = load_trials_csv(csv, ctx)
    notes, warnings = [], []
    n_logs = int((trials["log_path"] != "").sum())
    if n_logs < len(trials):
        notes.append(f"{len(trials) - n_logs} of {len(trials)} trials have no MCAP log; figures omit them.")
    bad = trials[~trials["log_problem"].isin(["", "missing"])]
    if len(bad):
        what = "; ".join(
            f"{log_path(csv.parent, r.variant, r.start, r.trial).name} ({r.log_problem})"
            for r in bad.itertuples()
        )
        warnings.append(f"skipped {len(bad)} unreadable MCAP log(s): {what}")
    return trials, notes, warnings


def _trials_from_bags(
    run_dir: Path, ctx: RunContext, default_variant: str
) -> tuple[pd.DataFrame, list[str], list[str]]:
    """(trials, notes, warnings) from the MCAP bags under ``run_dir``."""
    files = find_logs(run_dir)
    if not files:
        raise InputFileError(f"{run_dir}: neither trials.csv nor any .mcap file")
    trials, skipped = trials_from_logs(files, ctx, default_variant)
    warnings = [f"skipped {len(skipped)} of {len(files)} bags: {'; '.join(skipped)}"] if skipped else []
    notes = []
    for topic, n in trials["wrench_topic"].value_counts().sort_index().items():
        if topic:
            notes.append(f"Force read from {topic} in {n} of {len(trials)} bags.")
    no_force = int((trials["wrench_topic"] == "").sum())
    if no_force:
        warnings.append(
            f"{no_force} of {len(trials)} bags have no wrench messages: their peak forces are empty and "
            "they count as not within the force bound"
        )
    inferred = int((trials["outcome_source"] == "inferred").sum())
    if inferred:
        notes.append(
            f"{inferred} of {len(trials)} outcomes were inferred from the logs (no 'outcome: ...' "
            "event): slip event or force collapse -> slip, final grasp point within the goal radius "
            "-> success."
        )
    n_tool = int((trials["pose_topic"] == "tool").sum())
    if n_tool:
        notes.append(
            f"{n_tool} logs have no /grasp_pose; their grasp points are /tool_pose (tool0) plus "
            f"{ctx.grasp_offset_m:g} m along tool0 z (scene.grasp_offset_m)."
        )
    if trials["truncated"].any():
        notes.append(f"{int(trials['truncated'].sum())} logs were truncated; read up to the cut.")
    notes.append("compute_time_s is not in the logs and stays empty.")
    return trials, notes, warnings


def build_report(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    config: ExperimentConfig | None = None,
    default_variant: str = "unknown",
    wrench_topic: str | None = None,
) -> ReportResult:
    """Write the report of a run directory.

    Args:
        run_dir: Directory with trials.csv and/or MCAP logs (and run.json).
        out_dir: Report directory (default ``run_dir/report``); created if needed. It may be inside or
            above ``run_dir``, or ``run_dir`` itself: the report writes no ``.mcap`` and reads no output.
        config: Config used when run_dir has no run.json (e.g. for real-robot bags).
        default_variant: Variant label for logs that name none (metadata or file name).
        wrench_topic: WrenchStamped topic to read (None: the rule of :func:`branchbench.log.read_log`).

    Returns:
        What was written.

    Raises:
        InputFileError: no run directory, neither trials.csv nor MCAP files, or malformed inputs.
        AmbiguousInputError: a bag with several wrench topics and no ``wrench_topic``.
        OutputPathError: the report directory or a file in it cannot be written safely.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputFileError(f"{run_dir}: run directory not found")
    if (run_dir / "sweep.json").exists() or (run_dir / "sweep.json").is_symlink():
        from branchbench.report_sweep import build_sweep_report  # a sweep: sweep.csv, sweep.md, sweep.png

        return build_sweep_report(run_dir, out_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "report"
    ensure_dir(out, follow_symlink=out_dir is not None, what="report directory")
    ctx = load_context(run_dir, config)
    with log.wrench_topic_choice(wrench_topic):
        csv = run_dir / "trials.csv"
        if csv.is_file():
            trials, notes, warnings = _trials_from_csv(csv, ctx)
            source = "trials.csv"
        else:
            trials, notes, warnings = _trials_from_bags(run_dir, ctx, default_variant)
            source = "mcap"
        if trials.empty:
            raise InputFileError(f"{run_dir}: no trials to report")
        trials = _add_post_slip_force(trials)
        if ctx.source != "run.json":
            notes.append(f"No run.json: goal, threshold and slip force come from the {ctx.source} config.")
        paths = _write_report(trials, ctx, out, source, [*warnings, *notes], f"{run_dir} ({source})")
    return ReportResult(out, tuple(paths), len(trials), source, tuple(notes), tuple(warnings))


def _write_report(
    trials: pd.DataFrame, ctx: RunContext, out: Path, source: str, notes: list[str], where: str
) -> list[Path]:
    """Write the tables, figures and summary.md into ``out``; returns the paths written."""
    from branchbench import report_figures, report_tables

    paths: list[Path] = []
    table = report_tables.table_i(trials, ctx.goal_m)
    paths += report_tables.write_tables(table, out)
    if source == "mcap":
        derived = out / "trials_derived.csv"
        write_text(derived, trials.to_csv(index=False, float_format="%.6g"))
        paths.append(derived)
    try:
        paths += report_figures.write_figures(trials, ctx, out)
    except (OSError, ValueError) as err:
        raise BranchbenchError(f"{out}: writing figures failed: {err}") from None
    if ctx.config is not None and source == "trials.csv" and (trials["log_path"] != "").any():
        from branchbench.report_model import model_vs_sim_figure

        paths.append(model_vs_sim_figure(trials, ctx.config, out / "model_vs_sim.png"))
    checks = report_tables.check_claims(
        trials, ctx.threshold_n, ctx.slip_force_n, ctx.threshold_mode, ctx.load_basis
    )
    info = {
        "source": where,
        "config": ctx.source,
        "goal": "[" + ", ".join(f"{v:.3g}" for v in ctx.goal_m) + "] m",
        "force bound": f"{ctx.threshold_n:g} N ({ctx.threshold_mode})",
        "slip force": f"{ctx.slip_force_n:g} N",
        "load the bound tests": ctx.load_basis or "not known (no config)",
        **ctx.info,
    }
    summary = out / "summary.md"
    jitter = ctx.config.campaign.youngs_modulus_jitter if ctx.config is not None else 0.0
    comparison = report_tables.comparison_markdown(trials, ctx.threshold_n, ctx.threshold_mode, jitter)
    write_text(summary, report_tables.summary_markdown(checks, trials, info, notes, comparison))
    paths.append(summary)
    return paths
