"""Command line: parse, load config, call the core, map errors to exit codes. Typer only.

Every command takes ``--config`` (default ``configs/paper.toml``); its other flags override the config.
A :class:`~branchbench.errors.BranchbenchError` becomes one line on stderr and its exit code.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from branchbench.config import DEFAULT_CONFIG, ExperimentConfig, load_config, with_overrides
from branchbench.errors import BranchbenchError, ConfigError

app = typer.Typer(
    name="branchbench",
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


@contextmanager
def phase_progress() -> Iterator[Callable[[str, int, int], None]]:
    """A progress bar (on stderr) driven by ``callback(phase, done, total)``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    tasks: dict[str, Any] = {}

    def update(phase: str, done: int, total: int) -> None:
        if phase not in tasks:
            tasks[phase] = bar.add_task(phase, total=total)
        bar.update(tasks[phase], completed=done, total=total)

    with bar:
        yield update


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
) -> None:
    """Classify random grasp end-points into safe / caution / risky zones (paper Fig. 4).

    Writes safety_map.csv (x, z [m], zone, energy_over_EI [1/m], fx/fz_over_EI [1/m^2], solve_ms),
    safety_map.png, branch_shapes.png (Fig. 2a), dense_map.npz (the lookup map over r/L, z/L, cached
    under model.cache_dir) and safety_map.json (config, seed, versions).
    """
    from branchbench.report_safety_map import write_safety_map_outputs

    with user_errors():
        cfg = load(
            config,
            {"safety_map.samples": samples, "safety_map.seed": seed, "safety_map.out_dir": out},
        )
        with phase_progress() as progress:
            paths = write_safety_map_outputs(cfg, cfg.safety_map.out_dir, progress)
        for p in paths:
            typer.echo(f"wrote {p}")


def _plan_point(
    text: str, what: str, choices: list[tuple[float, float, float]] | None
) -> tuple[list[float], int | None]:
    """``i`` (1-based into ``choices``) or ``x,y,z`` [m] -> (point, index or None)."""
    from branchbench.errors import ConfigError

    parts = [t.strip() for t in text.split(",")]
    try:
        if len(parts) == 1 and choices is not None:
            i = int(parts[0])
            if not 1 <= i <= len(choices):
                raise ConfigError(f"--{what}: index {i} out of range 1..{len(choices)} (campaign.starts_m)")
            return list(choices[i - 1]), i
        if len(parts) == 3:
            return [float(t) for t in parts], None
    except ValueError:
        pass
    hint = f"an index 1..{len(choices)} or " if choices is not None else ""
    raise ConfigError(f"--{what}: expected {hint}x,y,z in metres, got {text!r}")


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
        str | None, typer.Option("--variant", help="baseline | informed | force-aware (default: config).")
    ] = None,
    seed: SeedOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Waypoint JSON to write.")] = Path(
        "results/plan/plan.json"
    ),
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Figure to write (default: OUT with suffix .png).")
    ] = None,
) -> None:
    """Plan the grasp point from a start to the goal region with constrained RRT* (paper Alg. 1) and write
    the waypoint file and a Fig. 5a-like figure (path, gripper frames, tree, goal region, reach sphere).

    The seed defaults to campaign.seed. No path within the budget: exit code 4, no file written.
    """
    import numpy as np

    from branchbench.plan_figure import plan_figure
    from branchbench.plan_file import PlanFile, save_plan
    from branchbench.rig import TrialRig

    with user_errors():
        cfg = load(config, {"planner.variant": variant})
        p_start, start_index = _plan_point(start, "start", list(cfg.campaign.starts_m))
        if goal is not None:  # the goal orientation and the camera follow the goal
            cfg = with_overrides(cfg, {"campaign.goal_m": _plan_point(goal, "goal", None)[0]})
        c = cfg.campaign
        seed_used = c.seed if seed is None else seed
        rig = TrialRig(cfg)
        start_task = rig.start_task(start_index, None if start_index else np.array(p_start))
        planner = rig.planner(cfg.planner.variant, start_task)
        result = planner.plan(
            p_start,
            start_task.rest.quat_start_xyzw,
            np.random.default_rng(seed_used),
            quat_goal_xyzw=start_task.quat_goal_xyzw,
        )
        pc = cfg.planner
        meta = {
            **result.meta(),
            "seed": seed_used,
            "start_index": start_index,
            "branch_base": list(cfg.scene.branch_base_in_base_m),
            "grasp_arc_length": cfg.branch.grasp_arc_length_m,
            "refine_iterations": pc.refine_iterations,
            "refine_time_s": pc.refine_time_s,
            "max_iterations": pc.max_iterations,
            "config_digest": cfg.digest(),
        }
        out.parent.mkdir(parents=True, exist_ok=True)
        pf = PlanFile(
            frame="base_link",
            variant=result.variant,
            p_grasp_in_base=result.p_grasp_in_base,
            quat_xyzw=result.quat_xyzw,
            meta=meta,
        )
        save_plan(out, pf)
        fig_path = plot if plot is not None else out.with_suffix(".png")
        fig_path.parent.mkdir(parents=True, exist_ok=True)
        zone_aware = result.variant != "baseline"
        plan_figure(
            result,
            fig_path,
            branch_base_in_base_m=cfg.scene.branch_base_in_base_m if zone_aware else None,
            grasp_arc_length_m=cfg.branch.grasp_arc_length_m if zone_aware else None,
            workspace_min_m=pc.workspace_min_m,
            workspace_max_m=pc.workspace_max_m,
        )
        typer.echo(
            f"{result.variant}: {len(result.p_grasp_in_base)} waypoints, path {result.length_m:.3f} m, "
            f"goal offset {result.goal_offset_m:.3f} m, {result.iterations} iterations, "
            f"{result.nodes} nodes, {1e3 * result.wall_time_s:.1f} ms"
        )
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
) -> None:
    """Follow a plan in the MuJoCo UR5 + branch scene: open loop, or closed loop with --replan.

    Settles at the start (rod in the model's shape, grasp on, sensor tared), follows the waypoints and stops
    at the end, on slip or at campaign.time_limit_s. Writes OUT/trial.mcap (ROS 2 messages) and
    OUT/summary.json (outcome, goal offset, peak force per axis and norm, slip, sim and wall time, steps).
    """
    from branchbench.execute import execute_closed_loop, execute_plan
    from branchbench.plan_file import load_plan

    with user_errors():
        cfg = load(config)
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


def _int_list(text: str | None, name: str) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ConfigError(f"{name}: expected comma-separated integers, got {text!r}") from None


@app.command("run-trials")
def run_trials_cmd(
    config: ConfigOpt = DEFAULT_CONFIG,
    variants: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated planner variants: baseline,informed,force-aware. Default: config."
        ),
    ] = None,
    starts: Annotated[
        str | None,
        typer.Option(help="Comma-separated 1-based start indices (campaign.starts_m). Default: all."),
    ] = None,
    trials: Annotated[int | None, typer.Option(min=1, help="Trials per start. Default: config (10).")] = None,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Worker processes. Default: the number of cores.")
    ] = None,
    executor: Annotated[
        str, typer.Option(help="'local' (process pool) or 'dask' (dask.distributed; optional extra).")
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(help="Dask scheduler address, e.g. tcp://HOST:8786. Default: a LocalCluster."),
    ] = None,
    seed: Annotated[int | None, typer.Option(help="Campaign seed (overrides campaign.seed).")] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Campaign directory. Default: config (results/paper).")
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume/--fresh",
            help="--resume (default) runs only the trials missing from DIR/trials.csv; --fresh deletes the "
            "directory's trials, MCAPs and run.json first.",
        ),
    ] = True,
) -> None:
    """Run every (variant, start, trial) of the campaign: trials.csv, run.json and one MCAP per trial.

    Resumable: re-running the same command after Ctrl-C or a kill finishes only the missing trials. A
    directory holding a run of another config is refused (use --fresh or another --out).
    """
    from branchbench.campaign import run_campaign, trial_specs

    with user_errors():
        if executor not in ("local", "dask"):
            raise ConfigError(f"--executor: {executor!r} is not one of: local, dask")
        cfg = load(config, {"campaign.seed": seed, "campaign.out_dir": out})
        specs = trial_specs(
            cfg,
            variants=[v.strip() for v in variants.split(",")] if variants else None,
            starts=_int_list(starts, "--starts"),
            trials=trials,
        )
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        bar = Progress(
            TextColumn("trials"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[succ]}"),
            console=Console(stderr=True),
        )
        with bar:
            task = bar.add_task("trials", total=len(specs), succ="")

            def progress(done: int, total: int, succ: dict[str, int], done_v: dict[str, int]) -> None:
                text = "  ".join(f"{v}: {succ.get(v, 0)}/{n} ok" for v, n in sorted(done_v.items()))
                bar.update(task, completed=done, total=total, succ=text)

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
        counts = ", ".join(f"{k} {v}" for k, v in summary.outcomes.items() if v)
        typer.echo(
            f"{summary.total} trials ({summary.skipped} already done, {summary.ran} run) in "
            f"{summary.wall_time_s:.1f} s: {counts}"
        )
        typer.echo(f"wrote {summary.out_dir / 'trials.csv'} and {summary.out_dir / 'mcap'}/")


@app.command("report")
def report_cmd(
    run_dir: Annotated[
        Path, typer.Argument(help="Run directory: trials.csv, run.json, mcap/*.mcap (or MCAP bags only).")
    ] = Path("results/paper"),
    out: Annotated[Path | None, typer.Option("--out", help="Report directory [default: DIR/report].")] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Config for goal, force bound and slip force when DIR has no run.json."
        ),
    ] = None,
    variant: Annotated[
        str, typer.Option("--variant", help="Variant label for bags that name none (e.g. force-aware).")
    ] = "unknown",
) -> None:
    """Write Table I (table.md/.csv/.tex, beside the paper's values), forces.png, peak_force.png,
    replanned_paths.png, paths.png and summary.md (the paper's claims checked against the run).

    Works on a run-trials directory or on a directory of ROS 2 MCAP bags from a real robot (see README).
    """
    from branchbench.report import build_report

    with user_errors():
        cfg = load(config) if config is not None else None
        result = build_report(run_dir, out, config=cfg, default_variant=variant)
        typer.echo(f"report of {result.n_trials} trials (from {result.source}) in {result.out_dir}")
        for note in result.notes:
            typer.echo(f"note: {note}")
        for p in result.paths:
            typer.echo(f"wrote {p}")


def main() -> None:
    app()
