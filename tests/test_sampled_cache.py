"""The sampled safety map's cache (branchbench.model.sampled_cache) and the safety-map CSV writer."""

from __future__ import annotations

import io
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from branchbench.config.sections import ModelConfig
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import SampledMap, load_or_build_dense_map, sample_safety_map
from branchbench.model.sampled_cache import (
    load_or_sample_safety_map,
    load_sampled_map,
    sampled_key,
    sampled_map_path,
    save_sampled_map,
)
from branchbench.report.safety_map_figures import columns_csv, sampled_columns

N = 40  # points: enough to hold all three zones and unreachable (unsolved) ones in the +-L box
L_M = 0.8


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> BranchModel:
    return BranchModel(ModelConfig(cache_dir=tmp_path_factory.mktemp("cache")))


@pytest.fixture(scope="module")
def solved(model: BranchModel) -> SampledMap:
    dense = load_or_build_dense_map(model)
    return sample_safety_map(model, dense, L_M, N, np.random.default_rng(5), 5)


def _same(a: SampledMap, b: SampledMap) -> None:
    """Every field of every shape equal (exactly: the cache stores the solver's own numbers, and a curve is
    evaluated again from the same coefficients by the same code)."""
    assert np.array_equal(a.points_m, b.points_m) and a.length_m == b.length_m and a.seed == b.seed
    for s, t in zip(a.shapes, b.shapes, strict=True):
        assert (s.ok, s.zone, s.reason, s.solve_time_s) == (t.ok, t.zone, t.reason, t.solve_time_s)
        for name in ("tip_m", "coeffs", "points", "tip_force_over_EI"):
            assert np.array_equal(getattr(s, name), getattr(t, name), equal_nan=True), name
        assert s.energy_over_EI == t.energy_over_EI or (np.isnan(s.energy_over_EI) and not s.ok)


def test_a_cached_map_is_the_solved_one(model: BranchModel, solved: SampledMap, tmp_path: Path) -> None:
    assert {s.zone for s in solved.shapes} == {"safe", "caution", "risky"}
    assert not all(s.ok for s in solved.shapes)  # unreachable corners of the box are cached too
    key = sampled_key(model.cfg, L_M, N, 5)
    save_sampled_map(solved, key, tmp_path / "m.npz")
    _same(solved, load_sampled_map(tmp_path / "m.npz", key, N, model))


def test_the_key_follows_what_decides_the_map(model: BranchModel) -> None:
    key = sampled_key(model.cfg, L_M, N, 5)
    others = [
        sampled_key(model.cfg, L_M, N, 6),
        sampled_key(model.cfg, L_M, N + 1, 5),
        sampled_key(model.cfg, 0.81, N, 5),
        sampled_key(model.cfg.model_copy(update={"curve_points": 65}), L_M, N, 5),
    ]
    assert len({key, *others}) == 5
    assert sampled_key(model.cfg.model_copy(update={"cache_dir": "/elsewhere"}), L_M, N, 5) == key


def test_load_or_sample_solves_once_then_reads(model: BranchModel, solved: SampledMap) -> None:
    dense = load_or_build_dense_map(model)
    path = sampled_map_path(model.cfg, sampled_key(model.cfg, L_M, N, 5))
    path.unlink(missing_ok=True)
    first, cached = load_or_sample_safety_map(model, dense, L_M, N, np.random.default_rng(5), 5)
    assert not cached and path.is_file()
    again, cached = load_or_sample_safety_map(model, dense, L_M, N, np.random.default_rng(5), 5)
    assert cached
    _same(first, again)
    assert np.array_equal(first.zones, solved.zones)  # and a fresh solve gives the same map


def _rewrite(src: Path, dst: Path, **replace: np.ndarray) -> None:
    """Copy a cache, with some members' arrays replaced."""
    with np.load(src, allow_pickle=False) as f:
        members = {k: f[k] for k in f.files}
    members.update(replace)
    buf = io.BytesIO()
    np.savez(buf, **members)
    dst.write_bytes(buf.getvalue())


@pytest.mark.parametrize(
    "crafted, needle",
    [
        ("nan-energy", "not finite exactly where a point was solved"),
        ("unknown-zone", "unknown zone codes"),
        ("inf-point", "not finite"),
        ("other-key", "made for key"),
        ("short", "declares"),
        ("huge-header", r"declares float64 \(1099511627776,\)"),
        ("extra-member", "are not a sampled map's"),
    ],
)
def test_crafted_caches_are_refused(
    model: BranchModel, solved: SampledMap, tmp_path: Path, crafted: str, needle: str
) -> None:
    key = sampled_key(model.cfg, L_M, N, 5)
    good, bad = tmp_path / "good.npz", tmp_path / "bad.npz"
    save_sampled_map(solved, key, good)
    with np.load(good, allow_pickle=False) as f:
        energy, zone, points = f["energy_over_EI"].copy(), f["zone"].copy(), f["points_m"].copy()
        meta = f["meta"]
    ok = np.array([s.ok for s in solved.shapes])
    if crafted == "nan-energy":
        energy[np.flatnonzero(ok)[0]] = np.nan
        _rewrite(good, bad, energy_over_EI=energy)
    elif crafted == "unknown-zone":
        zone[0] = 7
        _rewrite(good, bad, zone=zone)
    elif crafted == "inf-point":
        points[1, 0] = np.inf
        _rewrite(good, bad, points_m=points)
    elif crafted == "other-key":
        _rewrite(good, bad, meta=np.array(["0" * 16, *meta[1:]]))
    elif crafted == "short":
        _rewrite(good, bad, energy_over_EI=energy[:-1])
    elif crafted == "huge-header":  # a header declaring 2**40 floats over a member of a few bytes
        with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bad, "w") as zout:
            for name in zin.namelist():
                data = zin.read(name)
                if name == "solve_time_s.npy":
                    data = data.replace(f"({N},)".encode(), b"(1099511627776,)", 1)
                zout.writestr(name, data)
    else:
        _rewrite(good, bad, payload=np.zeros(3))
    with pytest.raises(ValueError, match=needle):
        load_sampled_map(bad, key, N, model)


def test_the_csv_is_what_pandas_writes(solved: SampledMap) -> None:
    columns = sampled_columns(solved)
    expected = pd.DataFrame(columns).to_csv(index=False, float_format="%.6g").encode()
    assert columns_csv(columns) == expected
    assert b",," in expected  # unsolved points: empty cells, as pandas writes NaN


def test_plan_and_safety_map_leave_the_heavy_libraries_unloaded() -> None:
    """`plan` builds its planners without the simulation (MuJoCo) and `safety-map` writes its table without
    pandas: importing their modules loads neither (timing itself is scripts/bench_cli.py's)."""
    code = (
        "import sys, branchbench.experiment.standalone_plan, branchbench.report.safety_map_figures; "
        "print([m for m in ('mujoco', 'pandas', 'branchbench.sim.simulation') if m in sys.modules])"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
