"""Planner variants: one registry, one entry each.

An entry says what a variant is (:class:`Variant`): its name, whether it plans in the branch's reach and the
paper's safe zone, whether it stops at the force bound and replans, whether it predicts the wrist force and
learns the branch's stiffness, how figures draw it, which of the paper's reference values compare with it,
and its planner strategy (:mod:`branchbench.planning.strategies`). config, planner, trial, execute, cli and
report read it here; adding a variant is one entry (plus its strategy, when it changes the search).

The registry lives with the config, below every stage, because a config names its variants and is validated
against it; a variant's strategy is held here as a value and only the planner calls it. Built-ins leave it
unset and get the paper's strategy of their kind (:func:`branchbench.planning.strategies.strategy_of`).
Plugins import :mod:`branchbench.variants`, the public face that gathers what a plugin needs.

Variants of other packages register through the Python entry-point group ``branchbench.variants``: each entry
point names a :class:`Variant` (or a function returning one), and every command then accepts it::

    # pyproject.toml of the package that brings it
    [project.entry-points."branchbench.variants"]
    greedy = "mypkg.variant:GREEDY"

A plugin's seed index (its planner's random stream) is derived from its name, so it never collides with a
built-in's and does not depend on what else is installed.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from dataclasses import dataclass
from importlib.metadata import entry_points
from types import TracebackType
from typing import Any, Protocol

from branchbench.errors import ConfigError

ENTRY_POINT_GROUP = "branchbench.variants"


class SearchStrategy(Protocol):
    """What the registry knows of a planner strategy (:class:`branchbench.planning.strategies.PlannerStrategy`
    is one): whether it needs the safety map, and the builders the planner calls."""

    @property
    def zone_aware(self) -> bool: ...

    @property
    def feasible_set(self) -> Any: ...

    @property
    def objective(self) -> Any: ...


@dataclass(frozen=True)
class Variant:
    """One planner variant.

    Attributes:
        name: What configs, flags, trials.csv and figures call it.
        summary: One line for ``--help`` and README.
        zone_aware: Plans in the branch's reach above its base and the safety map's SAFE zone.
        replans: Stops when the wrist force passes the bound, unloads the branch and replans (Eq. 8).
        predicts_force: Keeps the wrist force the model predicts under the bound and learns the branch's
            EI from the wrist as it moves (:mod:`branchbench.predictive`).
        colour: Matplotlib colour of its figures.
        marker: Matplotlib marker.
        linestyle: Matplotlib line style.
        seed_index: Index of its planner's random stream (built-ins 0-3; plugins from their name).
        paper_table: The paper's Table I reports this planner.
        strategy: What it changes in the search (a ``PlannerStrategy``); None: the paper's strategy of its
            kind, the workspace box when not zone-aware, the reach and the safe zone when zone-aware.
    """

    name: str
    summary: str
    zone_aware: bool
    replans: bool
    predicts_force: bool
    colour: str
    marker: str
    linestyle: str
    seed_index: int
    paper_table: bool = False
    strategy: SearchStrategy | None = None


BUILTIN: tuple[Variant, ...] = (
    Variant(
        "baseline",
        "plain RRT* in the workspace box, no branch knowledge (paper Fig. 3a)",
        zone_aware=False,
        replans=False,
        predicts_force=False,
        colour="tab:red",
        marker="v",
        linestyle=":",
        seed_index=0,
    ),
    Variant(
        "informed",
        "RRT* in the branch's reach and the model's safe zone (paper Fig. 3b)",
        zone_aware=True,
        replans=False,
        predicts_force=False,
        colour="tab:orange",
        marker="s",
        linestyle="--",
        seed_index=1,
    ),
    Variant(
        "force-aware",
        "informed, replanning with the Eq. 8 penalty when the force passes the bound (paper Fig. 3c, "
        "Table I)",
        zone_aware=True,
        replans=True,
        predicts_force=False,
        colour="tab:blue",
        marker="o",
        linestyle="-",
        seed_index=2,
        paper_table=True,
    ),
    Variant(
        "predictive",
        "informed, keeping the model's predicted wrist force under the bound and learning EI from the wrist "
        "(beyond the paper); replans like force-aware",
        zone_aware=True,
        replans=True,
        predicts_force=True,
        colour="tab:green",
        marker="D",
        linestyle="-.",
        seed_index=3,
    ),
)

_REGISTRY: dict[str, Variant] = {v.name: v for v in BUILTIN}
_PLUGINS_LOADED = False
_PLUGIN_FAILURE: list[ConfigError] = []
"""The failure of a plugin that did not load, raised again by every later look-up in this process."""
_PLUGIN_SOURCES: dict[str, str] = {}
"""Top-level module of each plugin's code -> how to name the plugin in a message."""


def plugin_seed_index(name: str) -> int:
    """The seed index of a plugin variant: stable, from its name, away from the built-ins' 0-99."""
    return 100 + zlib.crc32(name.encode()) % 1_000_000


def register(variant: Variant) -> Variant:
    """Add a variant (a plugin's, or a test's); its name must be new.

    Raises:
        ConfigError: the name is taken, or is not a plain word (it names files: ``<name>-s1-t1.mcap``).
    """
    if variant.name in _REGISTRY and _REGISTRY[variant.name] != variant:
        raise ConfigError(f"variant {variant.name!r} is registered already")
    if not variant.name or not all(c.isalnum() or c in "-_" for c in variant.name):
        raise ConfigError(f"variant name {variant.name!r}: use letters, digits, '-' and '_' only")
    _REGISTRY[variant.name] = variant
    if variant.strategy is not None:  # code that runs inside the planner: named when it fails there
        for part in (variant.strategy.feasible_set, variant.strategy.objective):
            module = getattr(part, "__module__", None) or ""
            if module and not module.startswith("branchbench."):
                _PLUGIN_SOURCES.setdefault(module.split(".")[0], f"variant {variant.name!r}")
    return variant


def unregister(name: str) -> None:
    """Remove a variant that :func:`register` added (tests); built-ins stay."""
    if name in {v.name for v in BUILTIN}:
        raise ConfigError(f"variant {name!r} is built in")
    _REGISTRY.pop(name, None)


def _load_plugins() -> None:
    global _PLUGINS_LOADED
    if _PLUGIN_FAILURE:
        raise _PLUGIN_FAILURE[0]
    if _PLUGINS_LOADED:
        return
    _PLUGINS_LOADED = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        where = f"variant plugin {ep.name!r} (entry point {ep.name} = {ep.value})"
        _PLUGIN_SOURCES[ep.value.split(":")[0].split(".")[0]] = where
        try:
            obj = ep.load()
            variant = obj() if callable(obj) and not isinstance(obj, Variant) else obj
        except KeyboardInterrupt:
            raise
        except BaseException as err:  # noqa: BLE001 (a broken plugin, or one calling sys.exit: one line)
            _PLUGIN_FAILURE.append(ConfigError(f"{where} failed to load: {_what(err)}"))
            raise _PLUGIN_FAILURE[0] from None
        if not isinstance(variant, Variant):
            raise ConfigError(f"{where} is not a branchbench Variant")
        register(variant)
        _PLUGIN_SOURCES[ep.value.split(":")[0].split(".")[0]] = where


def _what(err: BaseException) -> str:
    """An exception in a few words: ``ZeroDivisionError: division by zero``, ``sys.exit(0)``."""
    if isinstance(err, SystemExit):
        return f"it called sys.exit({err.code!r}), so nothing would have run"
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text[:300]}" if text else type(err).__name__


def plugin_behind(err: BaseException) -> str | None:
    """The plugin whose code raised ``err`` (found in its traceback), named with its entry point, or None
    when no plugin's code is in it."""
    tb: TracebackType | None = err.__traceback__
    found = None
    while tb is not None:
        module = str(tb.tb_frame.f_globals.get("__name__", "")).split(".")[0]
        found = _PLUGIN_SOURCES.get(module, found)
        tb = tb.tb_next
    return found


def plugin_failure(err: BaseException, doing: str) -> ConfigError | None:
    """``err``, raised by a plugin's code while ``doing`` (e.g. "plan"), as the one-line error that names
    the plugin and its entry point; None when no plugin's code raised it."""
    where = plugin_behind(err)
    return ConfigError(f"{where} failed in {doing}: {_what(err)}") if where else None


def registry() -> dict[str, Variant]:
    """Every variant by name: the built-ins, then the plugins (loaded once)."""
    _load_plugins()
    return dict(_REGISTRY)


def names() -> tuple[str, ...]:
    """Every variant's name, built-ins first in the paper's order."""
    return tuple(registry())


def get(name: str) -> Variant:
    """The variant called ``name``.

    Raises:
        ConfigError: no such variant (the message lists the valid ones).
    """
    reg = registry()
    if name not in reg:
        raise ConfigError(f"unknown planner variant {name!r} (valid: {', '.join(reg)})")
    return reg[name]


def paper_table_variant() -> str:
    """The built-in variant whose figures the paper's Table I reports (force-aware)."""
    return next(v.name for v in BUILTIN if v.paper_table)


def ordered(present: Iterable[str]) -> list[str]:
    """Variant names in registry order (built-ins first), unknown names (a robot's bags) last, sorted."""
    reg = registry()
    given = list(dict.fromkeys(present))
    return [n for n in reg if n in given] + sorted(n for n in given if n not in reg)
