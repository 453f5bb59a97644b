"""The rod's deformation energy (branchbench.sim.deformation) against the closed forms of a cantilever:
a tip load stores F^2 L^3 / (6 E I), a tip twist G J theta^2 / (2 L), the rest shape nothing, and the sum
is the spring potential MuJoCo itself reports with mjENBL_ENERGY."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from branchbench.config.experiment import ExperimentConfig
from branchbench.sim.branch_rod import branch_geometry, branch_xml, rod_vertices_on_curve
from branchbench.sim.deformation import deformation_energy_j, rod_springs

BASE = np.array([0.5, 0.0, -1.5])


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    """The default branch (its rod alone is built here, straight and vertical from BASE, gravity off)."""
    return ExperimentConfig()


def _rod(cfg: ExperimentConfig, rest: np.ndarray | None = None) -> tuple[mujoco.MjModel, mujoco.MjData]:
    xml = branch_xml(cfg.branch, BASE, rest).replace(
        "<mujoco>", '<mujoco><option timestep="0.002" integrator="discrete" gravity="0 0 0"/>'
    )
    m = mujoco.MjModel.from_xml_string(xml)
    return m, mujoco.MjData(m)


def _segments(m: mujoco.MjModel, n: int) -> np.ndarray:
    return np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"rod_{i}") for i in range(n)])


def _hold(m: mujoco.MjModel, d: mujoco.MjData, body: int, force: np.ndarray, torque: np.ndarray) -> None:
    """Load ``body`` at its origin with a constant force [N] and torque [N m] for 12 s: the rod's first
    bending mode, the least damped (Rayleigh damping grows with frequency), has then settled to < 1e-5 of
    its deflection (after 4 s it still carried 0.3 % of it)."""
    for _ in range(round(12.0 / m.opt.timestep)):
        d.qfrc_applied[:] = 0.0
        mujoco.mj_applyFT(m, d, force, torque, d.xpos[body], body, d.qfrc_applied)
        mujoco.mj_step(m, d)


def test_springs_are_every_rod_joint(cfg: ExperimentConfig) -> None:
    """Three hinges per node and the axial slide, each with its compiled stiffness."""
    m, _ = _rod(cfg)
    geo = branch_geometry(cfg.branch)
    springs = rod_springs(m, _segments(m, geo.n_segments))
    assert len(springs.qpos_adr) == 3 * geo.n_segments + 1
    assert (springs.stiffness > 0).all()


def test_zero_at_rest_in_a_curved_compiled_shape(cfg: ExperimentConfig) -> None:
    """The energy is measured from the compiled (stress-free) shape, curved or not: zero there, exactly."""
    geo = branch_geometry(cfg.branch)
    L = cfg.branch.grasp_arc_length_m
    a = np.linspace(0.0, 1.0, 40)
    arc = BASE + np.column_stack([0.8 * (1 - np.cos(a)), np.zeros_like(a), 0.8 * np.sin(a)])
    m, d = _rod(cfg, rod_vertices_on_curve(arc, geo, L))
    mujoco.mj_forward(m, d)
    assert deformation_energy_j(rod_springs(m, _segments(m, geo.n_segments)), d.qpos) == 0.0


def test_tip_load_stores_f2_l3_over_6ei(cfg: ExperimentConfig) -> None:
    """A small lateral load F at the grasp point: U = F^2 L^3 / (6 E I) to 0.2 % (the chain is the midpoint
    rule of the continuum's compliance, O((ds/L)^2) ~ 0.1 %, as its deflection in test_branch_rod.py; 0.04 %
    measured); U = F delta / 2 (Clapeyron: the work of a load raised from zero) to 5e-4, the geometric
    nonlinearity at delta = 0.9 % of L being ~ (delta/L)^2 = 1e-4 (4e-5 measured); and MuJoCo's own
    potential (mjENBL_ENERGY: energy[0], springs only with gravity off) to 1e-9 relative: the same sum."""
    m, d = _rod(cfg)
    geo = branch_geometry(cfg.branch)
    bodies = _segments(m, geo.n_segments)
    g = geo.grasp_vertex
    mujoco.mj_forward(m, d)
    x0 = d.xpos[bodies[g], 0]
    F = 0.05  # [N]: 18 mm at the grasp point
    _hold(m, d, bodies[g], np.array([F, 0.0, 0.0]), np.zeros(3))
    U = deformation_energy_j(rod_springs(m, bodies), d.qpos)
    L, EI = cfg.branch.grasp_arc_length_m, cfg.branch.bending_stiffness_n_m2
    assert U == pytest.approx(F**2 * L**3 / (6 * EI), rel=2e-3)
    assert U == pytest.approx(F * (d.xpos[bodies[g], 0] - x0) / 2, rel=5e-4)
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    mujoco.mj_forward(m, d)
    assert U == pytest.approx(d.energy[0], rel=1e-9)


def test_tip_twist_stores_gj_theta2_over_2l(cfg: ExperimentConfig) -> None:
    """A torque T about the straight rod's axis at the grasp segment twists it by theta: U = G J theta^2 /
    (2 L) with L the arc length to that segment's middle (the twist hinges' compliances sum to it exactly:
    node i stands for [s_i - ds/2, s_i + ds/2]), and U = T theta / 2, each to 1e-6 (the twist modes are
    overdamped: 3e-12 measured)."""
    m, d = _rod(cfg)
    geo = branch_geometry(cfg.branch)
    bodies = _segments(m, geo.n_segments)
    g = geo.grasp_vertex
    T = 0.05  # [N m]: a few degrees
    _hold(m, d, bodies[g], np.zeros(3), np.array([0.0, 0.0, T]))
    R = d.xmat[bodies[g]].reshape(3, 3)
    theta = math.atan2(R[1, 0], R[0, 0])  # the segment's x axis turned about the vertical
    U = deformation_energy_j(rod_springs(m, bodies), d.qpos)
    GJ = cfg.branch.shear_modulus_pa * math.pi * cfg.branch.radius_m**4 / 2.0
    L_mid = (g + 0.5) * geo.ds_m
    assert theta == pytest.approx(T * L_mid / GJ, rel=1e-6)
    assert U == pytest.approx(GJ * theta**2 / (2 * L_mid), rel=1e-6)
    assert U == pytest.approx(T * theta / 2, rel=1e-6)
