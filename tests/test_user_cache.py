"""The user cache (one per user, shared by every command), the solver compiled to C, and build progress.

The compiled solver must give the dense map of the virtual machine: zones identical, forces and energies
within FORCE_RTOL (relative). Measured on the paper's 71 x 141 map (x86-64, gcc 12, -ffp-contract=off):
no difference at all, bitwise; the tolerance leaves room for another compiler's libm, never for a change
of a local minimum (which moves a force by percents).
"""

from __future__ import annotations

import io
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.sections import ModelConfig
from branchbench.io.progress import BuildLines, build_progress, reporting_builds
from branchbench.io.user_cache import (
    ENV_VAR,
    cache_entries,
    cache_root,
    clear_cache,
    private_file,
)
from branchbench.model.branch_model import BranchModel
from branchbench.model.safety_map import build_dense_map, load_or_build_dense_map
from branchbench.model.shape_zones import zone_codes

FORCE_RTOL = 1e-9
runner = CliRunner()
SMALL = {"dense_r_cells": 21, "dense_z_cells": 41}  # the smoke config's grid: ~700 solved nodes


def test_cache_root_precedence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "env"))
    assert cache_root(tmp_path / "cfg") == tmp_path / "cfg"  # model.cache_dir wins
    assert cache_root(None) == tmp_path / "env"
    monkeypatch.delenv(ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform == "linux":
        assert cache_root(None) == tmp_path / "xdg" / "branchbench"


def test_clear_removes_only_branchbench_files(tmp_path: Path) -> None:
    root = tmp_path / "c"
    (root / "solvers").mkdir(parents=True)
    (root / "dense_map_0123.npz").write_bytes(b"x" * 10)
    (root / "solvers" / "branch_nlp_ab.so").write_bytes(b"y" * 5)
    (root / "history.jsonl").write_text("{}\n")
    (root / "notes.txt").write_text("mine")
    outside = tmp_path / "precious.npz"
    outside.write_text("keep")
    (root / "dense_map_link.npz").symlink_to(outside)
    kinds = sorted(e.kind for e in cache_entries(root))
    assert kinds == ["compiled solver", "dense map", "run history"]
    removed = clear_cache(root)
    assert sum(e.size_bytes for e in removed) == 10 + 5 + 3
    assert sorted(p.name for p in root.iterdir()) == ["dense_map_link.npz", "notes.txt"]
    assert outside.read_text() == "keep"


def test_cache_commands(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "c"))
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "dense_map_00.npz").write_bytes(b"z" * 2_000_000)
    res = runner.invoke(app, ["cache", "info"])
    assert res.exit_code == 0, res.output
    assert f"cache: {tmp_path / 'c'} (the environment variable {ENV_VAR})" in res.output
    assert "dense_map_00.npz" in res.output and "1 files, 2.00 MB" in res.output
    res = runner.invoke(app, ["cache", "clear"])
    assert res.exit_code == 0 and "removed 1 files (2.00 MB)" in res.output
    assert list((tmp_path / "c").iterdir()) == []


def test_private_file_refuses_what_others_can_write(tmp_path: Path) -> None:
    lib = tmp_path / "lib.so"
    lib.write_bytes(b"\0")
    os.chmod(tmp_path, 0o700)
    os.chmod(lib, 0o700)
    assert private_file(lib)
    os.chmod(lib, 0o720)
    assert not private_file(lib)
    os.chmod(lib, 0o700)
    os.chmod(tmp_path, 0o777)
    assert not private_file(lib)
    os.chmod(tmp_path, 0o700)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_build_lines_start_every_interval_and_end() -> None:
    out, clock = io.StringIO(), Clock()
    lines = BuildLines(out, interval_s=10.0, clock=clock)
    lines("solving map k", 0, 14)
    clock.t = 4.0
    lines("solving map k", 3, 14)  # within the interval: silent
    clock.t = 11.0
    lines("solving map k", 7, 14)
    clock.t = 75.0
    lines("solving map k", 14, 14)
    assert out.getvalue().splitlines() == [
        "solving map k ...",
        "solving map k: 50 % after 0:00:11",
        "solving map k: done in 0:01:15",
    ]


def test_builds_are_reported_only_where_installed() -> None:
    assert build_progress() is None  # a library call hears nothing
    out = io.StringIO()
    with reporting_builds(BuildLines(out)) as rep:
        assert build_progress() is rep
    assert build_progress() is None


def test_solving_a_map_reports_progress(tmp_path: Path) -> None:
    """A map solved the first time, under the command line's reporter, says so, then says it is done;
    read from the cache, it says nothing."""
    model = BranchModel(ModelConfig(cache_dir=tmp_path, **SMALL))
    out = io.StringIO()
    with reporting_builds(BuildLines(out)):
        load_or_build_dense_map(model)
    lines = [ln for ln in out.getvalue().splitlines() if ln.startswith("solving dense safety map")]
    assert lines[0].endswith(f"(once, then cached in {tmp_path}) ...") and "done in" in lines[-1]
    out2 = io.StringIO()
    with reporting_builds(BuildLines(out2)):
        load_or_build_dense_map(BranchModel(ModelConfig(cache_dir=tmp_path, **SMALL)))
    assert out2.getvalue() == ""


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
def test_compiled_solver_gives_the_virtual_machines_map(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    compiled_model = BranchModel(ModelConfig(cache_dir=tmp_path / "c", **SMALL))
    compiled = build_dense_map(compiled_model)
    assert list((tmp_path / "c" / "solvers").glob("branch_nlp_*.so")), "the solver was not compiled"
    monkeypatch.setenv("BRANCHBENCH_COMPILE", "0")
    vm = build_dense_map(BranchModel(ModelConfig(cache_dir=tmp_path / "vm", **SMALL)))
    assert not (tmp_path / "vm" / "solvers").exists()
    assert np.array_equal(compiled.zones, vm.zones)
    assert np.array_equal(np.isnan(compiled.force_hat), np.isnan(vm.force_hat))
    np.testing.assert_allclose(compiled.force_hat, vm.force_hat, rtol=FORCE_RTOL, atol=1e-12)
    np.testing.assert_allclose(compiled.energy_hat, vm.energy_hat, rtol=FORCE_RTOL, atol=1e-12)


def test_a_foreign_library_in_the_cache_is_not_loaded(tmp_path: Path) -> None:
    """A library that others can write is never loaded: the solver stays in the virtual machine and the
    map is the same."""
    cache = tmp_path / "c"
    first = build_dense_map(BranchModel(ModelConfig(cache_dir=cache, **SMALL)))
    libs = list((cache / "solvers").glob("*.so"))
    if not libs:
        pytest.skip("no C compiler: nothing compiled")
    for lib in libs:
        lib.write_bytes(b"not a library")
        os.chmod(lib, 0o777)
    again = build_dense_map(BranchModel(ModelConfig(cache_dir=cache, **SMALL)))
    assert np.array_equal(first.zones, again.zones)


def test_zone_codes_do_not_depend_on_the_block(tmp_path: Path) -> None:
    """A shape's zone is the same classified alone or among 300 others (the blocks are 128 shapes)."""
    model = BranchModel(ModelConfig(cache_dir=tmp_path, **SMALL))
    dense = build_dense_map(model)
    ok = ~np.isnan(dense.energy_hat)
    a = dense.coeffs[ok][:300]
    z = np.broadcast_to(dense.z_hat, dense.zones.shape)[ok][:300]
    together = zone_codes(model.basis, a, z, model.cfg.zone_tolerance)
    alone = np.array(
        [zone_codes(model.basis, a[k : k + 1], z[k : k + 1], model.cfg.zone_tolerance)[0] for k in range(300)]
    )
    assert np.array_equal(together, alone)
    assert np.array_equal(together, dense.zones[ok][:300])
    assert len(set(together.tolist())) >= 2  # the sample holds more than one zone
