"""The model's frame at a branch's base: the planar model is clamped along its z axis.

The minimum-energy model has no gravity, so it is the same in any frame turned about the branch's base. The
paper's branch stands vertical in its pot, and the model's plane is the vertical one through the base and
the grasp point. A lateral shoot leaves its trunk at 10-50° above horizontal: a model clamped vertical could
not reach its grasp point at rest at all (the scan fit fails on every generated branch). So a branch
whose base points along ``up`` (unit, base frame) is modelled in the frame turned by the least rotation Q
that takes ``up`` to z: a point's offset from the base d is ``Q d`` there, and the model's vectors (forces,
tangents) come back as ``Q^T v``. With ``up`` vertical (None) nothing is turned, and every result is the
paper model's to the last bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Rotation3 = np.ndarray  # (3, 3)


def base_rotation(up_in_base: Sequence[float] | np.ndarray | None) -> Rotation3 | None:
    """The least rotation Q (3, 3) with Q up = z; None when ``up`` is None or vertical (no turn).

    Raises:
        ValueError: ``up`` is not a finite non-zero vector.
    """
    if up_in_base is None:
        return None
    u = np.asarray(up_in_base, dtype=float).reshape(3)
    n = float(np.linalg.norm(u))
    if not np.isfinite(u).all() or n < 1e-12:
        raise ValueError(f"branch up direction {u.tolist()} is not a direction")
    u = u / n
    if u[0] == 0.0 and u[1] == 0.0:
        return None if u[2] > 0.0 else np.diag([1.0, -1.0, -1.0])  # straight down: a half turn about x
    axis = np.cross(u, [0.0, 0.0, 1.0])  # |axis| = sin(angle)
    s, c = float(np.linalg.norm(axis)), float(u[2])
    k = axis / s
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)  # Rodrigues


def to_model(d_in_base: np.ndarray, Q: Rotation3 | None) -> np.ndarray:
    """Offsets (..., 3) from the base, base frame -> the model's frame (unchanged when Q is None)."""
    return d_in_base if Q is None else np.asarray(d_in_base) @ Q.T


def to_base(v_in_model: np.ndarray, Q: Rotation3 | None) -> np.ndarray:
    """Vectors (..., 3) in the model's frame -> base frame (unchanged when Q is None)."""
    return v_in_model if Q is None else np.asarray(v_in_model) @ Q


def rotate_one(M: list[list[float]] | None, x: float, y: float, z: float) -> tuple[float, float, float]:
    """M v for one vector in Python floats (the planners' scalar paths; ``M``: ``Q.tolist()`` or
    ``Q.T.tolist()``, made once); v unchanged when M is None."""
    if M is None:
        return x, y, z
    r0, r1, r2 = M
    return (
        r0[0] * x + r0[1] * y + r0[2] * z,
        r1[0] * x + r1[1] * y + r1[2] * z,
        r2[0] * x + r2[1] * y + r2[2] * z,
    )


def as_lists(Q: Rotation3 | None) -> tuple[list[list[float]] | None, list[list[float]] | None]:
    """(Q, Q^T) as nested lists for :func:`rotate_one` (None, None when Q is None)."""
    return (None, None) if Q is None else (Q.tolist(), Q.T.tolist())


def plane_axes(
    p_grasp_in_base: np.ndarray, base_in_base_m: np.ndarray, Q: Rotation3 | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's plane through the base and a grasp point, base frame, each (3,): the radial unit e_r
    (from the base's axis toward the grasp point; x' when the point is on the axis), the base's axis e_up
    (z for an upright branch) and the plane's normal e_n = e_up x e_r."""
    d = to_model(np.asarray(p_grasp_in_base, dtype=float) - np.asarray(base_in_base_m, dtype=float), Q)
    r = math.hypot(d[0], d[1])
    e_r = np.array([d[0] / r, d[1] / r, 0.0]) if r > 1e-12 else np.array([1.0, 0.0, 0.0])
    e_n = np.array([-e_r[1], e_r[0], 0.0])
    if Q is None:
        return e_r, np.array([0.0, 0.0, 1.0]), e_n
    return to_base(e_r, Q), Q[2].copy(), to_base(e_n, Q)


def lift(
    points_xz: np.ndarray, p_grasp_in_base: np.ndarray, base_in_base_m: np.ndarray, Q: Rotation3 | None = None
) -> np.ndarray:
    """Planar (r, z) points (K, 2) [m] of the model's plane through the base and the grasp point, as base
    frame points (K, 3) [m]."""
    e_r, e_up, _ = plane_axes(p_grasp_in_base, base_in_base_m, Q)
    base = np.asarray(base_in_base_m, dtype=float)
    return base + points_xz[:, :1] * e_r + points_xz[:, 1:2] * e_up
