"""The branch files of a family campaign (issue 19): ``cfg.branch.family``'s ``branch-*.toml``, in sorted
order; a campaign's start s (1-based) is the s-th of them."""

from __future__ import annotations

from pathlib import Path

from branchbench.config.branch_generator import FILE_GLOB
from branchbench.config.experiment import ExperimentConfig


def family_files(cfg: ExperimentConfig) -> list[Path]:
    """The family's branch files in sorted order ([] when ``cfg.branch.family`` is unset)."""
    family = getattr(cfg.branch, "family", None)
    if family is None:
        return []
    return sorted(Path(family).glob(FILE_GLOB))
