"""The zone of a solved branch shape (paper section IV-B), for one shape or thousands at once.

A looped shape (its curve crosses itself) is ``RISKY``; one with a point above the tip (by more than the
zone tolerance, a fraction of L) is ``CAUTION``; any other is ``SAFE``. The curve is the fine trapezoid
curve of :meth:`~branchbench.model.shape_basis.ShapeBasis.curve`. A dense map classifies every node this
way, so the arrays are processed a block of shapes at a time, with the same arithmetic as one shape: each
tangent-angle profile is the same matrix-vector product, the rest is element-wise, so a shape's zone does
not depend on the block it is classified in.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from branchbench.model.shape_basis import ShapeBasis
from branchbench.model.zones import Zone

#: Shapes classified at once (the self-intersection test holds (block, 64, 64) arrays: ~30 MB).
_BLOCK = 128
#: Every 4th fine point is tested for crossings: loops are large features, and the test is O(n^2).
_LOOP_STRIDE = 4


def zone_codes(basis: ShapeBasis, a: np.ndarray, z_tips: np.ndarray, tolerance: float) -> np.ndarray:
    """(n,) int8 :class:`~branchbench.model.zones.Zone` codes of solved shapes.

    Args:
        basis: The model's basis.
        a: (n, m) reduced coefficients of the solutions (normalised, L = 1) [rad].
        z_tips: (n,) normalised tip heights z/L [-].
        tolerance: Height above the tip that counts as rising above it, as a fraction of L [-].
    """
    a = np.asarray(a, dtype=float).reshape(-1, basis.n_coeffs)
    z_tips = np.asarray(z_tips, dtype=float).reshape(-1)
    codes = np.full(len(a), Zone.SAFE, dtype=np.int8)
    for lo in range(0, len(a), _BLOCK):
        sl = slice(lo, lo + _BLOCK)
        codes[sl] = _block_codes(basis, a[sl], z_tips[sl], tolerance)
    return codes


def _block_codes(basis: ShapeBasis, a: np.ndarray, z_tips: np.ndarray, tolerance: float) -> np.ndarray:
    theta = np.stack([basis.B_fine @ row for row in a]) if len(a) else np.zeros((0, len(basis.s_fine)))
    curves = _curves(basis, theta)  # (k, fine, 2)
    codes = np.where(curves[:, :, 1].max(axis=1) > z_tips + tolerance, Zone.CAUTION, Zone.SAFE)
    # A curve whose tangent stays within a half-turn cannot cross itself; only test the others.
    turning = np.flatnonzero(np.ptp(theta, axis=1) >= math.pi)
    if len(turning):
        looped = _self_intersects(curves[turning, ::_LOOP_STRIDE])
        codes[turning[looped]] = Zone.RISKY
    return codes.astype(np.int8)


def _curves(basis: ShapeBasis, theta_minus_half_pi: np.ndarray) -> np.ndarray:
    """Fine curves (k, fine, 2) of tangent-angle profiles (k, fine) (``basis.curve``, row by row)."""
    theta = math.pi / 2 + theta_minus_half_pi
    ds = basis.s_fine[1] - basis.s_fine[0]
    c, s = np.cos(theta), np.sin(theta)
    zero = np.zeros((len(theta), 1))
    x = np.concatenate([zero, np.cumsum(0.5 * (c[:, 1:] + c[:, :-1]) * ds, axis=1)], axis=1)
    z = np.concatenate([zero, np.cumsum(0.5 * (s[:, 1:] + s[:, :-1]) * ds, axis=1)], axis=1)
    return np.stack([x, z], axis=2)


@cache
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), j >= i + 2, of the non-adjacent segments of a polyline of ``m`` segments."""
    return np.triu_indices(m, k=2)


def _self_intersects(curves: np.ndarray) -> np.ndarray:
    """(k,) bool: whether two non-adjacent segments of each polyline of ``curves`` (k, n, 2) cross."""
    p, q = curves[:, :-1], curves[:, 1:]
    d = q - p  # (k, m, 2)
    # Segment i vs j: solve p_i + t d_i = p_j + u d_j.
    cross = d[:, :, None, 0] * d[:, None, :, 1] - d[:, :, None, 1] * d[:, None, :, 0]
    r = p[:, None, :, :] - p[:, :, None, :]  # p_j - p_i
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (r[..., 0] * d[:, None, :, 1] - r[..., 1] * d[:, None, :, 0]) / cross
        u = (r[..., 0] * d[:, :, None, 1] - r[..., 1] * d[:, :, None, 0]) / cross
    hit = (t > 0) & (t < 1) & (u > 0) & (u < 1) & (np.abs(cross) > 1e-15)
    i, j = _pairs(d.shape[1])
    return hit[:, i, j].any(axis=1)
