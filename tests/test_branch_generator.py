"""The branch generator (branchbench.config.branch_generator) and the ``branches`` commands: a seed gives
a family byte for byte, the family stays in its ranges, bad flags are one line, ``show`` draws a figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.branch_file import load_branch_file
from branchbench.config.branch_generator import FamilyRanges, generate_family
from branchbench.sim.branch_compile import compile_branch

runner = CliRunner()
R = FamilyRanges()


def _generate(out: Path, *flags: str) -> None:
    res = runner.invoke(app, ["branches", "generate", "--out", str(out), *flags])
    assert res.exit_code == 0, res.output


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def test_a_seed_gives_its_family_byte_for_byte(tmp_path: Path) -> None:
    _generate(tmp_path / "a", "--n", "12", "--seed", "11")
    _generate(tmp_path / "b", "--n", "12", "--seed", "11")
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert len(a) == 13 and "family.json" in a  # 12 branches and the record
    assert a == b


def test_another_seed_gives_another_family(tmp_path: Path) -> None:
    _generate(tmp_path / "a", "--n", "5", "--seed", "11")
    _generate(tmp_path / "b", "--n", "5", "--seed", "12")
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert a.keys() == b.keys()
    assert all(a[k] != b[k] for k in a if k.startswith("branch-"))


def test_the_generator_uses_only_the_generator_passed_in() -> None:
    """No global RNG: numpy's legacy state is untouched, and two generators of one seed agree."""
    before = np.random.get_state()[1].copy()  # type: ignore[index]  # noqa: NPY002  (checked, not used)
    one = generate_family(4, np.random.default_rng(3))
    assert np.array_equal(np.random.get_state()[1], before)  # type: ignore[index]  # noqa: NPY002
    assert one == generate_family(4, np.random.default_rng(3))


def _within(x: float, r: tuple[float, float], rel: float = 1e-9) -> bool:
    return r[0] * (1 - rel) - 1e-12 <= x <= r[1] * (1 + rel) + 1e-12


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_branch_is_within_its_ranges_and_compiles(seed: int) -> None:
    """Ranges as drawn (rounding to the written digits: 1e-3 relative at most); the centreline's length
    within 1 % of the drawn length (the spline through the control points is longer than their polygon by
    (h κ)² / 24 < 1e-3)."""
    for b in generate_family(30, np.random.default_rng(seed)):
        curve = b.curve()
        L = curve.length_m
        assert _within(L, R.length_m, 0.01), (b.name, L)
        assert b.radius.base_m is not None and b.radius.tip_m is not None
        assert _within(2 * b.radius.base_m, R.base_diameter_m, 1e-3), b.name
        assert _within(b.radius.tip_m, R.tip_radius_m, 1e-3) and _within(
            b.radius.exponent, R.taper_exponent, 1e-3
        )
        w = b.wood
        assert _within(w.youngs_modulus_pa, R.youngs_modulus_pa, 1e-3)
        assert _within(w.shear_modulus_pa / w.youngs_modulus_pa, R.shear_ratio, 2e-3)
        assert _within(w.density_kg_m3, R.density_kg_m3, 1e-3)
        kinds = [m.kind for m in b.masses]
        assert kinds.count("flower") == 1, b.name
        for m in b.masses:
            limits = {"leaf": R.leaf_mass_kg, "flower": R.flower_mass_kg}
            fruit = R.apple_mass_kg if b.species == "apple" else R.cherry_spur_mass_kg
            assert _within(m.mass_kg, limits.get(m.kind, fruit), 1e-3), (b.name, m)
        if "fruit" in kinds:
            assert 2 * b.radius.base_m >= R.fruit_min_base_diameter_m
        tip = curve.points_at(np.array([L]))[0]
        assert all(_within(x, r, 1e-5) for x, r in zip(tip, R.tip_box_in_base_m, strict=True)), (b.name, tip)
        c = compile_branch(b)
        assert np.all(np.diff(c.sections.radius_m[: c.geometry.grasp_vertex]) <= 1e-12)  # tapers, base to tip


def _one_line_error(args: list[str], needle: str) -> None:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("branchbench: error:") and needle in lines[0], res.output
    assert "Traceback" not in res.output


def test_bad_flags_are_one_line(tmp_path: Path) -> None:
    out = str(tmp_path / "f")
    _one_line_error(["branches", "generate", "--out", out, "--seed", "1", "--n", "0"], "--n")
    _one_line_error(["branches", "generate", "--out", out, "--seed", "-1"], "--seed")
    _one_line_error(["branches", "generate", "--out", out, "--seed", "x"], "--seed")
    _one_line_error(["branches", "generate", "--out", out], "--seed")
    _one_line_error(["branches", "show", str(tmp_path / "none")], "no such branch file")


def test_a_non_empty_directory_is_refused_unless_forced(tmp_path: Path) -> None:
    out = tmp_path / "f"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    _one_line_error(["branches", "generate", "--out", str(out), "--seed", "1", "--n", "4"], "--force")
    assert [p.name for p in out.iterdir()] == ["mine.txt"]
    _generate(out, "--seed", "1", "--n", "4", "--force")
    _generate(out, "--seed", "2", "--n", "2", "--force")  # the old family's extra branches go
    assert sorted(p.name for p in out.iterdir()) == [
        "branch-000.toml",
        "branch-001.toml",
        "family.json",
        "mine.txt",
    ]


def test_show_draws_a_family_in_one_figure(tmp_path: Path) -> None:
    fam = tmp_path / "f"
    _generate(fam, "--seed", "5", "--n", "6")
    res = runner.invoke(app, ["branches", "show", str(fam)])
    assert res.exit_code == 0 and "(6 branches)" in res.output, res.output
    assert (fam / "branches.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = runner.invoke(
        app, ["branches", "show", str(fam / "branch-002.toml"), "--out", str(tmp_path / "b.svg")]
    )
    assert res.exit_code == 0 and b"<svg" in (tmp_path / "b.svg").read_bytes()[:400]


def test_show_names_a_bad_file_and_its_field(tmp_path: Path) -> None:
    fam = tmp_path / "f"
    _generate(fam, "--seed", "5", "--n", "2")
    bad = fam / "branch-001.toml"
    bad.write_text(bad.read_text().replace("[wood]", "[wood]\ncolour = 1"))
    _one_line_error(["branches", "show", str(fam)], f"{bad}: wood.colour: unknown key")
    assert load_branch_file(fam / "branch-000.toml").name == "branch-000"
