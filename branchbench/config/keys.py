"""Every config key, documented from the typed config itself (``branchbench config keys``, configs/KEYS.md).

Each key's type, bounds and default come from its pydantic field; its unit is the bracket that ends its
description (``[m]``, ``[N m/rad]``; ``[-]``: dimensionless); its description is the field's. So the
reference cannot drift from the code: ``tests/test_config_keys.py`` keeps the committed configs/KEYS.md
equal to :func:`keys_markdown`.
"""

from __future__ import annotations

import json
import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import annotated_types
from pydantic.fields import FieldInfo

from branchbench.config.experiment import ExperimentConfig

_UNIT = re.compile(r"\[([^\[\]]+)\](?=[^\[\]]*$)")


@dataclass(frozen=True)
class KeyDoc:
    """One config key.

    Attributes:
        key: ``section.name``, as ``--set`` and a TOML file spell it.
        type: Its type, in Python's notation (``float``, ``tuple[float, float, float]``, ``Path | None``).
        unit: Its unit (the description's last bracket), "" when the description names none.
        bounds: Its limits (``>= 0, <= 0.01``), "" when it has none.
        default: Its default, as TOML would write it ("unset" for None).
        description: The field's description.
    """

    key: str
    type: str
    unit: str
    bounds: str
    default: str
    description: str


def _type_name(t: Any) -> str:
    origin, args = typing.get_origin(t), typing.get_args(t)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is typing.Literal:
        return " | ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if origin is not None:
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(_type_name(a) for a in args)}]"
    if t is type(None):
        return "None"
    return getattr(t, "__name__", str(t))


_BOUND_SIGNS = (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="), ("min_length", "len >="))


def _bounds(field: FieldInfo) -> str:
    parts = []
    for meta in field.metadata:
        for attr, sign in _BOUND_SIGNS:
            value = getattr(meta, attr, None)
            if value is not None and isinstance(meta, annotated_types.BaseMetadata):
                parts.append(f"{sign} {value:g}" if isinstance(value, float) else f"{sign} {value}")
    return ", ".join(parts)


def _toml_value(value: Any) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (str, Path)):
        return json.dumps(str(value))
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    return str(value)


def config_keys() -> list[KeyDoc]:
    """Every key of :class:`~branchbench.config.experiment.ExperimentConfig`, section by section, in the
    order of the code."""
    out = []
    for section, sfield in ExperimentConfig.model_fields.items():
        cls = sfield.annotation
        for name, field in cls.model_fields.items():  # type: ignore[union-attr]
            desc = " ".join((field.description or "").split())
            unit = m.group(1) if (m := _UNIT.search(desc)) else ""
            default = field.get_default(call_default_factory=True)
            out.append(
                KeyDoc(
                    f"{section}.{name}",
                    _type_name(field.annotation),
                    unit,
                    _bounds(field),
                    _toml_value(default),
                    desc,
                )
            )
    return out


def keys_text(keys: list[KeyDoc]) -> str:
    """The keys for a terminal: one line per key (key, type, unit, bounds, default), its description below."""
    lines = []
    for k in keys:
        head = f"{k.key}: {k.type}"
        head += f" [{k.unit}]" if k.unit else ""
        head += f", {k.bounds}" if k.bounds else ""
        lines += [f"{head}; default {k.default}", f"    {k.description}"]
    return "\n".join(lines) + "\n"


def keys_markdown(keys: list[KeyDoc]) -> str:
    """configs/KEYS.md: a table per section."""

    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    out = [
        "# Config keys",
        "",
        "Every key of a branchbench config, generated from the typed config (`branchbench config keys "
        "--markdown > configs/KEYS.md`; `tests/test_config_keys.py` keeps this file equal to the code). Set "
        "one in a TOML file (`[section]` then `key = value`) or with `--set section.key=VALUE`. The unit is "
        "the bracket that ends each description; `[-]` is dimensionless.",
    ]
    section = ""
    for k in keys:
        sec = k.key.split(".", 1)[0]
        if sec != section:
            section = sec
            out += [
                "",
                f"## `[{sec}]`",
                "",
                "| key | type | unit | bounds | default | description |",
                "|---|---|---|---|---|---|",
            ]
        name = k.key.split(".", 1)[1]
        out.append(
            f"| `{name}` | `{cell(k.type)}` | {cell(k.unit)} | {cell(k.bounds)} | `{cell(k.default)}` | "
            f"{cell(k.description)} |"
        )
    return "\n".join(out) + "\n"


def key_label(key: str, max_chars: int = 48) -> str:
    """A human axis label of a config key: its description up to the unit, then the unit
    (``branch.youngs_modulus_pa`` -> ``Young's modulus E [Pa]``); the key itself when the description
    names no unit or is too long to be a label, or the key is unknown."""
    doc = next((k for k in config_keys() if k.key == key), None)
    if doc is None or not doc.unit:
        return key
    head = doc.description.split("[", 1)[0].strip().rstrip(".,;:")
    if not head or len(head) > max_chars or "." in head:
        return f"{key} [{doc.unit}]"
    return f"{head} [{doc.unit}]"
