"""Changing a loaded config: dotted-key overrides from flags, ``--set KEY=VALUE`` (several values for a
sweep), and the default dense-map cache of a command. Every change is validated again.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import (
    ValidationError,
)

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import _format_validation_error
from branchbench.errors import ConfigError
from branchbench.io.user_cache import cache_root


def with_overrides(
    cfg: ExperimentConfig, overrides: dict[str, Any], flags: dict[str, str] | None = None
) -> ExperimentConfig:
    """Return ``cfg`` with dotted-key overrides applied (``{"planner.variant": "baseline"}``), re-validated.

    ``None`` values are skipped, so optional command-line flags can be passed straight through. ``flags``
    maps a dotted key to the flag that set it (``{"planner.variant": "--variant"}``), for the message.
    """
    data = cfg.to_dict()
    for key, value in overrides.items():
        if value is None:
            continue
        node: Any = data
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.get(p) if isinstance(node, dict) else None
        if not isinstance(node, dict) or leaf not in node:
            raise ConfigError(f"override: {key}: unknown key")
        node[leaf] = str(value) if isinstance(value, Path) else value
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_validation_error("command line", err, flags)) from None


def with_default_cache(cfg: ExperimentConfig, out_dir: Path) -> ExperimentConfig:
    """``cfg`` with ``model.cache_dir`` set to the user cache when the config leaves it unset.

    The dense maps and the compiled solver go to one cache per user, shared by every command and every
    output directory (:func:`branchbench.io.user_cache.cache_root`: ``$BRANCHBENCH_CACHE_DIR``, else the
    platform's user cache directory); writing there is the one exception to "nothing outside ``--out``".
    Resolving it here, once per command, records in the run's files which cache served it. An explicit
    ``model.cache_dir`` wins. ``out_dir`` (the command's output directory) is no longer where the cache
    goes; it stays in the signature so that every command calls this the same way.
    """
    if cfg.model.cache_dir is not None:
        return cfg
    return with_overrides(cfg, {"model.cache_dir": str(cache_root())})


PATH_FIELDS = tuple(
    f"{section}.{name}"
    for section, sfield in ExperimentConfig.model_fields.items()
    for name, field in sfield.annotation.model_fields.items()  # type: ignore[union-attr]
    if field.annotation in (Path, Path | None)
)
"""Every path field, dotted; each is relative to the working directory (module docstring)."""


@dataclass(frozen=True)
class SetArg:
    """One ``--set KEY=V1[,V2...]``: the dotted key, the values as written and as parsed (TOML)."""

    key: str
    texts: tuple[str, ...]
    values: tuple[Any, ...]


def _check_key(key: str, flag: str) -> None:
    """Refuse a dotted key that is not ``section.field`` of the config, listing the valid choices."""
    parts = key.split(".")
    sections = ExperimentConfig.model_fields
    if parts[0] not in sections:
        raise ConfigError(f"{flag} {key}: unknown section {parts[0]!r} (sections: {', '.join(sections)})")
    fields = sections[parts[0]].annotation.model_fields  # type: ignore[union-attr]
    if len(parts) == 1:
        raise ConfigError(f"{flag} {key}: a section, not a key (e.g. {key}.{next(iter(fields))})")
    if len(parts) > 2 or parts[1] not in fields:
        raise ConfigError(f"{flag} {key}: unknown key (keys of {parts[0]}: {', '.join(fields)})")


def split_values(text: str) -> list[str]:
    """Split ``V1,V2,...`` at the commas that are outside brackets and quotes (``[1,2],[3,4]`` is two)."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [s.strip() for s in parts]


_TOML_START = tuple("[{\"'")
"""A value starting with one of these is meant as TOML (a list, a table, a string): it must parse as one."""


def parse_value(text: str) -> Any:
    """A ``--set`` value: one TOML value (``6.8e9``, ``true``, ``[0.4, 0.2, 0.3]``, ``"x"``), else the bare
    text as a string (``force-aware``, ``results/x``).

    Raises:
        ValueError: a control character (a newline would let the value carry more TOML lines, which
            ``config show`` would then write out live), or anything after the value (``1 # x``,
            ``[1, 2] junk``), or text meant as TOML that does not parse (``[0.4, 0.3``).
    """
    bad = next((c for c in text if ord(c) < 0x20 or ord(c) == 0x7F), None)
    if bad is not None:
        raise ValueError(f"a control character ({bad!r}) in the value; give one value on one line")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if text.lstrip().startswith(_TOML_START):
            raise ValueError("not one TOML value") from None
        return text
    # A comment after the value parses, and would be dropped: inside brackets it swallows the "]".
    try:
        whole = tomllib.loads(f"v = [{text}]")["v"]
    except tomllib.TOMLDecodeError:
        whole = None
    if repr(whole) != repr([value]):  # repr: nan is not equal to itself
        raise ValueError("text after the value; give one TOML value")
    return value


def parse_set(text: str, flag: str = "--set", many: bool = False) -> SetArg:
    """Read ``KEY=VALUE`` (``many``: ``KEY=V1,V2,...``).

    Raises:
        ConfigError: no ``=``, an unknown key, an empty or (without ``many``) several values.
    """
    key, sep, rhs = text.partition("=")
    key = key.strip()
    if not sep or not key:
        example = "branch.youngs_modulus_pa=4.8e9,6.8e9" if many else "branch.youngs_modulus_pa=6.8e9"
        raise ConfigError(f"{flag} {text!r}: expected KEY=VALUE, e.g. {flag} {example}")
    _check_key(key, flag)
    texts = split_values(rhs) if many else [rhs.strip()]
    if any(t == "" for t in texts):
        raise ConfigError(f"{flag} {text!r}: empty value")
    if len(set(texts)) != len(texts):
        raise ConfigError(f"{flag} {text!r}: a value is given twice")
    values = []
    for t in texts:
        try:
            values.append(parse_value(t))
        except ValueError as err:
            raise ConfigError(f"{flag} {key}={t!r}: {err}") from None
    return SetArg(key, tuple(texts), tuple(values))


def apply_sets(cfg: ExperimentConfig, sets: list[SetArg] | tuple[SetArg, ...]) -> ExperimentConfig:
    """``cfg`` with each single-valued :class:`SetArg` applied (later ones win), re-validated; a bad value
    is named by its ``--set``."""
    keys = [s.key for s in sets]
    if len(set(keys)) != len(keys):
        twice = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"--set {twice}: given twice")
    flags = {s.key: f"--set {s.key}={s.texts[0]}" for s in sets}
    return with_overrides(cfg, {s.key: s.values[0] for s in sets}, flags)
