"""Experiment config: the shipped files load, bad files fail with one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from branchbench.config import ExperimentConfig, load_config, with_overrides
from branchbench.errors import ConfigError

PAPER = Path("configs/paper.toml")


def test_paper_config_holds_the_paper_setup() -> None:
    cfg = load_config(PAPER)
    c = cfg.campaign
    assert c.goal_m == (0.45, -0.43, 0.36)
    assert c.starts_m == [
        (0.66, 0.046, 0.52),
        (0.65, 0.07, 0.62),
        (0.81, -0.007, 0.4),
        (0.63, 0.12, 0.58),
        (0.62, 0.15, 0.43),
    ]
    assert c.trials_per_start == 10 and c.time_limit_s == 400.0
    assert cfg.planner.goal_radius_m == 0.05 and cfg.sensing.threshold_n == 40.0
    assert cfg.safety_map.samples == 200
    assert cfg.planner.refine_iterations == 0  # the paper's code returns the first solution


def test_smoke_config_loads() -> None:
    cfg = load_config("configs/smoke.toml")
    assert len(cfg.campaign.starts_m) == 2 and cfg.campaign.trials_per_start == 2


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[branch\nradius_m = 1", "TOML syntax error"),
        ("[branch]\nradius_mm = 0.01\n", "branch.radius_mm: unknown key"),
        ("[branch]\nradius_m = 'thick'\n", "branch.radius_m"),
        (
            "[branch]\ngrasp_arc_length_m = -1.0\n",
            "branch.grasp_arc_length_m: Input should be greater than 0",
        ),
        ("[planner]\nvariant = 'magic'\n", "planner.variant"),
        ("[campaign]\ngoal_m = [0.1, 0.2]\n", "campaign.goal_m"),
        ("[campaign]\nstart_quat_xyzw = [0, 0, 0, 2]\n", "unit quaternion"),
        ("[planner]\nworkspace_min_m = [1, 0, 0]\nworkspace_max_m = [0, 1, 1]\n", "workspace_min_m"),
        ("[nonsense]\nx = 1\n", "nonsense: unknown key"),
    ],
)
def test_bad_files_name_file_field_and_problem(tmp_path: Path, text: str, fragment: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_config(p)
    msg = str(err.value)
    assert msg.startswith(str(p)) and fragment in msg and "\n" not in msg
    assert err.value.exit_code == 2


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.toml")


def test_overrides_revalidate_and_skip_none() -> None:
    cfg = load_config(PAPER)
    new = with_overrides(cfg, {"planner.variant": "baseline", "planner.step_m": None})
    assert new.planner.variant == "baseline" and new.planner.step_m == cfg.planner.step_m
    with pytest.raises(ConfigError, match="planner.step_m"):
        with_overrides(cfg, {"planner.step_m": -1.0})


def test_digest_is_stable_and_sensitive() -> None:
    a, b = ExperimentConfig(), ExperimentConfig()
    assert a.digest() == b.digest()
    assert a.digest() != with_overrides(a, {"campaign.seed": 1}).digest()


def test_extends_merges_over_the_parent(tmp_path: Path) -> None:
    (tmp_path / "base.toml").write_text("[branch]\nradius_m = 0.004\nsegments = 12\n")
    child = _write(tmp_path, 'extends = "base.toml"\n[branch]\nsegments = 8\n')
    cfg = load_config(child)
    assert cfg.branch.radius_m == 0.004 and cfg.branch.segments == 8


def test_extends_errors(tmp_path: Path) -> None:
    p = _write(tmp_path, 'extends = "nope.toml"\n')
    with pytest.raises(ConfigError, match="not found"):
        load_config(p)
    loop = tmp_path / "loop.toml"
    loop.write_text('extends = "loop.toml"\n')
    with pytest.raises(ConfigError, match="circular"):
        load_config(loop)


def test_smoke_extends_paper() -> None:
    paper, smoke = load_config(PAPER), load_config("configs/smoke.toml")
    assert smoke.branch.youngs_modulus_pa == paper.branch.youngs_modulus_pa
    assert smoke.campaign.goal_m == paper.campaign.goal_m


def test_stiff_variation_extends_paper() -> None:
    paper, stiff = load_config(PAPER), load_config("configs/stiff.toml")
    assert stiff.branch.youngs_modulus_pa > paper.branch.youngs_modulus_pa
    assert stiff.campaign.starts_m == paper.campaign.starts_m and stiff.campaign.youngs_modulus_jitter > 0
    assert str(stiff.campaign.out_dir) != str(paper.campaign.out_dir)
