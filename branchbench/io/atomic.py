"""Safe output files: checked paths, atomic replacement, modes kept.

Every file branchbench writes goes through this module:

- **The destination must be a regular file or absent.** A directory, device, FIFO, socket or symbolic link
  at an output path is refused (:class:`~branchbench.errors.OutputPathError`) before anything is written,
  and checked again just before the rename, so ``--out /dev/null`` or a planted link never replaces or
  writes through anything.
- **Atomic.** Data goes to a temporary file in the destination's directory, is flushed to disk, then
  ``os.replace``-d over the destination: readers see the old file or the new one, never half of one, and a
  crash, Ctrl-C or SIGKILL leaves at most a hidden ``.NAME.PID.*.tmp`` file. The temporary name carries the
  writer's PID, so that a later run removes only the leftovers of writers that are gone
  (:func:`remove_stale_temps`), never the file another live writer is filling; it is shortened to fit the
  file-name limit when ``NAME`` is long.
- **Modes.** A new file gets ``0o666`` minus the umask (what ``open()`` would give); a rewritten file keeps
  its previous permission bits.
- **A full disk** (``ENOSPC``, ``EDQUOT``) raises :class:`~branchbench.errors.DiskFullError` (exit 5); the
  previous file is untouched. A path the system cannot take (a name too long, a loop of links, a parent
  that is a file) is an :class:`~branchbench.errors.OutputPathError` (exit 2).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from branchbench.errors import BranchbenchError, DiskFullError, OutputPathError

_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
_NOT_ALLOWED = (errno.EACCES, errno.EPERM, errno.EROFS)
BAD_PATH = (
    errno.ENAMETOOLONG,
    errno.ELOOP,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.EEXIST,
    errno.EMLINK,
    errno.ENXIO,
    errno.ETXTBSY,
    errno.EINVAL,
)
"""errno values that mean the path itself cannot be used (the user's to change): one line, exit 2."""
NAME_MAX = 255
"""Longest file name (bytes) on the filesystems branchbench writes to (ext4, XFS, btrfs, tmpfs, NFS)."""


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def check_output_path(path: str | Path) -> Path:
    """Refuse ``path`` unless it is absent or a regular file (symbolic links are never followed).

    Raises:
        OutputPathError: something other than a regular file is there, or a parent is not a directory.
    """
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return path
    except NotADirectoryError:
        raise OutputPathError(f"{path}: cannot write here: {_blocker(path)} is not a directory") from None
    except OSError as err:  # a name too long, a loop of links, ...: the path cannot be used at all
        raise OutputPathError(f"{path}: cannot write here: {err.strerror or err}") from None
    if not stat.S_ISREG(st.st_mode):
        raise OutputPathError(f"{path}: refusing to write: it is {_kind(st.st_mode)}, not a regular file")
    return path


def _blocker(path: Path) -> Path:
    """The first existing non-directory among ``path`` and its parents (what stops a mkdir)."""

    def blocks(p: Path) -> bool:
        try:
            return p.exists() and not p.is_dir()
        except OSError:  # a name too long or a loop of links: not the blocker
            return False

    return next((p for p in (path, *path.parents) if blocks(p)), path)


def ensure_dir(path: str | Path, *, follow_symlink: bool = True, what: str = "output directory") -> Path:
    """Create directory ``path`` (and parents) or check the existing one is a writable directory.

    Args:
        path: The directory.
        follow_symlink: Accept ``path`` being a symbolic link to a directory (a directory the user named);
            False for directories branchbench itself puts inside an output directory.
        what: What the directory is, for messages.

    Raises:
        OutputPathError: a file (or, with ``follow_symlink=False``, a link) is in the way, or the directory
            cannot be created or written.
        DiskFullError: no space to create it.
    """
    path = Path(path)
    try:
        linked = path.is_symlink()
    except OSError as err:  # ENAMETOOLONG, ELOOP: nothing can be created there
        raise _write_error(path, err, f"cannot create {what}") from None
    if not follow_symlink and linked:
        raise OutputPathError(f"{path}: refusing to write into {what}: it is a symbolic link")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputPathError(f"{path}: cannot create {what}: {_blocker(path)} is not a directory") from None
    except OSError as err:
        raise _write_error(path, err, f"cannot create {what}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise OutputPathError(f"{path}: {what} is not writable")
    return path


def _umask() -> int:
    """The process umask, read without changing it where /proc allows (os.umask is set-and-return)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode_for(path: Path) -> int:
    """Permission bits for (re)writing ``path``: the existing file's, else 0o666 minus the umask."""
    try:
        return stat.S_IMODE(os.lstat(path).st_mode) & 0o777
    except OSError:
        return 0o666 & ~_umask()


def _write_error(path: Path, err: OSError, doing: str = "cannot write") -> BranchbenchError:
    """A one-line error for an OSError met while writing ``path``."""
    reason = err.strerror or str(err)
    if err.errno in _DISK_FULL:
        return DiskFullError(f"{path}: {doing}: {reason} (disk full; finished files were kept)")
    if err.errno in (*_NOT_ALLOWED, *BAD_PATH) or isinstance(err, FileNotFoundError | NotADirectoryError):
        return OutputPathError(f"{path}: {doing}: {reason}")
    return BranchbenchError(f"{path}: {doing}: {reason}")


def _write_all(fd: int, data: bytes) -> None:
    """``os.write`` until every byte is written (the one low-level write, patched by the fault tests)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def temp_prefix(path: Path) -> str:
    """``.NAME.PID.``: the start of a temporary file's name for ``path`` (mkstemp adds 8 random characters
    and the suffix). ``NAME`` is cut, at a character boundary, so that the whole name fits :data:`NAME_MAX`
    bytes with a suffix of up to 16."""
    tail = f".{os.getpid()}."
    room = NAME_MAX - 1 - len(tail) - 8 - 16
    name = path.name.encode("utf-8", "surrogateescape")[:room].decode("utf-8", "ignore")
    return f".{name}{tail}"


_TEMP_PID = re.compile(r"^\..*\.(?P<pid>\d+)\.[A-Za-z0-9_]{8}[^/]*$")


def _writer_alive(name: str) -> bool:
    """Whether the temporary file ``name`` (:func:`temp_prefix`) belongs to a process that is still
    running: this one, or another live PID on this host. A name without a PID (written by an older
    branchbench) has no owner to ask and counts as left over."""
    m = _TEMP_PID.match(name)
    if m is None:
        return False
    pid = int(m.group("pid"))
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except PermissionError:  # a live process of another user
        return True
    except (ProcessLookupError, OverflowError):  # gone, or no PID at all
        return False
    return True


def remove_stale_temps(directory: Path, patterns: tuple[str, ...]) -> list[Path]:
    """Remove the temporary files matching ``patterns`` (globs) in ``directory`` whose writer is gone: the
    leftovers of a crash, a SIGKILL or a power cut. A file of a live writer is left alone, and so is
    anything that is not a regular file (links are never followed). Call it under the directory's lock.
    Returns what was removed."""
    removed = []
    for pattern in patterns:
        for p in directory.glob(pattern):
            try:
                if stat.S_ISREG(os.lstat(p).st_mode) and not _writer_alive(p.name):
                    p.unlink()
                    removed.append(p)
            except FileNotFoundError:
                pass
    return removed


def _replace(tmp: str | Path, path: Path) -> None:
    check_output_path(path)  # again: something may have been planted while the data was written
    os.replace(tmp, path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (the directory must exist). Returns ``path``.

    Raises:
        OutputPathError: ``path`` is not a regular file or absent, or its directory is missing or read-only.
        DiskFullError: the disk or quota is full (the old file is kept).
    """
    path = check_output_path(path)
    mode = _mode_for(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(path), suffix=".tmp")
    except OSError as err:
        raise _write_error(path, err) from None
    try:
        try:
            _write_all(fd, data)
            os.fchmod(fd, mode)  # mkstemp creates 0600
            os.fsync(fd)
        finally:
            os.close(fd)
        _replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):
            raise _write_error(path, err) from None
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    """:func:`write_bytes` of UTF-8 text."""
    return write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """For writers that need a file name (MCAP, MP4): yield a temporary path beside ``path``, then move it
    into place when the block ends without an exception (removed otherwise).

    Args:
        path: The destination, checked as by :func:`check_output_path` before and after.
        suffix: Ending of the temporary name (an encoder that picks its format by suffix needs ``.mp4``).

    Raises:
        OutputPathError, DiskFullError: as :func:`write_bytes`; an ``ENOSPC`` raised inside the block
            also becomes :class:`DiskFullError`.
    """
    path = check_output_path(path)
    mode = _mode_for(path)
    try:
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=temp_prefix(path), suffix=suffix)
    except OSError as err:
        raise _write_error(path, err) from None
    tmp = Path(name)
    try:
        try:
            os.fchmod(fd, mode)
        finally:
            os.close(fd)
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        _replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, OSError) and (err.errno in _DISK_FULL or err.filename in (str(tmp), str(path))):
            raise _write_error(path, err) from None
        raise


def save_figure(fig: Any, path: str | Path, **savefig_kwargs: Any) -> Path:
    """Render a matplotlib figure in memory, then write it atomically (format from the suffix)."""
    path = check_output_path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", **savefig_kwargs)
    return write_bytes(path, buf.getvalue())
