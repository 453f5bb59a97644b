"""Reading a config: a packaged config by name or a TOML file by path, with ``extends`` chains.

Every failure is one :class:`~branchbench.errors.ConfigError` naming the file, the field and the problem.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from pydantic import (
    ValidationError,
)

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.toml_in import read_toml
from branchbench.errors import ConfigError

DEFAULT_CONFIG = "paper"
"""The packaged config used when ``--config`` is not given."""


MAX_EXTENDS_DEPTH = 16
"""Longest ``extends`` chain accepted (a deeper one is surely a mistake, and would exhaust the stack)."""


def _format_validation_error(source: str, err: ValidationError, flags: dict[str, str] | None = None) -> str:
    """One line: ``source: field: problem`` (list items by index: ``campaign.starts_m[0]``); ``flags``
    names the command-line flag a field came from."""
    first = err.errors()[0]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"]).lstrip(".")
    loc = loc or "(top level)"
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    extra = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    flag = next((f for k, f in (flags or {}).items() if loc == k or loc.startswith((f"{k}[", f"{k}."))), None)
    if flag is not None:
        return f"{flag} ({loc}): {msg}{extra}"
    return f"{source}: {loc}: {msg}{extra}"


def config_from_dict(data: dict[str, Any], source: str = "config") -> ExperimentConfig:
    """Validate a dict into an :class:`ExperimentConfig`.

    Raises:
        ConfigError: naming ``source``, the field and what is wrong.
    """
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation_error(source, err)) from None


def load_config(config: str | Path = DEFAULT_CONFIG) -> ExperimentConfig:
    """Read and validate an experiment: a packaged config by name (``"paper"``) or a TOML file by path.

    A ``str`` without a path separator and without the ``.toml`` ending is a name
    (:func:`branchbench.packaged.is_config_name`); anything else, and every ``Path``, is a path (relative
    paths from the working directory).

    Raises:
        ConfigError: unknown name, missing file, TOML syntax error, unknown key, wrong type or out-of-range
            value.
    """
    source = _locate(config, None)
    return config_from_dict(_read_toml(source, chain=()), source=source.label)


@dataclass(frozen=True)
class _Source:
    """Where a config's text comes from: a file, or a file of the package (``packaged``)."""

    label: str  # for messages: the path as given, or "paper.toml (packaged)"
    file: Path | Traversable
    packaged: bool

    @property
    def identity(self) -> str:
        return f"packaged:{self.label}" if self.packaged else os.path.realpath(str(self.file))


def _locate(ref: str | Path, referrer: _Source | None) -> _Source:
    """The config ``ref`` names: a packaged name, or a path (relative to the referring file, for
    ``extends``, else to the working directory). A relative path in a packaged file is a file of the
    package (``extends = "paper.toml"`` works in the package as in ``configs/``)."""
    from branchbench.config import packaged

    if isinstance(ref, str) and packaged.is_config_name(ref):
        entry = packaged.config_file(ref)
        return _Source(entry.name + " (packaged)", entry, True)
    path = Path(ref)
    if referrer is not None and referrer.packaged and not path.is_absolute():
        if len(path.parts) != 1:
            raise ConfigError(f"{referrer.label}: extends: {ref}: not a file of the package")
        entry = packaged.config_file(path.name)
        return _Source(entry.name + " (packaged)", entry, True)
    if referrer is not None:
        path = Path(os.path.realpath(Path(str(referrer.file)).parent / path))  # a loop: not found, later
    return _Source(str(path), path, False)


def _read_toml(source: _Source, chain: tuple[_Source, ...]) -> dict[str, Any]:
    """TOML of ``source`` merged over the config its top-level ``extends`` names (:func:`_locate`)."""
    file = source.file
    if not file.is_file():
        where = f" (extended by {chain[-1].label})" if chain else ""
        what = "not a regular file" if isinstance(file, Path) and file.exists() else "config file not found"
        raise ConfigError(f"{source.label}: {what}{where}")
    if len(chain) >= MAX_EXTENDS_DEPTH:
        raise ConfigError(
            f"{chain[0].label}: extends: chain deeper than {MAX_EXTENDS_DEPTH} files (at {source.label})"
        )
    data = read_toml(file, source.label)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{source.label}: extends: expected a file name or a packaged config's name")
    try:
        parent_source = _locate(parent, source)
    except ConfigError as err:
        raise ConfigError(f"{source.label}: extends: {err}") from None
    if parent_source.identity in {s.identity for s in (*chain, source)}:
        raise ConfigError(f"{source.label}: extends: circular reference to {parent}")
    return _deep_merge(_read_toml(parent_source, (*chain, source)), data)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
