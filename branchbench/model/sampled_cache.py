"""The sampled safety map (paper Fig. 4) in the user cache, beside the dense map it is warm-started from.

``branchbench safety-map`` solves ``safety_map.samples`` random end-points (about 0.7 s for 200 on 2 cores):
the same model settings, branch length, sample count and seed give the same points and the same solutions,
so the solved map is cached by the digest of those (:func:`sampled_key`) and a second ``safety-map`` into a
new directory reads it instead. Per point the cache holds what the solver returned (the full coefficients,
energy, tip force, zone, the reason, the solve time of the run that solved it); the curve drawn in Fig. 2a is
evaluated again from the coefficients.

A cache is data from disk and is checked as the dense map's is (:mod:`branchbench.model.cache_check`):
the members and every declared shape and dtype from the ``.npy`` headers before anything is allocated,
then the values (known zone codes, finite points, finite coefficients, energies and forces exactly where a
point was solved, unsolved points risky) and the key. A cache that fails is refused (``ValueError``) and
the caller solves the map again. No code runs from it and nothing loads a pickle.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from branchbench.config.sections import ModelConfig
from branchbench.io.atomic import check_output_path, ensure_dir, write_bytes
from branchbench.io.user_cache import cache_root
from branchbench.model.branch_model import BranchModel
from branchbench.model.branch_shape import BranchShape
from branchbench.model.cache_check import MAX_KEY_CHARS, npy_header
from branchbench.model.safety_map import DenseMap, SampledMap, model_key, sample_safety_map
from branchbench.model.zones import Zone, zone_name

SAMPLED_MAP_VERSION = 1
"""Bumped when the cached fields or their meaning change."""
MAX_REASON_CHARS = 200
"""Longest reason a cache may declare (the solver's reasons are one short phrase)."""

#: Member -> (shape with "n" for the sample count and "m" for the coefficients, allowed dtype kinds).
_MEMBERS: dict[str, tuple[tuple[int | str, ...], str]] = {
    "points_m": (("n", 2), "f"),
    "ok": (("n",), "b"),
    "zone": (("n",), "iu"),
    "coeffs": (("n", "m"), "f"),
    "energy_over_EI": (("n",), "f"),
    "tip_force_over_EI": (("n", 2), "f"),
    "solve_time_s": (("n",), "f"),
}


def sampled_key(cfg: ModelConfig, length_m: float, n_samples: int, seed: int) -> str:
    """Digest of what decides the sampled map: the model settings (:func:`model_key`), L, n and the seed."""
    blob = json.dumps(
        [SAMPLED_MAP_VERSION, model_key(cfg), float(f"{length_m:.12g}"), int(n_samples), int(seed)]
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def sampled_map_path(cfg: ModelConfig, key: str) -> Path:
    """The cache file of the sampled map with this key (it may not exist yet)."""
    return cache_root(cfg.cache_dir) / f"sampled_map_{key}.npz"


def save_sampled_map(sampled: SampledMap, key: str, path: Path) -> None:
    """Write ``sampled`` to ``path`` atomically, creating its directory."""
    ensure_dir(path.parent, what="cache directory")
    shapes = sampled.shapes
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        points_m=np.asarray(sampled.points_m, dtype=float),
        ok=np.array([s.ok for s in shapes], dtype=bool),
        zone=sampled.zones,
        coeffs=np.array([s.coeffs for s in shapes], dtype=float),
        energy_over_EI=np.array([s.energy_over_EI for s in shapes], dtype=float),
        tip_force_over_EI=np.array([s.tip_force_over_EI for s in shapes], dtype=float),
        solve_time_s=np.array([s.solve_time_s for s in shapes], dtype=float),
        reason=np.array([s.reason for s in shapes], dtype=str),
        meta=np.array([key, str(float(sampled.length_m)), str(int(sampled.seed))]),
    )
    write_bytes(path, buf.getvalue())


def _check_headers(zf: zipfile.ZipFile, n_samples: int, n_coeffs: int) -> None:
    """Refuse members, shapes or dtypes other than a map of ``n_samples`` points would have, from the
    headers alone (a declared 8 TiB array costs nothing)."""
    names = sorted(zf.namelist())
    want = sorted(f"{m}.npy" for m in (*_MEMBERS, "reason", "meta"))
    if names != want:
        raise ValueError(f"members {names[:10]} are not a sampled map's")
    sizes = {"n": n_samples, "m": n_coeffs}
    for name, (shape, kinds) in _MEMBERS.items():
        got, dtype, head_len = npy_header(zf, name)
        expected = tuple(sizes[d] if isinstance(d, str) else d for d in shape)
        if got != expected or dtype.kind not in kinds or dtype.hasobject:
            raise ValueError(f"{name} declares {dtype} {got}, not {kinds} of shape {expected}")
        if int(np.prod(expected)) * dtype.itemsize != zf.getinfo(f"{name}.npy").file_size - head_len:
            raise ValueError(f"{name}: its member does not hold the array it declares")
    for name, shape, chars in (("reason", (n_samples,), MAX_REASON_CHARS), ("meta", (3,), MAX_KEY_CHARS)):
        got, dtype, _ = npy_header(zf, name)
        if got != shape or dtype.kind != "U" or dtype.itemsize > 4 * chars:
            raise ValueError(f"{name} declares {dtype} {got}")


def _check_values(f: dict[str, np.ndarray]) -> None:
    """Refuse values that no solve could have made."""
    ok = f["ok"]
    codes = [int(z) for z in Zone]
    if not np.isin(f["zone"], codes).all():
        raise ValueError("unknown zone codes")
    if not (np.isfinite(f["points_m"]).all() and np.isfinite(f["solve_time_s"]).all()):
        raise ValueError("points or solve times that are not finite")
    solved = np.isfinite(f["coeffs"]).all(axis=1)
    finite = np.isfinite(f["energy_over_EI"]) & np.isfinite(f["tip_force_over_EI"]).all(axis=1)
    if (solved != ok).any() or (finite != ok).any():
        raise ValueError("coefficients, energies or forces are not finite exactly where a point was solved")
    if (f["zone"][~ok] != int(Zone.RISKY)).any() or (f["energy_over_EI"][ok] < 0).any():
        raise ValueError("unsolved points that are not risky, or negative energies")


def load_sampled_map(path: Path, key: str, n_samples: int, model: BranchModel) -> SampledMap:
    """Read and check a map written by :func:`save_sampled_map`; its shapes' curves are evaluated again
    from their coefficients with ``model``.

    Raises:
        ValueError: not such a map, another key, or values no solve could make; OSError: unreadable.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            _check_headers(zf, n_samples, model.n_coeffs + 1)
        with np.load(path, allow_pickle=False) as npz:
            f = {name: npz[name] for name in (*_MEMBERS, "reason", "meta")}
    except (EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f"{path}: not a sampled-map cache ({type(err).__name__}: {err})") from None
    if str(f["meta"][0]) != key:
        raise ValueError(f"{path}: made for key {f['meta'][0]}, not {key}")
    _check_values(f)
    length_m, seed = float(f["meta"][1]), int(f["meta"][2])
    shapes = tuple(_shape(model, f, i, length_m) for i in range(n_samples))
    return SampledMap(f["points_m"], shapes, length_m, seed)


def _shape(model: BranchModel, f: dict[str, np.ndarray], i: int, length_m: float) -> BranchShape:
    """Point ``i``'s solved shape, as :meth:`BranchModel.solve_many` returned it."""
    ok = bool(f["ok"][i])
    coeffs = f["coeffs"][i].copy()
    points = model.curve(model.reduced(coeffs))[model.basis.curve_idx] * length_m if ok else np.zeros((0, 2))
    return BranchShape(
        ok=ok,
        zone=zone_name(int(f["zone"][i])),
        tip_m=f["points_m"][i].copy(),
        length_m=length_m,
        coeffs=coeffs,
        points=points,
        energy_over_EI=float(f["energy_over_EI"][i]),
        tip_force_over_EI=f["tip_force_over_EI"][i].copy(),
        solve_time_s=float(f["solve_time_s"][i]),
        reason=str(f["reason"][i]),
    )


def load_or_sample_safety_map(
    model: BranchModel,
    dense: DenseMap,
    length_m: float,
    n_samples: int,
    rng: np.random.Generator,
    seed: int,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[SampledMap, bool]:
    """(the sampled map, whether it came from the cache): :func:`~branchbench.model.safety_map.
    sample_safety_map` with ``rng`` (seeded with ``seed``, which keys the cache), read from the user cache
    when a valid map of the same key is there, else solved and cached."""
    key = sampled_key(model.cfg, length_m, n_samples, seed)
    path = sampled_map_path(model.cfg, key)
    check_output_path(path)  # a planted directory or link is refused before solving, not after
    if path.is_file():
        try:
            return load_sampled_map(path, key, n_samples, model), True
        except (OSError, ValueError):
            pass  # damaged, foreign or crafted: solve again and replace it atomically
    sampled = sample_safety_map(model, dense, length_m, n_samples, rng, seed, progress)
    save_sampled_map(sampled, key, path)
    return sampled, False
