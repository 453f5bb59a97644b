"""A trial on a branch file (branchbench/experiment/file_branch.py, sim/rest_settle.py; issue 19, item 3):
the file compiles into the scene with its masses, settles under gravity, runs a trial, and no planner can
see its true wood, radius profile or centreline."""

from __future__ import annotations

import csv
import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.branch_file import branch_from_dict, branch_toml, load_branch_file
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.experiment.rig import TrialRig
from branchbench.experiment.trial_result import TrialResult
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import model_key

ROOT = Path(__file__).resolve().parents[1]
APPLE = ROOT / "configs" / "branches" / "apple-lateral.toml"
SMOKE = ROOT / "configs" / "smoke.toml"
#: A goal inside the apple lateral's reach from its settled grasp point (0.49, 0.01, 0.30) [m].
GOAL = [0.54, 0.0, 0.34]


def _with_file(cfg: ExperimentConfig, path: Path) -> ExperimentConfig:
    branch = cfg.branch.model_copy(update={"file": path})
    campaign = cfg.campaign.model_copy(update={"goal_m": tuple(GOAL)})
    return cfg.model_copy(update={"branch": branch, "campaign": campaign})


@pytest.fixture(scope="module")
def smoke_cfg() -> ExperimentConfig:
    return load_config(SMOKE)


@pytest.fixture(scope="module")
def smoke_model(smoke_cfg: ExperimentConfig) -> BranchModel:
    return BranchModel(smoke_cfg.model)


def test_tapered_file_compiles_into_the_scene_with_its_masses(smoke_cfg: ExperimentConfig) -> None:
    from branchbench.sim.branch_compile import compile_config_file, compiled_branch_xml
    from branchbench.sim.scene import BRANCH_PREFIX, build_scene

    cfg = _with_file(smoke_cfg, APPLE)
    scene = build_scene(cfg)
    source = load_branch_file(APPLE)
    m = scene.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(m.nbody)]
    rod = [b for b, n in enumerate(names) if n.startswith(f"{BRANCH_PREFIX}rod_")]
    assert len(rod) == scene.geometry.n_segments  # one body per segment, the masses are geoms on them
    # The scene compiler drops geoms that never collide (discardvisual) once their mass is counted: the
    # masses are counted in the branch's own spec, and weighed in the scene.
    compiled = compile_config_file(cfg.branch)
    spec = mujoco.MjSpec.from_string(compiled_branch_xml(compiled, cfg.branch.damping))
    spheres = [g for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_SPHERE]
    assert len(spheres) == len(source.masses)
    # MuJoCo sums each body's geoms: the wood (each cylinder rho pi r^2 times its chord) and the lumped
    # masses, to rounding.
    chords = np.linalg.norm(np.diff(compiled.rest_vertices_in_base, axis=0), axis=1)
    wood = source.wood.density_kg_m3 * math.pi * float(np.sum(compiled.sections.radius_m**2 * chords))
    lumped = sum(x.mass_kg for x in source.masses)
    assert float(m.body_subtreemass[rod[0]]) == pytest.approx(wood + lumped, rel=1e-9)
    radii = [g.size[0] for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER]
    assert len(radii) == len(rod) and radii[0] > 2.0 * radii[-1]  # tapered: r 8 mm at the base, 2 at the tip
    np.testing.assert_allclose(scene.branch_base_in_base_m, source.centreline.points_in_base_m[0], atol=1e-12)
    # The grasp point is branch.tip_length_m short of the free tip along the centreline.
    grasp_s = scene.geometry.arc_length_m[scene.geometry.grasp_vertex]
    assert grasp_s == pytest.approx(source.curve().length_m - cfg.branch.tip_length_m, rel=1e-12)


def test_settled_branch_hangs_below_its_stress_free_shape(smoke_cfg: ExperimentConfig) -> None:
    from branchbench.sim.rest_settle import settle_rod
    from branchbench.sim.scene import build_scene

    scene = build_scene(_with_file(smoke_cfg, APPLE))
    settled = settle_rod(scene, smoke_cfg)
    assert scene.rest_vertices_in_base is not None
    sag = settled.vertices_in_base[:, 2] - scene.rest_vertices_in_base[:, 2]  # (n_vertices,) [m]
    # Gravity lowers every node but the clamped base (the base slide moves it by micrometres only);
    # a 0.15 kg fruit on a 0.84 m shoot: millimetres, not centimetres (README draft: 1-40 mm).
    assert sag[0] == pytest.approx(0.0, abs=1e-5)
    assert (sag[1:] < 0).all() and 1e-3 < -sag.min() < 0.04
    assert np.linalg.norm(settled.tangent_in_base) == pytest.approx(1.0, abs=1e-12)


def _poisoned_copy(tmp_path: Path) -> Path:
    """The apple file with its wood, radius profile and centreline changed beyond recognition."""
    data = tomllib.loads(APPLE.read_text(encoding="utf-8"))
    data["wood"]["youngs_modulus_pa"] *= 3.0
    data["wood"]["shear_modulus_pa"] *= 3.0
    data["radius"] = {"points": [[0.0, 0.02], [0.3, 0.012], [0.6, 0.004]]}
    pts = np.array(data["centreline"]["points_in_base_m"])
    pts[1:, 2] += 0.1 * np.arange(1, len(pts))  # bent up by 0.1-0.5 m, a longer branch
    data["centreline"]["points_in_base_m"] = pts.tolist()
    data["masses"] = [m for m in data["masses"] if m["s_m"] < 0.5]
    path = tmp_path / "poisoned.toml"
    path.write_text(branch_toml(branch_from_dict(data)), encoding="utf-8")
    return path


def _listed(a: np.ndarray | None) -> list[float] | None:
    return None if a is None else np.asarray(a).tolist()


def _planner_inputs(rig: TrialRig) -> dict[str, object]:
    """Everything a planner is given: its config, the safety map, the perceived rest, the wrist model, the
    predictor's prior and the first plan of the force-aware planner."""
    st = rig.start_task(1)
    kit = rig.kit(st)
    assert kit.safety_map is not None and kit.perceived_rest is not None
    plan = kit.planners["force-aware"].plan(
        st.rest.p_start_in_base,
        st.rest.quat_start_xyzw,
        np.random.default_rng(0),
        quat_goal_xyzw=st.quat_goal_xyzw,
    )
    est = kit.predictor(rig.cfg).estimate
    return {
        "config": rig.cfg.model_dump(exclude={"branch": {"file"}}),
        "safety_map": (
            model_key(rig.cfg.model, None),
            kit.safety_map.base_in_base_m.tolist(),
            kit.safety_map.length_m,
        ),
        "perceived_rest": kit.perceived_rest.rest_coeffs.tolist(),
        "task": (
            st.rest.p_start_in_base.tolist(),
            st.rest.quat_start_xyzw.tolist(),
            st.quat_goal_xyzw.tolist(),
        ),
        "wrist": (kit.wrist_model.base.tolist(), kit.wrist_model.length_m, _listed(kit.wrist_model.rest)),
        "prior": repr(est),
        "first_plan": np.asarray(plan.p_grasp_in_base).tolist(),
    }


def test_no_planner_reads_the_branch_file(
    smoke_cfg: ExperimentConfig, smoke_model: BranchModel, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The planners' view of the branch is given a poisoned file; only the simulation's loader is told
    where the true one is. Anything but the simulation that read ``branch.file`` (its E, r(s), centreline,
    by any route) would see the poison and change what the planners are given."""
    import branchbench.sim.branch_compile as branch_compile

    names = ("force-aware", "predictive")
    true = _planner_inputs(TrialRig(_with_file(smoke_cfg, APPLE), smoke_model, names))
    poisoned = _poisoned_copy(tmp_path)
    real_loader = branch_compile.load_branch_file

    def simulation_loader(path: str | Path) -> object:
        return real_loader(APPLE if Path(path) == poisoned else path)

    monkeypatch.setattr(branch_compile, "load_branch_file", simulation_loader)
    seen = _planner_inputs(TrialRig(_with_file(smoke_cfg, poisoned), smoke_model, names))
    for key, value in true.items():
        assert seen[key] == value, f"the planners' {key} changed with the file's true values"
    assert (
        load_branch_file(poisoned).wood.youngs_modulus_pa
        == 3.0 * load_branch_file(APPLE).wood.youngs_modulus_pa
    )


def test_one_trial_runs_on_a_branch_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run"
    args = ["run-trials", "--config", str(SMOKE), "--starts", "1", "--trials", "1", "--variants", "baseline"]
    sets = [f"branch.file={APPLE}", f"campaign.goal_m={GOAL}", f"model.cache_dir={tmp_path / 'cache'}"]
    res = CliRunner().invoke(app, [*args, "--out", str(out), *[x for s in sets for x in ("--set", s)]])
    assert res.exit_code == 0, res.output
    with (out / "trials.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1
    row = rows[0]
    assert set(row) >= set(TrialResult.__dataclass_fields__)
    # The baseline follows its plan to the end: a success (it does not stop for force).
    assert row["outcome"] == "success", row["reason"]
    # the predictor's estimate, the oracle's load, and the median move of replans it never made
    not_baseline = {"ei_estimate_n_m2", "goal_least_load_n", "median_replan_move_m"}
    empty = [k for k in TrialResult.__dataclass_fields__ if k not in not_baseline and row[k] in ("", "nan")]
    assert not empty, f"empty cells: {empty}"
    settled = np.array([float(row[f"start_{a}"]) for a in "xyz"])
    # The start is the settled grasp point, below the stress-free one by the sag (millimetres).
    source = load_branch_file(APPLE)
    curve = source.curve()
    p_free = curve.points_at(np.array([curve.length_m - 0.10]))[0]
    assert 0.0 < p_free[2] - settled[2] < 0.04 and math.dist(settled, p_free) < 0.04


def test_a_branch_file_refuses_the_e_jitter(smoke_cfg: ExperimentConfig) -> None:
    """The jitter scales the config's E, which the file's branch does not have: refused at load."""
    from branchbench.config.overrides import apply_sets, parse_set
    from branchbench.errors import ConfigError

    with pytest.raises(ConfigError, match="branch.file: campaign.youngs_modulus_jitter"):
        apply_sets(
            smoke_cfg, [parse_set(f"branch.file={APPLE}"), parse_set("campaign.youngs_modulus_jitter=0.1")]
        )
