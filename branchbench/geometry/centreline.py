"""A branch's rest centreline: a smooth curve through control points, read by arc length.

The curve is scipy's ``make_interp_spline`` through the control points (a C² cubic, not-a-knot ends; a
quadratic through three points, a straight line through two), parametrised by the control polygon's
cumulative chord length. Arc length along it is tabulated once, from :data:`SAMPLES_PER_SPAN` samples per
span (a polyline's length undershoots a curve's by (h κ)² / 24: below 1e-6 relative for a span of
0.3 m and a bend of 1 / 0.1 m), and points at an arc length are found by interpolating that table.
Beyond the last control point the curve goes on straight along its end tangent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

from branchbench.errors import ConfigError

#: Arc-length samples per span between control points.
SAMPLES_PER_SPAN = 256


@dataclass(frozen=True)
class Centreline:
    """The spline through a branch's control points, with its arc-length table (build with
    :meth:`through`)."""

    control_points_m: np.ndarray  # (K, 3) [m]
    spline: BSpline  # chord parameter u [m] -> point (3,) [m]
    u_table: np.ndarray  # (M,) chord parameter of the samples [m]
    s_table_m: np.ndarray  # (M,) arc length of the samples [m]

    @classmethod
    def through(cls, control_points_m: np.ndarray) -> Centreline:
        """The centreline through ``control_points_m`` (K >= 2, 3) [m].

        Raises:
            ConfigError: fewer than two points, or two consecutive points closer than 1 mm.
        """
        pts = np.asarray(control_points_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise ConfigError(f"a centreline needs at least 2 points of 3 coordinates, got shape {pts.shape}")
        chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if chords.min() < 1e-3:
            i = int(np.argmin(chords))
            raise ConfigError(f"control points {i} and {i + 1} are {chords[i]:.3g} m apart (at least 1 mm)")
        u = np.concatenate([[0.0], np.cumsum(chords)])
        spline = make_interp_spline(u, pts, k=min(3, len(pts) - 1))
        u_table = np.linspace(0.0, u[-1], SAMPLES_PER_SPAN * (len(pts) - 1) + 1)
        steps = np.linalg.norm(np.diff(spline(u_table), axis=0), axis=1)
        s_table = np.concatenate([[0.0], np.cumsum(steps)])
        return cls(pts, spline, u_table, s_table)

    @property
    def length_m(self) -> float:
        """Arc length from the first control point to the last [m]."""
        return float(self.s_table_m[-1])

    def points_at(self, s_m: np.ndarray) -> np.ndarray:
        """Points (n, 3) [m] at arc lengths ``s_m`` (n,) [m] >= 0; beyond the end, straight on."""
        s = np.atleast_1d(np.asarray(s_m, dtype=float))
        inside = np.minimum(s, self.length_m)
        out = np.asarray(self.spline(np.interp(inside, self.s_table_m, self.u_table)), dtype=float)
        beyond = s > self.length_m
        if beyond.any():
            out[beyond] += (s[beyond] - self.length_m)[:, None] * self.end_tangent()
        return out

    def tangents_at(self, s_m: np.ndarray) -> np.ndarray:
        """Unit tangents (n, 3) at arc lengths ``s_m`` (n,) [m] (the end tangent beyond the end)."""
        s = np.minimum(np.atleast_1d(np.asarray(s_m, dtype=float)), self.length_m)
        d = np.asarray(self.spline(np.interp(s, self.s_table_m, self.u_table), nu=1), dtype=float)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def end_tangent(self) -> np.ndarray:
        """Unit tangent at the last control point (3,)."""
        return self.tangents_at(np.array([self.length_m]))[0]
