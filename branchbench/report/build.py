"""``branchbench report``: Table I, Fig. 3-style force traces, path figures and the claims summary of a run.

Inputs, in a run directory ``DIR``:

- ``DIR/trials.csv``: one row per trial (:data:`TRIAL_COLUMNS`), written by ``run-trials``; authoritative
  for outcomes and metrics when present.
- ``DIR/mcap/<variant>-s<start>-t<trial>.mcap``: the trial logs, read only through :mod:`branchbench.log`.
- ``DIR/run.json``: the resolved config (goal, force threshold, slip force, goal radius, starts).

Without ``trials.csv`` (bags recorded on a real robot), every ``*.mcap`` under ``DIR`` is one trial and the
row is derived from the log (:func:`trial_row_from_log`): the trial's identity from the MCAP metadata record
``trial`` (keys variant, start, trial, seed) or the file name pattern, else the nearest configured start; its
outcome from an ``outcome: <outcome>`` event on ``/events``, else inferred (slip event or force collapse:
"slip"; final grasp point within the goal radius: "success"; otherwise "failure"). Without ``run.json`` the
config passed in (or the defaults, which are the paper's values) gives goal, threshold and slip force.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import BranchbenchError, InputFileError
from branchbench.io.atomic import ensure_dir, write_text
from branchbench.io.log_reader import capped, wrench_topic_choice
from branchbench.report.bags import _add_post_slip_force, find_logs, log_path, trials_from_logs
from branchbench.report.context import ReportResult, RunContext, load_context
from branchbench.report.trials_csv import load_trials_csv

# --- trials from trials.csv -----------------------------------------------------------------------


# --- trials from MCAP logs only -------------------------------------------------------------------


# --- the report -----------------------------------------------------------------------------------


def unjudged_warnings(trials: pd.DataFrame) -> list[str]:
    """One warning naming the bags that cannot be judged and why (the first few, then a count)."""
    un = trials[trials["outcome"] == "unjudged"]
    if un.empty:
        return []
    named = capped([f"{Path(r.log_path).name} ({r.unjudged_reason})" for r in un.itertuples()])
    return [
        f"{len(un)} of {len(trials)} bags cannot be judged (outcome unjudged; the claims leave them out): "
        + named
    ]


def _trials_from_csv(csv: Path, ctx: RunContext) -> tuple[pd.DataFrame, list[str], list[str]]:
    """(trials, notes, warnings) from a trials table."""
    trials = load_trials_csv(csv, ctx)
    notes, warnings = [], []
    nonfinite = trials.attrs.get("nonfinite") or {}
    if nonfinite:
        cols = capped([f"{c}: {k}" for c, k in sorted(nonfinite.items())])
        warnings.append(
            f"{csv.name} holds {sum(nonfinite.values())} NaN or Inf values ({cols}); the force claims leave "
            "out the trials whose peak is not finite"
        )
    n_logs = int((trials["log_path"] != "").sum())
    if n_logs < len(trials):
        notes.append(f"{len(trials) - n_logs} of {len(trials)} trials have no MCAP log; figures omit them.")
    bad = trials[~trials["log_problem"].isin(["", "missing"])]
    if len(bad):
        what = capped(
            [
                f"{log_path(csv.parent, r.variant, r.start, r.trial).name} ({r.log_problem})"
                for r in bad.itertuples()
            ],
            sep="; ",
        )
        warnings.append(f"skipped {len(bad)} unreadable MCAP log(s): {what}")
    return trials, notes, warnings


def _trials_from_bags(
    run_dir: Path, ctx: RunContext, default_variant: str
) -> tuple[pd.DataFrame, list[str], list[str]]:
    """(trials, notes, warnings) from the MCAP bags under ``run_dir``."""
    files = find_logs(run_dir)
    if not files:
        raise InputFileError(f"{run_dir}: neither trials.csv nor any .mcap file")
    trials, skipped = trials_from_logs(files, ctx, default_variant)
    warnings = (
        [f"skipped {len(skipped)} of {len(files)} bags: {capped(skipped, sep='; ')}"] if skipped else []
    )
    notes = []
    for topic, n in trials["wrench_topic"].value_counts().sort_index().items():
        if topic:
            notes.append(f"Force read from {topic} in {n} of {len(trials)} bags.")
    warnings += unjudged_warnings(trials)
    inferred = int((trials["outcome_source"] == "inferred").sum())
    if inferred:
        notes.append(
            f"{inferred} of {len(trials)} outcomes were inferred from the logs (no 'outcome: ...' "
            "event): slip event or force collapse -> slip, final grasp point within the goal radius "
            "-> success."
        )
    n_tool = int((trials["pose_topic"] == "tool").sum())
    if n_tool:
        notes.append(
            f"{n_tool} logs have no /grasp_pose; their grasp points are /tool_pose (tool0) plus "
            f"{ctx.grasp_offset_m:g} m along tool0 z (scene.grasp_offset_m)."
        )
    if trials["truncated"].any():
        cut = trials[trials["truncated"].astype(bool)]
        named = capped([f"{Path(r.log_path).name}: {r.damage}" for r in cut.itertuples()])
        notes.append(f"{len(cut)} logs end early or are damaged; read up to that point ({named}).")
    notes.append("compute_time_s is not in the logs and stays empty.")
    return trials, notes, warnings


def trials_of_run(
    run_dir: Path, config: ExperimentConfig | None = None, default_variant: str = "unknown"
) -> tuple[pd.DataFrame, RunContext, list[str]]:
    """(trials, context, notes and warnings) of a run directory or a folder of bags, read as
    :func:`build_report` reads them (``branchbench compare`` uses it).

    Raises:
        InputFileError: no such directory, neither trials.csv nor MCAP files, or no trials.
    """
    if not run_dir.is_dir():
        raise InputFileError(f"{run_dir}: run directory not found")
    ctx = load_context(run_dir, config)
    csv = run_dir / "trials.csv"
    if csv.is_file():
        trials, notes, warnings = _trials_from_csv(csv, ctx)
    else:
        trials, notes, warnings = _trials_from_bags(run_dir, ctx, default_variant)
    if trials.empty:
        raise InputFileError(f"{run_dir}: no trials")
    return trials, ctx, [*warnings, *notes]


def build_report(
    run_dir: str | Path,
    out_dir: str | Path | None = None,
    config: ExperimentConfig | None = None,
    default_variant: str = "unknown",
    wrench_topic: str | None = None,
) -> ReportResult:
    """Write the report of a run directory.

    Args:
        run_dir: Directory with trials.csv and/or MCAP logs (and run.json).
        out_dir: Report directory (default ``run_dir/report``); created if needed. It may be inside or
            above ``run_dir``, or ``run_dir`` itself: the report writes no ``.mcap`` and reads no output.
        config: Config used when run_dir has no run.json (e.g. for real-robot bags).
        default_variant: Variant label for logs that name none (metadata or file name).
        wrench_topic: WrenchStamped topic to read (None: the rule of
            :func:`branchbench.io.log_reader.read_log`).

    Returns:
        What was written.

    Raises:
        InputFileError: no run directory, neither trials.csv nor MCAP files, or malformed inputs.
        AmbiguousInputError: a bag with several wrench topics and no ``wrench_topic``.
        OutputPathError: the report directory or a file in it cannot be written safely.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputFileError(f"{run_dir}: run directory not found")
    if (run_dir / "sweep.json").exists() or (run_dir / "sweep.json").is_symlink():
        from branchbench.report.sweep_report import build_sweep_report

        return build_sweep_report(run_dir, out_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "report"
    ensure_dir(out, follow_symlink=out_dir is not None, what="report directory")
    ctx = load_context(run_dir, config)
    with wrench_topic_choice(wrench_topic):
        csv = run_dir / "trials.csv"
        if csv.is_file():
            trials, notes, warnings = _trials_from_csv(csv, ctx)
            source = "trials.csv"
        else:
            trials, notes, warnings = _trials_from_bags(run_dir, ctx, default_variant)
            source = "mcap"
        if trials.empty:
            raise InputFileError(f"{run_dir}: no trials to report")
        trials = _add_post_slip_force(trials)
        if ctx.source != "run.json":
            notes.append(f"No run.json: goal, threshold and slip force come from the {ctx.source} config.")
        paths = _write_report(trials, ctx, out, source, [*warnings, *notes], f"{run_dir} ({source})")
    return ReportResult(out, tuple(paths), len(trials), source, tuple(notes), tuple(warnings))


def _write_report(
    trials: pd.DataFrame, ctx: RunContext, out: Path, source: str, notes: list[str], where: str
) -> list[Path]:
    """Write the tables, figures and summary.md into ``out``; returns the paths written."""
    from branchbench.report import claims, summary, table_i
    from branchbench.report import figures as report_figures

    paths: list[Path] = []
    table = table_i.table_i(trials, ctx.goal_m)
    paths += table_i.write_tables(table, out)
    if source == "mcap":
        derived = out / "trials_derived.csv"
        write_text(derived, trials.to_csv(index=False, float_format="%.6g"))
        paths.append(derived)
    try:
        # An unjudged bag's trace is not drawn: its readings are what could not be judged (NaN, Inf).
        judged_logs = trials.assign(log_path=trials["log_path"].where(trials["outcome"] != "unjudged", ""))
        paths += report_figures.write_figures(judged_logs, ctx, out)
    except (OSError, ValueError) as err:
        raise BranchbenchError(f"{out}: writing figures failed: {err}") from None
    cfg = ctx.config
    one_rod = cfg is not None and cfg.branch.file is None and cfg.branch.family is None
    if cfg is not None and one_rod and source == "trials.csv" and (trials["log_path"] != "").any():
        # A branch file's branch is not the config's rod that figure models: its trials carry the planners'
        # model error themselves (model_error_* columns)
        from branchbench.report.model_vs_sim import model_vs_sim_figure

        paths.append(model_vs_sim_figure(trials, cfg, out / "model_vs_sim.png"))
    paths += _orchard_outputs(trials, ctx, out)
    checks = claims.check_claims(trials, ctx.threshold_n, ctx.slip_force_n, ctx.threshold_mode)
    info = {
        "source": where,
        "config": ctx.source,
        "goal": "[" + ", ".join(f"{v:.3g}" for v in ctx.goal_m) + "] m"
        if ctx.config is None or ctx.config.campaign.goal_rule == "fixed"
        else f"one per branch ({ctx.config.campaign.goal_rule} rule, README)",
        "force bound": f"{ctx.threshold_n:g} N ({ctx.threshold_mode})",
        "slip force": f"{ctx.slip_force_n:g} N",
        "load the bound tests": ctx.load_basis or "not known (no config)",
        **ctx.info,
    }
    summary_path = out / "summary.md"
    jitter = ctx.config.campaign.youngs_modulus_jitter if ctx.config is not None else 0.0
    comparison = summary.comparison_markdown(trials, ctx.threshold_n, ctx.threshold_mode, jitter)
    write_text(summary_path, summary.summary_markdown(checks, trials, info, notes, comparison))
    paths.append(summary_path)
    return paths


def _orchard_outputs(trials: pd.DataFrame, ctx: RunContext, out: Path) -> list[Path]:
    """orchard.md, orchard.json and the orchard figures when the run's config names a family of branch
    files (``branch.family``); nothing otherwise."""
    if ctx.config is None:
        return []
    from branchbench.config.family import family_files

    files = family_files(ctx.config)
    if not files:
        return []
    from branchbench.report.orchard import orchard_report, write_orchard
    from branchbench.report.orchard_figures import write_orchard_figures

    report = orchard_report(trials, ctx.config, files)
    paths = write_orchard(report, out)
    try:
        paths += write_orchard_figures(trials, report, out)
    except (OSError, ValueError) as err:
        raise BranchbenchError(f"{out}: writing the orchard figures failed: {err}") from None
    return paths
