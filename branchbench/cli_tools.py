"""Commands about the tool itself rather than an experiment: the user cache (``branchbench cache info`` /
``clear``), the config's reference (``branchbench config keys``), and the campaigns' ``--dry-run`` and run
history. :mod:`branchbench.cli` adds them to its groups. Nothing heavy is imported at module level
(``--help`` stays fast).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from branchbench.cli_errors import OneLineErrors, user_errors

if TYPE_CHECKING:
    from branchbench.config.experiment import ExperimentConfig
    from branchbench.experiment.campaign import CampaignSummary
    from branchbench.experiment.trial_spec import TrialSpec

DryRunOpt = Annotated[
    bool,
    typer.Option(
        "--dry-run",
        help="Print what would run and what it costs (trials to run and done, dense maps cached or to solve, "
        "output paths, a time estimate from the last runs on this machine), then exit; writes nothing.",
    ),
]


def print_dry_run(
    campaigns: list[tuple[ExperimentConfig, Path, list[TrialSpec]]], fresh: bool, workers: int | None
) -> None:
    """Print :func:`branchbench.experiment.dry_run.dry_run` of each campaign (a sweep: one per point)."""
    from branchbench.experiment.dry_run import dry_run

    total: float | None = 0.0
    for cfg, out, specs in campaigns:
        plan = dry_run(cfg, out, specs, fresh, workers)
        for line in plan.lines():
            typer.echo(line)
        total = None if total is None or plan.estimate_s is None else total + plan.estimate_s
    if len(campaigns) > 1:
        typer.echo(f"{len(campaigns)} points" + (f", about {total / 60:.1f} min in all" if total else ""))
    typer.echo("dry run: nothing was written")


def record_history(summary: CampaignSummary, workers: int | None, cache_dir: Path | None) -> None:
    """Add a finished campaign's wall times to the run history in the user cache (``model.cache_dir``
    when set), what --dry-run estimates from."""
    from branchbench.experiment.dry_run import record_campaign
    from branchbench.io.user_cache import cache_root

    record_campaign(summary.ran, summary.wall_time_s, workers, cache_root(cache_dir))


cache_app = typer.Typer(
    name="cache",
    cls=OneLineErrors,
    rich_markup_mode=None,
    help="The user cache (dense maps, compiled solver, run history), shared by every command: where it is, "
    "what it holds, clear it.",
    no_args_is_help=True,
)
CacheDirOpt = Annotated[
    Path | None,
    typer.Option("--dir", help="Cache directory (default: $BRANCHBENCH_CACHE_DIR, else the platform's)."),
]


@cache_app.command("info")
def cache_info_cmd(directory: CacheDirOpt = None) -> None:
    """Print where the user cache is (and why there), then each file branchbench keeps in it with its size."""
    with user_errors():
        from branchbench.io.user_cache import cache_entries, cache_origin, cache_root

        root = cache_root(directory)
        entries = cache_entries(root)
        typer.echo(f"cache: {root} ({cache_origin(directory)})")
        for e in entries:
            typer.echo(f"  {e.kind:15s} {e.size_bytes / 1e6:8.2f} MB  {e.path.name}")
        total = sum(e.size_bytes for e in entries)
        typer.echo(f"{len(entries)} files, {total / 1e6:.2f} MB")


@cache_app.command("clear")
def cache_clear_cmd(directory: CacheDirOpt = None) -> None:
    """Delete the files branchbench keeps in the user cache (nothing else there is touched). Each command
    then solves the maps it needs again, once."""
    with user_errors():
        from branchbench.io.user_cache import cache_root, clear_cache

        root = cache_root(directory)
        removed = clear_cache(root)
        typer.echo(
            f"removed {len(removed)} files ({sum(e.size_bytes for e in removed) / 1e6:.2f} MB) from {root}"
        )


def config_keys_cmd(
    markdown: Annotated[
        bool, typer.Option("--markdown", help="Write the Markdown reference (configs/KEYS.md) instead.")
    ] = False,
) -> None:
    """List every config key with its type, unit, bounds, default and description, from the typed config
    itself (the same as configs/KEYS.md)."""
    with user_errors():
        from branchbench.config.keys import config_keys, keys_markdown, keys_text

        keys = config_keys()
        typer.echo(keys_markdown(keys) if markdown else keys_text(keys), nl=False)


def show_cmd(
    target: Annotated[Path, typer.Argument(help="A trial's MCAP (or a robot's bag), or a run directory.")],
    key: Annotated[
        str | None, typer.Argument(help="With a run directory: the trial, e.g. force-aware-s1-t3.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Figure to write. Default: TRIAL.png here.")
    ] = None,
    video: Annotated[
        Path | None,
        typer.Option(
            "--video",
            help="Also render the scene to this .gif or .mp4: the trial is run again in the simulation from "
            "its run.json and trials.csv (a run directory's trial; a robot's bag has no scene).",
        ),
    ] = None,
) -> None:
    """Draw one trial: force and torque against time with the bound and the events, the executed and
    planned grasp-point paths (top and side), and the EI estimate where the run recorded one. The figure
    reads the MCAP only (no Foxglove); --video replays the trial to render the scene."""
    with user_errors():
        from branchbench.report.trial_view import resolve_trial, show_trial

        mcap, run = resolve_trial(target, key)
        if video is not None:
            from branchbench.report.trial_replay import check_replayable

            check_replayable(run, mcap.stem, video)  # before the figure and the replay: nothing written
        typer.echo(f"wrote {show_trial(mcap, run, out or Path(f'{mcap.stem}.png'))}")
        if video is not None:
            _show_video(run, mcap.stem, video)


def _show_video(run: Path | None, key: str, video: Path) -> None:
    """Replay and render ``key`` (``show --video``); says on stderr where the replay differs."""
    from branchbench.report.trial_replay import replay_video

    done = replay_video(run, key, video, lambda line: typer.echo(line, err=True))
    for diff in done.differences:
        typer.echo(f"branchbench: warning: the replay differs from the recorded trial: {diff}", err=True)
    typer.echo(f"wrote {done.path}")


def compare_cmd(
    a: Annotated[Path, typer.Argument(help="Run directory A (trials.csv, or a folder of MCAP bags).")],
    b: Annotated[Path, typer.Argument(help="Run directory B, e.g. a robot's bags.")],
    out: Annotated[Path, typer.Option("--out", help="Directory for compare.md/.csv and the figure.")] = Path(
        "compare"
    ),
    variant: Annotated[
        str, typer.Option("--variant", help="Variant label for bags that name none (e.g. force-aware).")
    ] = "unknown",
    paired: Annotated[
        bool,
        typer.Option(
            "--paired",
            help="Cut both runs to their shared (variant, start, trial) trials and give B - A as the mean "
            "per-pair difference (two campaigns of one seed share their trials' seeds).",
        ),
    ] = False,
) -> None:
    """Compare two runs: Table I's metrics side by side per variant with 95 % intervals and the difference
    B - A (compare.md, compare.csv), and the force traces of matching (variant, start, trial) pairs
    overlaid (compare_forces.png)."""
    with user_errors():
        from branchbench.report.compare import compare_runs

        for p in compare_runs(a, b, out, default_variant=variant, paired=paired):
            typer.echo(f"wrote {p}")
