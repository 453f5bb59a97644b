"""The planar model clamped along a tilted base (branchbench/model/base_frame.py): the model has no gravity,
so turning the whole problem about the branch's base must turn the model's base-frame answers with it and
leave the sensor-frame ones unchanged. And an upright base must give the paper model's numbers exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from branchbench.config.load import load_config
from branchbench.geometry.orientation import matrix_to_quat_xyzw
from branchbench.model.base_frame import base_rotation, plane_axes, to_base, to_model
from branchbench.model.branch_model import BranchModel
from branchbench.model.force_model import WristForceModel
from branchbench.model.grasp import grasp_rotation
from branchbench.model.safety_map import SafetyMap, load_or_build_dense_map


def _turn(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * K + (1.0 - math.cos(angle_rad)) * (K @ K)


@pytest.mark.parametrize("up", [[0.3, -0.2, 0.9], [-0.8, 0.1, 0.2], [0.0, 1.0, 1e-3], [0.0, 0.0, -1.0]])
def test_base_rotation_takes_up_to_z_and_is_a_rotation(up: list[float]) -> None:
    Q = base_rotation(up)
    assert Q is not None
    u = np.asarray(up) / np.linalg.norm(up)
    assert Q @ u == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)  # rounding only
    assert Q @ Q.T == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.det(Q) == pytest.approx(1.0, abs=1e-12)
    v = np.array([[0.1, -0.4, 0.7]])
    assert to_base(to_model(v, Q), Q) == pytest.approx(v, abs=1e-15)


def test_upright_is_no_turn() -> None:
    assert base_rotation(None) is None
    assert base_rotation([0.0, 0.0, 2.5]) is None
    e_r, e_up, e_n = plane_axes(np.array([0.3, 0.4, 1.0]), np.zeros(3))
    assert (
        e_r.tolist() == [0.6, 0.8, 0.0]
        and e_up.tolist() == [0.0, 0.0, 1.0]
        and e_n.tolist() == [-0.8, 0.6, 0.0]
    )


@pytest.fixture(scope="module")
def model() -> BranchModel:
    return BranchModel(load_config("smoke").model)


def test_turned_problem_turns_the_wrist_force(model: BranchModel) -> None:
    """Symmetry: the branch's base, its grasp points and the gripper turned by M about the base. The predicted
    force in the base frame turns by M; in the sensor frame, which turns with the gripper, it is the same.
    Tolerance 1e-9 relative: the same NLP solved from the same point in a frame turned by rounding."""
    base, L = np.array([0.9, 0.2, -0.3]), 0.8
    p = base + np.array([[-0.45, 0.05, 0.5], [-0.5, -0.1, 0.4], [-0.3, 0.2, 0.55]])
    R = np.stack([grasp_rotation(np.array([-0.7, 0.0, 0.7]) / math.sqrt(0.98), q) for q in p])
    upright = WristForceModel(model, base, L, clamped=True)
    before = upright.predict(p, np.stack([matrix_to_quat_xyzw(r) for r in R]))
    M = _turn([0.3, -1.0, 0.4], 0.6)
    p_turned = base + (p - base) @ M.T
    q_turned = np.stack([matrix_to_quat_xyzw(M @ r) for r in R])
    tilted = WristForceModel(model, base, L, clamped=True, up_in_base=M @ np.array([0.0, 0.0, 1.0]))
    after = tilted.predict(p_turned, q_turned)
    assert before.ok.all() and after.ok.all()
    scale = float(np.abs(before.force_in_base_over_EI).max())
    assert after.force_in_base_over_EI == pytest.approx(before.force_in_base_over_EI @ M.T, abs=1e-9 * scale)
    assert after.force_in_sensor_over_EI == pytest.approx(before.force_in_sensor_over_EI, abs=1e-9 * scale)


def test_turned_problem_turns_the_safety_map(model: BranchModel) -> None:
    """The same symmetry for the zones and the map's base-frame tip force."""
    base, L = np.array([0.9, 0.2, -0.3]), 0.8
    dense = load_or_build_dense_map(model)
    rng = np.random.default_rng(3)
    p = base + rng.uniform(-0.6, 0.6, size=(40, 3))
    M = _turn([1.0, 0.5, -0.2], -0.9)
    upright = SafetyMap(dense, base, L)
    tilted = SafetyMap(dense, base, L, up_in_base=M @ np.array([0.0, 0.0, 1.0]))
    zones, force = upright.zone_of(p)
    zones_t, force_t = tilted.zone_of(base + (p - base) @ M.T)
    assert zones_t.tolist() == zones.tolist()
    ok = np.isfinite(force).all(axis=1)
    assert force_t[ok] == pytest.approx(force[ok] @ M.T, abs=1e-12 * float(np.abs(force[ok]).max()))
    one = [tilted.zone_code(q) for q in base + (p - base) @ M.T]  # the planners' scalar path
    assert one == zones.tolist()
