"""One trial in a worker process: the per-process rig, the MCAP written atomically, the CSV row.

Shared by the local process pool (:mod:`~branchbench.experiment.campaign`) and Dask workers
(:mod:`~branchbench.experiment.campaign_dask`); a trial's failure becomes an ``error`` row here, never an
exception that takes the campaign down.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import DiskFullError, OutputPathError
from branchbench.experiment.run_dir import (
    MCAP_TEMP_SUFFIX,
    mcap_path,
)
from branchbench.experiment.trial_result import TrialResult
from branchbench.experiment.trial_spec import TrialSpec
from branchbench.io.atomic import atomic_path

if TYPE_CHECKING:
    from branchbench.experiment.family_rig import FamilyRig
    from branchbench.experiment.rig import TrialRig

#: This process's trial rig, built once per trials digest.
_WORKER: dict[str, Any] = {}


def _worker_rig(cfg: ExperimentConfig, variant_names: tuple[str, ...]) -> TrialRig | FamilyRig:
    """This process's trial rig (task, safety maps, planners, simulations; a family's: one per branch),
    built once per config and set of variants."""
    from branchbench.experiment.family_rig import make_rig  # heavy (MuJoCo, CasADi): only where trials run

    key = (cfg.trials_digest(), variant_names)
    if _WORKER.get("key") != key:
        _WORKER.clear()
        _WORKER.update(key=key, rig=make_rig(cfg, variant_names))
    rig: TrialRig | FamilyRig = _WORKER["rig"]
    return rig


def run_one(
    cfg: ExperimentConfig,
    spec: TrialSpec,
    out_dir: Path,
    variant_names: tuple[str, ...],
    config_digest: str | None = None,
) -> dict[str, Any]:
    """Run one trial in this process and write its MCAP atomically; returns the CSV row.

    ``variant_names``: the campaign's variants (this process's rig builds their planners once).
    ``config_digest``: the digest the MCAP records (default ``cfg.digest()``; a Dask worker, whose cache
    directory differs, records the client's).
    """
    from branchbench.io.log_writer import TrialLog

    rig = _worker_rig(cfg, variant_names)
    with atomic_path(mcap_path(out_dir, spec), suffix=MCAP_TEMP_SUFFIX) as tmp, TrialLog(tmp) as log:
        log.write_metadata(
            "trial",
            {
                "variant": spec.variant,
                "start": str(spec.start),
                "trial": str(spec.trial),
                "seed": str(spec.seed),
                "config_digest": config_digest or cfg.digest(),
            },
        )
        result = rig.run(spec, log)
    return result.row()


def run_one_safe(
    cfg: ExperimentConfig,
    spec: TrialSpec,
    out_dir: Path,
    variant_names: tuple[str, ...],
    parent_pid: int | None = None,
    config_digest: str | None = None,
) -> dict[str, Any]:
    """:func:`run_one`, turning an unexpected exception into an ``error`` row (the campaign goes on).

    A full disk or an unsafe output path is not the trial's fault: it stops the campaign (rows finished so
    far are kept) instead of turning every remaining trial into an ``error`` row. ``parent_pid``: tie this
    process's life to that process when it is our parent (a Dask LocalCluster worker).
    """
    if parent_pid is not None and os.getppid() == parent_pid:
        from branchbench.experiment.lifeline import die_with_parent

        die_with_parent(parent_pid)
    try:
        return run_one(cfg, spec, out_dir, variant_names, config_digest)
    except (KeyboardInterrupt, DiskFullError, OutputPathError):
        raise
    except (Exception, SystemExit) as err:  # noqa: BLE001 (a trial, or a plugin's sys.exit, never ends the campaign)
        from branchbench.config.variants import plugin_failure

        blamed = plugin_failure(err, "the trial")
        return error_row(cfg, spec, str(blamed) if blamed else f"{type(err).__name__}: {err}")


def error_row(cfg: ExperimentConfig, spec: TrialSpec, reason: str) -> dict[str, Any]:
    starts = cfg.campaign.starts_m
    # a branch file's start is its grasp point, unknown when the trial failed before the branch was seen
    one_rod = cfg.branch.file is None and cfg.branch.family is None
    s = starts[spec.start - 1] if one_rod and spec.start <= len(starts) else (float("nan"),) * 3
    return {
        **dict.fromkeys(TrialResult.__dataclass_fields__, float("nan")),
        "variant": spec.variant,
        "start": spec.start,
        "trial": spec.trial,
        "seed": spec.seed,
        "start_x": s[0],
        "start_y": s[1],
        "start_z": s[2],
        "success": False,
        "outcome": "error",
        "reason": reason.replace("\n", " ")[:300],
        "replans": 0,
        "slip": False,
    }
