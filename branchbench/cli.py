"""Command line: parse, load config, call the core, map errors to exit codes. Typer only.

Every command takes ``--config`` (default ``configs/paper.toml``); its other flags override the config.
A :class:`~branchbench.errors.BranchbenchError` becomes one line on stderr and its exit code.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from branchbench.config import DEFAULT_CONFIG, ExperimentConfig, load_config, with_overrides
from branchbench.errors import BranchbenchError

app = typer.Typer(
    name="branchbench",
    help="Force-aware branch manipulation experiments: geometric branch model and safety map, "
    "constrained RRT*, MuJoCo UR5 trials, campaigns and reports. Units: m, s, N, Pa, rad.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

ConfigOpt = Annotated[Path, typer.Option("--config", "-c", help="Experiment TOML file.", show_default=True)]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Random seed (overrides the config).")]


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn BranchbenchError (and Ctrl-C) into a one-line message and an exit code."""
    try:
        yield
    except BranchbenchError as err:
        typer.echo(f"branchbench: error: {err}", err=True)
        raise typer.Exit(err.exit_code) from None
    except KeyboardInterrupt:
        typer.echo("branchbench: interrupted", err=True)
        raise typer.Exit(130) from None


def load(config: Path, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """Load ``config`` and apply flag overrides (dotted keys; None values skipped)."""
    cfg = load_config(config)
    return with_overrides(cfg, overrides or {})


@app.command("safety-map")
def safety_map_cmd(
    config: ConfigOpt = DEFAULT_CONFIG,
    samples: Annotated[
        int | None, typer.Option(help="Random end-points in the X-Z box of +-L [count].")
    ] = None,
    seed: SeedOpt = None,
    out: Annotated[Path | None, typer.Option("--out", help="Output directory.")] = None,
) -> None:
    """Classify random grasp end-points into safe / caution / risky zones (paper Fig. 4) and build the
    dense lookup map. Writes safety_map.csv, safety_map.png, branch_shapes.png and dense_map.npz."""
    from branchbench import report_safety_map, safety_map

    with user_errors():
        cfg = load(
            config,
            {"safety_map.samples": samples, "safety_map.seed": seed, "safety_map.out_dir": out},
        )
        out_dir = cfg.safety_map.out_dir
        paths = report_safety_map.write_safety_map_outputs(cfg, out_dir, progress=True)
        for p in paths:
            typer.echo(f"wrote {p}")
        del safety_map


def main() -> None:
    app()
