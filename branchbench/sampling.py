"""The RRT* sampler: the goal with probability ``goal_bias``, else a uniform point of the feasible set.

Uniform box points are drawn in batches and, unless every box point is feasible, filtered with one
vectorised membership test per batch. The batch sizes are part of the random stream's definition: the
first batch is small (most plans need only tens of samples) and they double up to :data:`SAMPLE_BATCH`;
each candidate takes 4 uniforms (3 for the point, 1 for the goal-bias coin). A batch is drawn only when the
search asks for a sample beyond the previous one, so how much of the generator a search consumes depends on
its iterations only.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

#: Largest and first batch of random draws. Part of the random stream's definition: changing them changes
#: every plan.
SAMPLE_BATCH = 256
FIRST_BATCH = 32


def goal_biased_samples(
    rng: np.random.Generator,
    lo: np.ndarray,
    hi: np.ndarray,
    goal: np.ndarray,
    goal_bias: float,
    accept: Callable[[np.ndarray], np.ndarray] | None,
) -> Iterator[tuple[float, float, float]]:
    """Endless stream of samples (x, y, z) [m] as Python floats.

    Args:
        rng: The only source of randomness.
        lo, hi: Sampling box corners (3,) [m].
        goal: The goal-region centre (3,) [m], sampled with probability ``goal_bias``.
        goal_bias: Probability of sampling the goal.
        accept: Vectorised membership test ``(n, 3) -> (n,) bool`` of the feasible set; None when every box
            point is feasible.
    """
    span = hi - lo
    x0, y0, z0 = lo.tolist()
    wx, wy, wz = span.tolist()
    g = (float(goal[0]), float(goal[1]), float(goal[2]))
    batch = FIRST_BATCH
    while True:
        u = rng.random((batch, 4))
        if accept is not None:
            pts = lo + u[:, :3] * span  # (B, 3) [m]
            keep = accept(pts)
            for (x, y, z), c in zip(pts[keep].tolist(), u[keep, 3].tolist(), strict=True):
                yield g if c < goal_bias else (x, y, z)
        else:
            for a, b, c, coin in u.tolist():
                yield g if coin < goal_bias else (x0 + a * wx, y0 + b * wy, z0 + c * wz)
        batch = min(2 * batch, SAMPLE_BATCH)
