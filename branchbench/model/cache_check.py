"""Checks of a dense-map cache before it is trusted (:func:`branchbench.model.safety_map.load_dense_map`).

A cache is data from disk: damaged, left by another version, or crafted. It is refused (``ValueError``, and
the caller rebuilds it) unless

- **before anything is allocated**, the file is a zip of exactly the map's ``.npy`` members, each header
  declaring a plain numeric dtype and the shape of the grid the config asks for (:func:`check_members`), so
  that a header declaring an 8 TiB array costs nothing;
- **its values** are a map this code could have built (:func:`check_values`): the axes are the grid's
  (``r/L`` from 0 to 1, ``z/L`` from -1 to 1, evenly spaced: what the lookup assumes), zone codes are
  known, nothing is infinite, forces and energies are finite exactly where a node was solved (NaN where
  not), energies are not negative, solved nodes have finite coefficients, and unsolved nodes are risky.

No code runs from a cache and nothing loads a pickle (``allow_pickle=False``); the config digest in its
``key`` is checked by the caller.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

MEMBERS = ("r_hat", "z_hat", "zones", "force_hat", "energy_hat", "coeffs", "key")
MAX_COEFFS = 64
"""Most reduced coefficients per node a cache may declare (the basis has 2n + 3 <= 27)."""
MAX_CELLS = (1000, 2000)
"""Most cells along r/L and z/L (the bounds of ``model.dense_r_cells`` and ``dense_z_cells``)."""
MAX_KEY_CHARS = 64


def npy_header(zf: zipfile.ZipFile, name: str) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, header length [bytes]) of the ``.npy`` member ``name``, read from its header only."""
    from numpy.lib import format as npy

    with zf.open(f"{name}.npy") as f:
        version = npy.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = npy.read_array_header_1_0(f, max_header_size=10_000)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy.read_array_header_2_0(f, max_header_size=10_000)
        else:
            raise ValueError(f"{name}: unknown .npy version {version}")
        return tuple(int(n) for n in shape), np.dtype(dtype), f.tell()


def check_members(path: Path, shape: tuple[int, int] | None = None) -> None:
    """Refuse a cache whose members or declared arrays are not those of a map of ``shape`` = (nr, nz)
    cells (None: the shape its axes declare, within :data:`MAX_CELLS`), from the headers alone.

    Raises:
        ValueError: not a zip, a member missing or extra, an object or unknown dtype, a declared shape
            other than the grid's, or declared data larger than the member holds.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            names = sorted(zf.namelist())
            if names != sorted(f"{m}.npy" for m in MEMBERS):
                raise ValueError(f"members {names[:8]} are not a dense map's")
            heads = {m: npy_header(zf, m) for m in MEMBERS}
            sizes = {m: zf.getinfo(f"{m}.npy").file_size for m in MEMBERS}
    except (zipfile.BadZipFile, EOFError, KeyError, OSError) as err:
        raise ValueError(f"not a dense-map zip ({type(err).__name__}: {err})") from None
    nr = heads["r_hat"][0][0] if len(heads["r_hat"][0]) == 1 else -1
    nz = heads["z_hat"][0][0] if len(heads["z_hat"][0]) == 1 else -1
    if shape is not None and (nr, nz) != shape:
        raise ValueError(f"a grid of {nr} x {nz} cells, where the config asks for {shape[0]} x {shape[1]}")
    if not (2 <= nr <= MAX_CELLS[0] and 2 <= nz <= MAX_CELLS[1]):
        raise ValueError(f"axes of {nr} and {nz} cells")
    m = heads["coeffs"][0][-1] if len(heads["coeffs"][0]) == 3 else -1
    expected = {
        "r_hat": (nr,),
        "z_hat": (nz,),
        "zones": (nr, nz),
        "force_hat": (nr, nz, 2),
        "energy_hat": (nr, nz),
        "coeffs": (nr, nz, m),
    }
    if not 1 <= m <= MAX_COEFFS:
        raise ValueError(f"coeffs declares {heads['coeffs'][0]}")
    for name, want in expected.items():
        got, dtype, head_len = heads[name]
        if got != want or dtype.kind not in "fiu" or dtype.hasobject:
            raise ValueError(f"{name} declares {dtype} {got}, not a numeric array of shape {want}")
        if int(np.prod(want)) * dtype.itemsize != sizes[name] - head_len:
            raise ValueError(
                f"{name} declares {int(np.prod(want)) * dtype.itemsize} bytes, its member holds "
                f"{sizes[name] - head_len}"
            )
    key_shape, key_dtype, _ = heads["key"]
    if key_shape != () or key_dtype.kind != "U" or key_dtype.itemsize > 4 * MAX_KEY_CHARS:
        raise ValueError(f"key declares {key_dtype} {key_shape}")


def check_values(
    r_hat: np.ndarray,
    z_hat: np.ndarray,
    zones: np.ndarray,
    force_hat: np.ndarray,
    energy_hat: np.ndarray,
    coeffs: np.ndarray,
    codes: tuple[int, ...],
    risky: int,
) -> None:
    """Refuse arrays that no build could have made (the module docstring lists the rules).

    Args:
        r_hat, z_hat: (nr,), (nz,) axes [-].
        zones: (nr, nz) zone codes.
        force_hat: (nr, nz, 2) [-]. energy_hat: (nr, nz) [-]. coeffs: (nr, nz, m) [rad].
        codes: The valid zone codes. risky: The code of an unsolved node.

    Raises:
        ValueError: naming the first rule broken.
    """
    nr, nz = r_hat.shape[0], z_hat.shape[0]
    if not (
        np.allclose(r_hat, np.linspace(0.0, 1.0, nr), rtol=0, atol=1e-12)
        and np.allclose(z_hat, np.linspace(-1.0, 1.0, nz), rtol=0, atol=1e-12)
    ):
        raise ValueError("its axes are not the evenly spaced grid r/L in [0, 1], z/L in [-1, 1]")
    if not np.isin(zones, codes).all():
        raise ValueError("unknown zone codes")
    if np.isinf(force_hat).any() or np.isinf(energy_hat).any() or np.isinf(coeffs).any():
        raise ValueError("infinite values")
    solved = np.isfinite(energy_hat)
    if (np.isfinite(force_hat).all(axis=-1) != solved).any():
        raise ValueError("forces are not finite exactly where a node was solved")
    if (energy_hat[solved] < 0).any():
        raise ValueError("negative bending energies")
    if not np.isfinite(coeffs[solved]).all():
        raise ValueError("solved nodes without finite coefficients")
    if (zones[~solved] != risky).any():
        raise ValueError("unsolved nodes that are not risky")
