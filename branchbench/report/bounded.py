"""Summaries of a stream of samples in bounded memory, whatever the stream's length: the exact median of
values that take few distinct values (:class:`CountMedian`), a min/max envelope of a trace
(:class:`Envelope`) and an evenly thinned path (:class:`Thinned`), each at most :data:`TRACE_BUCKETS` long.
"""

from __future__ import annotations

import math

import numpy as np

TRACE_BUCKETS = 65_536
"""Most buckets of an :class:`Envelope` or points of a :class:`Thinned` path: a trial of 2 min at 500 Hz
keeps every sample, a longer trace keeps at most this many (80 B a bucket of a force envelope)."""

MEDIAN_DISTINCT = 65_536
"""Most distinct values a :class:`CountMedian` counts (16 B each) before it drops mantissa bits."""


class CountMedian:
    """The median of floats added batch by batch, from the count of each distinct value.

    Exact (equal to ``np.median`` of all values) while they take at most ``cap`` distinct values (sample
    gaps of a recording at a steady rate take a few hundred); beyond, the low mantissa bits are dropped
    until they do, and the median is the exact one of the values so rounded toward zero (a relative error
    below 2**-(52 - bits)). A NaN makes the median NaN, as in ``np.median``.
    """

    def __init__(self, cap: int = MEDIAN_DISTINCT) -> None:
        self.cap = cap
        self.values = np.zeros(0)
        self.counts = np.zeros(0, dtype=np.int64)
        self.bits = 0
        self.nan = False

    def _round(self, x: np.ndarray) -> np.ndarray:
        if not self.bits:
            return x
        return (x.view(np.int64) & ~np.int64((1 << self.bits) - 1)).view(np.float64)

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).ravel()
        if not x.size:
            return
        self.nan |= bool(np.isnan(x).any())
        x = self._round(x[~np.isnan(x)])
        vals = np.concatenate([self.values, x])
        counts = np.concatenate([self.counts, np.ones(x.size, dtype=np.int64)])
        while True:
            u, inv = np.unique(vals, return_inverse=True)
            if u.size <= self.cap:
                break
            self.bits += 1
            vals = self._round(vals)
        self.values, self.counts = u, np.bincount(inv.ravel(), weights=counts).astype(np.int64)

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    def median(self) -> float:
        """The median (NaN when nothing was added or a value was NaN)."""
        n = self.n
        if self.nan or not n:
            return math.nan
        cum = np.cumsum(self.counts)
        lo = self.values[np.searchsorted(cum, (n - 1) // 2, side="right")]
        hi = self.values[np.searchsorted(cum, n // 2, side="right")]
        return float(np.mean(np.array([lo, hi]))) if n % 2 == 0 else float(hi)


class Envelope:
    """Min and max of each column of a trace over at most ``cap`` buckets of ``width`` consecutive samples;
    the width doubles (neighbouring buckets merge) whenever the buckets would exceed ``cap``. While the
    trace has at most ``cap`` samples each bucket is one sample: the trace itself. Its extremes are never
    lost: the max of the bucket maxima is the max of the trace."""

    def __init__(self, columns: int, cap: int = TRACE_BUCKETS) -> None:
        self.cap = cap
        self.width = 1
        self.n = 0
        self.t_first = np.zeros(0)  # (b,) [s] first stamp of each bucket
        self.t_last = np.zeros(0)  # (b,) [s]
        self.lo = np.zeros((0, columns))  # (b, columns)
        self.hi = np.zeros((0, columns))

    def add(self, t: np.ndarray, v: np.ndarray) -> None:
        """Append samples: stamps ``t`` (m,) [s] in order and values ``v`` (m, columns)."""
        m = len(t)
        if not m:
            return
        bucket = (self.n + np.arange(m)) // self.width
        starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
        ends = np.r_[starts[1:], m] - 1
        lo, hi = np.minimum.reduceat(v, starts, axis=0), np.maximum.reduceat(v, starts, axis=0)
        t_first, t_last = t[starts], t[ends]
        if len(self.t_first) and bucket[0] == len(self.t_first) - 1:  # the last bucket goes on
            lo[0], hi[0] = np.minimum(lo[0], self.lo[-1]), np.maximum(hi[0], self.hi[-1])
            t_first[0] = self.t_first[-1]
            self.t_first, self.t_last, self.lo, self.hi = (a[:-1] for a in self._arrays())
        self.t_first = np.r_[self.t_first, t_first]
        self.t_last = np.r_[self.t_last, t_last]
        self.lo, self.hi = np.vstack([self.lo, lo]), np.vstack([self.hi, hi])
        self.n += m
        while len(self.t_first) > self.cap:
            self._halve()

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.t_first, self.t_last, self.lo, self.hi

    def _halve(self) -> None:
        b = len(self.t_first)
        k = b // 2
        pair = slice(0, 2 * k, 2), slice(1, 2 * k, 2)
        rest = slice(2 * k, b)
        self.lo = np.vstack([np.minimum(self.lo[pair[0]], self.lo[pair[1]]), self.lo[rest]])
        self.hi = np.vstack([np.maximum(self.hi[pair[0]], self.hi[pair[1]]), self.hi[rest]])
        self.t_first = np.r_[self.t_first[pair[0]], self.t_first[rest]]
        self.t_last = np.r_[self.t_last[pair[1]], self.t_last[rest]]
        self.width *= 2

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(t (k,) [s], v (k, columns)) to draw: the samples themselves while each bucket is one, else per
        bucket its min at its first stamp and its max at its last (at most 2 ``cap`` points)."""
        if self.width == 1:
            return self.t_first.copy(), self.lo.copy()
        t = np.column_stack([self.t_first, self.t_last]).ravel()
        v = np.stack([self.lo, self.hi], axis=1).reshape(-1, self.lo.shape[1])
        return t, v


class Thinned:
    """Every ``stride``-th point of a path and its last point, at most ``cap`` + 1 points; the stride
    doubles (every other kept point is dropped) whenever more would be kept. A path of at most ``cap``
    points is kept whole."""

    def __init__(self, columns: int, cap: int = TRACE_BUCKETS) -> None:
        self.cap = cap
        self.stride = 1
        self.n = 0
        self.kept = np.zeros((0, columns))
        self.last = np.zeros((0, columns))

    def add(self, p: np.ndarray) -> None:
        """Append points ``p`` (m, columns)."""
        m = len(p)
        if not m:
            return
        idx = self.n + np.arange(m)
        self.kept = np.vstack([self.kept, p[idx % self.stride == 0]])
        self.last = p[-1:].copy()
        self.n += m
        while len(self.kept) > self.cap:
            self.kept = self.kept[::2]
            self.stride *= 2

    def points(self) -> np.ndarray:
        """The kept points in order, the path's last point included (k, columns)."""
        if self.n and (self.n - 1) % self.stride:
            return np.vstack([self.kept, self.last])
        return self.kept.copy()


__all__ = ["MEDIAN_DISTINCT", "TRACE_BUCKETS", "CountMedian", "Envelope", "Thinned"]
