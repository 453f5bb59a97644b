"""The RRT* search loop, paper Algorithm 1, with its parts passed in (as OMPL's ``RRTstar::solve``).

The loop knows no variant. It is given a sample stream (:mod:`~branchbench.planning.sampling`), a growth
rule that accepts nodes and edges (:mod:`~branchbench.planning.feasible_sets`), an objective
(:mod:`~branchbench.planning.cost_terms`), a goal ball and a termination rule, and it builds its own tree
(:mod:`~branchbench.planning.rrt_tree`) and spatial index (:mod:`~branchbench.planning.spatial_index`). Per
iteration it calls, in this order:

1. ``next(samples)``; the index's ``nearest(x, y, z)``; steers; the rule's ``node_ok(x, y, z)``;
2. the index's ``near(x, y, z, shift)``; choose parent: the objective's edge terms for the candidate
   parents (if any), the rule's ``parent_edges_ok(tree, parents, x, y, z)`` (if the rule checks edges);
3. the objective's node terms (if any); ``tree.add``; the rule's ``added`` (if set) (the index reads new
   nodes from the tree at the next ``nearest``);
4. rewire: the objective's edge terms for the rewires (if any), the rule's ``rewire_edges_ok(tree, new,
   targets)`` (if the rule checks edges and a neighbour would get cheaper), ``tree.rewire`` for each;
5. the goal test (inline), the cheapest goal node if a goal cost may have changed; the termination rule's
   ``done(it, first_it, first_t)`` once a solution exists or a time budget is set (the iteration budget
   is tested inline).

A root that is already in the goal region (the ball's start radius: R itself, since the arm stands still
there) is the answer at once, before any sample: no path costs less than its zero, so refining could not
improve it. A replan that starts inside the goal region (the arm unloaded there after a force stop)
therefore ends where it is, as a plan ends at its first node inside the region.

Choose parent (:func:`_parent_chooser`), rewire (:func:`_rewirer`) and the cheapest goal node
(:class:`_GoalNodes`) are small functions of their own; the other steps are calls of the parts, and
steering is four lines of arithmetic, left inline like the goal test.

Speed: the loop runs 10^4 times per second, so the methods it calls every iteration are bound to locals
once, the steps are closures (their variables are read several times faster than attributes), and the
tree's lists are read directly (they are only appended to or updated in place). A further Python call per
iteration would cost about 1 % of the time to a first solution, which is why steering and adding the node
are not functions of their own. The random stream is consumed one sample per iteration, so the same parts
and generator seed give the same tree, bit for bit, unless a wall-time budget cuts the search.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from branchbench.planning.cost_terms import Objective
from branchbench.planning.feasible_sets import GrowthRule
from branchbench.planning.rrt_tree import Tree
from branchbench.planning.spatial_index import SpatialIndex


class GoalBall:
    """The goal region the search accepts: the ball of ``radius_m`` around ``centre`` (3,) [m].

    The loop tests membership inline, ``|q - centre|^2 <= radius2`` in Python floats, every iteration. A
    start (the root) is tested against ``start_radius_m`` (default ``radius_m``): the arm stands still there,
    so the margin that keeps a moving servo's final error inside the region is not needed.
    """

    def __init__(self, centre: np.ndarray, radius_m: float, start_radius_m: float | None = None) -> None:
        self.centre = np.array(centre, dtype=float)
        self.radius_m = float(radius_m)
        self.radius2 = self.radius_m**2
        self.start_radius_m = self.radius_m if start_radius_m is None else float(start_radius_m)

    def contains(self, x: float, y: float, z: float) -> bool:
        cx, cy, cz = self.centre.tolist()
        dx, dy, dz = x - cx, y - cy, z - cz
        return dx * dx + dy * dy + dz * dz <= self.radius2

    def holds_start(self, start: np.ndarray) -> bool:
        """Whether a search from ``start`` (3,) [m] has arrived before it begins."""
        return float(np.linalg.norm(np.asarray(start, dtype=float) - self.centre)) <= self.start_radius_m


@dataclass(frozen=True)
class Termination:
    """When the search stops (OMPL's termination condition).

    Before the first solution: after ``max_iterations`` or ``max_time_s``. After it: as well after
    ``refine_iterations`` more iterations and, if ``refine_time_s > 0``, that much more wall time.
    """

    max_iterations: int
    max_time_s: float | None = None
    refine_iterations: int = 0
    refine_time_s: float = 0.0

    def checker(self, t0: float) -> Callable[[int, int, float], bool]:
        """``done(it, first_it, first_t)``: stop before iteration ``it + 1``? (first solution at ``first_it``,
        -1 if none, ``first_t`` s after ``t0``, the ``time.perf_counter()`` at which the search started).

        A closure, as it runs every iteration; without a time budget it reads no clock.
        """
        max_it, max_time = self.max_iterations, self.max_time_s
        refine_it, refine_time = self.refine_iterations, self.refine_time_s
        timed = max_time is not None or refine_time > 0.0
        clock = time.perf_counter

        def done(it: int, first_it: int, first_t: float) -> bool:
            if it >= max_it:
                return True
            if first_it < 0:
                return max_time is not None and clock() - t0 >= max_time
            now = clock() if timed else 0.0
            if max_time is not None and now - t0 >= max_time:
                return True
            return it - first_it >= refine_it and (not refine_time or now - first_t - t0 >= refine_time)

        return done


@dataclass(frozen=True)
class SearchResult:
    """The tree at the end of a search and when it found what (``goal_node < 0``: the goal not reached)."""

    nodes: np.ndarray  # (n, 3) [m]
    parent: np.ndarray  # (n,) int64, -1 for the root
    cost: np.ndarray  # (n,)
    goal_node: int
    iterations: int
    first_iteration: int
    first_time_s: float
    wall_time_s: float
    history: list[tuple[int, float]]  # (iteration, best goal cost) at each improvement

    def path_nodes(self) -> np.ndarray:
        """The tree vertices from the root to the goal node, (k, 3) [m] (the goal must have been reached)."""
        path = [self.goal_node]
        while self.parent[path[-1]] >= 0:
            path.append(int(self.parent[path[-1]]))
        return self.nodes[path[::-1]]


def rrt_star(
    start: np.ndarray,
    samples: Iterator[Sequence[float]],
    rule: GrowthRule,
    objective: Objective,
    goal: GoalBall,
    stop: Termination,
    *,
    step_m: float,
    radius_m: float,
    origin: np.ndarray,
    capacity: int,
    started_s: float | None = None,
) -> SearchResult:
    """Grow an RRT* tree from ``start`` until ``stop``; the cheapest goal node is the answer.

    Args:
        start: Root of the tree (3,) [m]; the rule decides how the tree may leave it.
        samples: Endless sample stream (x, y, z) [m].
        rule: Which nodes and edges may be added.
        objective: Path length plus node and edge terms.
        goal: Nodes in this ball are goal nodes.
        stop: When to stop.
        step_m: Steer step dq [m].
        radius_m: Choose-parent and rewire radius r [m] (>= step_m).
        origin: Corner of the sampling box (3,) [m] (spatial hash keys).
        capacity: Nodes to preallocate.
        started_s: ``time.perf_counter()`` when planning began, the caller's setup included (default: now).
    """
    t0 = time.perf_counter() if started_s is None else started_s
    tree = Tree(start, capacity)  # 1: initialise the tree T with the start
    index = SpatialIndex(tree, radius_m, origin)
    nearest, near, node_ok = index.nearest, index.near, rule.node_ok  # bound once (module docstring)
    xs, ys, zs, add, added = tree.xs, tree.ys, tree.zs, tree.add, rule.added
    node_cost = objective.node_cost if objective.node_terms else None
    choose_parent, rewire = _parent_chooser(tree, rule, objective), _rewirer(tree, rule, objective)
    done, max_it = stop.checker(t0), stop.max_iterations
    clocked = stop.max_time_s is not None  # before the first solution only a time budget can stop early
    (gx, gy, gz), goal_r2, sqrt, step2 = goal.centre.tolist(), goal.radius2, math.sqrt, step_m * step_m
    found = _GoalNodes(tree.cost)
    if goal.holds_start(start):  # 11 for the root: a start in G is its own path (module docstring)
        return found.root(tree, t0)
    goal_nodes, improve = found.nodes, found.improve
    it, first_it, first_t = 0, -1, math.nan
    while it < max_it:  # 2: for i = 1 to N
        if (first_it >= 0 or clocked) and done(it, first_it, first_t):  # refined enough, or out of time
            break
        it += 1
        qx, qy, qz = next(samples)  # 3: sample q_rand obeying the branch constraints
        i_near, d2 = nearest(qx, qy, qz)  # 4: q_near, the nearest node
        if d2 <= 0.0:
            continue
        shift = None
        if d2 > step2:  # 5: steer from q_near towards q_rand by dq (the sample moves by shift)
            d = sqrt(d2)
            f = step_m / d
            px, py, pz = xs[i_near], ys[i_near], zs[i_near]
            qx, qy, qz = px + (qx - px) * f, py + (qy - py) * f, pz + (qz - pz) * f
            shift = d - step_m
        if not node_ok(qx, qy, qz):  # 6: the geometric model says q_new is safe
            continue
        near_idx, near_len = near(qx, qy, qz, shift)  # the nodes within r, and their distances [m]
        i_par, c_via = choose_parent(qx, qy, qz, near_idx, near_len)  # 8: parent q_min
        if i_par < 0:
            continue
        own_new = node_cost(qx, qy, qz) if node_cost is not None else 0.0  # 7: set_node_cost (Eq. 8)
        new = add(qx, qy, qz, i_par, c_via + own_new, own_new)  # 9: add q_new under q_min
        if added is not None:
            added(tree, new)
        cheaper = rewire(new, i_par, near_idx, near_len)  # 10: rewire the neighbours cheaper through q_new
        dx, dy, dz = qx - gx, qy - gy, qz - gz
        if dx * dx + dy * dy + dz * dz <= goal_r2:  # 11: q_new in the goal region G
            goal_nodes.append(new)
            cheaper = True
            if first_it < 0:
                first_it, first_t = it, time.perf_counter() - t0
        if cheaper and goal_nodes:  # 12: Path(T, G): the cheapest goal node (only 10 and 11 change it)
            improve(it)

    return found.result(tree, it, first_it, first_t, t0)


# ----------------------------------------------------------------------------------------- the steps


def _parent_chooser(
    tree: Tree, rule: GrowthRule, objective: Objective
) -> Callable[[float, float, float, list[int], list[float]], tuple[int, float]]:
    """Step 8 as a closure, ``choose_parent(x, y, z, near_idx, near_len) -> (i_par, c_via)``.

    Among the neighbours ``near_idx`` of the new point (x, y, z), at distances ``near_len`` [m], the
    parent is the one with the cheapest valid edge (edges checked cheapest first, if the rule checks
    edges); ``c_via`` is the cost to the new point through it, the new point's own cost not included.
    ``i_par`` is -1 when no edge is valid.
    """
    cost, inf = tree.cost, math.inf
    checks_edges, parent_edges_ok = rule.checks_edges, rule.parent_edges_ok
    edge_cost = objective.edge_cost if objective.edge_terms else None

    def choose_parent(
        qx: float, qy: float, qz: float, near_idx: list[int], near_len: list[float]
    ) -> tuple[int, float]:
        near_c = near_len  # edge costs: length plus edge terms
        if edge_cost is not None:
            extra = edge_cost(tree.xyz[near_idx], np.array([[qx, qy, qz]])).tolist()
            near_c = [d + e for d, e in zip(near_len, extra, strict=True)]
        if not checks_edges:  # every edge is valid: the cheapest, the first of equals
            k, c_min = 0, inf
            for m, (j, c) in enumerate(zip(near_idx, near_c)):  # noqa: B905 (same length; strict= costs)
                c += cost[j]
                if c < c_min:
                    k, c_min = m, c
            if c_min == inf:  # no finite cost: the first neighbour, as k starts there
                return near_idx[0], near_c[0] + cost[near_idx[0]]
            return near_idx[k], c_min
        via = []  # cost(q_j) + c(q_j, q_new)
        for j, c in zip(near_idx, near_c):  # noqa: B905 (same length; strict= costs here)
            c += cost[j]
            via.append(c)
        order = sorted(range(len(via)), key=via.__getitem__)
        ok = parent_edges_ok(tree, np.array([near_idx[o] for o in order]), qx, qy, qz)
        if not ok.any():
            return -1, math.nan
        k = order[int(ok.argmax())]
        return near_idx[k], via[k]

    return choose_parent


def _rewirer(
    tree: Tree, rule: GrowthRule, objective: Objective
) -> Callable[[int, int, list[int], list[float]], bool]:
    """Step 10 as a closure, ``rewire(new, i_par, near_idx, near_len) -> bool``.

    Node ``new``, just added under ``i_par``, becomes the parent of each of its neighbours ``near_idx``
    (at distances ``near_len`` [m]) that gets cheaper through it over a valid edge; each keeps its own
    cost, and the gain goes down its subtree (``tree.rewire``). False when no neighbour was cheaper (no
    cost changed), else True.
    """
    cost, own, tree_rewire = tree.cost, tree.own, tree.rewire
    checks_edges, rewire_edges_ok = rule.checks_edges, rule.rewire_edges_ok
    edge_cost = objective.edge_cost if objective.edge_terms else None

    def rewire(new: int, i_par: int, near_idx: list[int], near_len: list[float]) -> bool:
        c_new = cost[new]
        back = near_len  # edge costs new -> neighbour: length plus edge terms
        if edge_cost is not None:
            extra = edge_cost(tree.xyz[new : new + 1], tree.xyz[near_idx]).tolist()
            back = [d + e for d, e in zip(near_len, extra, strict=True)]
        cand = []
        for j, dj in zip(near_idx, back):  # noqa: B905 (same length by construction)
            if j != i_par:
                c_j = c_new + dj + own[j]
                if c_j < cost[j] - 1e-12:
                    cand.append((j, c_j))
        if not cand:
            return False
        if checks_edges:
            ok_r = rewire_edges_ok(tree, new, np.array([j for j, _ in cand])).tolist()
            cand = [c for c, o in zip(cand, ok_r, strict=True) if o]
        for j, c_j in cand:
            tree_rewire(j, new, c_j)
        return True

    return rewire


class _GoalNodes:
    """Step 12, Path(T, G): the goal nodes found, the cheapest of them and the history of its cost.

    Rewiring may lower any goal node's cost, so :meth:`improve` looks at all of them, whenever a rewire or a
    new goal node may have changed the cheapest.
    """

    def __init__(self, cost: list[float]) -> None:
        self.cost = cost  # the tree's cost list (updated in place)
        self.nodes: list[int] = []
        self.best = math.inf
        self.best_node = -1
        self.history: list[tuple[int, float]] = []  # (iteration, best goal cost) at each improvement

    def improve(self, it: int) -> None:
        """After iteration ``it``: take the cheapest goal node if it is cheaper than the best so far."""
        cost = self.cost
        c = min(map(cost.__getitem__, self.nodes))
        if c < self.best:
            self.best = c
            self.best_node = next(g for g in self.nodes if cost[g] == c)
            self.history.append((it, c))

    def root(self, tree: Tree, t0: float) -> SearchResult:
        """The search's result when the root is a goal node: found at iteration 0, at cost 0."""
        self.nodes.append(0)
        self.improve(0)
        return self.result(tree, 0, 0, time.perf_counter() - t0, t0)

    def result(self, tree: Tree, it: int, first_it: int, first_t: float, t0: float) -> SearchResult:
        """The search's result after ``it`` iterations (first solution at ``first_it``, ``first_t`` s after
        ``t0``, the ``time.perf_counter()`` at which it started)."""
        return SearchResult(
            nodes=tree.positions(),
            parent=np.array(tree.parent, dtype=np.int64),
            cost=np.array(tree.cost),
            goal_node=self.best_node,
            iterations=it,
            first_iteration=first_it,
            first_time_s=first_t,
            wall_time_s=time.perf_counter() - t0,
            history=self.history,
        )
