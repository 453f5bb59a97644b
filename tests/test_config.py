"""Experiment config: the shipped files load, bad files fail with one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import PATH_FIELDS, apply_sets, parse_set, split_values, with_overrides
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


# --- packaged configs, names and extends --------------------------------------------------------------


def test_a_name_is_the_packaged_config_and_a_path_is_a_file(tmp_path: Path, monkeypatch) -> None:
    """`paper` is the packaged config wherever the command runs; `paper.toml` is a file of that name."""
    repo_paper = PAPER.resolve()
    monkeypatch.chdir(tmp_path)
    assert load_config("paper").digest() == load_config(repo_paper).digest()
    assert load_config().digest() == load_config("paper").digest()  # the default
    with pytest.raises(ConfigError, match="paper.toml: config file not found"):
        load_config("paper.toml")  # a path in the working directory, which has none
    (tmp_path / "paper.toml").write_text("[branch]\nradius_m = 0.004\n")
    assert load_config("paper.toml").branch.radius_m == 0.004


def test_unknown_name_lists_the_packaged_configs() -> None:
    with pytest.raises(
        ConfigError,
        match=r"nope: no packaged config .*packaged: orchard, paper, preloaded, smoke, stiff, "
        r"unknown-stiffness",
    ):
        load_config("nope")


def test_packaged_configs_extend_their_siblings() -> None:
    """smoke.toml says `extends = "paper.toml"`: in the package that is the packaged paper.toml."""
    for name in ("smoke", "stiff", "preloaded", "unknown-stiffness"):
        assert load_config(name).digest() == load_config(f"configs/{name}.toml").digest()


def test_a_file_outside_extends_a_packaged_config_by_name(tmp_path: Path) -> None:
    child = tmp_path / "mine.toml"
    child.write_text('extends = "smoke"\n[branch]\nyoungs_modulus_pa = 4.8e9\n')
    cfg = load_config(child)
    assert cfg.branch.youngs_modulus_pa == 4.8e9
    assert cfg.campaign.trials_per_start == load_config("smoke").campaign.trials_per_start
    child.write_text('extends = "smoky"\n')
    with pytest.raises(ConfigError, match=r"mine.toml: extends: smoky: no packaged config"):
        load_config(child)


# --- the path rule ----------------------------------------------------------------------------------


def test_paths_in_a_config_are_relative_to_the_working_directory(tmp_path: Path, monkeypatch) -> None:
    """Every Path field is kept as written and means the same as --out: relative to where the command
    runs, whichever directory the config file is in (and for a packaged config)."""
    assert set(PATH_FIELDS) == {"branch.file", "model.cache_dir", "safety_map.out_dir", "campaign.out_dir"}
    sub = tmp_path / "deep" / "configs"
    sub.mkdir(parents=True)
    body = '[branch]\nfile = "b"\n[model]\ncache_dir = "c"\n'
    body += '[safety_map]\nout_dir = "s"\n[campaign]\nout_dir = "o"\n'
    (sub / "x.toml").write_text(body)
    monkeypatch.chdir(tmp_path)
    cfg = load_config("deep/configs/x.toml")
    for key in PATH_FIELDS:
        section, name = key.split(".")
        value = getattr(getattr(cfg, section), name)
        assert not value.is_absolute() and value.resolve().parent == tmp_path, key
    assert load_config("paper").campaign.out_dir == Path("results/paper")


# --- --set ------------------------------------------------------------------------------------------


def test_set_parses_toml_values_and_bare_words() -> None:
    cfg = load_config("paper")
    sets = [
        parse_set("branch.youngs_modulus_pa=4.8e9"),
        parse_set("planner.variant=baseline"),
        parse_set("campaign.goal_m=[0.4, -0.4, 0.3]"),
        parse_set("sensing.tare=false"),
        parse_set("campaign.out_dir=results/x"),
    ]
    new = apply_sets(cfg, sets)
    assert new.branch.youngs_modulus_pa == 4.8e9 and new.planner.variant == "baseline"
    assert new.campaign.goal_m == (0.4, -0.4, 0.3) and new.sensing.tare is False
    assert new.campaign.out_dir == Path("results/x")


def test_set_with_several_values_splits_outside_brackets_and_quotes() -> None:
    s = parse_set("campaign.goal_m=[0.4,0.2,0.3],[0.5,0.2,0.3]", many=True)
    assert s.values == ([0.4, 0.2, 0.3], [0.5, 0.2, 0.3]) and s.texts == ("[0.4,0.2,0.3]", "[0.5,0.2,0.3]")
    assert split_values('"a,b",c') == ['"a,b"', "c"]


@pytest.mark.parametrize(
    "text, needle",
    [
        ("branch", "expected KEY=VALUE"),
        ("=3", "expected KEY=VALUE"),
        ("robot.speed=1", "unknown section 'robot' (sections: scene, branch"),
        ("branch=1", "a section, not a key"),
        ("branch.radius=1", "unknown key (keys of branch: file, family, grasp_arc_length_m"),
        ("branch.radius_m.x=1", "unknown key"),
        ("branch.radius_m=", "empty value"),
        ("branch.radius_m=-1", "--set branch.radius_m=-1 (branch.radius_m): Input should be greater than 0"),
        ("branch.radius_m=nan", "Input should be a finite number"),
        ("branch.radius_m=true", "true/false given where a number is expected"),
        ("planner.variant=magic", "unknown planner variant 'magic' (valid: baseline, informed, force-aware"),
        ("campaign.goal_m=[1,2]", "campaign.goal_m"),
    ],
)
def test_bad_set_is_one_clear_error(text: str, needle: str) -> None:
    with pytest.raises(ConfigError) as err:
        apply_sets(load_config("smoke"), [parse_set(text)])
    assert needle in str(err.value)


def test_set_twice_is_refused() -> None:
    with pytest.raises(ConfigError, match="given twice"):
        apply_sets(
            load_config("smoke"), [parse_set("branch.radius_m=0.005"), parse_set("branch.radius_m=0.004")]
        )


def test_a_force_predicting_variant_refuses_a_tared_preloaded_start() -> None:
    """The predictive planner models a branch grasped at rest; a reading tared on a preloaded start is the
    change since the start. One line names the variant and the two ways out."""
    with pytest.raises(ConfigError, match=r"'predictive' predicts the load .* sensing.tare = false"):
        with_overrides(load_config("paper"), {"branch.rest_shape": "straight"})
    assert with_overrides(load_config("paper"), {"branch.rest_shape": "straight", "sensing.tare": False})
    assert "predictive" not in load_config("preloaded").campaign.variants
