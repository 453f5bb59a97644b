"""The MuJoCo scene: composition, smoke stepping, and the default placement criterion (the rod's physics:
test_branch_rod.py)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.overrides import with_overrides
from branchbench.sim.branch_rod import branch_geometry, node_positions
from branchbench.sim.kinematics import ARM_JOINTS
from branchbench.sim.scene import build_scene, check_warnings


@pytest.fixture(scope="module")
def cfg() -> ExperimentConfig:
    return ExperimentConfig()


@pytest.fixture(scope="module")
def scene(cfg):
    return build_scene(cfg)


def test_composition(scene, cfg) -> None:
    m = scene.model
    geo = scene.geometry
    assert scene.joint_names == ARM_JOINTS
    assert m.nu == 6
    assert m.nflex == 0  # the branch is a chain of rigid segments (branchbench.sim.branch_rod)
    # A node sits exactly at the grasp arc length L (float round-off only).
    assert geo.arc_length_m[geo.grasp_vertex] == pytest.approx(cfg.branch.grasp_arc_length_m, abs=1e-12)
    # The free tip takes segments of the same length: 0.10 m at L / segments = 6.7 cm is 2 segments.
    n_tip = round(cfg.branch.tip_length_m / (cfg.branch.grasp_arc_length_m / cfg.branch.segments))
    assert n_tip == 2 and geo.n_vertices == cfg.branch.segments + 1 + n_tip
    # Every node has its three hinges (bend x, bend y, twist), and the base its axial slide: 6 arm joints.
    assert scene.ids.hinge_qpos.shape == (geo.n_segments, 3) and len(np.unique(scene.ids.hinge_qpos)) == 3 * (
        geo.n_segments
    )
    assert m.njnt == 6 + 3 * geo.n_segments + 1
    # Actuator torque limits are the URDF efforts (150 N m shoulder/elbow, 28 N m wrists).
    assert m.actuator_forcerange[scene.ids.arm_actuators, 1].tolist() == [150, 150, 150, 28, 28, 28]


def test_branch_geometry_without_tip() -> None:
    cfg = with_overrides(ExperimentConfig(), {"branch.tip_length_m": 0.0, "task.flower_arc_m": 0.0})
    geo = branch_geometry(cfg.branch)
    assert geo.grasp_vertex == geo.n_vertices - 1


def test_default_scene_steps_without_warnings(scene, cfg) -> None:
    m = scene.model
    d = mujoco.MjData(m)
    q = np.array(cfg.scene.ik_seed_q_rad)
    d.qpos[scene.ids.arm_qpos] = q
    d.ctrl[scene.ids.arm_actuators] = q
    for _ in range(10):
        mujoco.mj_step(m, d, 100)
        check_warnings(d, d.time)
    # The arm links are gravity compensated, the 1.2 kg gripper is not (the F/T sensor must feel it): it
    # droops the position-controlled joints by ~ m g r / kp = 1.2 * 9.81 * 0.8 / 20000 ~ 0.5 mrad. A larger
    # drift would be a bug. The free rod stays upright (straight vertical rest shape) to < 1 mm.
    assert np.abs(d.qpos[scene.ids.arm_qpos] - q).max() < 1.5e-3
    base = np.array(cfg.scene.branch_base_in_base_m)
    g = scene.geometry.grasp_vertex
    nodes = node_positions(d, scene.ids.segment_body, scene.ids.tip_site)
    assert np.linalg.norm(nodes[g] - (base + [0, 0, cfg.branch.grasp_arc_length_m])) < 1e-3


def test_default_placement_is_reachable_and_safe(cfg) -> None:
    """The criterion behind scene.branch_base_in_base_m and L: every paper start, the goal and the straight
    segments between each start and the goal are within reach and in the model's safe zone."""
    from branchbench.model.safety_map import load_or_build_safety_map
    from branchbench.model.zones import Zone

    sm = load_or_build_safety_map(
        cfg.model, cfg.branch.grasp_arc_length_m, np.array(cfg.scene.branch_base_in_base_m)
    )
    goal = np.array(cfg.campaign.goal_m)
    pts = [np.linspace(s, goal, 200) for s in cfg.campaign.starts_m]
    zones, _ = sm.zone_of(np.concatenate(pts))
    assert (zones == Zone.SAFE).all()
