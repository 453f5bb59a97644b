"""`branchbench show --video`: a run's trial replayed in the simulation and rendered (needs a headless GL,
as tests/test_video.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from bad_input_helpers import assert_one_line, invoke, smoke_config, tree_state
from PIL import Image

from branchbench.report.trial_replay import REPLAY_RTOL, _differences

KEY = "force-aware-s1-t1"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-trial smoke campaign of the force-aware planner (its MCAP, trials.csv and run.json)."""
    tmp = tmp_path_factory.mktemp("showvideo")
    cfg = smoke_config(tmp)
    out = tmp / "run"
    res = invoke(
        "run-trials", "--config", cfg, "--variants", "force-aware", "--starts", "1", "--trials", "1",
        "--out", out,
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return out


def test_a_trial_is_replayed_as_recorded_and_rendered(
    run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("BRANCHBENCH_CACHE_DIR", str(run.parent / "cache"))  # the campaign's maps
    video = tmp_path / "trial.gif"
    res = invoke("show", run, KEY, "--out", tmp_path / "trial.png", "--video", video)
    assert res.exit_code == 0, res.output
    assert "warning" not in res.output  # the replay's row is the recorded one (decisions and numbers)
    assert f"wrote {video}" in res.output and (tmp_path / "trial.png").is_file()
    with Image.open(video) as gif:
        n = gif.n_frames
        first = np.asarray(gif.convert("RGB"))
        gif.seek(n - 1)
        last = np.asarray(gif.convert("RGB"))
    assert n > 25  # at least a second of the trial at 25 frames per second
    assert (first != last).any(axis=-1).mean() > 0.001  # the arm and the branch moved


def test_a_bag_without_its_run_is_refused_before_anything_is_written(run: Path, tmp_path: Path) -> None:
    bag = tmp_path / "robot.mcap"
    shutil.copyfile(run / "mcap" / f"{KEY}.mcap", bag)
    before = tree_state(tmp_path)
    res = invoke("show", bag, "--out", tmp_path / "bag.png", "--video", tmp_path / "bag.gif")
    assert_one_line(res, 2, "--video replays a simulated trial", "a robot's bag has no scene")
    assert tree_state(tmp_path) == before


@pytest.mark.parametrize("name, needle", [("trial.avi", "unknown video format '.avi'"), ("no/t.gif", "no")])
def test_a_bad_video_path_is_refused_before_the_replay(
    run: Path, tmp_path: Path, name: str, needle: str
) -> None:
    res = invoke("show", run, KEY, "--out", tmp_path / "t.png", "--video", tmp_path / name)
    assert_one_line(res, 2, needle)
    assert not (tmp_path / "t.png").exists()


def test_a_trial_without_a_row_cannot_be_replayed(run: Path, tmp_path: Path) -> None:
    copy = tmp_path / "run"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(".branchbench.lock"))
    (copy / "trials.csv").write_text((copy / "trials.csv").read_text().splitlines()[0] + "\n")
    res = invoke("show", copy, KEY, "--video", tmp_path / "v.gif")
    assert_one_line(res, 2, f"no row for {KEY}")


def test_differences_name_decisions_exactly_and_numbers_beyond_the_tolerance() -> None:
    recorded = {"outcome": "success", "replans": 3, "route_changes": 0, "peak_force_norm_n": 40.0}
    same = {**recorded, "peak_force_norm_n": 40.0 * (1 + 0.1 * REPLAY_RTOL), "path_length_m": 0.3}
    assert _differences(recorded, same) == ()
    other = {**recorded, "replans": 4, "peak_force_norm_n": 40.0 * (1 + 10 * REPLAY_RTOL)}
    diffs = _differences(recorded, other)
    assert len(diffs) == 2 and diffs[0] == "replans: 3 -> 4" and diffs[1].startswith("peak_force_norm_n")
