"""The per-trial metrics of issue 19, item 5, on one smoke trial: the planners' wrist-force model against the
simulated force (branchbench.experiment.model_error), and the rod's deformation energy in the row; and a
trials.csv written before them (branchbench.report.trials_csv)."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import InputFileError
from branchbench.experiment.model_error import held_samples, model_error
from branchbench.experiment.rig import TrialRig
from branchbench.experiment.trial_result import METRIC_COLUMNS, TrialResult
from branchbench.experiment.trial_spec import TrialSpec, trial_seed
from branchbench.model.force_model import WristForceModel
from branchbench.report.context import RunContext
from branchbench.report.trials_csv import load_trials_csv
from branchbench.sim.results import FollowResult


@pytest.fixture(scope="module")
def trial(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[TrialRig, TrialResult, list[FollowResult]]:
    """One baseline trial from smoke start 1 (the paper's setup: compiled at rest in the start's shape,
    clamped, the planners' EI the simulation's): it reaches the goal without a force stop. The rig also
    builds the predictive planner, as the campaign does: its scan of the rest shape makes the start kit's
    wrist model rest-aware (without a variant that scans, the kit's model is the paper's straight one)."""
    cfg = load_config("configs/smoke.toml")
    cfg = with_overrides(cfg, {"model.cache_dir": str(tmp_path_factory.mktemp("cache"))})
    rig = TrialRig(cfg, variant_names=("baseline", "predictive"))
    spec = TrialSpec("baseline", 1, 1, trial_seed(cfg.campaign.seed, 1, 1))
    result, follows, _ = rig.run_detailed(spec)
    return rig, result, follows


def test_the_twin_model_is_close_and_a_wrong_one_is_not(
    trial: tuple[TrialRig, TrialResult, list[FollowResult]],
) -> None:
    """The planners' model of the smoke branch (rest-aware, clamped, the right EI) errs by the planar
    model's reduction (no torsion, Fourier order 3): 8 % of the median force measured; 30 % is asserted,
    which a sign or frame error (~ 200 %) or a stiffness off by 2 (~ 100 %) would pass. With EI doubled
    the error must grow: twice the predicted force is as far from the simulated one as the force itself."""
    rig, result, follows = trial
    assert result.outcome == "success", result.reason
    assert result.model_error_median_n <= result.model_error_p90_n
    assert 0.0 < result.model_error_median_pct < 30.0
    wrist = rig.kit(rig.task.start(1)).wrist_model
    EI = rig.cfg.branch.bending_stiffness_n_m2
    right, wrong = model_error(follows, wrist, EI), model_error(follows, wrist, 2.0 * EI)
    assert right.median_n == pytest.approx(
        result.model_error_median_n, rel=1e-12
    )  # the row's, after the trial
    assert wrong.median_n > 3.0 * right.median_n
    assert wrong.median_pct > 60.0
    straight = WristForceModel(wrist.model, wrist.base, wrist.length_m, clamped=wrist.clamped)
    assert model_error(follows, straight, EI).median_n > 3.0 * right.median_n  # the paper's: rest unknown


def test_samples_after_a_slip_are_left_out(trial: tuple[TrialRig, TrialResult, list[FollowResult]]) -> None:
    """After a slip the gripper holds nothing: only the ``held_samples`` of each follow are scored."""
    _, _, follows = trial
    cut = dataclasses.replace(follows[0], held_samples=3)
    p, q, f = held_samples([cut, *follows[1:]])
    n = 3 + sum(r.held_samples for r in follows[1:])
    assert p.shape == (n, 3) and q.shape == (n, 4) and f.shape == (n, 3)
    assert all(r.held_samples == len(r.force_t_s) for r in follows)  # no slip in this trial


def test_deformation_energy_columns(trial: tuple[TrialRig, TrialResult, list[FollowResult]]) -> None:
    """Compiled at rest in the start's shape, the settled start stores only the gravity sag's energy
    (0.1 mJ measured, against J at the goal); the peak bounds the start and the end, and is the largest
    sample along the path."""
    _, result, follows = trial
    start, peak, final = (
        result.start_deformation_energy_j,
        result.peak_deformation_energy_j,
        result.final_deformation_energy_j,
    )
    assert 0.0 <= start < 0.01 * final
    assert start <= peak and final <= peak
    assert peak == max(start, final, *(float(r.deformation_energy_j.max()) for r in follows))
    assert follows[0].deformation_energy_j[0] == pytest.approx(start, rel=1e-12)  # first sample: the start
    assert math.isfinite(final)


def _old_table(tmp_path: Path, text_of: dict[str, str] | None = None) -> Path:
    """A trials.csv of one committed paper row, written before the metrics columns (or with some set)."""
    with (Path(__file__).parents[1] / "results" / "paper" / "trials.csv").open(newline="") as f:
        reader = csv.DictReader(f)
        row = next(reader)
        columns = [c for c in reader.fieldnames or () if c not in METRIC_COLUMNS]
    row = {c: row[c] for c in columns} | (text_of or {})
    path = tmp_path / "trials.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(row))
        writer.writeheader()
        writer.writerow(row)
    return path


def test_a_table_without_the_metrics_reads_them_as_nan(tmp_path: Path) -> None:
    """A trials.csv written before these columns still loads, with NaN in each; present, they must be
    numbers (everything else stays as strict as before)."""
    ctx = RunContext(np.zeros(3), 0.03, 35.0, "per_axis", 60.0, np.zeros((1, 3)))
    df = load_trials_csv(_old_table(tmp_path), ctx)
    assert all(df[c].isna().all() for c in METRIC_COLUMNS)
    assert (
        load_trials_csv(_old_table(tmp_path, {"model_error_p90_n": "2.5"}), ctx)["model_error_p90_n"][0]
        == 2.5
    )
    with pytest.raises(InputFileError, match="model_error_p90_n is 'lots', not a number"):
        load_trials_csv(_old_table(tmp_path, {"model_error_p90_n": "lots"}), ctx)
