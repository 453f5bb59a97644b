"""Reading a TOML file (a config or a branch file) into its table, with one-line errors."""

from __future__ import annotations

import tomllib
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from branchbench.errors import ConfigError


def read_toml(file: Path | Traversable, label: str) -> dict[str, Any]:
    """The table of the TOML file ``file``; a syntax error or a file that cannot be read is one
    :class:`ConfigError` naming ``label`` (the file as the user named it)."""
    try:
        return tomllib.loads(file.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{label}: TOML syntax error: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{label}: cannot read: {err}") from None
