"""The variant registry: a toy variant registered in a test alone runs a trial, and README's plugin example,
installed into the test venv as a package, is accepted by the commands."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from branchbench.config import variants
from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import ConfigError
from branchbench.experiment.rig import TrialRig
from branchbench.experiment.trial_spec import TrialSpec, trial_seed
from branchbench.planning.strategies import INFORMED, PlannerStrategy

ROOT = Path(__file__).resolve().parents[1]


def test_a_toy_variant_registered_here_runs_a_trial(tmp_path: Path) -> None:
    """One registry entry and its strategy, nothing else: config validation, the planner and the trial
    loop accept it; unregistering removes it everywhere."""
    toy = variants.Variant(
        "toy",
        "informed with the baseline's box (a test)",
        zone_aware=True,
        replans=True,
        predicts_force=False,
        colour="k",
        marker="x",
        linestyle="-",
        seed_index=variants.plugin_seed_index("toy"),
        strategy=PlannerStrategy(zone_aware=True, feasible_set=INFORMED.feasible_set),
    )
    variants.register(toy)
    try:
        cfg = with_overrides(
            load_config("configs/smoke.toml"),
            {"model.cache_dir": str(tmp_path), "campaign.variants": ["informed", "toy"]},
        )
        rig = TrialRig(cfg)
        res = rig.run(TrialSpec("toy", 1, 1, trial_seed(cfg.campaign.seed, 1, 1)))
        assert res.variant == "toy" and res.outcome == "success", res.reason
        st = rig.task.start(1)
        plan = (
            rig.kit(st)
            .planners["toy"]
            .plan(st.rest.p_start_in_base, st.rest.quat_start_xyzw, np.random.default_rng(0))
        )
        assert plan.variant == "toy"
    finally:
        variants.unregister("toy")
    with pytest.raises(ConfigError, match="unknown planner variant 'toy'"):
        variants.get("toy")
    assert variants.names() == ("baseline", "informed", "force-aware", "predictive")


def _readme_plugin(dest: Path) -> None:
    """Write README's plugin example (the fenced block after each ``<!-- plugin-example: PATH -->``)."""
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"<!-- plugin-example: (\S+) -->\n```\w+\n(.*?)```", text, flags=re.S)
    assert {p for p, _ in blocks} == {"bbwire/pyproject.toml", "bbwire/bbwire/__init__.py"}
    for rel, body in blocks:  # README's paths start with the project folder, bbwire/: dest is that folder
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        (dest / rel).write_text(body)
    py = next(b for p, b in blocks if p.endswith(".py"))
    assert len(py.strip().splitlines()) <= 35  # README promises an example of about 20 lines of code


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("branchbench")
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True, timeout=900)


def test_readme_plugin_installs_and_every_command_accepts_it(tmp_path: Path) -> None:
    """pip-installs README's example into this venv (no build isolation, no network), then runs ``plan``
    and a one-trial ``run-trials`` in a new process, which finds it through the entry point."""
    _readme_plugin(tmp_path)
    pkg = tmp_path / "bbwire"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "install", "--no-build-isolation", "--no-deps", str(pkg)], check=True, timeout=300)
    try:
        work = tmp_path / "work"
        work.mkdir()
        config = ["--config", "smoke", "--set", f"model.cache_dir='{tmp_path / 'cache'}'"]
        res = _run(["plan", *config, "--variant", "under-wire", "--start", "1", "--out", "wire.json"], work)
        assert res.returncode == 0, res.stderr
        assert "under-wire" in " ".join(_run(["plan", "--help"], work).stdout.replace("│", " ").split())
        plan = json.loads((work / "wire.json").read_text())
        assert plan["variant"] == "under-wire"
        assert max(w["p"][2] for w in plan["waypoints"]) <= 0.6 + 1e-9  # the plugin's constraint holds
        args = ["run-trials", *config, "--variants", "informed,under-wire", "--starts", "1", "--trials", "1"]
        res = _run([*args, "--workers", "1", "--out", "runs"], work)
        assert res.returncode == 0, res.stderr
        rows = (work / "runs" / "trials.csv").read_text().splitlines()
        assert sum(",under-wire," in f",{r}" or r.startswith("under-wire,") for r in rows[1:]) == 1
        res = _run(["plan", *config, "--variant", "no-such-planner", "--start", "1", "--out", "x.json"], work)
        assert res.returncode == 2 and "under-wire" in res.stderr  # the valid list names the plugin
    finally:
        subprocess.run([*pip, "uninstall", "-y", "bbwire"], check=True, timeout=300)
    res = _run(["plan", "--config", "smoke", "--variant", "under-wire", "--start", "1"], tmp_path)
    assert res.returncode == 2 and "unknown planner variant 'under-wire'" in res.stderr
