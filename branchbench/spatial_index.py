"""Exact nearest-node and radius-r queries over a growing RRT* tree (OMPL's ``NearestNeighbors`` role).

Two regimes, both exact:

* Below ``SCAN_BELOW`` nodes, a vectorised scan of the tree's live position rows (one subtract, square and
  row sum; cheaper than hashing while the tree is small).
* From ``SCAN_BELOW`` nodes on, a spatial hash of cell size r, filled once and then one node per insert.
  Every node within r of a point lies in the point's 27 cells, so the radius-r query is exact, and the
  nearest node among those cells is the true nearest whenever one is within r; otherwise the query falls
  back to the scan.

The search asks for the neighbours of the new node right after asking for the sample's nearest node, and the
new node is the sample itself or the sample moved towards that nearest node by ``shift``. :meth:`near` reuses
the last :meth:`nearest` query: in a small tree a node within r of the new node is within ``shift + r`` of
the sample (triangle inequality), so only those few rows of the scan are tested exactly; in a hashed tree the
sample's own neighbours are returned when the new node is the sample.

Distances are squared sums ``dx*dx + dy*dy + dz*dz`` evaluated in that order, as Python floats or by a
matrix product with ones (the same rounding, checked bit for bit), so both regimes agree to the last bit.
Neighbours come in ascending index order from the scan and in cell order from the hash.
"""

from __future__ import annotations

import numpy as np

from branchbench.rrt_tree import Tree

#: Below this many nodes queries scan the live prefix (cheaper than hashing for small trees).
SCAN_BELOW = 128

_OFF = 1 << 10  # grid index offset: keeps cell indices positive for |p| < 1000 cells
_SHIFT = 1 << 11  # cell index range per axis in the packed key
#: Packed-key offsets of a cell's 27 neighbours (itself included).
_CELL_OFFSETS = tuple(
    (a * _SHIFT + b) * _SHIFT + c for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
)


class SpatialIndex:
    """Nearest and radius queries over the nodes of ``tree``; call :meth:`insert` after each ``tree.add``.

    Args:
        tree: The tree whose nodes are indexed (its root is already in).
        radius_m: The radius r of :meth:`near` and the hash cell size [m].
        origin: A corner of the sampling box (3,) [m]; cell keys are taken relative to it.
    """

    def __init__(self, tree: Tree, radius_m: float, origin: np.ndarray) -> None:
        self.tree = tree
        self.radius_m = radius_m
        self._r2 = radius_m * radius_m
        self._inv_h = 1.0 / radius_m
        self._ox, self._oy, self._oz = (float(v) for v in origin)
        self._grid: dict[int, list[int]] = {}
        self._hashed = False
        self._q = np.empty(3)
        self._ones = np.ones(3)
        # The last nearest() query: its scan row (small tree) or hashed neighbours, and its answer.
        self._row = self._ones
        self._hash_near: tuple[list[int], list[float]] | None = None
        self._nearest = (0, 0.0)

    def _key(self, x: float, y: float, z: float) -> int:
        inv_h = self._inv_h
        return (
            int((x - self._ox) * inv_h + _OFF) * _SHIFT + int((y - self._oy) * inv_h + _OFF)
        ) * _SHIFT + int((z - self._oz) * inv_h + _OFF)

    def _within(self, x: float, y: float, z: float) -> tuple[list[int], list[float]]:
        """Hashed nodes within r of (x, y, z) and their squared distances, in cell order."""
        k = self._key(x, y, z)
        grid_get = self._grid.get
        xs, ys, zs = self.tree.xs, self.tree.ys, self.tree.zs
        r2 = self._r2
        idx: list[int] = []
        dd: list[float] = []
        for o in _CELL_OFFSETS:
            cell = grid_get(k + o)
            if cell:
                for j in cell:
                    dx, dy, dz = xs[j] - x, ys[j] - y, zs[j] - z
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 <= r2:
                        idx.append(j)
                        dd.append(d2)
        return idx, dd

    def nearest(self, x: float, y: float, z: float) -> tuple[int, float]:
        """The node nearest to (x, y, z) (lowest index on ties) and its squared distance [m^2]."""
        self._hash_near = None
        if self._hashed:
            idx, dd = self._within(x, y, z)
            if idx:
                self._hash_near = idx, dd
                m = dd.index(min(dd))
                self._nearest = idx[m], dd[m]
                return self._nearest
        q = self._q
        q[0], q[1], q[2] = x, y, z
        d = self.tree.xyz[: len(self.tree)] - q
        np.multiply(d, d, out=d)
        row = d @ self._ones  # row sums (x^2 + y^2) + z^2; matmul has the lowest fixed cost here
        i = int(row.argmin())
        self._row = row
        self._nearest = i, float(row[i])
        return self._nearest

    def near(self, x: float, y: float, z: float, shift_m: float | None) -> tuple[list[int], list[float]]:
        """Nodes within r of the new node (x, y, z) and their squared distances [m^2].

        Args:
            x, y, z: The new node [m].
            shift_m: None when it is the last :meth:`nearest` query's point itself, else how far it was
                moved from there towards that query's nearest node [m].

        Returns:
            (indices, squared distances), never empty: the query's nearest node is always a neighbour (it is
            within the steer step of the new node; only rounding could drop it). Do not modify the lists.
        """
        if self._hashed:
            if shift_m is None and self._hash_near is not None:
                return self._hash_near
            idx, dd = self._within(x, y, z)
        else:
            xs, ys, zs = self.tree.xs, self.tree.ys, self.tree.zs
            r2 = self._r2
            lim = self.radius_m if shift_m is None else shift_m + self.radius_m
            idx, dd = [], []
            for j in (self._row <= lim * lim).nonzero()[0].tolist():
                dx, dy, dz = xs[j] - x, ys[j] - y, zs[j] - z
                d2 = dx * dx + dy * dy + dz * dz
                if d2 <= r2:
                    idx.append(j)
                    dd.append(d2)
        if not idx:
            i, d2 = self._nearest
            return [i], [d2]
        return idx, dd

    def insert(self, i: int) -> None:
        """Index node ``i``, the tree's newest node."""
        n = i + 1
        if self._hashed:
            tree = self.tree
            k = self._key(tree.xs[i], tree.ys[i], tree.zs[i])
            cell = self._grid.get(k)
            if cell is None:
                self._grid[k] = [i]
            else:
                cell.append(i)
        elif n == SCAN_BELOW:  # from now on queries use the hash: fill it once
            tree = self.tree
            for j in range(n):
                self._grid.setdefault(self._key(tree.xs[j], tree.ys[j], tree.zs[j]), []).append(j)
            self._hashed = True
