"""configs/orchard.toml at small size (issue 19, item 7): a campaign across a family of branch files runs
from the packaged config, each branch its own start with its own goal, and its report has the orchard
tables. The full campaign is results/orchard (scripts/reproduce.sh)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.family import family_files
from branchbench.config.load import load_config
from branchbench.config.overrides import apply_sets, parse_set
from branchbench.experiment import family_rig
from branchbench.experiment.rig import TrialRig

#: The smoke config's model and map sizes, so that the small campaign builds its maps in seconds.
SMALL = [
    "model.fourier_order=3",
    "model.quadrature_points=32",
    "model.curve_points=32",
    "model.dense_r_cells=21",
    "model.dense_z_cells=41",
    "safety_map.samples=40",
    "planner.max_iterations=3000",
    "campaign.max_replans=3",
    "campaign.goal_oracle=false",
    "branch.segments=20",
]


def _sets(family: Path, out: Path) -> list[str]:
    sets = [*SMALL, f'branch.family="{family}"', f'model.cache_dir="{out / "cache"}"']
    return [a for s in sets for a in ("--set", s)]


@pytest.fixture(scope="module")
def family(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("family") / "fam"
    result = CliRunner().invoke(app, ["branches", "generate", "--n", "2", "--seed", "5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_orchard_config_is_the_shipped_family() -> None:
    cfg = load_config("orchard")
    files = family_files(cfg)
    assert len(files) >= 30 and [f.name for f in files] == sorted(f.name for f in files)
    assert cfg.campaign.goal_rule == "deflect" and cfg.branch.family == "orchard"


@pytest.fixture(scope="module")
def local_run(family: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small orchard campaign, baseline and predictive, one local worker."""
    out = tmp_path_factory.mktemp("local") / "run"
    args = ["run-trials", "--config", "orchard", "--trials", "1", "--variants", "baseline,predictive"]
    result = CliRunner().invoke(app, [*args, "--out", str(out), "--workers", "1", *_sets(family, out)])
    assert result.exit_code == 0, result.output
    return out


def test_orchard_smoke_campaign_and_report(local_run: Path, tmp_path: Path) -> None:
    out = local_run
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert sorted((r["variant"], r["start"]) for r in rows) == [
        ("baseline", "1"),
        ("baseline", "2"),
        ("predictive", "1"),
        ("predictive", "2"),
    ]
    by = {(r["variant"], r["start"]): r for r in rows}
    for s in ("1", "2"):  # paired: one seed, one start (the branch's settled grasp point) per branch
        assert by[("baseline", s)]["seed"] == by[("predictive", s)]["seed"]
        assert by[("baseline", s)]["start_x"] == by[("predictive", s)]["start_x"]
    starts = {tuple(float(by[("baseline", s)][k]) for k in ("start_x", "start_y", "start_z")) for s in "12"}
    assert len(starts) == 2  # two branches, two starts
    for r in rows:
        assert r["outcome"] != "error", r["reason"]
        d = float(r["euclidean_distance_m"])
        assert 0.05 < d <= 0.6 + 1e-9  # the deflection goal: at most the drawn distance and its pull-back
    report = CliRunner().invoke(app, ["report", str(out), "--out", str(tmp_path / "report")])
    assert report.exit_code == 0, report.output
    data = json.loads((tmp_path / "report" / "orchard.json").read_text())
    assert np.isfinite(len(data))
    assert (tmp_path / "report" / "orchard.md").read_text().count("|") > 10


def test_a_family_sweep_on_dask_gives_the_local_rows(family: Path, local_run: Path, tmp_path: Path) -> None:
    """A sweep over a family, run on a Dask LocalCluster (which ships every branch's prebuilt maps): its
    point at the config's own bound gives the local campaign's rows exactly (timing columns aside)."""
    pytest.importorskip("distributed")
    out = tmp_path / "sweep"
    args = ["sweep", "--config", "orchard", "--variants", "baseline", "--starts", "1", "--trials", "1"]
    args += ["--executor", "dask", "--workers", "1", "--out", str(out), "--set", "sensing.threshold_n=40,45"]
    result = CliRunner().invoke(app, [*args, *_sets(family, out)])
    assert result.exit_code == 0, result.output
    timing = ["compute_time_s", "planning_time_s", "trial_time_s"]
    ref = pd.read_csv(local_run / "trials.csv").drop(columns=timing)
    ref = ref[(ref.variant == "baseline") & (ref.start == 1)].reset_index(drop=True)
    point = pd.read_csv(out / "sensing.threshold_n=40" / "trials.csv").drop(columns=timing)
    pd.testing.assert_frame_equal(point, ref, check_dtype=False)
    assert len(pd.read_csv(out / "sensing.threshold_n=45" / "trials.csv")) == 1


def test_prebuild_builds_only_the_branches_asked_for(
    family: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Dask ships the maps of the branches its trials run on: prebuilding start 2 builds branch 2's rig
    only (the maps themselves are shared when the model's settings are: one key for the whole family)."""
    sets = [*SMALL, f'branch.family="{family}"', f'model.cache_dir="{tmp_path / "cache"}"']
    cfg = apply_sets(load_config("orchard"), [parse_set(s) for s in sets])
    built: list[Path] = []

    def record(r: TrialRig) -> list[str]:
        built.append(Path(str(r.cfg.branch.file)))
        return ["k"]

    monkeypatch.setattr(family_rig, "prebuild_dense_maps", record)
    rig = family_rig.FamilyRig(cfg, ("informed",))
    assert rig.prebuild([2, 2]) == ["k"]
    assert built == [family_files(cfg)[1]]
    rig.prebuild()
    assert built[1:] == list(family_files(cfg))
