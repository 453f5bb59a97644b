"""Safety zones: dense map quality, caching, 3D lookup, and the default scene's zone criterion."""

from __future__ import annotations

import numpy as np
import pytest

from branchbench.config import ModelConfig, load_config
from branchbench.model import BranchModel
from branchbench.safety_map import (
    SafetyMap,
    Zone,
    load_or_build_dense_map,
    load_or_build_safety_map,
    model_key,
    sample_safety_map,
    zone_code,
)


@pytest.fixture(scope="session")
def model_cfg(tmp_path_factory: pytest.TempPathFactory) -> ModelConfig:
    # The default model settings (the map the planner uses), cached in a temp dir for this session.
    return ModelConfig(cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def model(model_cfg: ModelConfig) -> BranchModel:
    return BranchModel(model_cfg)


@pytest.fixture(scope="session")
def dense(model: BranchModel):  # noqa: ANN201
    return load_or_build_dense_map(model)


def test_cache_round_trip(model: BranchModel, dense) -> None:  # noqa: ANN001
    again = load_or_build_dense_map(model)  # second call reads the npz written by the fixture
    assert again.key == dense.key == model_key(model.cfg)
    assert np.array_equal(again.zones, dense.zones)
    assert np.array_equal(again.force_hat, dense.force_hat, equal_nan=True)


def test_cache_key_follows_settings(model_cfg: ModelConfig) -> None:
    assert model_key(model_cfg) != model_key(model_cfg.model_copy(update={"fourier_order": 3}))
    assert model_key(model_cfg) == model_key(model_cfg.model_copy(update={"cache_dir": "elsewhere"}))


def test_no_isolated_cell_flips_under_a_careful_resolve(model: BranchModel, dense) -> None:  # noqa: ANN001
    """A cell whose zone differs from all its in-reach 4-neighbours is re-solved from every analytic
    start and every neighbour's solution (8-neighbourhood); the lowest energy must keep its zone."""
    Z = dense.zones
    nr, nz = Z.shape
    checked = 0
    for i in range(nr):
        for j in range(nz):
            nb = [
                (i + a, j + b)
                for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + a < nr and 0 <= j + b < nz
            ]
            r, z = dense.r_hat[i], dense.z_hat[j]
            if r * r + z * z > 1.0 or not nb or any(Z[p] == Z[i, j] for p in nb):
                continue
            ring = [
                dense.coeffs[i + a, j + b]
                for a in (-1, 0, 1)
                for b in (-1, 0, 1)
                if 0 <= i + a < nr and 0 <= j + b < nz and np.isfinite(dense.coeffs[i + a, j + b]).all()
            ]
            shape = model.solve(r, z, 1.0, warm_starts=ring)
            assert zone_code(shape.zone) == Z[i, j], f"isolated cell ({r:.3f}, {z:.3f}) flips"
            checked += 1
    assert checked < 0.01 * Z.size  # isolated cells must be rare in the first place


def test_sampled_map_agrees_with_dense_map(model: BranchModel, dense) -> None:  # noqa: ANN001
    rng = np.random.default_rng(7)
    sampled = sample_safety_map(model, dense, 0.8, 150, rng, 7)
    smap = SafetyMap(dense, np.zeros(3), 0.8)
    pts3 = np.column_stack([sampled.points_m[:, 0], np.zeros(150), sampled.points_m[:, 1]])
    looked_up, _ = smap.zone_of(pts3)
    # Nearest-node lookup can differ only next to a zone boundary (within one cell): allow 10%.
    assert np.mean(looked_up == sampled.zones) > 0.9
    assert sampled.seed == 7 and len(sampled.shapes) == 150


def test_lookup_vectorized_equals_scalar_and_is_rotation_invariant(dense) -> None:  # noqa: ANN001
    base = np.array([0.3, 0.2, -0.3])
    smap = SafetyMap(dense, base, 1.0)
    rng = np.random.default_rng(0)
    pts = base + rng.uniform(-1.1, 1.1, size=(2000, 3))
    zones, force = smap.zone_of(pts)
    assert all(smap.zone_code(p) == z for p, z in zip(pts, zones, strict=True))
    far = np.linalg.norm(pts - base, axis=1) > 1.0
    assert np.all(zones[far] == Zone.RISKY)
    # Rotating about the vertical axis through the base keeps r and z: same zone, rotated force.
    c, s = np.cos(1.1), np.sin(1.1)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    zr, fr = smap.zone_of(base + (pts - base) @ Rz.T)
    assert np.array_equal(zr, zones)
    ok = np.isfinite(force).all(1)
    assert np.allclose(fr[ok], force[ok] @ Rz.T, atol=1e-9)


def test_lookup_force_matches_model(model: BranchModel, dense) -> None:  # noqa: ANN001
    """Bilinear force lookup vs a direct solve in the safe band; the grid spacing (1/70 L) bounds the
    interpolation error to a few percent of the force."""
    L = 1.0
    smap = SafetyMap(dense, np.zeros(3), L)
    for r, z in [(0.35, 0.85), (0.5, 0.75), (0.2, 0.9)]:
        shape = model.solve(r, z, L)
        _, f = smap.zone_of(np.array([[r, 0.0, z]]))
        assert np.allclose(f[0, [0, 2]], shape.tip_force_over_EI, rtol=0.05, atol=0.05)


def test_paper_starts_goal_and_segments_are_safe(model_cfg: ModelConfig) -> None:
    """The default-scene criterion: every paper start, the goal and each straight start-goal segment
    are within reach and in the model's safe zone."""
    cfg = load_config("configs/paper.toml")
    smap = load_or_build_safety_map(
        model_cfg.model_copy(update=cfg.model.model_dump(exclude={"cache_dir"})),
        cfg.branch.grasp_arc_length_m,
        np.array(cfg.scene.branch_base_in_base_m),
    )
    goal = np.array(cfg.campaign.goal_m)
    for start in cfg.campaign.starts_m:
        seg = np.linspace(start, goal, 60)
        zones, _ = smap.zone_of(seg)
        assert np.all(zones == Zone.SAFE), f"start {start}: zones {np.bincount(zones, minlength=3)}"


def test_single_point_path_equals_batch_path(dense) -> None:  # noqa: ANN001
    smap = SafetyMap(dense, np.array([0.3, 0.2, -0.3]), 0.9)
    pts = np.array([0.3, 0.2, -0.3]) + np.random.default_rng(3).uniform(-0.9, 0.9, size=(300, 3))
    zones, force = smap.zone_of(pts)
    for p, z, f in zip(pts, zones, force, strict=True):
        z1, f1 = smap.zone_of(p)
        assert z1[0] == z
        assert np.allclose(f1[0], f, equal_nan=True, atol=1e-12)


def test_zones_only_lookup_equals_zone_of(dense) -> None:  # noqa: ANN001
    smap = SafetyMap(dense, np.array([0.3, 0.2, -0.3]), 1.0)
    pts = np.array([0.3, 0.2, -0.3]) + np.random.default_rng(5).uniform(-1.1, 1.1, size=(5000, 3))
    assert np.array_equal(smap.zones_of(pts), smap.zone_of(pts)[0])
