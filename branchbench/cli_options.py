"""The command line's flags: the options several commands share, how their text becomes values, and the
config they give (``--config``, then ``--set``, then the flags).

Nothing heavy is imported here (:mod:`branchbench.cli` imports it): the config is loaded inside
:func:`load`. Messages name the flag (``--starts``, ``--executor``), never "command line".
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Annotated, Any

import typer

from branchbench.config.variants import BUILTIN
from branchbench.errors import ConfigError

if TYPE_CHECKING:
    from branchbench.config.experiment import ExperimentConfig


DEFAULT_CONFIG = "paper"  # branchbench.config.DEFAULT_CONFIG, not imported here (pydantic is slow to load)
ConfigOpt = Annotated[
    str,
    typer.Option(
        "--config",
        "-c",
        help="Experiment: a packaged config's name (paper, smoke, stiff, preloaded, unknown-stiffness; "
        "`branchbench config show`) or a path to a TOML file. Relative paths inside it are relative to the "
        "working directory.",
        show_default=True,
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="KEY=VALUE: set any config key (TOML value), repeatable, applied after --config and before "
        "the other flags. E.g. --set campaign.trials=3 --set sensing.threshold_n=30 (`branchbench config "
        "keys` lists every key).",
        show_default=False,
    ),
]
SeedOpt = Annotated[
    int | None, typer.Option("--seed", min=0, help="Random seed, >= 0 (overrides the config).")
]


FLAG_OF = {
    "safety_map.samples": "--samples",
    "safety_map.seed": "--seed",
    "safety_map.out_dir": "--out",
    "planner.variant": "--variant",
    "campaign.seed": "--seed",
    "campaign.out_dir": "--out",
}
"""The flag behind each config override, named in messages instead of "command line"."""


def load(
    config: str, overrides: dict[str, Any] | None = None, sets: list[str] | None = None
) -> ExperimentConfig:
    """Load ``config``, apply ``--set KEY=VALUE`` and then the flag overrides (dotted keys; None values
    skipped)."""
    from branchbench.config.load import load_config
    from branchbench.config.overrides import apply_sets, parse_set, with_overrides

    cfg = apply_sets(load_config(config), [parse_set(s) for s in sets or []])
    return with_overrides(cfg, overrides or {}, FLAG_OF)


def variant_help(flag: str, names: tuple[str, ...] | list[str]) -> str:
    """The help of ``--variant`` (``flag == "variant"``) or ``--variants``, listing ``names``."""
    if flag == "variant":
        return f"Planner variant, one of: {', '.join(names)}. Default: config."
    listed = ", ".join(names)
    return f"Planner variants, comma-separated (e.g. baseline,force-aware), of: {listed}. Default: config."


#: The commands with a variant option, and its parameter's name.
VARIANT_PARAMS = {"plan": "variant", "run-trials": "variants", "sweep": "variants"}


def fill_variant_help(group: Any, args: list[str]) -> None:
    """Before ``--help`` of a command in :data:`VARIANT_PARAMS` is shown, list every registered variant,
    plugins included, in its variant option's help (at import time the help names the built-ins only: the
    plugins are loaded only when the help, or a variant, is asked for)."""
    command = next((a for a in args if not a.startswith("-")), None)
    if command not in VARIANT_PARAMS or not {"--help", "-h"} & set(args):
        return
    from branchbench.config.variants import names

    try:
        listed = list(names())
    except ConfigError as err:  # a broken plugin: the built-ins, and why the others are missing
        listed = [v.name for v in BUILTIN] + [f"(plugins not listed: {' '.join(str(err).split())})"]
    cmd = getattr(group, "commands", {}).get(command)
    for param in getattr(cmd, "params", []):
        if param.name == VARIANT_PARAMS[command]:
            param.help = variant_help(param.name, listed)


#: Options of the campaign commands (run-trials, sweep).
VariantsOpt = Annotated[str | None, typer.Option(help=variant_help("variants", [v.name for v in BUILTIN]))]
StartsOpt = Annotated[
    str | None, typer.Option(help="Comma-separated 1-based start indices (campaign.starts_m). Default: all.")
]
TrialsOpt = Annotated[int | None, typer.Option(min=1, help="Trials per start. Default: config (10).")]
WorkersOpt = Annotated[
    int | None, typer.Option(min=1, help="Worker processes. Default: the number of cores.")
]
ExecutorOpt = Annotated[
    str, typer.Option(help="'local' (process pool) or 'dask' (dask.distributed; optional extra).")
]
AddressOpt = Annotated[
    str | None,
    typer.Option(help="Dask scheduler address, e.g. tcp://HOST:8786. Default: a LocalCluster."),
]
ResumeOpt = Annotated[
    bool,
    typer.Option(
        "--resume/--fresh",
        help="--resume (default) runs only the trials missing from DIR/trials.csv; --fresh deletes the "
        "directory's trials, MCAPs and run.json first.",
    ),
]


def variant_list(text: str | None) -> list[str] | None:
    """``--variants`` text (``"baseline,informed"``) as names; None when the flag is not given."""
    return [v.strip() for v in text.split(",")] if text else None


def int_list(text: str | None, name: str) -> list[int] | None:
    """Comma-separated integers (``--starts 1,3``); None when the flag is not given. ``name``: the flag,
    for the message."""
    if text is None:
        return None
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ConfigError(f"{name}: expected comma-separated integers, got {text!r}") from None


def check_executor(executor: str, address: str | None, workers: int | None) -> None:
    """``--executor``, ``--address`` and ``--workers`` together, before any trial runs."""
    if executor not in ("local", "dask"):
        raise ConfigError(f"--executor: {executor!r} is not one of: local, dask")
    if address is not None:
        if executor != "dask":
            raise ConfigError("--address: only with --executor dask")
        from branchbench.experiment.dask_connect import parse_address

        parse_address(address)
    most = max(8, 4 * (os.cpu_count() or 1))
    if workers is not None and workers > most and address is None:
        raise ConfigError(f"--workers {workers}: more than {most} worker processes on this machine")
