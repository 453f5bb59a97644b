"""Planar minimum-bending-energy branch model (paper section IV-A, Eq. 1-5), solved with CasADi.

The branch is an inextensible rod of arc length ``L`` clamped vertically at its base (theta(0) = pi/2).
Its tangent angle is a finite series in the normalised arc length ``sigma = s / L`` in [0, 1]::

    theta(sigma) = a0 + a1 sigma [+ a2 sigma^2] + sum_i b_i sin(2 pi i sigma) + c_i cos(2 pi i sigma)

The paper's basis is (1, s, sin, cos). Its derivative theta' is a constant plus a periodic series, so
theta'(0) = theta'(L) for every coefficient vector: a moment-free tip (theta'(L) = 0) then forces a
moment-free base too, which is wrong for a clamped rod. The shape still comes out close, but the
multipliers of the tip constraints (the tip force) are off by tens of percent and converge only like
1/order. One extra ``sigma^2`` term removes this; it is the default basis (``basis = "paper+s2"``).

The model is dimensionless: the shape for (x, z, L) is L x shape(x/L, z/L, 1), and EI only scales energy
and force. Everything is solved at L = 1 and scaled.

Multipliers and force: with g(a) = (int cos theta, int sin theta) - p_tip and the Lagrangian
f + lambda^T g, the sensitivity of the optimal energy is dU*/dp_tip = -lambda. That derivative is the
force the gripper applies on the branch at the grasp point (``tip_force_over_EI``; positive x pulls the
tip towards +x).

The NLP is built once per model (CasADi ``sqpmethod`` with the ``qrqp`` QP solver and exact
Hessians; IPOPT as a fallback) and re-solved from several starting guesses, keeping the lowest energy, since
the problem has several local minima (a buckled branch can bow either way; loops).

This module is the model's query API (:class:`BranchModel`: shapes in metres, zones). Its parts: the basis
(:mod:`branchbench.model.shape_basis`), the NLP (:mod:`branchbench.model.branch_nlp`), the multi-start batch
solve and its thread-parallel map (:mod:`branchbench.model.batch_solve`), the result
(:mod:`branchbench.model.branch_shape`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from branchbench.config.sections import ModelConfig
from branchbench.io.user_cache import cache_root
from branchbench.model.batch_solve import BatchSolution, BatchSolver
from branchbench.model.branch_shape import BranchShape
from branchbench.model.shape_basis import ShapeBasis
from branchbench.model.shape_zones import zone_codes
from branchbench.model.zones import Zone, ZoneName, zone_name


@dataclass(frozen=True)
class _Solution:
    """A normalised (L = 1) solution: reduced coefficients, energy, force, multipliers."""

    ok: bool
    a: np.ndarray  # reduced coefficients (a0 eliminated) [rad]
    energy: float  # [-]
    force: np.ndarray  # (2,) [-]
    lam: np.ndarray = field(repr=False)


class BranchModel:
    """Builds the NLP once; :meth:`solve` re-solves it for any tip position.

    Args:
        cfg: Model settings (basis, Fourier order, quadrature, zone tolerance; the cache directory, where
            the solver compiled to C is kept: :mod:`branchbench.model.compiled_nlp`).
        compiled: Run the solver compiled to C (compiling it into the cache when absent); False: CasADi's
            virtual machine, same results, slower, nothing written (``--dry-run``).
    """

    def __init__(self, cfg: ModelConfig, compiled: bool = True) -> None:
        self.cfg = cfg
        self.basis = ShapeBasis(cfg)
        self.n_coeffs = self.basis.n_coeffs
        self._batch = BatchSolver(self.basis, cache_root(cfg.cache_dir) if compiled else None)

    def full_coeffs(self, a: np.ndarray) -> np.ndarray:
        """Paper-form coefficients (a0, a1, [a2], b.., c..) from the reduced vector."""
        return self.basis.full_coeffs(a)

    # ---------------------------------------------------------------------------------------- solver
    def initial_guesses(
        self, x: float, z: float, tip_angle: float | None = None, rest: np.ndarray | None = None
    ) -> list[np.ndarray]:
        """Analytic starting guesses for a normalised tip (x, z), see
        :meth:`branchbench.model.batch_solve.BatchSolver.initial_guesses`."""
        return self._batch.initial_guesses(x, z, tip_angle, rest)

    def solve_batch(
        self,
        tips: np.ndarray,
        tip_angle: float | np.ndarray | None = None,
        warm_starts: np.ndarray | None = None,
        cold_starts: bool = True,
        n_cold: int | None = None,
        fallback: bool = True,
        rest: np.ndarray | None = None,
    ) -> BatchSolution:
        """Lowest-energy converged solution for each normalised tip (L = 1).

        See :meth:`branchbench.model.batch_solve.BatchSolver.solve` for the arguments.
        """
        return self._batch.solve(tips, tip_angle, warm_starts, cold_starts, n_cold, fallback, rest)

    def solve_normalized(
        self,
        x: float,
        z: float,
        tip_angle: float | None = None,
        warm_starts: Sequence[np.ndarray] = (),
        rest: np.ndarray | None = None,
    ) -> _Solution | None:
        """Lowest-energy converged solution for one normalised tip, or None if every start failed."""
        ws = np.asarray(warm_starts, dtype=float).reshape(1, -1, self.n_coeffs) if len(warm_starts) else None
        b = self.solve_batch(np.array([[x, z]]), tip_angle, ws, rest=rest)
        if not b.ok[0]:
            return None
        return _Solution(True, b.a[0], float(b.energy[0]), b.force[0], b.lam[0])

    # ----------------------------------------------------------------------------------------- zones
    def curve(self, a: np.ndarray) -> np.ndarray:
        """Fine curve (FINE_POINTS, 2) for reduced coefficients ``a`` at L = 1 (trapezoid integral)."""
        return self.basis.curve(a)

    def classify(self, a: np.ndarray, z_tip: float) -> tuple[ZoneName, str]:
        """Zone of a solved shape (normalised): loops are risky, rising above the tip is caution."""
        code = int(self.zone_codes(np.asarray(a)[None], np.array([z_tip]))[0])
        return zone_name(code), "self-intersecting (looped) curve" if code == Zone.RISKY else ""

    def zone_codes(self, a: np.ndarray, z_tips: np.ndarray) -> np.ndarray:
        """(n,) int8 zone codes of solved shapes (normalised): :meth:`classify` of each row of ``a`` (n, m)
        at tip heights ``z_tips`` (n,), a block at a time (:mod:`branchbench.model.shape_zones`)."""
        return zone_codes(self.basis, a, z_tips, self.cfg.zone_tolerance)

    # ----------------------------------------------------------------------------------------- API
    def solve(
        self,
        tip_x_m: float,
        tip_z_m: float,
        length_m: float,
        tip_angle_rad: float | None = None,
        warm_starts: Sequence[np.ndarray] = (),
        rest: np.ndarray | None = None,
    ) -> BranchShape:
        """Minimum-energy shape with the grasp point at (tip_x_m, tip_z_m) relative to the base.

        Args:
            tip_x_m: Horizontal grasp point coordinate [m].
            tip_z_m: Grasp point height above the base [m].
            length_m: Arc length L from base to grasp point [m].
            tip_angle_rad: Fixed tip angle theta(L) [rad]; None for the config's (default: free tip).
            warm_starts: Extra reduced coefficient vectors to start from (e.g. a neighbour's solution).
            rest: Reduced coefficients (in sigma = s/L) of the stress-free shape; None: straight (the
                paper's model). See :meth:`reduced`.

        Returns:
            The lowest-energy shape found; out-of-reach points are risky without calling the solver.
        """
        ws = np.asarray(warm_starts, dtype=float).reshape(1, -1, self.n_coeffs)
        tips = np.array([[tip_x_m, tip_z_m]], dtype=float)
        return self.solve_many(tips, length_m, tip_angle_rad, ws if ws.shape[1] else None, rest=rest)[0]

    def solve_many(
        self,
        tips_m: np.ndarray,
        length_m: float,
        tip_angle_rad: float | np.ndarray | None = None,
        warm_starts: np.ndarray | None = None,
        rest: np.ndarray | None = None,
        cold_starts: bool = True,
    ) -> list[BranchShape]:
        """:meth:`solve` for many grasp points at once (one parallel batch).

        Args:
            tips_m: (n, 2) grasp points (x, z) relative to the base [m].
            length_m: Arc length L [m].
            tip_angle_rad: Fixed tip angle [rad] (one, or (n,) one per point) or None for the config's.
            warm_starts: (n, k, m) extra reduced starts per point (NaN rows skipped), or None.
            rest: Reduced coefficients of the stress-free shape (see :meth:`solve`); None: straight.
            cold_starts: Also start from the analytic guesses (False: the warm starts only, where given).
        """
        if not length_m > 0:
            raise ValueError(f"length_m must be positive, got {length_m}")
        if tip_angle_rad is None:
            tip_angle_rad = self.cfg.tip_angle_rad
        t0 = time.perf_counter()
        tips_m = np.asarray(tips_m, dtype=float).reshape(-1, 2)
        hat = tips_m / length_m
        reach = (hat**2).sum(1) <= 1.0
        ws = warm_starts[reach] if warm_starts is not None else None
        angles = None
        if tip_angle_rad is not None:
            angles = np.broadcast_to(np.asarray(tip_angle_rad, dtype=float), (len(tips_m),))[reach]
        batch = self.solve_batch(hat[reach], angles, ws, cold_starts=cold_starts, rest=rest)
        dt = (time.perf_counter() - t0) / max(1, len(tips_m))  # wall time shared evenly [s]
        shapes: list[BranchShape] = []
        k = 0
        for i in range(len(tips_m)):
            if not reach[i]:
                shapes.append(self._risky(tips_m[i], length_m, dt, "out of reach (|p| > L)"))
                continue
            if not batch.ok[k]:
                shapes.append(self._risky(tips_m[i], length_m, dt, "solver failed from every start"))
            else:
                a = batch.a[k]
                zone, reason = self.classify(a, float(hat[i, 1]))
                shapes.append(
                    BranchShape(
                        ok=True,
                        zone=zone,
                        tip_m=tips_m[i].copy(),
                        length_m=float(length_m),
                        coeffs=self.full_coeffs(a),
                        points=self.curve(a)[self.basis.curve_idx] * length_m,
                        energy_over_EI=float(batch.energy[k]) / length_m,
                        tip_force_over_EI=batch.force[k] / length_m**2,
                        solve_time_s=dt,
                        reason=reason,
                    )
                )
            k += 1
        return shapes

    def tip_angles_rad(self, reduced_coeffs: np.ndarray) -> np.ndarray:
        """Tip angles theta(L) [rad] of shapes from their reduced coefficients (..., m); NaN stays NaN."""
        return math.pi / 2 + np.asarray(reduced_coeffs, dtype=float) @ self.basis.B_one[0]

    def tip_angle_rad(self, coeffs: np.ndarray) -> float:
        """Tip angle theta(L) [rad] of a shape from its full coefficients (:attr:`BranchShape.coeffs`)."""
        return math.pi / 2 + float(self.basis.B_one[0] @ self.reduced(coeffs))

    def reduced(self, coeffs: np.ndarray) -> np.ndarray:
        """Reduced coefficient vector (a0 dropped) from :attr:`BranchShape.coeffs`, for warm starts."""
        return np.asarray(coeffs, dtype=float)[1:]

    def _risky(self, tip: np.ndarray, length_m: float, dt: float, reason: str) -> BranchShape:
        nan2 = np.full(2, np.nan)
        return BranchShape(
            ok=False,
            zone="risky",
            tip_m=tip,
            length_m=float(length_m),
            coeffs=np.full(self.n_coeffs + 1, np.nan),
            points=np.zeros((0, 2)),
            energy_over_EI=math.nan,
            tip_force_over_EI=nan2,
            solve_time_s=dt,
            reason=reason,
        )


def solve_shape(
    tip_x: float,
    tip_z: float,
    length: float,
    tip_angle: float | None = None,
    cfg: ModelConfig | None = None,
) -> BranchShape:
    """One-off convenience wrapper; build a :class:`BranchModel` once for repeated solves."""
    return BranchModel(cfg or ModelConfig()).solve(tip_x, tip_z, length, tip_angle)
