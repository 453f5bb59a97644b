"""Online estimate of the branch's bending stiffness EI from the wrist (beyond the paper).

The geometric model predicts the wrist force per unit EI for every grasp pose
(:mod:`branchbench.force_model`), and the force of an elastic branch is linear in EI, so each measured force
f_k against its prediction g_k (both (3,) in the sensor frame) is one observation of ``f_k = EI g_k + e_k``.
The estimate is the Bayesian weighted least-squares one with a Gaussian prior:

    prior   EI ~ N(EI_0, (u EI_0)^2)      (u = ``predictive.prior_uncertainty``: one standard deviation)
    error   e_k ~ N(0, sigma_k^2 I),  sigma_k = sigma_abs + sigma_rel |f_k|
    posterior precision  P = 1 / s_0^2 + sum |g_k|^2 / sigma_k^2
    posterior mean       EI = (EI_0 / s_0^2 + sum g_k . f_k / sigma_k^2) / P,   std 1 / sqrt(P)

The error stands for what separates the planar model from the branch (a few percent of the force, plus the
sensor's filtered noise), not for the noise alone. That error is smooth along a path, so samples taken a
millimetre apart are not independent: the caller takes one observation per ``observation_spacing_m`` of
travel (:func:`observation_weights` weighs each sample by the distance it covers), which keeps the
confidence honest. The planner uses the upper
confidence bound ``mean + k std`` (``predictive.ucb_sigmas``): the less it knows, the stiffer it assumes the
branch, the more careful it is.

Values, not state: :meth:`StiffnessEstimate.update` returns a new estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StiffnessEstimate:
    """The posterior of EI: Gaussian, kept as its prior and the sufficient statistics of the data.

    Attributes:
        prior_n_m2: Prior mean EI_0 [N m^2].
        prior_std_n_m2: Prior standard deviation [N m^2].
        sigma_abs_n: Absolute part of an observation's force error [N].
        sigma_rel: Relative part, a fraction of the measured force [-].
        sum_gg: Sum of |g_k|^2 / sigma_k^2 over the observations [1/(N m^2)^2].
        sum_gf: Sum of g_k . f_k / sigma_k^2 [1/(N m^2)].
        samples: Observations so far.
    """

    prior_n_m2: float
    prior_std_n_m2: float
    sigma_abs_n: float
    sigma_rel: float
    sum_gg: float = 0.0
    sum_gf: float = 0.0
    samples: int = 0

    @classmethod
    def from_prior(
        cls, ei_n_m2: float, uncertainty: float, sigma_abs_n: float, sigma_rel: float
    ) -> StiffnessEstimate:
        """A fresh estimate: EI_0 known to +-``uncertainty`` (a fraction: one standard deviation)."""
        if not ei_n_m2 > 0 or not uncertainty > 0 or not sigma_abs_n > 0 or sigma_rel < 0:
            raise ValueError("EI, its uncertainty and the absolute error must be positive")
        return cls(ei_n_m2, uncertainty * ei_n_m2, sigma_abs_n, sigma_rel)

    def update(
        self, predicted_over_EI: np.ndarray, measured_n: np.ndarray, weights: np.ndarray | None = None
    ) -> StiffnessEstimate:
        """The estimate after observations: predictions per EI (n, 3) [1/m^2], measurements (n, 3) [N],
        each worth ``weights`` (n,) of an independent observation (default 1).

        Rows with a non-finite prediction or measurement are skipped.
        """
        g = np.asarray(predicted_over_EI, dtype=float).reshape(-1, 3)
        f = np.asarray(measured_n, dtype=float).reshape(-1, 3)
        share = np.ones(len(g)) if weights is None else np.asarray(weights, dtype=float).reshape(len(g))
        ok = np.isfinite(g).all(axis=1) & np.isfinite(f).all(axis=1)
        g, f, share = g[ok], f[ok], share[ok]
        w = share / (self.sigma_abs_n + self.sigma_rel * np.linalg.norm(f, axis=1)) ** 2  # (n,) [1/N^2]
        return StiffnessEstimate(
            self.prior_n_m2,
            self.prior_std_n_m2,
            self.sigma_abs_n,
            self.sigma_rel,
            self.sum_gg + float(w @ np.einsum("ij,ij->i", g, g)),
            self.sum_gf + float(w @ np.einsum("ij,ij->i", g, f)),
            self.samples + int(ok.sum()),
        )

    @property
    def precision(self) -> float:
        """Posterior precision [1/(N m^2)^2]."""
        return 1.0 / self.prior_std_n_m2**2 + self.sum_gg

    @property
    def mean_n_m2(self) -> float:
        """Posterior mean of EI [N m^2]."""
        return (self.prior_n_m2 / self.prior_std_n_m2**2 + self.sum_gf) / self.precision

    @property
    def std_n_m2(self) -> float:
        """Posterior standard deviation of EI [N m^2]."""
        return 1.0 / math.sqrt(self.precision)

    def upper_n_m2(self, k_sigmas: float) -> float:
        """Upper confidence bound ``mean + k std`` [N m^2]."""
        return self.mean_n_m2 + k_sigmas * self.std_n_m2

    def lower_n_m2(self, k_sigmas: float) -> float:
        """Lower confidence bound ``mean - k std`` [N m^2], never below 1 % of the mean (EI > 0)."""
        return max(self.mean_n_m2 - k_sigmas * self.std_n_m2, 0.01 * self.mean_n_m2)


def observation_weights(path_in_base: np.ndarray, spacing_m: float) -> np.ndarray:
    """Weight of each sample (n,) of an executed path (n, 3) [m] as a fraction of one independent
    observation: the distance it moved since the previous sample over ``spacing_m`` (the model's error is
    smooth along a path, so information grows with travel, not with the sample rate)."""
    p = np.asarray(path_in_base, dtype=float).reshape(-1, 3)
    ds = np.concatenate([[0.0], np.linalg.norm(np.diff(p, axis=0), axis=1)])
    return np.minimum(ds / spacing_m, 1.0)
