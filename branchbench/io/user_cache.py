"""The user cache: one directory per user, shared by every command and every output directory.

What is cached there is derived, never data a user ran: the dense safety maps (``dense_map_<key>.npz``, keyed
by the digest of the model settings and rest shape that made them), the solved end-points of
``safety-map`` (``sampled_map_<key>.npz``, by the model settings, branch length, count and seed), the
model's solver compiled to C
(``solvers/branch_nlp_<key>.so``, keyed by the digest of its generated source and the compiler) and the
wall times of the last campaigns on this machine (``history.jsonl``, what ``--dry-run`` estimates from).
Deleting any of it costs only the time to make it again.

Where it is, first match wins:

1. ``model.cache_dir`` of the config (a config file or ``--set``), relative to the working directory;
2. the environment variable ``BRANCHBENCH_CACHE_DIR``;
3. the platform's user cache directory (``platformdirs``): ``~/.cache/branchbench`` on Linux (or
   ``$XDG_CACHE_HOME/branchbench``), ``~/Library/Caches/branchbench`` on macOS,
   ``%LOCALAPPDATA%\\branchbench\\Cache`` on Windows.

Writing there is the one exception to "nothing outside the output directory is touched", as pip and
matplotlib do with theirs.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path

ENV_VAR = "BRANCHBENCH_CACHE_DIR"
"""Environment variable that moves the user cache (below ``model.cache_dir``, above the platform's)."""

DENSE_MAP_GLOB = "dense_map_*.npz"
SAMPLED_MAP_GLOB = "sampled_map_*.npz"
SOLVER_DIR = "solvers"
SOLVER_GLOB = "branch_nlp_*.so"
HISTORY_FILE = "history.jsonl"


def cache_root(explicit: str | Path | None = None) -> Path:
    """The cache directory: ``explicit`` (``model.cache_dir``), else ``$BRANCHBENCH_CACHE_DIR``, else the
    platform's user cache directory (module docstring). Not created here."""
    if explicit is not None and str(explicit) != "":
        return Path(explicit)
    env = os.environ.get(ENV_VAR, "")
    if env:
        return Path(env)
    import platformdirs

    return Path(platformdirs.user_cache_path("branchbench", appauthor=False))


def cache_origin(explicit: str | Path | None = None) -> str:
    """Why :func:`cache_root` chose its directory, in words (for ``branchbench cache info``)."""
    if explicit is not None and str(explicit) != "":
        return "model.cache_dir of the config"
    if os.environ.get(ENV_VAR, ""):
        return f"the environment variable {ENV_VAR}"
    return "the platform's user cache directory"


@dataclass(frozen=True)
class CacheEntry:
    """One file of the cache.

    Attributes:
        kind: "dense map", "sampled map", "compiled solver" or "run history".
        path: The file.
        size_bytes: Its size [B].
    """

    kind: str
    path: Path
    size_bytes: int


def _regular_files(directory: Path, pattern: str) -> list[Path]:
    """Regular files (not links) in ``directory`` matching ``pattern``; none when it is not a directory."""
    try:
        if not stat.S_ISDIR(os.lstat(directory).st_mode):
            return []
    except OSError:
        return []
    out = []
    for p in sorted(directory.glob(pattern)):
        try:
            if stat.S_ISREG(os.lstat(p).st_mode):
                out.append(p)
        except OSError:
            continue
    return out


def cache_entries(root: Path) -> list[CacheEntry]:
    """The files branchbench keeps in ``root``: dense and sampled maps, compiled solvers, the run history.
    Other files there (and symbolic links) are not branchbench's and are not listed."""
    kinds = (
        ("dense map", root, DENSE_MAP_GLOB),
        ("sampled map", root, SAMPLED_MAP_GLOB),
        ("compiled solver", root / SOLVER_DIR, SOLVER_GLOB),
        ("run history", root, HISTORY_FILE),
    )
    entries = []
    for kind, directory, pattern in kinds:
        for p in _regular_files(directory, pattern):
            try:
                entries.append(CacheEntry(kind, p, os.lstat(p).st_size))
            except OSError:
                continue
    return entries


def clear_cache(root: Path) -> list[CacheEntry]:
    """Remove the files :func:`cache_entries` lists (and the ``solvers/`` directory when that leaves it
    empty); nothing else in ``root`` is touched and no link is followed. Returns what was removed."""
    removed = []
    for entry in cache_entries(root):
        try:
            entry.path.unlink()
        except FileNotFoundError:
            continue
        removed.append(entry)
    try:
        (root / SOLVER_DIR).rmdir()  # only when empty, and never through a link (rmdir does not follow)
    except OSError:
        pass
    return removed


def private_file(path: Path) -> bool:
    """Whether ``path`` is a regular file owned by this user that nobody else may write (nor its
    directory): the test for loading code from the cache. Always true where there are no owners (Windows)."""
    getuid = getattr(os, "getuid", None)
    if getuid is None:
        return path.is_file()
    try:
        st, dst = os.lstat(path), os.stat(path.parent)
    except OSError:
        return False
    others_write = stat.S_IWGRP | stat.S_IWOTH
    return (
        stat.S_ISREG(st.st_mode)
        and st.st_uid == getuid()
        and not st.st_mode & others_write
        and dst.st_uid == getuid()
        and not dst.st_mode & others_write
    )
