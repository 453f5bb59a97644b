"""Branch files (branchbench.config.branch_file) and their chain (branchbench.sim.branch_compile): one-line
errors, the compiled E I(s), G J(s) and mass, a tapered cantilever and a lumped weight against their closed
forms."""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest
from scipy.integrate import quad, tanhsinh

from branchbench.config.branch_file import BranchFile, branch_from_dict, branch_toml, load_branch_file
from branchbench.errors import ConfigError
from branchbench.sim.branch_compile import compile_branch, compiled_branch_xml, node_cover_m

E, G, RHO = 7.0e9, 5.6e8, 800.0  # [Pa], [Pa], [kg/m^3]
L = 0.8  # [m]
G0 = 9.81  # [m/s^2]


def _branch(**over: Any) -> dict[str, Any]:
    """A straight horizontal branch along +x, linearly tapered 8 -> 4 mm; ``over`` replaces top-level keys."""
    data: dict[str, Any] = {
        "name": "test",
        "centreline": {"points_in_base_m": [[0.0, 0.0, 0.0], [L, 0.0, 0.0]]},
        "radius": {"base_m": 0.008, "tip_m": 0.004, "exponent": 1.0},
        "wood": {"youngs_modulus_pa": E, "shear_modulus_pa": G, "density_kg_m3": RHO},
    }
    data.update(over)
    return data


@pytest.mark.parametrize(
    ("change", "names"),
    [
        ({"colour": "brown"}, "colour: unknown key"),
        ({"wood": {"youngs_modulus_pa": E, "shear_modulus_pa": G}}, "wood.density_kg_m3: missing"),
        ({"radius": {"base_m": 0.01}}, "radius: give base_m and tip_m"),
        ({"radius": {"base_m": 0.01, "tip_m": 0.005, "points": [[0.0, 0.01]]}}, "radius: give either"),
        ({"radius": {"points": [[0.1, 0.01], [0.5, 0.005]]}}, "points: s must start at 0"),
        ({"knots": [{"start_m": 0.5, "end_m": 0.4, "stiffness_factor": 2.0}]}, "knots[0]: end_m (0.4)"),
        ({"knots": [{"start_m": 0.5, "end_m": 0.9, "stiffness_factor": 2.0}]}, "knots[0].end_m: 0.9 m is"),
        ({"masses": [{"s_m": 1.0, "mass_kg": 0.1}]}, "masses[0].s_m: 1.0 m is beyond"),
        ({"masses": [{"s_m": 0.5, "mass_kg": True}]}, "masses[0].mass_kg: true/false"),
        ({"centreline": {"points_in_base_m": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]}}, "control points 0 and 1"),
        ({"centreline": {"points_in_base_m": [[0.0, 0.0, 0.0], [0.5, 0.0]]}}, "points_in_base_m[1]: 3 coord"),
    ],
)
def test_a_bad_branch_is_one_line_naming_the_field(change: dict[str, Any], names: str) -> None:
    with pytest.raises(ConfigError) as err:
        branch_from_dict(_branch(**change), "b.toml")
    text = str(err.value)
    assert "\n" not in text and text.startswith("b.toml: ") and names in text, text


def test_a_file_reads_back_to_the_same_branch_and_the_same_bytes(tmp_path: Path) -> None:
    masses = [{"kind": "fruit", "s_m": 0.6, "mass_kg": 0.15, "shoot_length_m": 0.03}]
    knots = [{"start_m": 0.2, "end_m": 0.25, "stiffness_factor": 3.0}]
    b = branch_from_dict(_branch(masses=masses, knots=knots))
    text = branch_toml(b, "a header")
    (tmp_path / "b.toml").write_text(text)
    again = load_branch_file(tmp_path / "b.toml")
    assert again == b and branch_toml(again, "a header") == text


def test_missing_file_and_bad_toml_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="branch file not found"):
        load_branch_file(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("name = \n")
    with pytest.raises(ConfigError, match="TOML syntax error") as err:
        load_branch_file(tmp_path / "bad.toml")
    assert "\n" not in str(err.value)


def test_the_shipped_examples_load_through_the_package() -> None:
    shipped = [p for p in resources.files("branchbench.configs").joinpath("branches").iterdir()]
    files = [p for p in shipped if p.name.endswith(".toml")]
    assert files, "no branch file is packaged"
    for p in files:
        b = branch_from_dict(tomllib.loads(p.read_text()), p.name)
        assert compile_branch(b).geometry.n_segments >= 30


def _compliance(b: BranchFile, twist: bool, lo: float, hi: float) -> float:
    """∫ ds / E I(s) (or G J) by tanh-sinh quadrature, piecewise between the knot's ends: another rule than
    the compiler's (QUADPACK), and one at ease with the taper's infinite r' at the tip."""
    f = b.twist_stiffness_at if twist else b.bending_stiffness_at
    cuts = [lo, *(x for x in b.arc_breaks_m() if lo < x < hi), hi]
    pairs = [(x0, x1) for x0, x1 in zip(cuts, cuts[1:], strict=False) if x1 - x0 > 1e-12]  # none of 4e-17 m
    pieces = [tanhsinh(lambda s: 1.0 / f(s, L), x0, x1, rtol=1e-13) for x0, x1 in pairs]
    return float(sum(p.integral for p in pieces))


def test_node_stiffness_is_the_integrated_compliance_of_e_i_s_and_g_j_s() -> None:
    """Each node's 1/k is ∫ ds / EI(s) over its stretch, knot included, for a pipe-model taper (exponent
    0.5); the chain's total is the continuum's. 1e-9: two quadrature rules, each to ~1e-12."""
    knots = [{"start_m": 0.30, "end_m": 0.36, "stiffness_factor": 4.0}]
    b = branch_from_dict(_branch(knots=knots, radius={"base_m": 0.008, "tip_m": 0.003, "exponent": 0.5}))
    c = compile_branch(b)
    for i, (lo, hi) in enumerate(node_cover_m(c.geometry)):
        assert 1.0 / c.sections.bending_n_m_rad[i] == pytest.approx(_compliance(b, False, lo, hi), rel=1e-9)
        assert 1.0 / c.sections.twist_n_m_rad[i] == pytest.approx(_compliance(b, True, lo, hi), rel=1e-9)
    assert (1.0 / c.sections.bending_n_m_rad).sum() == pytest.approx(_compliance(b, False, 0, L), rel=1e-9)
    plain = compile_branch(branch_from_dict(_branch(radius=b.radius.model_dump(exclude_none=True))))
    stiffer = c.sections.bending_n_m_rad / plain.sections.bending_n_m_rad  # the knot stiffens its nodes only
    inside = [i for i, (lo, hi) in enumerate(node_cover_m(c.geometry)) if lo >= 0.30 and hi <= 0.36]
    assert inside and np.allclose(stiffer[inside], 4.0, rtol=1e-12)
    far = [i for i, (lo, hi) in enumerate(node_cover_m(c.geometry)) if hi < 0.30 or lo > 0.36]
    assert np.allclose(stiffer[far], 1.0, rtol=1e-12)


def test_the_chain_weighs_the_wood_and_the_masses() -> None:
    """MuJoCo's body masses sum to ρ π ∫ r(s)² ds + the lumped masses (1e-9: straight, so the cylinders'
    chords are the arc)."""
    masses = [{"kind": "leaf", "s_m": 0.3, "mass_kg": 0.0005}, {"kind": "fruit", "s_m": 0.7, "mass_kg": 0.2}]
    b = branch_from_dict(_branch(masses=masses))
    m = mujoco.MjModel.from_xml_string(compiled_branch_xml(compile_branch(b), 0.05))
    wood = quad(lambda s: RHO * math.pi * float(b.radius_at(np.array(s), L)) ** 2, 0.0, L)[0]
    assert m.body_mass.sum() == pytest.approx(wood + 0.2005, rel=1e-9)


def _static_tip_z(b: BranchFile, gravity: float, tip_force_n: float = 0.0) -> float:
    """The tip's height after the chain settles (4 s; Rayleigh damping 0.2 s x k settles it to < 1e-8 m)."""
    xml = compiled_branch_xml(compile_branch(b), 0.2).replace(
        "<mujoco>", f'<mujoco><option timestep="0.001" integrator="implicitfast" gravity="0 0 {-gravity}"/>'
    )
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    tip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    body = int(m.site_bodyid[tip])
    for _ in range(4000):
        d.qfrc_applied[:] = 0.0
        force = np.array([0.0, 0.0, -tip_force_n])
        mujoco.mj_applyFT(m, d, force, np.zeros(3), d.site_xpos[tip], body, d.qfrc_applied)
        mujoco.mj_step(m, d)
    return float(d.site_xpos[tip][2])


def test_a_linearly_tapered_cantilever_deflects_as_its_closed_form() -> None:
    """Gravity off, a small tip load P on a cone 8 -> 4 mm over 0.8 m: δ = P ∫ (L - s)² / EI(s) ds, which for
    r = a + (b - a) s / L is 4 P L³ / (E π (b - a)³) [1/a - b/a² + b²/(3a³) - 1/(3b)]. The chain's hinges
    lump each stretch's compliance at its node: a midpoint rule, error O((ds / L)²) with 30 segments (the
    base node, lumped at its stretch's end, contributes the leading term); measured +0.12 %, 1 % asserted."""
    a, bb, P = 0.008, 0.004, 0.2  # [m], [m], [N]: δ ≈ 4 mm, 0.5 % of L, linear
    closed = (
        4 * P * L**3 / (E * math.pi * (bb - a) ** 3) * (1 / a - bb / a**2 + bb**2 / (3 * a**3) - 1 / (3 * bb))
    )
    b = branch_from_dict(_branch())
    check = P * quad(lambda s: (L - s) ** 2 / float(b.bending_stiffness_at(np.array(s), L)), 0, L)[0]
    assert closed == pytest.approx(check, rel=1e-10)  # the closed form is the integral
    delta = -_static_tip_z(b, 0.0, P)
    assert delta == pytest.approx(closed, rel=0.01)


def test_a_lumped_weight_at_the_tip_deflects_as_a_tip_load() -> None:
    """A uniform 6 mm rod under gravity with a 20 g mass at its tip: the mass adds P L³ / 3 EI with
    P = m g (its own weight, w L⁴ / 8 EI, is subtracted: superposition holds to (δ/L)² ~ 1e-4); 1 % for the
    chain's midpoint rule, as above (measured: own weight +0.11 %, the lumped weight +0.03 %)."""
    r, mass = 0.006, 0.02  # [m], [kg]
    uniform = {"base_m": r, "tip_m": r}
    bare = branch_from_dict(_branch(radius=uniform))
    loaded = branch_from_dict(_branch(radius=uniform, masses=[{"kind": "fruit", "s_m": L, "mass_kg": mass}]))
    EI = E * math.pi * r**4 / 4
    z_bare, z_loaded = _static_tip_z(bare, G0), _static_tip_z(loaded, G0)
    w = RHO * math.pi * r**2 * G0  # [N/m]
    assert -z_bare == pytest.approx(w * L**4 / (8 * EI), rel=0.01)
    assert z_bare - z_loaded == pytest.approx(mass * G0 * L**3 / (3 * EI), rel=0.01)


def test_a_grasp_inside_the_branch_leaves_a_free_tip() -> None:
    """Grasped at 0.6 m: 30 segments of 2 cm to the grasp node, then as many as fit to the tip; the grasp
    site sits on the centreline there (1e-12 m: the node is placed on it)."""
    b = branch_from_dict(
        _branch(centreline={"points_in_base_m": [[0, 0, 0], [0.4, 0.0, 0.1], [L, 0.1, 0.1]]})
    )
    c = compile_branch(b, grasp_arc_length_m=0.6)
    n_tip = round((c.length_m - 0.6) / 0.02)
    assert n_tip >= 10 and (c.geometry.grasp_vertex, c.geometry.n_vertices) == (30, 31 + n_tip)
    m = mujoco.MjModel.from_xml_string(compiled_branch_xml(c, 0.05))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    grasp = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "grasp_point")]
    assert np.abs(grasp - b.curve().points_at(np.array([0.6]))[0]).max() < 1e-12
    with pytest.raises(ConfigError, match="not on the branch"):
        compile_branch(b, grasp_arc_length_m=0.9)
