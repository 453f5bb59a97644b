"""What a report needs to know of the run behind it (goal, starts, bound, grasp offset, model basis), and
what a report wrote.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import config_from_dict
from branchbench.errors import ConfigError, InputFileError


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
        load_basis: What the force reading is a load of (stated once, in the summary's header).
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
    except RecursionError:
        raise InputFileError(f"{path}: cannot read run record: nested too deeply") from None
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
