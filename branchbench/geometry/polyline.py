"""Polylines: their length, how far points are from one, and how much of one a length covers."""

from __future__ import annotations

import numpy as np


def path_length_m(path: np.ndarray) -> float:
    """Length of a polyline (n, 3) [m] (0 for fewer than two points)."""
    p = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 3) to the polyline (K, 3), its segments included (n,) [m]; a polyline of
    one point is that point."""
    pts = np.asarray(points, dtype=float)
    line = np.asarray(polyline, dtype=float)
    if len(line) == 1:
        return np.linalg.norm(pts - line[0], axis=1)
    a, b = line[:-1], line[1:]  # (K-1, 3)
    ab = b - a
    t = np.einsum("nkj,kj->nk", pts[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(axis=1), 1e-18)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]  # (n, K-1, 3)
    return np.linalg.norm(pts[:, None, :] - foot, axis=2).min(axis=1)


def prefix_count(path: np.ndarray, length_m: float) -> int:
    """How many points of a polyline (n, 3) [m] cover its first ``length_m`` (at least 2, at most n)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    return min(len(path), max(2, int(np.searchsorted(s, length_m)) + 1))
