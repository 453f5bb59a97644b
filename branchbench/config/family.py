"""A family of branch files (``branch.family``): where its files are, and the one-branch config of each.

A campaign across branches runs every branch of the family as one start: start ``s`` (1-based) is the
``s``-th ``branch-*.toml`` of the family's directory in sorted order, run exactly as a config with
``branch.file`` set to it (:func:`branch_config`). ``branch.family`` is a directory, or the name of a
family shipped with the package (``orchard``: ``configs/branches/orchard``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from branchbench.config.branch_generator import FILE_GLOB
from branchbench.errors import ConfigError

if TYPE_CHECKING:
    from branchbench.config.experiment import ExperimentConfig

#: The package that holds the shipped families, one directory each.
FAMILIES_PACKAGE = "branchbench.configs.branches"


def family_dir(family: str) -> Path:
    """The directory ``branch.family`` names: a directory path, else a shipped family's name.

    Raises:
        ConfigError: neither a directory nor a shipped family.
    """
    path = Path(family)
    if path.is_dir():
        return path
    if "/" not in family and "\\" not in family:
        shipped = resources.files(FAMILIES_PACKAGE) / family
        if shipped.is_dir():
            return Path(str(shipped))
    raise ConfigError(f"branch.family: {family}: not a directory, nor a family shipped with the package")


def family_files(cfg: ExperimentConfig) -> list[Path]:
    """The family's branch files in start order ([] when ``branch.family`` is unset).

    Raises:
        ConfigError: the family does not resolve, or holds no ``branch-*.toml``.
    """
    family = cfg.branch.family
    if family is None:
        return []
    directory = family_dir(family)
    files = sorted(p for p in directory.glob(FILE_GLOB) if p.is_file())
    if not files:
        raise ConfigError(f"branch.family: {directory} holds no {FILE_GLOB} (branchbench branches generate)")
    return files


def n_branches(cfg: ExperimentConfig) -> int:
    """How many starts the campaign has: the family's branches, a branch file's one, or the config's."""
    if cfg.branch.family is not None:
        return len(family_files(cfg))
    return 1 if cfg.branch.file is not None else len(cfg.campaign.starts_m)


def branch_config(cfg: ExperimentConfig, files: list[Path], start: int) -> ExperimentConfig:
    """The one-branch config of the family's start ``start`` (1-based; ``files``: :func:`family_files`)."""
    if not 1 <= start <= len(files):
        raise ConfigError(f"start {start} is not in 1..{len(files)} of branch.family")
    branch = cfg.branch.model_copy(update={"file": files[start - 1], "family": None})
    return cfg.model_copy(update={"branch": branch})
