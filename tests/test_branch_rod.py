"""The branch as a chain of rigid segments (branchbench.sim.branch_rod) against the closed forms of a rod:
bending, twist through the clamped gripper, axial stretch, and its stress-free shape."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.overrides import with_overrides
from branchbench.geometry.orientation import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from branchbench.model.grasp import grasp_rotation
from branchbench.sim.branch_rod import (
    AXIAL_JOINT,
    branch_geometry,
    branch_xml,
    hinge_angles_on_curve,
    node_positions,
    node_stiffness,
    segment_frames,
)
from branchbench.sim.simulation import Simulation

BASE = np.array(
    [0.5, 0.0, -1.5]
)  # a vertical branch whose straight grasp point (0.5, 0, 0.5) the UR5 reaches


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    return with_overrides(
        ExperimentConfig(),
        {
            "scene.gravity_m_s2": 0.0,
            "scene.branch_base_in_base_m": BASE.tolist(),
            "branch.rest_shape": "straight",
            "sensing.noise_std_n": 0.0,
            "sensing.torque_noise_std_nm": 0.0,
            "campaign.variants": ["informed"],
        },
    )


def _rod(cfg: ExperimentConfig, rest: np.ndarray | None = None) -> tuple[mujoco.MjModel, mujoco.MjData]:
    xml = branch_xml(cfg.branch, BASE, rest).replace(
        "<mujoco>", '<mujoco><option timestep="0.002" integrator="discrete" gravity="0 0 0"/>'
    )
    m = mujoco.MjModel.from_xml_string(xml)
    return m, mujoco.MjData(m)


def _nodes(m: mujoco.MjModel, d: mujoco.MjData, n_segments: int) -> np.ndarray:
    bodies = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"rod_{i}") for i in range(n_segments)])
    return node_positions(d, bodies, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip"))


def _settle(m: mujoco.MjModel, d: mujoco.MjData, seconds: float) -> None:
    mujoco.mj_step(m, d, round(seconds / m.opt.timestep))


def test_tip_load_deflection_matches_the_cantilever(cfg: ExperimentConfig) -> None:
    """delta = F L^3 / (3 E I) for a small lateral force at the grasp point. The chain's node stiffnesses
    integrate the compliance over each node's share of the rod, so the discrete sum is the midpoint rule of
    the continuum's integral: error O((ds/L)^2) ~ 0.1 %; 1 % is asserted."""
    m, d = _rod(cfg)
    geo = branch_geometry(cfg.branch)
    mujoco.mj_forward(m, d)
    g = geo.grasp_vertex
    p0 = _nodes(m, d, geo.n_segments)[g].copy()
    force = np.array([0.05, 0.0, 0.0])  # [N]: 4 mm at the tip, 0.2 % of L: linear
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"rod_{g}")
    for _ in range(round(4.0 / m.opt.timestep)):  # 4 s: the damped rod settles to < 1e-7 m
        d.qfrc_applied[:] = 0.0
        mujoco.mj_applyFT(m, d, force, np.zeros(3), d.xpos[body], body, d.qfrc_applied)
        mujoco.mj_step(m, d)
    delta = _nodes(m, d, geo.n_segments)[g, 0] - p0[0]
    L = cfg.branch.grasp_arc_length_m
    assert delta == pytest.approx(force[0] * L**3 / (3 * cfg.branch.bending_stiffness_n_m2), rel=0.01)


def test_axial_stretch_is_the_wood_s(cfg: ExperimentConfig) -> None:
    """A straight branch pulled along its axis stretches F L / (E A): the base slide carries it (0.1 mm at
    40 N), the segments are rigid. 1e-3 relative: the spring is exact, the settle leaves < 1e-6."""
    m, d = _rod(cfg)
    geo = branch_geometry(cfg.branch)
    g = geo.grasp_vertex
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"rod_{g}")
    mujoco.mj_forward(m, d)
    z0 = d.xpos[body][2]
    for _ in range(round(2.0 / m.opt.timestep)):
        d.qfrc_applied[:] = 0.0
        mujoco.mj_applyFT(m, d, np.array([0.0, 0.0, 40.0]), np.zeros(3), d.xpos[body], body, d.qfrc_applied)
        mujoco.mj_step(m, d)
    EA = cfg.branch.youngs_modulus_pa * math.pi * cfg.branch.radius_m**2
    assert d.xpos[body][2] - z0 == pytest.approx(40.0 * cfg.branch.grasp_arc_length_m / EA, rel=1e-3)
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, AXIAL_JOINT) >= 0


@pytest.mark.slow
def test_rolling_the_clamp_twists_the_branch_as_g_j_theta_over_l(cfg: ExperimentConfig) -> None:
    """The clamped gripper rolls about the straight branch's axis by 10, 20, 30 degrees: the wrist torque
    about that axis is G J theta / L (issue 16). theta is the roll the arm achieved (the servo stops within
    its 0.57 deg orientation tolerance, which would be a 6 % error at 10 deg); the chain puts the grasp
    node's twist at the middle of its segment (ds / 2L = 1.7 %): 3 % is asserted, the issue asks 10 %."""
    sim = Simulation.build(cfg, np.random.default_rng(0))
    p = BASE + [0.0, 0.0, cfg.branch.grasp_arc_length_m]
    R0 = grasp_rotation(np.array([0.0, 0.0, 1.0]), p)
    q0 = matrix_to_quat_xyzw(R0)
    sim.reset_to_start(p, q0)
    GJ = cfg.branch.shear_modulus_pa * math.pi * cfg.branch.radius_m**4 / 2.0
    for deg in (10.0, 20.0, 30.0):
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        q = matrix_to_quat_xyzw(R0 @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]))
        res = sim.follow(np.array([p, p]), np.array([q0, q]), time_limit_s=20.0)
        assert res.status == "done", res.reason
        R = quat_xyzw_to_matrix(sim.tool_pose[1])
        roll = math.atan2((R0.T @ R)[2, 1], (R0.T @ R)[1, 1])  # about tool x, the branch's axis
        torque = abs(res.torque_nm[-10:, 0].mean())  # sensor x is tool0 x: the branch's axis
        assert torque == pytest.approx(GJ * abs(roll) / cfg.branch.grasp_arc_length_m, rel=0.03), deg


def test_node_stiffness_sums_to_the_rod_s_compliance(cfg: ExperimentConfig) -> None:
    geo = branch_geometry(cfg.branch)
    kb, kt = node_stiffness(cfg.branch, geo)
    length = geo.ds_m * geo.n_segments  # base to free tip
    EI = cfg.branch.bending_stiffness_n_m2
    GJ = cfg.branch.shear_modulus_pa * math.pi * cfg.branch.radius_m**4 / 2.0
    assert (1.0 / kb).sum() == pytest.approx(length / EI, rel=1e-12)
    assert (1.0 / kt).sum() == pytest.approx(length / GJ, rel=1e-12)


def _arc(cfg: ExperimentConfig) -> np.ndarray:
    """Nodes on a planar arc of radius 1.5 m from the base (vertical there), then a helix-like lean in y."""
    geo = branch_geometry(cfg.branch)
    s = geo.arc_length_m
    rho = 1.5
    pts = np.column_stack([rho * (1 - np.cos(s / rho)), 0.05 * s**2, rho * np.sin(s / rho)])
    return BASE + pts


def test_a_chain_compiled_on_a_curve_holds_it(cfg: ExperimentConfig) -> None:
    """The compiled shape is stress free: released at zero gravity, the nodes stay put (1e-9 m: rounding)."""
    rest = _arc(cfg)
    m, d = _rod(cfg, rest)
    _settle(m, d, 1.0)
    nodes = _nodes(m, d, branch_geometry(cfg.branch).n_segments)
    assert np.abs(nodes - rest).max() < 1e-9


def test_hinge_angles_put_a_straight_chain_on_a_curve(cfg: ExperimentConfig) -> None:
    """The angles that place the preloaded (straight-compiled) rod on a curve reproduce the curve's nodes."""
    geo = branch_geometry(cfg.branch)
    m, d = _rod(cfg)
    straight = BASE + np.column_stack([np.zeros((geo.n_vertices, 2)), geo.arc_length_m])
    target = _arc(cfg)
    angles = hinge_angles_on_curve(segment_frames(straight), target)
    for i in range(geo.n_segments):
        for k, name in enumerate(("bx", "by", "tz")):
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"rod_{name}_{i}")
            d.qpos[m.jnt_qposadr[j]] = angles[i, k]
    mujoco.mj_forward(m, d)
    chord = np.linalg.norm(np.diff(target, axis=0), axis=1)
    # The chain's links keep the straight compile's length ds; the target's chords are shorter by the arc's
    # sagitta (ds^2 / 24 rho^2 relative): the nodes agree to that, ~1e-5 m over the branch.
    tol = float(np.abs(geo.ds_m - chord).sum()) + 1e-9
    assert np.abs(_nodes(m, d, geo.n_segments) - target).max() <= tol
