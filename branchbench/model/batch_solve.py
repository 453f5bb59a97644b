"""Solving the normalised (L = 1) branch NLP for batches of tips, from many starts, keeping the lowest energy.

The problem has several local minima (a buckled branch can bow either way; loops), so every tip is solved from
analytic starting guesses (and any warm starts), and the lowest-energy valid solution is kept
(:class:`BatchSolution`). Solves go through CasADi ``sqpmethod`` with the ``qrqp`` QP solver and exact
Hessians; batches of at least ``_MAP_MIN`` starts through its thread-parallel map; tips that fail every start
are retried with IPOPT. A solution counts when it is finite, feasible, stationary (KKT) and resolved by the
quadrature.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from branchbench.model.branch_nlp import build_branch_nlp
from branchbench.model.shape_basis import ShapeBasis

#: Solves whose KKT residual exceeds this are treated as failures [-] (normalised units).
_CONSTRAINT_TOL = 1e-7
#: Solves whose Lagrangian gradient exceeds this are treated as failures [-].
_KKT_TOL = 1e-6
#: Quadrature and fine-curve tip positions must agree to this [-] (fraction of L).
_RESOLUTION_TOL = 2e-3
#: Batches at least this large go through the thread-parallel mapped solver.
_MAP_MIN = 16
#: Size of one mapped-solver call (the last chunk is padded).
_MAP_CHUNK = 256


@dataclass
class BatchSolution:
    """Best solution per tip of a batch (normalised units). Mutable only while it is being filled."""

    ok: np.ndarray  # (n,) bool
    a: np.ndarray  # (n, m) reduced coefficients [rad]
    energy: np.ndarray  # (n,) [-]
    force: np.ndarray  # (n, 2) dU/dp [-]
    lam: np.ndarray  # (n, ng) multipliers

    @classmethod
    def empty(cls, n: int, m: int, ng: int) -> BatchSolution:
        return cls(
            np.zeros(n, bool),
            np.full((n, m), np.nan),
            np.full(n, np.inf),
            np.full((n, 2), np.nan),
            np.full((n, ng), np.nan),
        )

    def update(
        self, owner: np.ndarray, a: np.ndarray, lam: np.ndarray, f: np.ndarray, valid: np.ndarray
    ) -> None:
        """Keep, per owner index, the lowest-energy valid candidate."""
        for j in np.flatnonzero(valid):
            i = owner[j]
            if f[j] < self.energy[i] - 1e-12:
                self.ok[i] = True
                self.a[i] = a[j]
                self.energy[i] = f[j]
                self.lam[i] = lam[j]
                self.force[i] = -lam[j, :2]


class BatchSolver:
    """Builds each solver once (per plugin and tip-angle mode, and the mapped one) and solves batches of tips.

    Args:
        basis: The model's basis (the NLP's variables are its reduced coefficients).
        cache_dir: Where the compiled solvers are kept (:mod:`branchbench.model.compiled_nlp`); None: the
            solvers run in CasADi's virtual machine (same results, slower).
    """

    def __init__(self, basis: ShapeBasis, cache_dir: Path | None = None) -> None:
        self.basis = basis
        self.cache_dir = cache_dir
        self._solvers: dict[tuple[str, bool], ca.Function] = {}

    def _solver(self, plugin: str, fixed_tip_angle: bool) -> ca.Function:
        key = (plugin, fixed_tip_angle)
        if key not in self._solvers:
            self._solvers[key] = build_branch_nlp(self.basis, plugin, fixed_tip_angle, self.cache_dir)
        return self._solvers[key]

    def _run(self, plugin: str, fixed: bool, X0: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, ...]:
        """Solve N problems: starts X0 (N, m), parameters P (N, 3 + m). Returns a, lam, g, f arrays."""
        S = self._solver(plugin, fixed)
        ng = 3 if fixed else 2
        N, m = X0.shape
        if plugin != "sqpmethod" or N < _MAP_MIN:
            out = [S(x0=x0, p=p, lbg=np.zeros(ng), ubg=np.zeros(ng)) for x0, p in zip(X0, P, strict=True)]
            cols = [np.stack([np.asarray(o[k]).ravel() for o in out]) for k in ("x", "lam_g", "g", "f")]
            return cols[0], cols[1], cols[2], cols[3].ravel()
        Smap = self._mapped(fixed)
        chunks = []
        inf = np.full((m, _MAP_CHUNK), np.inf)
        zero = np.zeros((ng, _MAP_CHUNK))
        for lo in range(0, N, _MAP_CHUNK):
            n_real = min(_MAP_CHUNK, N - lo)
            # Pad the last chunk with the straight branch (tip at (0, 1) from a zero start): the solver
            # returns at once, so padding costs nothing. The real problems are spread over the chunk, as the
            # threads take it in equal consecutive parts: padding at the end would leave one thread idle.
            at = np.arange(n_real) * _MAP_CHUNK // n_real
            x0 = np.zeros((_MAP_CHUNK, m))
            p = np.zeros((_MAP_CHUNK, 3 + m))
            p[:, 1], p[:, 2] = 1.0, math.pi / 2
            x0[at], p[at] = X0[lo : lo + n_real], P[lo : lo + n_real]
            # Mapped nlpsol defaults its bounds to 0, so the +-inf variable bounds must be explicit.
            r = Smap(x0=x0.T, p=p.T, lbx=-inf, ubx=inf, lbg=zero, ubg=zero)
            chunks.append([np.asarray(r[k])[:, at].T for k in ("x", "lam_g", "g", "f")])
        a, lam, g, f = (np.concatenate([c[i] for c in chunks]) for i in range(4))
        return a, lam, g, f.ravel()

    def _mapped(self, fixed: bool) -> ca.Function:
        key = ("map", fixed)
        if key not in self._solvers:
            threads = max(1, os.cpu_count() or 1)
            self._solvers[key] = self._solver("sqpmethod", fixed).map(_MAP_CHUNK, "thread", threads)
        return self._solvers[key]

    def _valid(self, a: np.ndarray, lam: np.ndarray, g: np.ndarray, P: np.ndarray) -> np.ndarray:
        """(N,) bool: finite, feasible, stationary and resolved by the quadrature."""
        finite = np.isfinite(a).all(1) & np.isfinite(lam).all(1)
        a = np.where(np.isfinite(a), a, 0.0)
        lam = np.where(np.isfinite(lam), lam, 0.0)
        theta = math.pi / 2 + a @ self.basis.B_q.T  # (N, nq)
        wq = self.basis.wq
        # Lagrangian gradient Q (a - a_rest) + lam_x d(int cos)/da + lam_z d(int sin)/da
        # [+ lam_t dtheta(1)/da].
        grad = (a - P[:, 3:]) @ self.basis.Q
        grad += (lam[:, :1] * (-np.sin(theta) * wq)) @ self.basis.B_q
        grad += (lam[:, 1:2] * (np.cos(theta) * wq)) @ self.basis.B_q
        if lam.shape[1] == 3:
            grad += lam[:, 2:3] * self.basis.B_one
        feasible = np.abs(g).max(1) < _CONSTRAINT_TOL
        stationary = np.abs(grad).max(1) < _KKT_TOL
        # Reject spurious wildly oscillating solutions that the quadrature does not resolve: the fine
        # trapezoid curve must end where the quadrature says the tip is.
        ends = self.basis.curve_ends(a)
        resolved = np.hypot(*(ends - P[:, :2]).T) < _RESOLUTION_TOL
        return finite & feasible & stationary & resolved

    def initial_guesses(
        self, x: float, z: float, tip_angle: float | None = None, rest: np.ndarray | None = None
    ) -> list[np.ndarray]:
        """Analytic starting guesses for a normalised tip (x, z): arcs, cantilever and buckled shapes.

        Each guess is a tangent-angle profile projected on the basis by least squares. With a curved rest
        shape (reduced coefficients ``rest``) the rest shape itself and the rest shape turned by the arc that
        carries its tip's chord onto the target's come first.
        """
        turn = _arc_turn(x, z)
        rest_guesses: list[np.ndarray] = []
        if rest is not None and np.any(rest):
            tip_rest = self.basis.curve_ends(rest[None])[0]
            extra = (turn - _arc_turn(float(tip_rest[0]), float(tip_rest[1]))) * self.basis.sq
            rest_guesses = [rest, rest + self.basis.B_pinv @ extra]
        other = turn - math.copysign(2.0 * math.pi, turn)  # round the other way (looping guesses)
        s = self.basis.sq
        bow = np.sin(2.0 * math.pi * s)  # leans out and comes back (buckled C shapes, either side)
        profiles = [  # ordered by how often each start alone converges over the disk
            turn * s + 0.8 * bow,
            turn * s,  # constant curvature
            turn * s - 0.8 * bow,
            turn * (2 * s - s**2),  # cantilever-like: zero curvature at the tip
            other * (2 * s - s**2),
        ]
        if tip_angle is not None:
            profiles.append((tip_angle - math.pi / 2) * s)
        return rest_guesses + list(np.stack(profiles) @ self.basis.B_pinv.T)

    def solve(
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

        Args:
            tips: (n, 2) normalised tip positions (x/L, z/L); all must be within reach.
            tip_angle: Fixed tip angle [rad], one for all tips or (n,) one per tip; None for a free tip.
            warm_starts: (n, k, m) extra reduced starts per tip (NaN rows are skipped), or None.
            cold_starts: Also start from the analytic guesses.
            n_cold: Use only the first ``n_cold`` analytic guesses (None: all).
            fallback: Retry tips that failed every start with IPOPT.
            rest: (m,) reduced coefficients of the stress-free shape; None: straight.
        """
        tips = np.asarray(tips, dtype=float).reshape(-1, 2)
        n, m = len(tips), self.basis.n_coeffs
        fixed = tip_angle is not None
        angles = np.broadcast_to(np.asarray(tip_angle if fixed else 0.0, dtype=float), (n,))
        a_rest = np.zeros(m) if rest is None else np.asarray(rest, dtype=float).reshape(m)
        starts: list[np.ndarray] = []
        owner: list[int] = []
        for i, (x, z) in enumerate(tips):
            cand = list(warm_starts[i]) if warm_starts is not None else []
            if cold_starts or not cand:
                cand += self.initial_guesses(x, z, float(angles[i]) if fixed else None, a_rest)[:n_cold]
            for a0 in cand:
                if np.all(np.isfinite(a0)):
                    starts.append(a0)
                    owner.append(i)
        X0 = np.asarray(starts).reshape(-1, m)
        own = np.asarray(owner, dtype=int)
        P = np.column_stack([tips[own], angles[own], np.tile(a_rest, (len(own), 1))])
        best = BatchSolution.empty(n, m, 3 if fixed else 2)
        for plugin in ("sqpmethod", "ipopt") if fallback else ("sqpmethod",):
            if plugin == "sqpmethod":
                sel = np.arange(len(X0))
            else:  # rare: fall back to IPOPT from the first start of each failed tip
                sel = np.concatenate([np.flatnonzero(own == i)[:1] for i in np.flatnonzero(~best.ok)] + [[]])
                sel = sel.astype(int)
            if len(sel):
                a, lam, g, f = self._run(plugin, fixed, X0[sel], P[sel])
                best.update(own[sel], a, lam, f, self._valid(a, lam, g, P[sel]))
        return best


def _arc_turn(x: float, z: float) -> float:
    """Total turn of the circular arc of length 1 from a vertical base to the normalised tip (x, z) [rad].

    Such an arc has its chord at pi/2 + turn/2.
    """
    return math.remainder(2.0 * (math.atan2(z, x) - math.pi / 2), 4.0 * math.pi)
