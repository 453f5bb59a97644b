"""The geometric model's prediction of the wrist force for a grasp pose.

The paper uses its minimum-energy branch model only for zones, but the model contains the force: the
multipliers of the tip constraints give dU/dp, the force the gripper applies on the branch per unit EI
(:attr:`~branchbench.model.BranchShape.tip_force_over_EI`, within 0.2 % of the exact elastica). This module
turns a grasp pose (grasp point and gripper orientation, base frame) into that force:

* the pose is evaluated in the vertical plane through the branch base and the grasp point (the rest shape,
  when the model knows one, swung into that plane: the torsion this takes is what the planar model omits);
* a **clamped** grasp fixes the tip angle theta(L): the grasped tangent (-x_tool, see
  :mod:`branchbench.task`) projected on that plane; a ball grasp leaves the tip free;
* the planar force is lifted to the base frame and rotated into the sensor (tool0) frame, the frame in which
  the paper's per-axis bound is tested. The F/T sensor reads exactly this force (checked against the
  simulation), so a prediction times EI is a predicted sensor reading [N].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from branchbench.geometry.orientation import quat_xyzw_to_matrix
from branchbench.model.base_frame import base_rotation, to_base, to_model
from branchbench.model.branch_model import BranchModel


@dataclass(frozen=True)
class ForcePrediction:
    """Predicted force per unit EI at n poses [1/m^2]; multiply by EI [N m^2] for newtons."""

    ok: np.ndarray  # (n,) bool: the model solved the pose (out of reach or failed: NaN forces)
    force_in_base_over_EI: np.ndarray  # (n, 3)
    force_in_sensor_over_EI: np.ndarray  # (n, 3)
    tip_angle_rad: np.ndarray  # (n,) the tip angle used (NaN for a free tip)

    def __post_init__(self) -> None:
        for v in self.__dict__.values():
            v.setflags(write=False)


class WristForceModel:
    """Predicts the sensor reading of a grasp pose from the planar minimum-energy model.

    Args:
        model: The geometric model (its NLP is built once and shared).
        branch_base_in_base_m: (3,) the clamped base of the branch [m].
        grasp_arc_length_m: L [m].
        clamped: The gripper holds the branch's tangent (fixed tip angle); False: free tip (ball grasp).
        rest_coeffs: Reduced coefficients of the branch's stress-free shape; None: straight (the paper's).
        up_in_base: (3,) the branch's direction at its clamped base; None: vertical (the paper's pot).
            The model is solved in the frame that turns it to z (:mod:`branchbench.model.base_frame`).
    """

    def __init__(
        self,
        model: BranchModel,
        branch_base_in_base_m: np.ndarray,
        grasp_arc_length_m: float,
        *,
        clamped: bool,
        rest_coeffs: np.ndarray | None = None,
        up_in_base: np.ndarray | None = None,
    ) -> None:
        self.model = model
        self.base = np.asarray(branch_base_in_base_m, dtype=float).reshape(3)
        self._Q = base_rotation(up_in_base)
        self.length_m = float(grasp_arc_length_m)
        self.clamped = clamped
        self.rest = None if rest_coeffs is None else np.asarray(rest_coeffs, dtype=float)

    def predict(
        self,
        p_grasp_in_base: np.ndarray,
        quat_tool_xyzw: np.ndarray,
        warm_starts: np.ndarray | None = None,
    ) -> ForcePrediction:
        """Force per EI at grasp points (n, 3) [m] held with tool0 orientations (n, 4).

        ``warm_starts`` (n, k, m): reduced coefficients to start each solve from; when given, the analytic
        starting guesses are skipped (a neighbouring solution converges in a few SQP steps).
        """
        p = np.asarray(p_grasp_in_base, dtype=float).reshape(-1, 3)
        R = np.stack([quat_xyzw_to_matrix(q) for q in np.asarray(quat_tool_xyzw, dtype=float).reshape(-1, 4)])
        d = to_model(p - self.base, self._Q)
        r = np.hypot(d[:, 0], d[:, 1])
        e_r = np.where(r[:, None] > 1e-12, d[:, :2] / np.maximum(r, 1e-12)[:, None], [1.0, 0.0])
        angles = None
        if self.clamped:
            t = to_model(-R[:, :, 0], self._Q)  # grasped tangent (n, 3)
            angles = np.arctan2(t[:, 2], np.einsum("ij,ij->i", t[:, :2], e_r))
        shapes = self.model.solve_many(
            np.column_stack([r, d[:, 2]]),
            self.length_m,
            angles,
            warm_starts=warm_starts,
            rest=self.rest,
            cold_starts=warm_starts is None,
        )
        f2 = np.array([s.tip_force_over_EI for s in shapes])  # (n, 2): radial, vertical
        f_base = to_base(np.column_stack([f2[:, :1] * e_r, f2[:, 1]]), self._Q)
        f_sensor = np.einsum("nji,nj->ni", R, f_base)  # R^T f
        ok = np.array([s.ok for s in shapes], dtype=bool)
        return ForcePrediction(ok, f_base, f_sensor, np.full(len(p), np.nan) if angles is None else angles)
