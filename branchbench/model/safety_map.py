"""Safety zones of the geometric branch model (paper section IV-B): sampling, dense map, fast lookup.

Zones: ``safe`` = solved, the curve never rises above the grasp point and does not cross itself;
``caution`` = solved but some intermediate point is above the grasp point; ``risky`` = out of reach,
solver failure, or a looped curve.

3D use: the paper evaluates the model in the robot's X-Z plane and blames its Y-offset failures on that.
Here a 3D grasp point is evaluated in the vertical plane through the branch base and the point:
r = horizontal distance from the base, z = height above the base. Since the model is dimensionless, one
dense map over (r/L, z/L) in [0, 1] x [-1, 1] serves every branch length; it is cached in the user cache
(:mod:`branchbench.io.user_cache`), keyed by the digest of the model settings and rest shape, and shared by
every command and output directory.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import time
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from branchbench.config.sections import ModelConfig
from branchbench.io.atomic import check_output_path, ensure_dir, write_bytes
from branchbench.io.progress import build_progress
from branchbench.io.run_history import append_record
from branchbench.io.user_cache import cache_root
from branchbench.model.base_frame import as_lists, base_rotation, rotate_one, to_base, to_model
from branchbench.model.batch_solve import BatchSolution
from branchbench.model.branch_model import BranchModel
from branchbench.model.branch_shape import BranchShape
from branchbench.model.zones import Zone

#: Bump when the dense-map algorithm changes, so stale caches are rebuilt.
DENSE_MAP_VERSION = 1

ProgressFn = Callable[[int, int], None]


def zone_code(name: str) -> int:
    """Code of a zone name ('safe' | 'caution' | 'risky')."""
    return int(Zone.from_name(name))


@dataclass(frozen=True)
class DenseMap:
    """Zones and tip forces on a grid of normalised end-points (r/L, z/L).

    Attributes:
        r_hat: (nr,) node abscissae r/L in [0, 1] [-].
        z_hat: (nz,) node heights z/L in [-1, 1] [-].
        zones: (nr, nz) int8 zone codes.
        force_hat: (nr, nz, 2) tip force (r, z components) times L^2 / EI [-]; NaN where unsolved.
        energy_hat: (nr, nz) bending energy times L / EI [-]; NaN where unsolved.
        coeffs: (nr, nz, m) reduced coefficients of the solutions (warm starts for later solves) [rad].
        key: Hash of the model settings that made the map.
    """

    r_hat: np.ndarray
    z_hat: np.ndarray
    zones: np.ndarray
    force_hat: np.ndarray
    energy_hat: np.ndarray
    coeffs: np.ndarray
    key: str

    def __post_init__(self) -> None:
        for name in ("r_hat", "z_hat", "zones", "force_hat", "energy_hat", "coeffs"):
            getattr(self, name).setflags(write=False)

    def nearest_index(self, r_hat: np.ndarray, z_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the nearest grid node for normalised points (clipped to the grid)."""
        nr, nz = len(self.r_hat), len(self.z_hat)
        i = np.clip(np.rint(r_hat * (nr - 1)), 0, nr - 1).astype(int)
        j = np.clip(np.rint((z_hat + 1.0) * 0.5 * (nz - 1)), 0, nz - 1).astype(int)
        return i, j


def model_key(cfg: ModelConfig, rest: np.ndarray | None = None) -> str:
    """Cache key: every model setting that changes the solutions (not the cache location), and the rest
    shape's coefficients (a curved rest shape has its own map: bending towards it differs from bending
    away)."""
    settings = cfg.model_dump(exclude={"cache_dir"})
    settings["version"] = DENSE_MAP_VERSION
    if rest is not None and np.any(rest):
        settings["rest"] = [float(f"{v:.12g}") for v in np.asarray(rest, dtype=float)]
    blob = json.dumps(settings, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _zones_of_batch(model: BranchModel, tips: np.ndarray, ok: np.ndarray, a: np.ndarray) -> np.ndarray:
    zones = np.full(len(tips), Zone.RISKY, dtype=np.int8)
    zones[ok] = model.zone_codes(a[ok], tips[ok, 1])
    return zones


#: Slices of the cold phase, so that a long build reports progress (each node's solve is independent).
_COLD_SLICES = 10
_NEIGHBOURS = ((1, 0), (-1, 0), (0, 1), (0, -1))


@dataclass
class _Grid:
    """The dense map while it is built (mutable; :class:`DenseMap` is the frozen result)."""

    R: np.ndarray  # (nr, nz) r/L of each node [-]
    Z: np.ndarray  # (nr, nz) z/L [-]
    ok: np.ndarray  # (nr, nz) bool: solved
    A: np.ndarray  # (nr, nz, m) coefficients
    energy: np.ndarray  # (nr, nz), inf where unsolved
    force: np.ndarray  # (nr, nz, 2)
    zones: np.ndarray  # (nr, nz) int8

    def store(self, model: BranchModel, nodes: np.ndarray, sol: BatchSolution, keep: np.ndarray) -> None:
        """Keep the solutions ``sol[keep]`` of the nodes ``nodes[keep]`` ((k, 2) indices)."""
        i, j = nodes[keep, 0], nodes[keep, 1]
        self.ok[i, j] = sol.ok[keep]
        self.A[i, j], self.energy[i, j], self.force[i, j] = sol.a[keep], sol.energy[keep], sol.force[keep]
        tips = np.column_stack([self.R[i, j], self.Z[i, j]])
        self.zones[i, j] = _zones_of_batch(model, tips, sol.ok[keep], sol.a[keep])

    def candidates(self, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nodes in reach with a solved 4-neighbour of another zone, or unsolved with a solved neighbour;
        and each one's neighbours' solutions (c, 4, m) as warm starts (NaN where a neighbour is unsolved)."""
        nr, nz = self.ok.shape
        W = np.full((nr, nz, len(_NEIGHBOURS), self.A.shape[2]), np.nan)
        has_nbr = np.zeros((nr, nz), bool)
        differs = np.zeros((nr, nz), bool)
        for k, (di, dj) in enumerate(_NEIGHBOURS):
            dst = (slice(max(0, -di), nr - max(0, di)), slice(max(0, -dj), nz - max(0, dj)))
            src = (slice(max(0, di), nr + min(0, di)), slice(max(0, dj), nz + min(0, dj)))
            nbr_ok = self.ok[src]
            has_nbr[dst] |= nbr_ok
            differs[dst] |= nbr_ok & (self.zones[src] != self.zones[dst])
            W[dst][nbr_ok, k] = self.A[src][nbr_ok]
        nodes = np.argwhere(inside & has_nbr & (differs | ~self.ok))
        return nodes, W[nodes[:, 0], nodes[:, 1]]


def build_dense_map(
    model: BranchModel,
    progress: ProgressFn | None = None,
    max_passes: int = 4,
    rest: np.ndarray | None = None,
) -> DenseMap:
    """Solve the model on the dense (r/L, z/L) grid, for the straight branch or the rest shape ``rest``.

    Cold starts from three analytic guesses per node, then continuation passes: every node whose zone
    differs from a 4-neighbour's (or that failed next to a solved one) is re-solved from its neighbours'
    solutions, keeping the lower energy, until nothing changes. This removes the isolated misclassified
    cells that a single start leaves where the problem has several local minima. ``progress(done, total)``
    hears of each tenth of the cold starts and of each pass.
    """
    cfg = model.cfg
    r_hat = np.linspace(0.0, 1.0, cfg.dense_r_cells)
    z_hat = np.linspace(-1.0, 1.0, cfg.dense_z_cells)
    R, Z = np.meshgrid(r_hat, z_hat, indexing="ij")
    nr, nz, m = len(r_hat), len(z_hat), model.n_coeffs
    inside = R**2 + Z**2 <= 1.0  # boundary nodes: only the straight branch (0, 1) solves there
    grid = _Grid(
        R,
        Z,
        np.zeros((nr, nz), bool),
        np.full((nr, nz, m), np.nan),
        np.full((nr, nz), np.inf),
        np.full((nr, nz, 2), np.nan),
        np.full((nr, nz), Zone.RISKY, dtype=np.int8),
    )
    tip_angle = cfg.tip_angle_rad
    total_steps = _COLD_SLICES + max_passes
    nodes = np.argwhere(inside)
    for k, part in enumerate(np.array_split(nodes, _COLD_SLICES)):
        tips = np.column_stack([R[part[:, 0], part[:, 1]], Z[part[:, 0], part[:, 1]]])
        sol = model.solve_batch(tips, tip_angle, n_cold=3, fallback=False, rest=rest)
        grid.store(model, part, sol, np.ones(len(part), bool))
        if progress:
            progress(k + 1, total_steps)
    for step in range(max_passes):
        cand, W = grid.candidates(inside)
        if not len(cand):
            break
        ctips = np.column_stack([R[cand[:, 0], cand[:, 1]], Z[cand[:, 0], cand[:, 1]]])
        new = model.solve_batch(ctips, tip_angle, warm_starts=W, cold_starts=False, fallback=False, rest=rest)
        better = new.ok & (new.energy < grid.energy[cand[:, 0], cand[:, 1]] - 1e-9)
        if not better.any():
            break
        grid.store(model, cand, new, better)
        if progress:
            progress(_COLD_SLICES + step + 1, total_steps)
    if progress:
        progress(total_steps, total_steps)
    energy = np.where(grid.ok, grid.energy, np.nan)
    return DenseMap(r_hat, z_hat, grid.zones, grid.force, energy, grid.A, model_key(cfg, rest))


def _cache_path(cfg: ModelConfig, rest: np.ndarray | None = None) -> Path:
    """Where the map of these settings is cached: the user cache (``model.cache_dir`` when set;
    :mod:`branchbench.io.user_cache`), by the digest of the settings."""
    return cache_root(cfg.cache_dir) / f"dense_map_{model_key(cfg, rest)}.npz"


def dense_map_path(cfg: ModelConfig, rest: np.ndarray | None = None) -> Path:
    """The cache file of the dense map of these settings and rest shape (it may not exist yet)."""
    return _cache_path(cfg, rest)


def save_dense_map(dense: DenseMap, path: Path) -> None:
    """Write ``dense`` to ``path`` atomically (temp file + rename), creating its directory."""
    ensure_dir(path.parent, what="cache directory")
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        r_hat=dense.r_hat,
        z_hat=dense.z_hat,
        zones=dense.zones,
        force_hat=dense.force_hat,
        energy_hat=dense.energy_hat,
        coeffs=dense.coeffs,
        key=np.array(dense.key),
    )
    write_bytes(path, buf.getvalue())


def load_dense_map(path: Path, shape: tuple[int, int] | None = None) -> DenseMap:
    """Read a dense map written by :func:`save_dense_map`, checked before it is trusted
    (:mod:`branchbench.model.cache_check`: the declared arrays before anything is allocated, then the
    values).

    Args:
        path: The ``.npz`` file.
        shape: The (nr, nz) grid it must have (the config's); None: the one it declares.

    Raises:
        ValueError: the file is not such a map (truncated, empty, arrays missing, of other shapes or
            absurd declared sizes, values no build could make); OSError: it cannot be read.
    """
    from branchbench.model.cache_check import check_members, check_values

    try:
        check_members(path, shape)
        with np.load(path, allow_pickle=False) as f:
            r, z, zones, force = (f[k] for k in ("r_hat", "z_hat", "zones", "force_hat"))
            dense = DenseMap(r, z, zones, force, f["energy_hat"], f["coeffs"], str(f["key"]))
        check_values(
            dense.r_hat,
            dense.z_hat,
            dense.zones,
            dense.force_hat,
            dense.energy_hat,
            dense.coeffs,
            tuple(int(z) for z in Zone),
            int(Zone.RISKY),
        )
    except (EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f"{path}: not a dense-map cache ({type(err).__name__}: {err})") from None
    except ValueError as err:
        raise ValueError(f"{path}: dense-map cache refused: {err}") from None
    return dense


def load_or_build_dense_map(
    model: BranchModel,
    progress: ProgressFn | None = None,
    use_cache: bool = True,
    rest: np.ndarray | None = None,
) -> DenseMap:
    """The dense map for ``model``'s settings (and rest shape), from the user cache when present and valid;
    else built (reporting to ``progress``, or to the command line's :func:`~branchbench.io.progress.
    build_progress`) and cached, so that every later command and output directory reads it.
    """
    path = _cache_path(model.cfg, rest)
    if use_cache:
        check_output_path(path)  # a planted directory or link is refused before a 5 s build, not after
    if use_cache and path.is_file():
        try:
            dense = load_dense_map(path, (model.cfg.dense_r_cells, model.cfg.dense_z_cells))
            if dense.key == model_key(model.cfg, rest):  # the config digest behind it
                return dense
        except (OSError, ValueError):
            pass  # truncated, empty, foreign or crafted cache: rebuild it (and replace it atomically)
    if progress is None and (report := build_progress()) is not None:
        what = f"solving dense safety map {model_key(model.cfg, rest)} (once, then cached in {path.parent})"
        report(what, 0, 1)
        progress = functools.partial(report, what)
    t0 = time.perf_counter()
    dense = build_dense_map(model, progress, rest=rest)
    if use_cache:
        save_dense_map(dense, path)
        seconds = round(time.perf_counter() - t0, 3)
        append_record(path.parent, {"kind": "dense_map", "seconds": seconds})  # for --dry-run's estimate
    return dense


Up = np.ndarray | None  # the branch's direction at its base (None: upright)


class SafetyMap:
    """Zone and tip-force lookup for 3D grasp points of one branch.

    Args:
        dense: The dimensionless dense map.
        base_in_base_m: (3,) clamped base of the branch in the robot base frame [m].
        length_m: Arc length L from the base to the grasp point [m].
        up_in_base: (3,) the branch's direction at its base; None: vertical
            (:mod:`branchbench.model.base_frame`).
    """

    def __init__(
        self, dense: DenseMap, base_in_base_m: np.ndarray, length_m: float, up_in_base: Up = None
    ) -> None:
        if length_m <= 0:
            raise ValueError(f"length_m must be positive, got {length_m}")
        self.dense = dense
        self.base_in_base_m = np.asarray(base_in_base_m, dtype=float).reshape(3)
        self._Q = base_rotation(up_in_base)
        self._to_model, self._to_base = as_lists(self._Q)
        self.length_m = float(length_m)
        nr, nz = dense.zones.shape
        self._nr1, self._nz1 = nr - 1, nz - 1
        self._zones_list = dense.zones.tolist()  # Python lists: the scalar path avoids numpy overhead
        self._force_list = dense.force_hat.tolist()
        self._bx, self._by, self._bz = (float(v) for v in self.base_in_base_m)

    def planar(self, points_in_base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, z, e_r): distance from the base's axis, height along it [m], and the unit radial direction."""
        d = to_model(np.asarray(points_in_base, dtype=float).reshape(-1, 3) - self.base_in_base_m, self._Q)
        r = np.hypot(d[:, 0], d[:, 1])
        e_r = d[:, :2] / np.maximum(r, 1e-12)[:, None]  # ~0 on the axis, where the force is vertical
        return r, d[:, 2], e_r

    def zone_of(self, points_in_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Zones and tip forces of many grasp points.

        Args:
            points_in_base: (n, 3) grasp points in the robot base frame [m].

        Returns:
            zones: (n,) int8 :class:`Zone` codes (out of reach = RISKY, nearest grid node otherwise).
            tip_force_over_EI_in_base: (n, 3) force the gripper applies on the branch / EI [1/m^2],
            bilinearly interpolated; NaN where the map has no solution.
        """
        pts = np.asarray(points_in_base, dtype=float).reshape(-1, 3)
        if len(pts) == 1:
            return self._zone_of_one(pts[0])
        r, z, e_r = self.planar(pts)
        L = self.length_m
        rh, zh = r / L, z / L
        i, j = self.dense.nearest_index(rh, zh)
        zones = self.dense.zones[i, j]
        zones[rh * rh + zh * zh > 1.0] = Zone.RISKY  # fancy indexing made a copy
        f = self._bilinear_force(rh, zh) / L**2  # (n, 2): radial, vertical
        force = to_base(np.column_stack([f[:, 0:1] * e_r, f[:, 1]]), self._Q)
        return zones, force

    def zones_of(self, points_in_base: np.ndarray) -> np.ndarray:
        """(n,) int8 zone codes only: :meth:`zone_of` without the force interpolation (the planner's path)."""
        d = to_model(np.asarray(points_in_base, dtype=float).reshape(-1, 3) - self.base_in_base_m, self._Q)
        L = self.length_m
        rh = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) / L
        zh = d[:, 2] / L
        i, j = self.dense.nearest_index(rh, zh)
        zones = self.dense.zones[i, j]
        zones[rh * rh + zh * zh > 1.0] = Zone.RISKY
        return zones

    def _bilinear_force(self, rh: np.ndarray, zh: np.ndarray) -> np.ndarray:
        fr = np.clip(rh, 0.0, 1.0) * self._nr1
        fz = np.clip((zh + 1.0) * 0.5, 0.0, 1.0) * self._nz1
        i0 = np.minimum(np.floor(fr).astype(int), self._nr1 - 1)
        j0 = np.minimum(np.floor(fz).astype(int), self._nz1 - 1)
        tr, tz = (fr - i0)[:, None], (fz - j0)[:, None]
        F = self.dense.force_hat
        return (
            F[i0, j0] * (1 - tr) * (1 - tz)
            + F[i0 + 1, j0] * tr * (1 - tz)
            + F[i0, j0 + 1] * (1 - tr) * tz
            + F[i0 + 1, j0 + 1] * tr * tz
        )

    def _zone_of_one(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`zone_of` for one point with Python scalars (numpy's per-call overhead dominates)."""
        code = self.zone_code(p)
        dx, dy, dz = float(p[0]) - self._bx, float(p[1]) - self._by, float(p[2]) - self._bz
        dx, dy, dz = rotate_one(self._to_model, dx, dy, dz)
        r = math.sqrt(dx * dx + dy * dy)
        L = self.length_m
        fr = min(max(r / L, 0.0), 1.0) * self._nr1
        fz = min(max((dz / L + 1.0) * 0.5, 0.0), 1.0) * self._nz1
        i0, j0 = min(int(fr), self._nr1 - 1), min(int(fz), self._nz1 - 1)
        tr, tz = fr - i0, fz - j0
        F = self._force_list
        f = [
            F[i0][j0][k] * (1 - tr) * (1 - tz)
            + F[i0 + 1][j0][k] * tr * (1 - tz)
            + F[i0][j0 + 1][k] * (1 - tr) * tz
            + F[i0 + 1][j0 + 1][k] * tr * tz
            for k in (0, 1)
        ]
        er = (dx / r, dy / r) if r > 1e-12 else (0.0, 0.0)
        force = np.array([rotate_one(self._to_base, f[0] * er[0] / L**2, f[0] * er[1] / L**2, f[1] / L**2)])
        return np.array([code], dtype=np.int8), force

    def zone_code(self, p_in_base: np.ndarray) -> int:
        """Zone code of one grasp point [m, base frame]: the planner's hot path (a few microseconds)."""
        p = p_in_base
        dx, dy, dz = float(p[0]) - self._bx, float(p[1]) - self._by, float(p[2]) - self._bz
        if self._to_model is not None:
            dx, dy, dz = rotate_one(self._to_model, dx, dy, dz)
        zh = dz / self.length_m
        rh = math.sqrt(dx * dx + dy * dy) / self.length_m
        if rh * rh + zh * zh > 1.0:
            return Zone.RISKY
        i = min(int(rh * self._nr1 + 0.5), self._nr1)
        j = min(max(int((zh + 1.0) * 0.5 * self._nz1 + 0.5), 0), self._nz1)
        return self._zones_list[i][j]

    def within_reach(self, p_in_base: np.ndarray) -> bool:
        """|p - base| <= L."""
        d = np.asarray(p_in_base, dtype=float) - self.base_in_base_m
        return bool(d @ d <= self.length_m**2)


def load_or_build_safety_map(
    model_cfg: ModelConfig,
    length_m: float,
    base_in_base_m: np.ndarray,
    *,
    progress: ProgressFn | None = None,
    model: BranchModel | None = None,
    rest: np.ndarray | None = None,
    up_in_base: np.ndarray | None = None,
) -> SafetyMap:
    """The safety map of a branch, building (and caching) the dense map when needed.

    ``rest``: reduced model coefficients of the branch's stress-free shape (None: straight). The 3D lookup
    evaluates a grasp point in the vertical plane through the base and the point, with the rest shape swung
    into that plane: the model ignores the torsion it takes to turn a curved branch about its base.
    ``up_in_base``: the branch's direction at its base (None: vertical; the plane then contains it).
    """
    model = model or BranchModel(model_cfg)
    dense = load_or_build_dense_map(model, progress, rest=rest)
    return SafetyMap(dense, np.asarray(base_in_base_m, dtype=float), length_m, up_in_base)


@dataclass(frozen=True)
class SampledMap:
    """The paper's Fig. 4: random end-points in the X-Z plane (origin at the base) and their shapes.

    Attributes:
        points_m: (n, 2) sampled end-points (x, z) relative to the base [m].
        shapes: One :class:`BranchShape` per point.
        length_m: Branch length L [m].
        seed: Seed of the sampler.
    """

    points_m: np.ndarray
    shapes: tuple[BranchShape, ...]
    length_m: float
    seed: int

    @property
    def zones(self) -> np.ndarray:
        """(n,) int8 zone codes."""
        return np.array([zone_code(s.zone) for s in self.shapes], dtype=np.int8)


def sample_safety_map(
    model: BranchModel,
    dense: DenseMap,
    length_m: float,
    n_samples: int,
    rng: np.random.Generator,
    seed: int,
    progress: ProgressFn | None = None,
) -> SampledMap:
    """Classify ``n_samples`` uniform end-points in the box [-L, L]^2 (paper IV-B).

    Each point starts from the analytic guesses and from the dense map's solution at the nearest node
    (mirrored for x < 0), so sampled and dense maps agree.
    """
    pts = rng.uniform(-length_m, length_m, size=(n_samples, 2))
    i, j = dense.nearest_index(np.abs(pts[:, 0]) / length_m, pts[:, 1] / length_m)
    # The dense map is built for r >= 0; mirroring x -> -x negates the angle offsets (theta - pi/2).
    warm = (dense.coeffs[i, j] * np.where(pts[:, 0] < 0, -1.0, 1.0)[:, None])[:, None, :]
    shapes: list[BranchShape] = []
    chunk = max(100, n_samples // 10)
    for lo in range(0, n_samples, chunk):
        sl = slice(lo, min(lo + chunk, n_samples))
        shapes += model.solve_many(pts[sl], length_m, warm_starts=warm[sl])
        if progress:
            progress(len(shapes), n_samples)
    return SampledMap(pts, tuple(shapes), float(length_m), seed)
