"""Adversarial inputs, as a careless user or a hostile file would give them (issue 10): configs, plan files,
flags and security. Every case asserts the exit code and the one-line message (or the promised behaviour);
the security cases also assert that nothing outside the output directory changed.

Report inputs and robot bags: test_bad_reports.py. Faults (full disk, kills, locks, Dask, Ctrl-C, caches):
test_faults.py.
"""

from __future__ import annotations

import json
import os
import socket
import stat
from pathlib import Path

import numpy as np
import pytest
from bad_input_helpers import Q_DOWN, SMOKE, assert_one_line, invoke, make_outside, smoke_config, tree_state

from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.experiment.campaign import trial_specs
from branchbench.experiment.run_dir import open_run_dir
from branchbench.io.plan_file import PlanFile, save_plan
from branchbench.model.safety_map import _cache_path

# --- configs ----------------------------------------------------------------------------------------

CONFIG_CASES = {
    "toml-syntax": ("[branch\n", "TOML syntax error"),
    "unknown-key": ("[branch]\nradius_mm = 1\n", "branch.radius_mm: unknown key"),
    "unknown-section": ("[robot]\nspeed = 1\n", "robot: unknown key"),
    "negative-radius": ("[branch]\nradius_m = -1\n", "branch.radius_m: Input should be greater than 0"),
    "nan-float": ("[branch]\nradius_m = nan\n", "branch.radius_m: Input should be a finite number"),
    "inf-float-named-in-file": (
        "[branch]\nyoungs_modulus_pa = inf\n",
        "branch.youngs_modulus_pa: Input should be a finite",
    ),
    "nan-optional-not-unset": (
        "[model]\ntip_angle_rad = nan\n",
        "model.tip_angle_rad: Input should be a finite",
    ),
    "nan-optional-positive": ("[planner]\nmax_time_s = nan\n", "planner.max_time_s"),
    "bool-as-int": ("[planner]\nmax_iterations = true\n", "planner.max_iterations: true/false"),
    "bool-as-float": ("[branch]\nradius_m = true\n", "branch.radius_m: true/false"),
    "bool-in-vector": ("[campaign]\ngoal_m = [0.45, true, 0.36]\n", "campaign.goal_m: true/false"),
    "bool-in-starts": ("[campaign]\nstarts_m = [[0.66, false, 0.52]]\n", "campaign.starts_m: true/false"),
    "iterations-1e20": (
        "[planner]\nmax_iterations = 1e20\n",
        "max_iterations: Input should be less than or equal",
    ),
    "iterations-over-bound": ("[planner]\nmax_iterations = 10_000_000\n", "less than or equal to 1000000"),
    "refine-over-bound": ("[planner]\nrefine_iterations = 100_000_000\n", "planner.refine_iterations"),
    "tiny-step": ("[planner]\nstep_m = 1e-9\nedge_resolution_m = 1e-9\n", "planner.step_m"),
    "tiny-waypoint-spacing": ("[planner]\nwaypoint_spacing_m = 1e-9\n", "planner.waypoint_spacing_m"),
    "tiny-edge-resolution": ("[planner]\nedge_resolution_m = 1e-12\n", "planner.edge_resolution_m"),
    "exit-grid-too-fine": (
        "[planner]\nexit_grid_m = 0.003\nworkspace_min_m = [-2.0, -2.0, -2.0]\n"
        "workspace_max_m = [2.0, 2.0, 2.0]\n",
        "grid points",
    ),
    "huge-time-limit": ("[campaign]\ntime_limit_s = 1e12\n", "campaign.time_limit_s"),
    "huge-sensor-rate": ("[sensing]\nrate_hz = 1e9\n", "sensing.rate_hz"),
    "tiny-timestep": ("[scene]\ntimestep_s = 1e-12\n", "scene.timestep_s"),
    "negative-seed": ("[campaign]\nseed = -1\n", "campaign.seed"),
    "zero-trials": ("[campaign]\ntrials_per_start = 0\n", "campaign.trials_per_start"),
    "quaternion-not-unit": ("[campaign]\ngoal_quat_xyzw = [0, 0, 0, 2]\n", "unit quaternion"),
    "workspace-inverted": (
        "[planner]\nworkspace_min_m = [1, 1, 1]\nworkspace_max_m = [0, 0, 0]\n",
        "workspace_min_m must be below",
    ),
    "extends-not-a-string": ("extends = 3\n", "extends: expected a file name"),
    "extends-missing": ('extends = "nowhere.toml"\n', "config file not found"),
    "string-for-number": ("[safety_map]\nsamples = 'many'\n", "safety_map.samples"),
}


@pytest.mark.parametrize("text, needle", CONFIG_CASES.values(), ids=CONFIG_CASES.keys())
def test_bad_config(tmp_path: Path, text: str, needle: str) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    res = invoke("plan", "--config", cfg, "--out", tmp_path / "out" / "p.json")
    assert_one_line(res, 2, str(cfg), needle)
    assert not (tmp_path / "out").exists()


def test_extends_chain_of_1200_is_one_line(tmp_path: Path) -> None:
    """Python's recursion limit is ~1000: a chain this deep used to raise RecursionError."""
    for i in range(1200):
        (tmp_path / f"c{i}.toml").write_text(f'extends = "c{i + 1}.toml"\n' if i < 1199 else "")
    res = invoke("plan", "--config", tmp_path / "c0.toml", "--out", tmp_path / "p.json")
    assert_one_line(res, 2, "extends: chain deeper than 16 files")


def test_extends_cycle(tmp_path: Path) -> None:
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    assert_one_line(invoke("plan", "--config", tmp_path / "a.toml"), 2, "circular reference")


@pytest.mark.parametrize("kind", ["directory", "binary"])
def test_config_that_is_not_a_text_file(tmp_path: Path, kind: str) -> None:
    cfg = tmp_path / "c.toml"
    if kind == "directory":
        cfg.mkdir()
    else:
        cfg.write_bytes(b"\xff\xfe\x00[branch]\x80\x81")
    res = invoke("plan", "--config", cfg, "--out", tmp_path / "p.json")
    assert_one_line(res, 2, str(cfg), "not a regular file" if kind == "directory" else "cannot read")


def test_inf_override_from_a_file_is_blamed_on_the_file(tmp_path: Path) -> None:
    """A value read from a file and then re-validated with a flag override must still name the file."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[sensing]\nthreshold_n = inf\n")
    res = invoke("run-trials", "--config", cfg, "--seed", "3", "--out", tmp_path / "o")
    line = assert_one_line(res, 2, str(cfg), "sensing.threshold_n")
    assert "command line" not in line


# --- plan files -------------------------------------------------------------------------------------


def _wp(p: list[float]) -> dict:
    return {"p": p, "q": Q_DOWN}


GOOD_WPS = [_wp([0.66, 0.046, 0.52]), _wp([0.45, -0.43, 0.36])]
PLAN_CASES = {
    "invalid-json": ("{not json", "invalid JSON"),
    "nan-literal": (
        '{"frame": "base_link", "variant": "x", "waypoints": [{"p": [NaN, 0, 0]}]}',
        "non-finite",
    ),
    "top-level-array": ("[1, 2]", "top level must be a JSON object"),
    "missing-waypoints": (json.dumps({"frame": "base_link", "variant": "x"}), "missing key 'waypoints'"),
    "one-waypoint": (
        json.dumps({"frame": "base_link", "variant": "x", "waypoints": GOOD_WPS[:1]}),
        "at least 2",
    ),
    "not-unit-quaternion": (
        json.dumps(
            {
                "frame": "base_link",
                "variant": "x",
                "waypoints": [*GOOD_WPS, {"p": [0, 0, 0], "q": [0, 0, 0, 3]}],
            }
        ),
        "not a unit quaternion",
    ),
    "short-vector": (
        json.dumps({"frame": "base_link", "variant": "x", "waypoints": [_wp([0.1, 0.2]), *GOOD_WPS]}),
        "list of 3 numbers",
    ),
    "bool-coordinate": (
        json.dumps({"frame": "base_link", "variant": "x", "waypoints": [_wp([True, 0, 0]), *GOOD_WPS]}),
        "must hold numbers",
    ),
    "unknown-frame": (json.dumps({"frame": "world", "variant": "x", "waypoints": GOOD_WPS}), "unknown frame"),
    "unknown-key": (
        json.dumps({"frame": "base_link", "variant": "x", "waypoints": GOOD_WPS, "extra": 1}),
        "unknown key 'extra'",
    ),
}


@pytest.mark.parametrize("text, needle", PLAN_CASES.values(), ids=PLAN_CASES.keys())
def test_bad_plan_file(tmp_path: Path, text: str, needle: str) -> None:
    plan = tmp_path / "plan.json"
    plan.write_text(text)
    res = invoke("execute", "--plan", plan, "--config", SMOKE, "--out", tmp_path / "out")
    assert_one_line(res, 2, str(plan), needle)
    assert not (tmp_path / "out").exists()  # refused before anything was created


@pytest.mark.parametrize("kind", ["missing", "directory", "not-utf8"])
def test_plan_file_that_cannot_be_read(tmp_path: Path, kind: str) -> None:
    plan = tmp_path / "plan.json"
    if kind == "directory":
        plan.mkdir()
    elif kind == "not-utf8":
        plan.write_bytes(b'{"frame": "\xff\xfe"}')
    res = invoke("execute", "--plan", plan, "--config", SMOKE, "--out", tmp_path / "out")
    assert_one_line(res, 2, str(plan), "cannot read" if kind == "not-utf8" else "plan file not found")


# --- flags ------------------------------------------------------------------------------------------


@pytest.fixture
def good_plan(tmp_path: Path) -> Path:
    p = np.array([[0.66, 0.046, 0.52], [0.45, -0.43, 0.36]])
    return save_plan(tmp_path / "good.json", PlanFile("base_link", "baseline", p, np.array([Q_DOWN, Q_DOWN])))


FLAG_CASES = {
    "start-nan": (["plan", "--start", "nan,0,0"], "--start: 'nan,0,0' is not a finite point"),
    "start-inf": (["plan", "--start", "0.6,inf,0.4"], "not a finite point"),
    "goal-1e400": (["plan", "--goal", "1e400,0,0.3"], "--goal"),
    "goal-two-numbers": (["plan", "--goal", "0.4,0.3"], "--goal: expected x,y,z in metres"),
    "start-index-out-of-range": (["plan", "--start", "9"], "index 9 out of range 1..2"),
    "variant-unknown": (
        ["plan", "--variant", "magic"],
        "--variant (planner.variant): unknown planner variant 'magic' (valid: baseline, informed",
    ),
    "plan-seed-negative": (["plan", "--seed", "-1"], "'--seed'"),
    "plot-unknown-format": (["plan", "--plot", "{tmp}/fig.xyz"], "unknown figure format 'xyz'"),
    "plot-same-as-out": (["plan", "--out", "{tmp}/p.png", "--plot", "{tmp}/p.png"], "same file"),
    "run-seed-negative": (["run-trials", "--seed", "-5"], "'--seed'"),
    "run-trials-zero": (["run-trials", "--trials", "0"], "'--trials'"),
    "run-starts-zero": (["run-trials", "--starts", "0"], "--starts: start 0 is not in 1..2"),
    "run-starts-text": (["run-trials", "--starts", "a,b"], "--starts: expected comma-separated integers"),
    "run-variants-unknown": (["run-trials", "--variants", "baseline,magic"], "unknown variant 'magic'"),
    "executor-unknown": (["run-trials", "--executor", "slurm"], "--executor: 'slurm'"),
    "address-without-dask": (
        ["run-trials", "--address", "tcp://127.0.0.1:8786"],
        "only with --executor dask",
    ),
    "address-malformed": (
        ["run-trials", "--executor", "dask", "--address", "not an address"],
        "expected [tcp://]HOST:PORT",
    ),
    "address-bad-port": (
        ["run-trials", "--executor", "dask", "--address", "tcp://127.0.0.1:99999"],
        "port 99999",
    ),
    "address-bad-scheme": (
        ["run-trials", "--executor", "dask", "--address", "http://h:80"],
        "unknown scheme 'http'",
    ),
    "workers-bomb": (["run-trials", "--workers", "100000"], "--workers 100000"),
    "unknown-option": (["run-trials", "--frsh"], "No such option: --frsh"),
    "execute-start-zero": (
        ["execute", "--plan", "{plan}", "--start", "0"],
        "--start 0: valid starts are 1..2",
    ),
    "execute-seed-negative": (["execute", "--plan", "{plan}", "--seed", "-2"], "'--seed'"),
    "execute-missing-plan-flag": (["execute"], "Missing option '--plan'"),
    "safety-map-samples-zero": (
        ["safety-map", "--samples", "0"],
        "--samples (safety_map.samples): Input should",
    ),
}


@pytest.mark.parametrize("argv, needle", FLAG_CASES.values(), ids=FLAG_CASES.keys())
def test_bad_flag(tmp_path: Path, good_plan: Path, argv: list[str], needle: str) -> None:
    args = [a.format(tmp=tmp_path, plan=good_plan) for a in argv]
    cmd = args[0]
    defaults = {"plan": ["--out", str(tmp_path / "p.json")], "run-trials": ["--out", str(tmp_path / "run")]}
    extra = [] if "--out" in args else defaults.get(cmd, ["--out", str(tmp_path / "out")])
    res = invoke(*args, "--config", SMOKE, *extra) if cmd != "execute" or len(args) > 1 else invoke(*args)
    assert_one_line(res, 2, needle)
    assert not (tmp_path / "run" / "trials.csv").exists() and not (tmp_path / "out" / "trial.mcap").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["plan", "--out", "{file}/p.json"],
        ["plan", "--out", "{tmp}/new/p.json", "--plot", "{file}/sub/p.png"],
        ["safety-map", "--out", "{file}/sm"],
        ["run-trials", "--out", "{file}/run"],
        ["execute", "--plan", "{plan}", "--out", "{file}/ex"],
        ["report", "{run}", "--out", "{file}/rep"],
    ],
    ids=["plan", "plot", "safety-map", "run-trials", "execute", "report"],
)
def test_out_under_a_file(tmp_path: Path, good_plan: Path, argv: list[str]) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("I am a file\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / "x.mcap").write_bytes(b"")
    args = [x.format(file=a_file, plan=good_plan, run=run, tmp=tmp_path) for x in argv]
    res = invoke(*args) if args[0] == "report" else invoke(*args, "--config", SMOKE)
    assert_one_line(res, 2, f"{a_file} is not a directory")
    assert a_file.read_text() == "I am a file\n"
    assert not (tmp_path / "new").exists()  # refused before any directory was made


@pytest.mark.parametrize(
    "name, needle", [("run.avi", "unknown video format '.avi'"), ("novideo", "'(none)'")]
)
def test_video_extension_checked_before_simulating(
    tmp_path: Path, good_plan: Path, name: str, needle: str
) -> None:
    out = tmp_path / "ex"
    res = invoke("execute", "--plan", good_plan, "--config", SMOKE, "--out", out, "--video", tmp_path / name)
    assert_one_line(res, 2, needle)
    assert not (out / "trial.mcap").exists() and not (out / "summary.json").exists()  # nothing simulated


def test_video_in_a_missing_directory(tmp_path: Path, good_plan: Path) -> None:
    out = tmp_path / "ex"
    res = invoke(
        "execute", "--plan", good_plan, "--config", SMOKE, "--out", out, "--video", tmp_path / "no" / "a.gif"
    )
    assert_one_line(res, 2, "directory does not exist")
    assert not (out / "trial.mcap").exists()


# --- security ---------------------------------------------------------------------------------------


@pytest.mark.skipif(not Path("/dev/null").exists(), reason="needs /dev/null")
def test_plan_out_dev_null_is_refused(tmp_path: Path) -> None:
    """Run as root, the old writer replaced /dev/null by a regular file."""
    res = invoke(
        "plan", "--config", SMOKE, "--variant", "baseline", "--out", "/dev/null", "--plot", tmp_path / "p.png"
    )
    assert_one_line(res, 2, "/dev/null: refusing to write: it is a device")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize("target", ["plan", "plot"])
def test_plan_through_a_planted_link(tmp_path: Path, target: str) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "o"
    out.mkdir()
    link = out / ("p.json" if target == "plan" else "p.png")
    link.symlink_to(outside / "precious.txt")
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", out / "p.json")
    assert_one_line(res, 2, f"{link}: refusing to write: it is a symbolic link")
    assert tree_state(outside) == before


@pytest.mark.parametrize("kind", ["fifo", "socket", "directory"])
def test_plan_out_is_not_a_file(tmp_path: Path, kind: str) -> None:
    """A FIFO must be refused without opening it (opening one for writing blocks for ever)."""
    p = tmp_path / "p.json"
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "socket":
        s = socket.socket(socket.AF_UNIX)
        s.bind(str(p))
        s.close()
    else:
        p.mkdir()
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", p)
    word = {"fifo": "a FIFO", "socket": "a socket", "directory": "a directory"}[kind]
    assert_one_line(res, 2, f"it is {word}")


@pytest.mark.parametrize("name", ["trial.mcap", "summary.json"])
def test_execute_through_a_planted_link(tmp_path: Path, good_plan: Path, name: str) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "ex"
    out.mkdir()
    (out / name).symlink_to(outside / "precious.txt")
    res = invoke("execute", "--plan", good_plan, "--config", SMOKE, "--out", out)
    assert_one_line(res, 2, f"{out / name}: refusing to write: it is a symbolic link")
    assert tree_state(outside) == before
    assert sorted(p.name for p in out.iterdir()) == [name]  # refused before simulating: nothing written


def test_execute_video_through_a_planted_link(tmp_path: Path, good_plan: Path) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    (tmp_path / "run.gif").symlink_to(outside / "precious.txt")
    out = tmp_path / "ex"
    res = invoke(
        "execute", "--plan", good_plan, "--config", SMOKE, "--out", out, "--video", tmp_path / "run.gif"
    )
    assert_one_line(res, 2, "symbolic link")
    assert tree_state(outside) == before and not (out / "trial.mcap").exists()


def _run_trials(cfg: Path, out: Path, *extra: str):
    return invoke(
        "run-trials",
        "--config",
        cfg,
        "--out",
        out,
        "--variants",
        "baseline",
        "--starts",
        "1",
        "--trials",
        "1",
        *extra,
    )


@pytest.mark.parametrize("fresh", [False, True])
def test_fresh_does_not_follow_a_linked_mcap_dir(tmp_path: Path, fresh: bool) -> None:
    """With OUT/mcap a link to another directory, --fresh used to delete the recordings there."""
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "run"
    out.mkdir()
    (out / "mcap").symlink_to(outside / "recordings", target_is_directory=True)
    res = _run_trials(smoke_config(tmp_path), out, *(["--fresh"] if fresh else []))
    assert_one_line(res, 2, f"{out / 'mcap'}: refusing to write MCAP logs here: it is a symbolic link")
    assert tree_state(outside) == before


@pytest.mark.parametrize("name", ["trials.csv", "run.json", ".branchbench.lock"])
def test_run_dir_file_planted_as_a_link(tmp_path: Path, name: str) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "run"
    out.mkdir()
    (out / name).symlink_to(outside / "precious.txt")
    res = _run_trials(smoke_config(tmp_path), out, "--fresh")
    assert_one_line(res, 2, str(out / name))
    assert tree_state(outside) == before and (out / name).is_symlink()


def test_planted_directory_at_a_trial_mcap_is_refused_before_running(tmp_path: Path) -> None:
    out = tmp_path / "run"
    (out / "mcap" / "baseline-s1-t1.mcap").mkdir(parents=True)
    res = _run_trials(smoke_config(tmp_path), out)
    assert_one_line(res, 2, "baseline-s1-t1.mcap: refusing to write: it is a directory")
    assert not (out / "trials.csv").exists()  # no trial ran, no error row was recorded


def test_fresh_removes_only_its_own_regular_files(tmp_path: Path) -> None:
    """--fresh: run.json, trials.csv and mcap/<variant>-s<i>-t<j>.mcap go; nothing else in --out does."""
    cfg = with_overrides(load_config(SMOKE), {"model.cache_dir": str(tmp_path / "cache")})
    out = tmp_path / "run"
    (out / "mcap" / "sub").mkdir(parents=True)
    (out / "report").mkdir()
    ours = [out / "trials.csv", out / "run.json", out / "mcap" / "informed-s2-t7.mcap"]
    theirs = [out / "notes.txt", out / "mcap" / "my-bag.mcap", out / "mcap" / "sub" / "baseline-s1-t1.mcap"]
    for p in [*ours, *theirs, out / "report" / "table.md"]:
        p.write_text("x")
    (out / "trials.csv").write_text("variant\n")  # (a damaged table is no reason to refuse --fresh)
    kept = {str(p): p.read_text() for p in theirs}
    lock, rows = open_run_dir(cfg, out, fresh=True, specs=trial_specs(cfg))
    lock.release()
    assert (
        rows == {}
        and not (out / "trials.csv").exists()
        and not (out / "mcap" / "informed-s2-t7.mcap").exists()
    )
    assert json.loads((out / "run.json").read_text())["config_digest"] == cfg.digest()  # the new run's record
    assert {str(p): p.read_text() for p in theirs} == kept and (out / "report" / "table.md").is_file()


def test_report_through_a_planted_link(tmp_path: Path) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    from test_report import _make_run

    run = _make_run(tmp_path / "run", starts=(1,), trials=1)
    (run / "report").mkdir()
    (run / "report" / "table.tex").symlink_to(outside / "precious.txt")
    res = invoke("report", run)
    assert_one_line(res, 2, "table.tex: refusing to write: it is a symbolic link")
    assert tree_state(outside) == before


def test_default_report_dir_planted_as_a_link(tmp_path: Path) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    run = tmp_path / "run"
    run.mkdir()
    (run / "report").symlink_to(outside, target_is_directory=True)
    res = invoke("report", run)
    assert_one_line(
        res, 2, f"{run / 'report'}: refusing to write into report directory: it is a symbolic link"
    )
    assert tree_state(outside) == before


def test_cache_planted_as_a_link(tmp_path: Path) -> None:
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    cfg = smoke_config(tmp_path)
    cache = _cache_path(load_config(cfg).model)
    cache.parent.mkdir(parents=True)
    cache.symlink_to(outside / "precious.txt")
    res = invoke("plan", "--config", cfg, "--variant", "informed", "--out", tmp_path / "p.json")
    # the solver may be compiled (progress lines) before the cache is written and refused
    assert_one_line(res, 2, f"{cache}: refusing to write: it is a symbolic link", progress_ok=True)
    assert tree_state(outside) == before


def test_rewritten_plan_keeps_its_mode(tmp_path: Path) -> None:
    out = tmp_path / "p.json"
    out.write_text("{}")
    out.chmod(0o600)
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", out)
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["variant"] == "baseline" and stat.S_IMODE(out.stat().st_mode) == 0o600


# --- issue 17: the last tracebacks, --set, lists, sweep points, messages ------------------------------


def test_a_set_value_with_a_newline_is_refused(tmp_path: Path) -> None:
    """The rest of the value used to be dropped, and `config show` then wrote it out as live TOML."""
    res = invoke("config", "show", "--config", SMOKE, "--set", 'sensing.threshold_n=30\nextends = "x"')
    assert_one_line(res, 2, "--set sensing.threshold_n=", "control character")


@pytest.mark.parametrize("value", ["30 # a comment", "[0.4, 0.3, 0.3] junk", "[0.4, 0.3"])
def test_a_set_value_is_one_toml_value(value: str) -> None:
    key = "sensing.threshold_n" if value.startswith("30") else "campaign.goal_m"
    assert_one_line(
        invoke("config", "show", "--config", SMOKE, "--set", f"{key}={value}"), 2, f"--set {key}="
    )


def test_a_start_with_two_coordinates_names_the_start(tmp_path: Path) -> None:
    """It said 'campaign.starts_m.0.2: Field required'."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[campaign]\nstarts_m = [[0.66, 0.046]]\n")
    res = invoke("plan", "--config", cfg, "--out", tmp_path / "p.json")
    assert_one_line(res, 2, "campaign.starts_m[0]: 3 coordinates [m], got 2")


@pytest.mark.parametrize(
    "flag, value, needle",
    [("--variants", "baseline,baseline", "variant baseline is given twice"), ("--starts", "1,1", "start 1")],
)
def test_a_list_given_twice_is_refused(tmp_path: Path, flag: str, value: str, needle: str) -> None:
    """--variants baseline,baseline ran one trial twice and printed '2 trials ... success 1' over one row."""
    res = invoke("run-trials", "--config", SMOKE, "--out", tmp_path / "run", "--trials", "1", flag, value)
    assert_one_line(res, 2, flag, needle)
    assert not (tmp_path / "run").exists()


def test_a_sweep_point_planted_as_a_link_is_refused(tmp_path: Path) -> None:
    """sweep followed a link planted at a point directory and wrote that point's files outside --out."""
    outside = make_outside(tmp_path)
    before = tree_state(outside)
    out = tmp_path / "sweep"
    out.mkdir()
    point = out / "branch.youngs_modulus_pa=6.8e9"
    point.symlink_to(outside, target_is_directory=True)
    res = invoke(
        "sweep", "--config", smoke_config(tmp_path), "--set", "branch.youngs_modulus_pa=4.8e9,6.8e9",
        "--variants", "baseline", "--starts", "1", "--trials", "1", "--out", out,
    )  # fmt: skip
    assert_one_line(res, 2, str(point), "symbolic link")
    assert tree_state(outside) == before
    assert not (out / "branch.youngs_modulus_pa=4.8e9").exists()  # refused before any point ran


def test_a_derived_name_too_long_for_the_filesystem_is_one_line(tmp_path: Path) -> None:
    """A 255-character --out is a legal name; the .png derived from it (259) is not."""
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", tmp_path / ("a" * 255))
    assert_one_line(res, 2, ".png: cannot write here: File name too long")


def test_a_name_of_255_characters_is_written(tmp_path: Path) -> None:
    """The temporary file beside it used to be 14 characters longer than the limit."""
    out = tmp_path / ("a" * 250 + ".json")
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", out)
    assert res.exit_code == 0, res.output
    assert out.is_file() and out.with_suffix(".png").is_file()


def test_a_path_over_the_system_limit_is_one_line(tmp_path: Path) -> None:
    deep = tmp_path.joinpath(*["d" * 200] * 25) / "p.json"  # ~5000 characters, PATH_MAX is 4096
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", deep)
    assert_one_line(res, 2, "File name too long")


def test_a_loop_of_links_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", tmp_path / "a" / "p.json")
    assert_one_line(res, 2, "Too many levels of symbolic links")


def test_a_plan_file_of_100000_nested_brackets_is_one_line(tmp_path: Path) -> None:
    plan = tmp_path / "deep.json"
    plan.write_text("[" * 100_000)
    res = invoke("execute", "--plan", plan, "--config", SMOKE, "--out", tmp_path / "out")
    assert_one_line(res, 2, str(plan), "nested too deeply")


def test_a_branch_too_thin_for_mujoco_is_one_line(tmp_path: Path, good_plan: Path) -> None:
    res = invoke(
        "execute", "--plan", good_plan, "--config", SMOKE, "--set", "branch.radius_m=1e-12",
        "--out", tmp_path / "ex",
    )  # fmt: skip
    # the branch model's solver may be compiled (progress lines) before the scene is refused
    assert_one_line(res, 5, "the scene does not compile in MuJoCo", "branch.*", progress_ok=True)


# --- plugins --------------------------------------------------------------------------------------


@pytest.fixture
def plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Install a variant plugin (``source`` as module ``module``, entry point ``name = module:attr``) for
    one test, in this process only."""
    from importlib.metadata import EntryPoint

    from branchbench.config import variants

    def install(name: str, module: str, source: str, attr: str = "VARIANT") -> None:
        (tmp_path / f"{module}.py").write_text(source)
        monkeypatch.syspath_prepend(str(tmp_path))
        ep = EntryPoint(name=name, value=f"{module}:{attr}", group=variants.ENTRY_POINT_GROUP)
        monkeypatch.setattr(variants, "entry_points", lambda group: [ep])
        monkeypatch.setattr(variants, "_PLUGINS_LOADED", False)
        monkeypatch.setattr(variants, "_REGISTRY", dict(variants._REGISTRY))
        monkeypatch.setattr(variants, "_PLUGIN_FAILURE", [], raising=False)
        monkeypatch.setattr(variants, "_PLUGIN_SOURCES", {}, raising=False)

    return install


def test_a_plugin_calling_sys_exit_at_import_is_one_line(tmp_path: Path, plugin) -> None:
    """It made every command exit 0 silently, with nothing written."""
    plugin("quits", "bb_quits_plugin", "import sys\nsys.exit(0)\n")
    res = invoke("plan", "--config", SMOKE, "--variant", "baseline", "--out", tmp_path / "p.json")
    assert_one_line(
        res, 2, "variant plugin 'quits' (entry point quits = bb_quits_plugin:VARIANT)", "sys.exit(0)"
    )
    assert not (tmp_path / "p.json").exists()


_RAISING_PLUGIN = """
import sys
from branchbench.variants import PlannerStrategy, Variant, plugin_seed_index


def broken_set(planner):
    {body}


VARIANT = Variant(
    "{name}", "a planner whose feasible set fails", zone_aware=False, replans=False, predicts_force=False,
    colour="tab:gray", marker="x", linestyle="-", seed_index=plugin_seed_index("{name}"),
    strategy=PlannerStrategy(zone_aware=False, feasible_set=broken_set),
)
"""


@pytest.mark.parametrize("body", ["return 1 / 0", "sys.exit(0)"], ids=["raises", "exits"])
def test_a_plugin_failing_inside_plan_is_one_line(tmp_path: Path, plugin, body: str) -> None:
    name = "boom" if "1 / 0" in body else "quiet"
    module = f"bb_{name}_plugin"
    plugin(name, module, _RAISING_PLUGIN.format(body=body, name=name))
    res = invoke("plan", "--config", SMOKE, "--variant", name, "--out", tmp_path / "p.json")
    what = "ZeroDivisionError" if name == "boom" else "sys.exit(0)"
    assert_one_line(
        res, 2, f"variant plugin '{name}' (entry point {name} = {module}:VARIANT) failed in plan", what
    )
    assert not (tmp_path / "p.json").exists()
