"""What the RRT* search minimises: path length plus additive node and edge terms (OMPL's objective role).

The cost of a node is ``cost(parent) + |parent - node| + sum of edge terms + sum of node terms``:

* **Path length** is the base cost of every edge; the search takes it from the neighbour query's distances.
* **Node terms** (:class:`NodeCost`) depend on the node alone, not on its parent, so a node keeps them through
  every rewire (:class:`branchbench.rrt_tree.Tree` stores them as its own cost). The Eq. 8 penalty of failed
  paths (:class:`FailedPathPenalty`) is one.
* **Edge terms** (:class:`EdgeCost`) depend on the edge, so they are evaluated for every candidate parent and
  every rewire (vectorised over the candidates). None exists yet; a predicted-force cost integrated along
  an edge would be one.

Terms are small callables; :class:`Objective` sums them. With no terms the objective is the path length and
the search skips the calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class NodeCost(Protocol):
    """An additive cost of a node that does not depend on its parent."""

    def __call__(self, x: float, y: float, z: float) -> float:
        """Cost of a node at (x, y, z) [m]."""
        ...


class EdgeCost(Protocol):
    """An additive cost of edges, besides their length."""

    def __call__(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Costs (k,) of the edges src (k, 3) -> dst (k, 3) (parent to child) [m]."""
        ...


class FailedPathPenalty:
    """Paper Eq. 8 summed over failed paths: ``sum_k w / (min_i |q - zeta_k,i| + eps)`` over paths within r'.

    Args:
        failed_paths: Earlier paths zeta_k, each (m, 3) [m] (empty ones are ignored).
        radius_m: Penalty radius r' [m]: a path farther than this from q adds nothing.
        epsilon_m: eps [m], so the penalty stays finite on the path itself.
        weight_m2: w [m^2], which makes the penalty a length [m] to add to the path's; 1 in the paper's
            code. 0 switches the penalty off (the count stays).

    Attributes:
        count: Number of (non-empty) failed paths.
    """

    def __init__(
        self,
        failed_paths: Sequence[np.ndarray],
        radius_m: float,
        epsilon_m: float,
        weight_m2: float = 1.0,
    ) -> None:
        paths = [np.asarray(z, dtype=float).reshape(-1, 3) for z in failed_paths]
        paths = [z for z in paths if z.shape[0] > 0]
        self.count = len(paths)
        self.radius_m = radius_m
        self.epsilon_m = epsilon_m
        self.weight_m2 = weight_m2
        if paths:
            self.points = np.concatenate(paths)  # (M, 3) [m]
            self.starts = np.cumsum([0] + [z.shape[0] for z in paths[:-1]])  # (K,) first index of each path
            # A point outside this box is farther than r' from every failed point: no penalty, no numpy.
            self.lo = self.points.min(axis=0) - radius_m
            self.hi = self.points.max(axis=0) + radius_m

    def __call__(self, x: float, y: float, z: float) -> float:
        """Penalty of a node at (x, y, z) [m]."""
        if self.count == 0 or self.weight_m2 == 0.0:
            return 0.0
        lo, hi = self.lo, self.hi
        if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]):
            return 0.0
        d = self.points - (x, y, z)
        d2 = np.einsum("ij,ij->i", d, d)
        dmin = np.sqrt(np.minimum.reduceat(d2, self.starts))  # (K,) [m]
        near = dmin <= self.radius_m
        if not near.any():
            return 0.0
        return self.weight_m2 * float((1.0 / (dmin[near] + self.epsilon_m)).sum())


@dataclass(frozen=True)
class Objective:
    """Path length plus the sum of node and edge terms.

    Attributes:
        node_terms: Parent-free costs of a node (kept through rewires).
        edge_terms: Costs of an edge besides its length.
    """

    node_terms: tuple[NodeCost, ...] = ()
    edge_terms: tuple[EdgeCost, ...] = ()

    def node_cost(self, x: float, y: float, z: float) -> float:
        """The own cost of a node at (x, y, z): its node terms, summed in order."""
        terms = self.node_terms
        if not terms:
            return 0.0
        c = terms[0](x, y, z)
        for term in terms[1:]:
            c += term(x, y, z)
        return c

    def edge_cost(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """The extra costs (k,) of edges src (k, 3) -> dst (k, 3): their edge terms, summed in order."""
        terms = self.edge_terms
        if not terms:
            return np.zeros(np.broadcast_shapes(src.shape, dst.shape)[0])
        c = np.asarray(terms[0](src, dst), dtype=float)
        for term in terms[1:]:
            c = c + term(src, dst)
        return c
