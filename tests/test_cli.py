"""The command line: help texts, bad configs become one line and exit code 2, safety-map outputs."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from branchbench.cli import app

runner = CliRunner()


def test_help_lists_commands_and_units() -> None:
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0 and "safety-map" in res.output
    res = runner.invoke(app, ["safety-map", "--help"])
    assert res.exit_code == 0
    for opt in ("--config", "--samples", "--seed", "--out"):
        assert opt in res.output


def _commands(group, path=()):  # noqa: ANN001, ANN202
    """(path, click command) of every command and group below ``group``."""
    import typer.main

    group = typer.main.get_command(group) if not hasattr(group, "commands") else group
    for name, cmd in group.commands.items():
        yield (*path, name), cmd
        if hasattr(cmd, "commands"):
            yield from _commands(cmd, (*path, name))


@pytest.mark.parametrize("columns", [80, 100])
def test_help_is_never_cut(columns: int) -> None:
    """Every command's --help, piped (CliRunner is not a terminal) at 80 and 100 columns: no "…", and
    every word of every option's help is there (a cut cell loses words)."""
    import typer.main

    seen = 0
    for path, cmd in _commands(typer.main.get_command(app)):
        res = runner.invoke(app, [*path, "--help"], env={"COLUMNS": str(columns)}, terminal_width=columns)
        assert res.exit_code == 0, (path, res.output)
        assert "…" not in res.output, (path, res.output)
        flat = " ".join(res.output.replace("│", " ").split())
        for param in cmd.params:
            for word in (param.help or "").split():
                assert word in flat, (path, param.name, word)
        seen += 1
    assert seen >= 10


def test_variant_options_list_every_registered_variant() -> None:
    """plan/run-trials/sweep --help name every registered variant (a plugin's too: tests/test_variants.py
    installs README's), and so does the error for an unknown one."""
    from branchbench.config.variants import Variant, register, unregister

    register(Variant("help-probe", "a variant of this test", False, False, False, "k", "x", ":", 150))
    try:
        for cmd in ("plan", "run-trials", "sweep"):
            res = runner.invoke(app, [cmd, "--help"], env={"COLUMNS": "80"}, terminal_width=80)
            assert res.exit_code == 0
            flat = " ".join(res.output.replace("│", " ").split())
            for name in ("baseline", "informed", "force-aware", "predictive", "help-probe"):
                assert name in flat, (cmd, name)
        res = runner.invoke(
            app, ["plan", "--config", "smoke", "--variant", "nope", "--out", "/nonexistent/x"]
        )
        assert res.exit_code == 2 and "help-probe" in res.output and "predictive" in res.output
    finally:
        unregister("help-probe")


@pytest.mark.parametrize(
    "text",
    ["[branch\n", "[branch]\nradius_mm = 1\n", "[branch]\nradius_m = -1\n", "[safety_map]\nsamples = 'x'\n"],
)
def test_bad_config_is_one_line_exit_2(tmp_path: Path, text: str) -> None:
    p = tmp_path / "c.toml"
    p.write_text(text)
    res = runner.invoke(app, ["safety-map", "--config", str(p), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("branchbench: error:") and str(p) in lines[0]
    assert "Traceback" not in res.output


def test_missing_config_exit_2(tmp_path: Path) -> None:
    res = runner.invoke(app, ["safety-map", "--config", str(tmp_path / "none.toml")])
    assert res.exit_code == 2 and "config file not found" in res.output


def test_bad_flag_value_exit_2(tmp_path: Path) -> None:
    res = runner.invoke(app, ["safety-map", "--samples", "0", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "safety_map.samples" in res.output


def test_safety_map_writes_outputs(tmp_path: Path) -> None:
    out = tmp_path / "sm"
    cache = tmp_path / "cache"
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'extends = "{Path("configs/smoke.toml").resolve()}"\n[model]\ncache_dir = "{cache}"\n')
    res = runner.invoke(
        app, ["safety-map", "--config", str(cfg), "--samples", "30", "--seed", "3", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    table = pd.read_csv(out / "safety_map.csv")
    assert len(table) == 30
    assert list(table.columns) == ["x", "z", "zone", "energy_over_EI", "fx_over_EI", "fz_over_EI", "solve_ms"]
    assert set(table["zone"]) <= {"safe", "caution", "risky"}
    for name in ("safety_map.png", "branch_shapes.png", "dense_map.npz"):
        assert (out / name).stat().st_size > 0
    meta = json.loads((out / "safety_map.json").read_text())
    assert (
        meta["seed"] == 3 and meta["config"]["safety_map"]["samples"] == 30 and "mujoco" in meta["versions"]
    )
    assert list(cache.glob("dense_map_*.npz"))  # the lookup map is cached for the planner
    # Same seed, same table (solve times aside).
    res2 = runner.invoke(
        app, ["safety-map", "--config", str(cfg), "--samples", "30", "--seed", "3", "--out", str(out / "b")]
    )
    assert res2.exit_code == 0
    again = pd.read_csv(out / "b" / "safety_map.csv")
    pd.testing.assert_frame_equal(table.drop(columns="solve_ms"), again.drop(columns="solve_ms"))


def test_cli_module_imports_nothing_heavy() -> None:
    """`branchbench --help` stays fast because importing the CLI loads none of the heavy libraries; each
    command imports them in its body (timing itself is scripts/bench_cli.py's)."""
    import subprocess
    import sys

    heavy = ("numpy", "pandas", "pydantic", "casadi", "mujoco", "matplotlib", "scipy", "rich", "pinocchio")
    code = f"import sys, branchbench.cli; print([m for m in {heavy!r} if m in sys.modules])"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert res.stdout.strip() == "[]"


def test_config_show_prints_the_resolved_config(tmp_path: Path) -> None:
    res = runner.invoke(
        app, ["config", "show", "--config", "smoke", "--set", "branch.youngs_modulus_pa=4.8e9"]
    )
    assert res.exit_code == 0, res.output
    assert "youngs_modulus_pa = 4800000000.0" in res.output and "trials_per_start = 2" in res.output
    shown = tmp_path / "shown.toml"
    shown.write_text(res.output)
    again = runner.invoke(app, ["config", "show", "--config", str(shown)])
    assert again.output.splitlines()[1:] == res.output.splitlines()[1:]  # same config (but the first line)


def test_config_init_copies_then_refuses(tmp_path: Path) -> None:
    res = runner.invoke(app, ["config", "init", str(tmp_path / "cfg")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cfg" / "paper.toml").is_file() and "wrote" in res.output
    res = runner.invoke(app, ["config", "init", str(tmp_path / "cfg")])
    assert res.exit_code == 2
    assert res.output.strip().startswith("branchbench: error:") and "already exists" in res.output
    assert len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["config", "show", "--config", "papr"], "papr: no packaged config of that name"),
        (["config", "show", "--set", "branch.radius=1"], "--set branch.radius: unknown key"),
        (["config", "show", "--set", "nokey"], "expected KEY=VALUE"),
        (["safety-map", "--set", "safety_map.samples=0"], "--set safety_map.samples=0 (safety_map.samples)"),
        (["run-trials", "--config", "nope", "--trials", "1"], "nope: no packaged config"),
        (["run-trials", "--set", "campaign.trials_per_start=x"], "campaign.trials_per_start"),
        (["report", "--config", "papr", "."], "papr: no packaged config"),
    ],
)
def test_bad_config_name_or_set_is_one_line_exit_2(argv: list[str], needle: str) -> None:
    res = runner.invoke(app, argv)
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert lines[0].startswith("branchbench: error:") and needle in lines[0], lines[0]


def test_config_init_into_a_file_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    res = runner.invoke(app, ["config", "init", str(tmp_path / "f")])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "is not a directory" in lines[0], res.output


def test_flags_override_set_which_overrides_the_file(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'extends = "smoke"\n[model]\ncache_dir = "{cache}"\n[safety_map]\nsamples = 3\n')
    out = tmp_path / "sm"
    argv = ["safety-map", "--config", str(cfg), "--set", "safety_map.samples=5", "--set", "safety_map.seed=4"]
    res = runner.invoke(app, [*argv, "--samples", "7", "--out", str(out)])
    assert res.exit_code == 0, res.output
    meta = json.loads((out / "safety_map.json").read_text())
    assert meta["config"]["safety_map"]["samples"] == 7 and meta["seed"] == 4
    assert len(pd.read_csv(out / "safety_map.csv")) == 7


def test_commands_write_only_under_their_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With model.cache_dir unset, the dense maps go to the user cache (here BRANCHBENCH_CACHE_DIR), shared
    by both commands: the working directory (an empty one; `cd /` for a user) is left as it was, and no
    output directory holds a cache of its own."""
    cwd, user_cache = tmp_path / "cwd", tmp_path / "user-cache"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("BRANCHBENCH_CACHE_DIR", str(user_cache))
    out = tmp_path / "sm"
    res = runner.invoke(app, ["safety-map", "--config", "smoke", "--samples", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    maps = sorted(user_cache.glob("dense_map_*.npz"))
    assert maps
    stamps = [p.stat().st_mtime_ns for p in maps]
    plan = tmp_path / "p" / "plan.json"
    res = runner.invoke(app, ["plan", "--config", "smoke", "--variant", "informed", "--out", str(plan)])
    assert res.exit_code == 0, res.output
    assert list(cwd.iterdir()) == []
    assert not (out / "cache").exists() and not (plan.parent / "cache").exists()
    # plan read the maps safety-map solved (same settings, same files, not rewritten)
    assert sorted(user_cache.glob("dense_map_*.npz")) == maps
    assert [p.stat().st_mtime_ns for p in maps] == stamps
