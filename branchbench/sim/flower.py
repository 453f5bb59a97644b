"""Where the flower is on the simulated rod, and which way it faces."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from branchbench.geometry.orientation import quat_xyzw_to_matrix, rotation_between, unit

if TYPE_CHECKING:
    from branchbench.sim.branch_rod import BranchGeometry


def flower_on_rod(
    rod_vertices_in_base: np.ndarray,
    geometry: BranchGeometry,
    grasp_arc_length_m: float,
    flower_arc_m: float,
    quat_tool_xyzw: np.ndarray,
    flower_normal_in_tool: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Flower position [m] and facing direction on a simulated rod: (3,) each for one rod (V, 3), or (n, 3)
    each for n rods (n, V, 3) held with n tool0 orientations (n, 4).

    The flower sits at arc length L + ``flower_arc_m`` of the rod (interpolated between vertices). It faces
    ``flower_normal_in_tool`` carried by the gripper, turned by the smallest rotation that takes the
    gripper's branch axis (-x_tool) onto the rod's tangent there: exact for a clamped grasp, and for a
    ball grasp it follows the branch as it pivots in the fingers.

    Raises:
        ValueError: the flower lies beyond the rod's free tip.
    """
    verts = np.asarray(rod_vertices_in_base, dtype=float)
    one = verts.ndim == 2
    verts = verts[None] if one else verts
    quats = np.asarray(quat_tool_xyzw, dtype=float).reshape(-1, 4)
    s_v = geometry.arc_length_m
    s_f = grasp_arc_length_m + flower_arc_m
    if s_f > s_v[-1] + 1e-9:
        raise ValueError(f"flower at arc {s_f:.3f} m beyond the rod's tip at {s_v[-1]:.3f} m")
    j = min(max(int(np.searchsorted(s_v, s_f)) - 1, 0), len(s_v) - 2)
    w = (s_f - s_v[j]) / (s_v[j + 1] - s_v[j])
    p = (1.0 - w) * verts[:, j] + w * verts[:, j + 1]  # (n, 3)
    edge = verts[:, j + 1] - verts[:, j]
    tangent = edge / np.linalg.norm(edge, axis=1, keepdims=True)
    n_tool = unit(np.asarray(flower_normal_in_tool, dtype=float))
    normals = np.empty_like(p)
    for k, (q, t) in enumerate(zip(quats, tangent, strict=True)):
        R = quat_xyzw_to_matrix(q)
        normals[k] = rotation_between(-R[:, 0], t) @ R @ n_tool
    return (p[0], normals[0]) if one else (p, normals)
