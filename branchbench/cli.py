"""Command line: parse, load config, call the core, map errors to exit codes. Typer only.

Every command takes ``--config`` (a packaged config's name, default ``paper``, or a path to a TOML file) and
``--set KEY=VALUE``; its other flags override the config. Nothing heavy is imported here (no numpy, pandas,
pydantic, casadi or mujoco): each command imports what it needs in its body, so ``--help`` starts fast.
A :class:`~branchbench.errors.BranchbenchError` or a bad flag becomes one line on stderr and its exit code
(bad input: 2); Ctrl-C at any moment, start-up included (:mod:`branchbench.startup`), exits 130 with one
line. The flags several commands share are in :mod:`branchbench.cli_options`, the one-line errors in
:mod:`branchbench.cli_errors`; each command is its options and a call into the stage that does the work.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer

from branchbench.cli_branches import branches_app
from branchbench.cli_errors import OneLineErrors, OneLineTyper, user_errors
from branchbench.cli_options import (
    DEFAULT_CONFIG,
    AddressOpt,
    ConfigOpt,
    ExecutorOpt,
    ResumeOpt,
    SeedOpt,
    SetOpt,
    StartsOpt,
    TrialsOpt,
    VariantsOpt,
    WorkersOpt,
    check_executor,
    fill_variant_help,
    int_list,
    load,
    variant_help,
    variant_list,
)
from branchbench.cli_tools import (
    DryRunOpt,
    cache_app,
    compare_cmd,
    config_keys_cmd,
    print_dry_run,
    record_history,
    show_cmd,
)
from branchbench.config.variants import BUILTIN
from branchbench.errors import ConfigError


class _Commands(OneLineErrors):
    """The root group: :class:`OneLineErrors`, with every registered variant, plugins included, in the help of
    the variant options (:func:`~branchbench.cli_options.fill_variant_help`)."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        fill_variant_help(self, list(sys.argv[1:] if args is None else args))
        return super().main(args, prog_name, complete_var, standalone_mode, windows_expand_args, **extra)


app = OneLineTyper(
    name="branchbench",
    cls=_Commands,
    rich_markup_mode=None,  # plain click help: brackets ([m], [count]) are text, nothing is cut or boxed
    help="Force-aware branch manipulation experiments: geometric branch model and safety map, "
    "constrained RRT*, MuJoCo UR5 trials, campaigns and reports. Units: m, s, N, Pa, rad.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


@app.callback()
def _root() -> None:
    """Force-aware branch manipulation experiments (paper: Force-Aware Branch Manipulation). Units: m, s,
    N, Pa, rad; frames: the UR5 base frame unless an option says otherwise."""


@app.command("safety-map")
def safety_map_cmd(
    config: ConfigOpt = DEFAULT_CONFIG,
    samples: Annotated[
        int | None,
        typer.Option(help="Random end-points in the X-Z box of +-L [count]. Default: config (200)."),
    ] = None,
    seed: SeedOpt = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Output directory. Default: config (results/safety-map).")
    ] = None,
    sets: SetOpt = None,
) -> None:
    """Classify random grasp end-points into safe / caution / risky zones (paper Fig. 4).

    Writes safety_map.csv (x, z [m], zone, energy_over_EI [1/m], fx/fz_over_EI [1/m^2], solve_ms),
    safety_map.png, branch_shapes.png (Fig. 2a), dense_map.npz (the lookup map over r/L, z/L) and
    safety_map.json (config, seed, versions). The dense map and the solved end-points are cached in the
    user cache, so the same settings into a new directory solve nothing.
    """
    with user_errors():
        from branchbench.config.overrides import with_default_cache
        from branchbench.io.atomic import ensure_dir
        from branchbench.io.progress import phase_progress
        from branchbench.report.safety_map_figures import write_safety_map_outputs

        cfg = load(
            config,
            {"safety_map.samples": samples, "safety_map.seed": seed, "safety_map.out_dir": out},
            sets,
        )
        cfg = with_default_cache(cfg, cfg.safety_map.out_dir)
        ensure_dir(cfg.safety_map.out_dir)
        with phase_progress() as progress:
            paths = write_safety_map_outputs(cfg, cfg.safety_map.out_dir, progress)
        for p in paths:
            typer.echo(f"wrote {p}")


def _plan_point(
    text: str, what: str, choices: list[tuple[float, float, float]] | None
) -> tuple[list[float], int | None]:
    """``i`` (1-based into ``choices``) or ``x,y,z`` [m] -> (point, index or None)."""
    import math

    parts = [t.strip() for t in text.split(",")]
    try:
        if len(parts) == 1 and choices is not None:
            i = int(parts[0])
            if not 1 <= i <= len(choices):
                raise ConfigError(f"--{what}: index {i} out of range 1..{len(choices)} (campaign.starts_m)")
            return list(choices[i - 1]), i
        if len(parts) == 3:
            point = [float(t) for t in parts]
            if not all(math.isfinite(v) for v in point):
                raise ConfigError(f"--{what}: {text!r} is not a finite point (nan or inf given)")
            return point, None
    except ValueError:
        pass
    hint = f"an index 1..{len(choices)} or " if choices is not None else ""
    raise ConfigError(f"--{what}: expected {hint}x,y,z in metres, got {text!r}")


def _check_plan_outputs(out: Path, fig_path: Path) -> None:
    """Before planning: both outputs writable files, the figure in a format matplotlib can write."""
    from matplotlib.figure import Figure

    from branchbench.io.atomic import check_output_path, ensure_dir

    formats = Figure().canvas.get_supported_filetypes()
    fmt = fig_path.suffix.lower().lstrip(".")
    if fmt not in formats:
        raise ConfigError(
            f"--plot {fig_path}: unknown figure format {fmt!r} (valid: {', '.join(sorted(formats))})"
        )
    import os

    if os.path.realpath(out) == os.path.realpath(fig_path):  # realpath: a loop of links is no error here
        raise ConfigError(f"--out and --plot name the same file {out}")
    for p in (out, fig_path):  # both checked before either directory is created
        check_output_path(p)
    for p in (out, fig_path):
        ensure_dir(p.parent)
        check_output_path(p)


@app.command("plan")
def plan_cmd(
    config: ConfigOpt = DEFAULT_CONFIG,
    start: Annotated[
        str, typer.Option("--start", help="Start: 1-based index into campaign.starts_m, or x,y,z in metres.")
    ] = "1",
    goal: Annotated[
        str | None, typer.Option("--goal", help="Goal x,y,z in metres (default campaign.goal_m).")
    ] = None,
    variant: Annotated[
        str | None, typer.Option("--variant", help=variant_help("variant", [v.name for v in BUILTIN]))
    ] = None,
    seed: SeedOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Waypoint JSON to write.")] = Path(
        "results/plan/plan.json"
    ),
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Figure to write (default: OUT with suffix .png).")
    ] = None,
    sets: SetOpt = None,
) -> None:
    """Plan the grasp point from a start to the goal region with constrained RRT* (paper Alg. 1) and write
    the waypoint file and a Fig. 5a-like figure (path, gripper frames, tree, goal region, reach sphere).

    The seed defaults to campaign.seed. No path within the budget: exit code 4, no file written.
    """
    with user_errors():
        from branchbench.config.overrides import with_overrides
        from branchbench.experiment.standalone_plan import plan_from_config
        from branchbench.io.plan_file import save_plan
        from branchbench.report.plan_figure import write_plan_figure

        cfg = load(config, {"planner.variant": variant}, sets)
        p_start, start_index = _plan_point(start, "start", list(cfg.campaign.starts_m))
        if goal is not None:  # the goal orientation and the camera follow the goal
            cfg = with_overrides(cfg, {"campaign.goal_m": _plan_point(goal, "goal", None)[0]})
        fig_path = plot if plot is not None else out.with_suffix(".png")
        _check_plan_outputs(out, fig_path)
        planned = plan_from_config(cfg, p_start, start_index, seed, cache_dir=out.parent)
        save_plan(out, planned.plan_file)
        write_plan_figure(planned.plan, cfg, fig_path)
        typer.echo(planned.describe())
        typer.echo(f"wrote {out}")
        typer.echo(f"wrote {fig_path}")


@app.command("execute")
def execute_cmd(
    plan: Annotated[Path, typer.Option("--plan", help="Waypoint JSON (grasp point + gripper quaternion).")],
    config: ConfigOpt = DEFAULT_CONFIG,
    start: Annotated[
        int | None,
        typer.Option("--start", help="Start at campaign.starts_m[i] (1-based). Default: plan's first point."),
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", help="Output directory for trial.mcap and summary.json.")
    ] = Path("results/execute"),
    seed: SeedOpt = None,
    video: Annotated[
        Path | None, typer.Option("--video", help="Also render the run offscreen to this .gif or .mp4.")
    ] = None,
    replan: Annotated[
        bool,
        typer.Option(
            "--replan/--open-loop",
            help="--replan: one closed-loop force-aware trial (replan when the force passes "
            "sensing.threshold_n). Default: open loop.",
        ),
    ] = False,
    sets: SetOpt = None,
) -> None:
    """Follow a plan in the MuJoCo UR5 + branch scene: open loop, or closed loop with --replan.

    Settles at the start (rod in the model's shape, grasp on, sensor tared), follows the waypoints and stops
    at the end, on slip or at campaign.time_limit_s. Writes OUT/trial.mcap (ROS 2 messages) and
    OUT/summary.json (outcome, goal offset, peak force per axis and norm, slip, sim and wall time, steps).
    """
    with user_errors():
        from branchbench.config.overrides import with_default_cache
        from branchbench.experiment.execute import execute_closed_loop, execute_plan
        from branchbench.io.plan_file import load_plan

        cfg = with_default_cache(load(config, sets=sets), out)
        pf = load_plan(plan)
        run = execute_closed_loop if replan else execute_plan
        outputs = run(cfg, pf, out, start_index=start, seed=seed, video_path=video, plan_path=plan)
        s = outputs.summary
        typer.echo(
            f"{s['outcome']}: goal offset {s['goal_offset_m']:.3f} m, "
            f"peak |F| {s['peak_force_norm_n']:.1f} N "
            f"(axes {', '.join(f'{f:.1f}' for f in s['peak_force_n'])} N), slip {s['slip']}, "
            f"{s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s"
            + (f", {s['replans']} replans" if "replans" in s else "")
        )
        for p in (outputs.mcap_path, outputs.summary_path, outputs.video_path):
            if p is not None:
                typer.echo(f"wrote {p}")


@app.command("run-trials")
def run_trials_cmd(
    config: ConfigOpt = DEFAULT_CONFIG,
    variants: VariantsOpt = None,
    starts: StartsOpt = None,
    trials: TrialsOpt = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    address: AddressOpt = None,
    seed: Annotated[
        int | None, typer.Option(min=0, help="Campaign seed, >= 0 (overrides campaign.seed).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Campaign directory. Default: config (results/paper).")
    ] = None,
    resume: ResumeOpt = True,
    dry_run: DryRunOpt = False,
    sets: SetOpt = None,
) -> None:
    """Run every (variant, start, trial) of the campaign: trials.csv, run.json and one MCAP per trial.

    Resumable: re-running the same command after Ctrl-C or a kill finishes only the missing trials. A
    directory holding a run of another config is refused (use --fresh or another --out).
    """
    with user_errors():
        check_executor(executor, address, workers)
        from branchbench.experiment.campaign import run_campaign, trial_specs
        from branchbench.io.progress import campaign_progress

        cfg = load(config, {"campaign.seed": seed, "campaign.out_dir": out}, sets)
        specs = trial_specs(
            cfg, variants=variant_list(variants), starts=int_list(starts, "--starts"), trials=trials
        )
        if dry_run:
            return print_dry_run([(cfg, cfg.campaign.out_dir, specs)], not resume, workers)
        with campaign_progress() as progress:
            summary = run_campaign(
                cfg,
                cfg.campaign.out_dir,
                specs,
                workers=workers,
                executor=executor,
                address=address,
                fresh=not resume,
                progress=progress,
            )
        record_history(summary, workers, cfg.model.cache_dir)
        typer.echo(summary.describe())
        typer.echo(f"wrote {summary.out_dir / 'trials.csv'} and {summary.out_dir / 'mcap'}/")


@app.command("sweep")
def sweep_cmd(
    sets: Annotated[
        list[str],
        typer.Option(
            "--set",
            help="KEY=V1,V2,...: a swept config key and its values (TOML values; commas inside [...] or "
            "quotes do not split), repeatable: the grid is every combination. KEY=V (one value) sets a key "
            "for every point.",
            show_default=False,
        ),
    ],
    config: ConfigOpt = DEFAULT_CONFIG,
    variants: VariantsOpt = None,
    starts: StartsOpt = None,
    trials: TrialsOpt = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    address: AddressOpt = None,
    out: Annotated[
        Path, typer.Option("--out", help="Sweep directory: sweep.json and one run directory per point.")
    ] = Path("results/sweep"),
    resume: ResumeOpt = True,
    dry_run: DryRunOpt = False,
) -> None:
    """Run a campaign at every point of a grid of config values (a parameter sweep).

    Each point is a run-trials campaign in its own directory OUT/KEY=VALUE[,KEY2=VALUE2], with the same
    executors, resume and checks; OUT/sweep.json records the sweep. `branchbench report OUT` plots it.

    E.g. branchbench sweep --config paper --set branch.youngs_modulus_pa=3.4e9,6.8e9,13.6e9 --trials 2
    """
    with user_errors():
        check_executor(executor, address, workers)
        from branchbench.config.overrides import parse_set
        from branchbench.experiment.sweep import plan_sweep, run_sweep
        from branchbench.io.progress import campaign_progress

        sweep = plan_sweep(
            load(config),
            [parse_set(s, many=True) for s in sets],
            out,
            variants=variant_list(variants),
            starts=int_list(starts, "--starts"),
            trials=trials,
        )
        if dry_run:
            from branchbench.experiment.campaign import trial_specs

            points = [(p.cfg, out / p.name, trial_specs(p.cfg, sweep.variants, sweep.starts, sweep.trials))
                      for p in sweep.points]  # fmt: skip
            return print_dry_run(points, not resume, workers)

        def on_point(i: int, point: Any, summary: Any) -> None:
            record_history(summary, workers, point.cfg.model.cache_dir)
            typer.echo(f"[{i}/{len(sweep.points)}] {point.name}: {summary.describe()}")

        summaries = run_sweep(
            sweep,
            workers=workers,
            executor=executor,
            address=address,
            fresh=not resume,
            progress=lambda i, point: campaign_progress(f"[{i}/{len(sweep.points)}] {point.name}"),
            on_point=on_point,
        )
        typer.echo(f"{sum(s.total for s in summaries)} trials in {len(summaries)} points; wrote {out}/")


@app.command("report")
def report_cmd(
    run_dir: Annotated[
        Path, typer.Argument(help="Run directory: trials.csv, run.json, mcap/*.mcap (or MCAP bags only).")
    ] = Path("results/paper"),
    out: Annotated[Path | None, typer.Option("--out", help="Report directory [default: DIR/report].")] = None,
    config: Annotated[
        str | None,
        typer.Option(
            "--config",
            "-c",
            help="Config (name or path) for goal, force bound and slip force when DIR has no run.json.",
        ),
    ] = None,
    variant: Annotated[
        str, typer.Option("--variant", help="Variant label for bags that name none (e.g. force-aware).")
    ] = "unknown",
    wrench_topic: Annotated[
        str | None,
        typer.Option(
            "--wrench-topic",
            help="WrenchStamped topic to read from bags. Default: /force_torque_sensor_broadcaster/wrench, "
            "else the bag's only WrenchStamped topic; a bag with several others is refused.",
        ),
    ] = None,
) -> None:
    """Write Table I (table.md/.csv/.tex, beside the paper's values), forces.png, peak_force.png,
    replanned_paths.png, paths.png and summary.md (the paper's claims checked against the run).

    Works on a run-trials directory or on a directory of ROS 2 MCAP bags from a real robot (see README).
    On a sweep directory (sweep.json) it writes sweep.csv, sweep.md and sweep.png: success rate (Wilson
    95 % interval), peak force and replans against each swept value, per variant.
    """
    with user_errors():
        from branchbench.report.build import build_report

        cfg = load(config) if config is not None else None
        result = build_report(run_dir, out, config=cfg, default_variant=variant, wrench_topic=wrench_topic)
        typer.echo(f"report of {result.n_trials} trials (from {result.source}) in {result.out_dir}")
        for warning in result.warnings:
            typer.echo(f"branchbench: warning: {warning}", err=True)
        for note in result.notes:
            typer.echo(f"note: {note}")
        for p in result.paths:
            typer.echo(f"wrote {p}")


config_app = typer.Typer(
    name="config",
    cls=OneLineErrors,
    rich_markup_mode=None,
    help="Show a resolved config, or copy the packaged configs out for editing.",
    no_args_is_help=True,
)
app.add_typer(config_app)


@config_app.command("show")
def config_show_cmd(config: ConfigOpt = DEFAULT_CONFIG, sets: SetOpt = None) -> None:
    """Print the config as TOML, resolved: `extends` merged, --set applied, every key (defaults too).

    The output is a complete config: `branchbench config show --set ... > my.toml` and `--config my.toml`
    give the same experiment.
    """
    with user_errors():
        from branchbench.config.toml_out import config_toml

        typer.echo(config_toml(load(config, sets=sets), config, sets or []), nl=False)


@config_app.command("init")
def config_init_cmd(
    directory: Annotated[Path, typer.Argument(help="Directory to copy into (created if absent).")],
) -> None:
    """Copy the packaged configs (paper.toml, smoke.toml, ... and foxglove-layout.json) into DIRECTORY, to
    edit and use with --config DIRECTORY/NAME.toml (their `extends` then names the copies). Refuses to
    overwrite: if any of the files is there with other content, or all of them are, nothing is copied; all
    or nothing (a copy a kill cut short is completed)."""
    with user_errors():
        from branchbench.config.packaged import copy_configs_to

        for p in copy_configs_to(directory):
            typer.echo(f"wrote {p}")


app.add_typer(cache_app)
app.add_typer(branches_app)
config_app.command("keys")(config_keys_cmd)
app.command("show")(show_cmd)
app.command("compare")(compare_cmd)


def main() -> None:
    app()
