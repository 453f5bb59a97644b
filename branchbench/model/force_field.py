"""The predicted wrist force over the workspace, for a gripper that turns with the branch (beyond the paper).

A :class:`ForceField` reads the rest-aware dense map of one start's branch (the minimum-energy shapes of
that branch, in the vertical plane through its base and the grasp point) and answers, for many grasp points
at once and in microseconds each:

* the branch's **natural gripper orientation** there: the grasp frame of the moment-free shape's tangent
  (:func:`branchbench.task.grasp_rotations`), which the ``predictive`` planner gives its waypoints so that the
  clamped gripper adds no moment to the branch;
* the **predicted sensor reading per unit EI** held that way: the map's tip force per EI (dU/dp, the force
  the gripper applies, which the sensor reads) rotated into that orientation's sensor frame;
* its **level** under the bound's test (max |F_i| per axis, or |F|).

Holding the natural orientation, the clamped grasp's tip angle *is* the moment-free one, so the map's
free-tip force is the tip-angle-constrained force of that orientation. Interpolation is bilinear in
(r/L, z/L) on the dense map's grid (71 x 141 nodes: about 1.4 cm on a 2 m branch); a cell with an unsolved
corner predicts NaN, which callers treat as out of bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from branchbench.model.base_frame import as_lists, base_rotation, rotate_one, to_base, to_model
from branchbench.model.branch_model import BranchModel
from branchbench.model.force_level import force_level
from branchbench.model.grasp import grasp_rotations
from branchbench.model.safety_map import DenseMap


@dataclass(frozen=True)
class FieldPrediction:
    """Predictions at n grasp points; forces per unit EI [1/m^2] (times EI [N m^2]: newtons)."""

    force_in_sensor_over_EI: np.ndarray  # (n, 3); NaN where the map has no solution
    R_base_tool: np.ndarray  # (n, 3, 3) natural gripper orientation
    level_over_EI: np.ndarray  # (n,) the bound's test quantity per EI; NaN where unknown

    def __post_init__(self) -> None:
        for v in self.__dict__.values():
            v.setflags(write=False)


class ForceField:
    """Natural orientation and predicted wrist force of one branch, from its dense map.

    Args:
        dense: The dense map of the branch's rest shape (``load_or_build_dense_map(..., rest=...)``).
        model: The model that built it (for the tip angles of the stored shapes).
        base_in_base_m: (3,) the clamped base [m].
        length_m: Arc length L [m].
        threshold_mode: "per_axis" or "norm": how :attr:`FieldPrediction.level_over_EI` is taken.
        up_in_base: (3,) the branch's direction at its base; None: vertical
            (:mod:`branchbench.model.base_frame`).
    """

    def __init__(
        self,
        dense: DenseMap,
        model: BranchModel,
        base_in_base_m: np.ndarray,
        length_m: float,
        threshold_mode: str,
        up_in_base: np.ndarray | None = None,
    ) -> None:
        self.base = np.asarray(base_in_base_m, dtype=float).reshape(3)
        self._Q = base_rotation(up_in_base)
        self._to_model, self._to_base = as_lists(self._Q)
        self.length_m = float(length_m)
        self.mode = threshold_mode
        force_level(np.zeros(3), threshold_mode)  # validates the mode once
        nr, nz = dense.zones.shape
        self._n = (nr - 1, nz - 1)
        self._force = np.asarray(dense.force_hat, dtype=float)  # (nr, nz, 2) [-]
        self._theta = model.tip_angles_rad(np.asarray(dense.coeffs, dtype=float))  # (nr, nz) [rad]
        # Python lists for the scalar path (the planner's per-node test): numpy's per-call cost dominates.
        self._dense = dense
        self._f_list = self._force.tolist()
        self._t_list = self._theta.tolist()
        self._per_axis = threshold_mode == "per_axis"

    def predict(self, points_in_base: np.ndarray) -> FieldPrediction:
        """Natural orientation, sensor-frame force per EI and its level at grasp points (n, 3) [m]."""
        p = np.asarray(points_in_base, dtype=float).reshape(-1, 3)
        d = to_model(p - self.base, self._Q)
        r = np.hypot(d[:, 0], d[:, 1])
        e_r = np.where(r[:, None] > 1e-12, d[:, :2] / np.maximum(r, 1e-12)[:, None], [1.0, 0.0])
        L = self.length_m
        rh, zh = r / L, d[:, 2] / L
        f_hat, theta = self._interpolate(rh, zh)
        outside = rh * rh + zh * zh > 1.0
        f_hat[outside] = np.nan
        theta[outside] = np.nan
        f_base = to_base(np.column_stack([f_hat[:, :1] * e_r, f_hat[:, 1]]) / (L * L), self._Q)  # [1/m^2]
        tangent = to_base(np.column_stack([np.cos(theta)[:, None] * e_r, np.sin(theta)]), self._Q)
        R = grasp_rotations(tangent, p)
        f_sensor = np.einsum("nji,nj->ni", R, f_base)  # R^T f
        level = np.abs(f_sensor).max(axis=1) if self.mode == "per_axis" else np.linalg.norm(f_sensor, axis=1)
        return FieldPrediction(f_sensor, R, level)

    def _interpolate(self, rh: np.ndarray, zh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nr1, nz1 = self._n
        fr = np.clip(rh, 0.0, 1.0) * nr1
        fz = np.clip((zh + 1.0) * 0.5, 0.0, 1.0) * nz1
        i0 = np.minimum(np.floor(fr).astype(int), nr1 - 1)
        j0 = np.minimum(np.floor(fz).astype(int), nz1 - 1)
        tr, tz = fr - i0, fz - j0
        w = ((1 - tr) * (1 - tz), tr * (1 - tz), (1 - tr) * tz, tr * tz)
        corners = ((i0, j0), (i0 + 1, j0), (i0, j0 + 1), (i0 + 1, j0 + 1))
        F, T = self._force, self._theta
        f = sum(wk[:, None] * F[i, j] for wk, (i, j) in zip(w, corners, strict=True))
        theta = sum(wk * T[i, j] for wk, (i, j) in zip(w, corners, strict=True))
        return np.asarray(f, dtype=float), np.asarray(theta, dtype=float)

    @property
    def dense_key(self) -> str:
        """The key of the dense map this field reads (its cache file's name)."""
        return self._dense.key

    def warm_starts(self, points_in_base: np.ndarray) -> np.ndarray:
        """The stored shape nearest each grasp point (n, 1, m): a warm start for exact solves there."""
        p = np.asarray(points_in_base, dtype=float).reshape(-1, 3)
        d = to_model(p - self.base, self._Q)
        i, j = self._dense.nearest_index(np.hypot(d[:, 0], d[:, 1]) / self.length_m, d[:, 2] / self.length_m)
        return np.asarray(self._dense.coeffs)[i, j][:, None, :]

    def level_over_EI_at(self, x: float, y: float, z: float) -> float:
        """:attr:`FieldPrediction.level_over_EI` of one point, in Python floats (a few microseconds); NaN
        where the map has no solution. Equal to :meth:`predict` to rounding."""
        bx, by, bz = self.base.tolist()
        dx, dy, dz = rotate_one(self._to_model, x - bx, y - by, z - bz)
        r = math.sqrt(dx * dx + dy * dy)
        L = self.length_m
        rh, zh = r / L, dz / L
        if rh * rh + zh * zh > 1.0:
            return math.nan
        ex, ey = (dx / r, dy / r) if r > 1e-12 else (1.0, 0.0)
        fr_hat, fz_hat, theta = self._bilinear_one(rh, zh)
        if theta != theta:  # NaN: an unsolved corner
            return math.nan
        inv = 1.0 / (L * L)
        f = rotate_one(
            self._to_base, fr_hat * ex * inv, fr_hat * ey * inv, fz_hat * inv
        )  # base frame [1/m^2]
        c, s = math.cos(theta), math.sin(theta)
        t = rotate_one(self._to_base, c * ex, c * ey, s)  # tangent
        hx, hy = (x, y) if x * x + y * y > 1e-18 else (1.0, 0.0)
        ht = hx * t[0] + hy * t[1]
        zx, zy, zz = hx - ht * t[0], hy - ht * t[1], -ht * t[2]
        n = math.sqrt(zx * zx + zy * zy + zz * zz)
        if n < 1e-6:  # tangent along the hint: approach from above (as grasp_rotations)
            zx, zy, zz = -t[2] * t[0], -t[2] * t[1], -1.0 - t[2] * t[2]
            n = math.sqrt(zx * zx + zy * zy + zz * zz)
        zx, zy, zz = zx / n, zy / n, zz / n
        xx, xy, xz = -t[0], -t[1], -t[2]
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # y = z x x
        fx = xx * f[0] + xy * f[1] + xz * f[2]
        fy = yx * f[0] + yy * f[1] + yz * f[2]
        fz = zx * f[0] + zy * f[1] + zz * f[2]
        if self._per_axis:
            return max(abs(fx), abs(fy), abs(fz))
        return math.sqrt(fx * fx + fy * fy + fz * fz)

    def _bilinear_one(self, rh: float, zh: float) -> tuple[float, float, float]:
        nr1, nz1 = self._n
        fr = min(max(rh, 0.0), 1.0) * nr1
        fz = min(max((zh + 1.0) * 0.5, 0.0), 1.0) * nz1
        i0, j0 = min(int(fr), nr1 - 1), min(int(fz), nz1 - 1)
        tr, tz = fr - i0, fz - j0
        w00, w10, w01, w11 = (1 - tr) * (1 - tz), tr * (1 - tz), (1 - tr) * tz, tr * tz
        F, T = self._f_list, self._t_list
        a, b, c, d = F[i0][j0], F[i0 + 1][j0], F[i0][j0 + 1], F[i0 + 1][j0 + 1]
        f_r = w00 * a[0] + w10 * b[0] + w01 * c[0] + w11 * d[0]
        f_z = w00 * a[1] + w10 * b[1] + w01 * c[1] + w11 * d[1]
        theta = w00 * T[i0][j0] + w10 * T[i0 + 1][j0] + w01 * T[i0][j0 + 1] + w11 * T[i0 + 1][j0 + 1]
        return f_r, f_z, theta
