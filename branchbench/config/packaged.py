"""The configs shipped with the package: names, text, and copying them out for editing.

The repository's top-level ``configs/`` is the one copy. setuptools installs it as the package
``branchbench.configs`` (``[tool.setuptools.package-dir]`` in pyproject.toml), in an editable install as in
a wheel, and it is read here only through :mod:`importlib.resources`, so it works wherever the package is.

A config is named by its file name without ``.toml`` (``paper``, ``smoke``...). Which ``--config`` values
are names and which are paths is :func:`is_config_name`.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from branchbench.errors import ConfigError

PACKAGE = "branchbench.configs"
SUFFIX = ".toml"


def _root() -> Traversable:
    return resources.files(PACKAGE)


def config_names() -> list[str]:
    """Names of the packaged configs, sorted (``paper``, ``smoke``, ...)."""
    return sorted(p.name.removesuffix(SUFFIX) for p in _root().iterdir() if p.name.endswith(SUFFIX))


def is_config_name(text: str) -> bool:
    """A ``--config`` or ``extends`` value is a packaged config's *name* when it has no path separator and
    no ``.toml`` ending (``paper``); anything else (``paper.toml``, ``configs/paper.toml``, ``./x``) is a
    path."""
    return "/" not in text and "\\" not in text and not text.endswith(SUFFIX) and text not in ("", ".", "..")


def config_file(name: str) -> Traversable:
    """The packaged file of config ``name`` (or of a file name in the package, ``paper.toml``).

    Raises:
        ConfigError: no packaged config of that name (the message lists them).
    """
    file_name = name if name.endswith(SUFFIX) else name + SUFFIX
    entry = _root().joinpath(file_name)
    if "/" in file_name or not entry.is_file():
        raise ConfigError(
            f"{name}: no packaged config of that name (packaged: {', '.join(config_names())}); "
            "a path to a .toml file also works"
        )
    return entry


def copy_configs_to(directory: Path) -> list[Path]:
    """Copy every packaged file (the configs and the Foxglove layout) into ``directory`` (created), as a
    whole or not at all.

    A file already there with the packaged content is left as it is (a copy cut short by a kill is
    completed by running it again); any other file in the way refuses the whole copy, and so does a
    complete copy. A failure part-way
    (a full disk) removes what this call wrote, and the directories it made, before raising.

    Returns:
        The files written (those already there and identical are not).

    Raises:
        ConfigError: a destination file exists with other content, or every file is there already.
        OutputPathError: the directory cannot be created or written.
        DiskFullError: no space (nothing of this copy is left behind).
    """
    from branchbench.io.atomic import ensure_dir, remove_stale_temps

    entries = sorted((p for p in _root().iterdir() if p.is_file() and _shipped(p.name)), key=lambda p: p.name)
    made = [d for d in (directory, *directory.parents) if not d.exists() and not d.is_symlink()]
    ensure_dir(directory)
    pending = []
    for p in entries:
        target = directory / p.name
        data = p.read_bytes()
        if not _same_file(target, data):
            pending.append((target, data))
    existing = [t for t, _ in pending if t.exists() or t.is_symlink()]
    if not pending:  # a complete copy: refused as before (nothing to complete, nothing overwritten)
        existing = [directory / entries[0].name]
    if existing:
        raise ConfigError(
            f"{existing[0]}: already exists; config init copies into a directory without "
            f"{', '.join(p.name for p in entries)} (nothing was copied)"
        )
    remove_stale_temps(directory, tuple(f".{p.name}.*.tmp" for p in entries))  # of killed inits
    return _write_all_or_none(pending, made)


def _same_file(path: Path, data: bytes) -> bool:
    """``path`` is a regular file (not a link) holding exactly ``data``."""
    try:
        return path.is_file() and not path.is_symlink() and path.read_bytes() == data
    except OSError:
        return False


def _write_all_or_none(files: list[tuple[Path, bytes]], made: list[Path]) -> list[Path]:
    """Write each (path, bytes) atomically; on any failure remove the files written here (only while they
    are still the ones written) and the empty directories in ``made``, then raise."""
    import os

    from branchbench.io.atomic import write_bytes

    written: list[tuple[Path, tuple[int, int]]] = []
    try:
        for path, data in files:
            write_bytes(path, data)
            st = os.lstat(path)
            written.append((path, (st.st_dev, st.st_ino)))
    except BaseException:
        for path, inode in written:
            try:
                st = os.lstat(path)
                if (st.st_dev, st.st_ino) == inode:
                    path.unlink()
            except OSError:
                pass
        for d in made:  # deepest first
            try:
                d.rmdir()
            except OSError:
                break
        raise
    return [p for p, _ in written]


def _shipped(name: str) -> bool:
    return name.endswith((SUFFIX, ".json")) and not name.startswith(".")
