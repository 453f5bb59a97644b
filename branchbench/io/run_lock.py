"""One writer per run directory: an exclusive, non-blocking lock held for the whole run.

What is locked is **the run directory itself** (``flock(2)`` on a descriptor of the directory), so the lock
cannot be deleted from under the run: removing ``DIR/.branchbench.lock`` lets no second writer in. The
kernel releases it when the holder's process ends in any way (exit, crash, SIGKILL), so a stale lock needs
no cleaning.

The file ``DIR/.branchbench.lock`` is locked too (what earlier versions lock) and holds the holder's PID and
host, read only to name the holder in the refusal. It is opened without following a link
(``O_NOFOLLOW``), never truncated, and refused unless it is a regular file with one link: a symbolic link,
a hard link to another file, a FIFO or a device planted there is never written. The record is 64 bytes,
written in place.

Where the filesystem cannot lock a directory (NFS, whose ``flock`` is a POSIX lock that needs a file open
for writing), the lock falls back to the file alone and :meth:`RunLock.verify` (called after every trial
and before any clean-up) checks that the path still names the locked file; a lock file removed or replaced
stops the run.

Limits (also in README): the lock is advisory (it binds branchbench, not other programs); it needs a
filesystem with working ``flock`` (local filesystems, and NFS on Linux, where the kernel maps it to POSIX
byte-range locks); and it is POSIX-only (no ``fcntl`` on Windows).
"""

from __future__ import annotations

import errno
import os
import socket
import stat
from pathlib import Path
from types import TracebackType
from typing import Self

from branchbench.errors import DiskFullError, OutputPathError, RunLockedError

LOCK_NAME = ".branchbench.lock"
RECORD_BYTES = 64
"""Length of the holder record (``PID HOST``, padded): written in place, so the file is never truncated."""

_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
_NO_DIR_LOCKS = (errno.EBADF, errno.EINVAL, errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP)


class RunLock:
    """Exclusive lock on a run directory, held from :meth:`acquire` (or ``with``) to :meth:`release`.

    Args:
        run_dir: The directory (must exist).
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.dir = Path(run_dir)
        self.path = self.dir / LOCK_NAME
        self._dir_fd: int | None = None
        self._fd: int | None = None
        self._inode: tuple[int, int] | None = None

    def acquire(self) -> Self:
        """Take the lock, or refuse at once.

        Raises:
            RunLockedError: another process holds it (the message names its PID).
            OutputPathError: the lock cannot be taken safely (a link, hard link, FIFO or other non-file
                planted at the lock path; a read-only directory).
            DiskFullError: no space to create or write the lock file.
        """
        try:
            self._dir_fd = self._lock_dir()
            self._fd, self._inode = self._open_file()
            self._lock(self._fd)
            self._write_holder(self._fd)
        except BaseException:
            self.release()
            raise
        return self

    def _lock_dir(self) -> int | None:
        """A descriptor of the directory, locked; None where the filesystem cannot lock directories."""
        import fcntl

        flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.dir, flags)
        except OSError as err:
            raise OutputPathError(f"{self.dir}: cannot open the run directory: {err.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise self._locked() from None
        except OSError as err:
            os.close(fd)
            if err.errno in _NO_DIR_LOCKS:
                return None  # the lock file alone, checked by verify()
            raise OutputPathError(f"{self.dir}: cannot lock: {err.strerror}") from None
        return fd

    def _open_file(self) -> tuple[int, tuple[int, int]]:
        """The lock file, opened without following a link and without blocking on a FIFO, checked to be
        a regular file with one link: (descriptor, (device, inode))."""
        flags = (
            os.O_RDWR
            | os.O_CREAT
            | getattr(os, "O_NOFOLLOW", 0)
            | getattr(os, "O_CLOEXEC", 0)
            | getattr(os, "O_NONBLOCK", 0)
            | getattr(os, "O_NOCTTY", 0)
        )
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as err:
            if err.errno in _DISK_FULL:
                raise DiskFullError(
                    f"{self.path}: cannot create the run lock: {err.strerror} (disk full)"
                ) from None
            what = "it is a symbolic link" if err.errno == errno.ELOOP else err.strerror
            raise OutputPathError(f"{self.path}: cannot open the run lock: {what}") from None
        st = os.fstat(fd)
        problem = None
        if not stat.S_ISREG(st.st_mode):
            problem = f"it is {_kind(st.st_mode)}, not a regular file"
        elif st.st_nlink != 1:
            problem = f"it has {st.st_nlink} hard links (a file linked there would be overwritten)"
        if problem:
            os.close(fd)
            raise OutputPathError(f"{self.path}: refusing the run lock: {problem}; remove it")
        return fd, (st.st_dev, st.st_ino)

    def _lock(self, fd: int) -> None:
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise self._locked() from None
        except OSError as err:
            raise OutputPathError(f"{self.path}: cannot lock: {err.strerror}") from None

    def _write_holder(self, fd: int) -> None:
        record = f"{os.getpid()} {socket.gethostname()}".encode()[: RECORD_BYTES - 1]
        try:
            os.pwrite(fd, record.ljust(RECORD_BYTES - 1) + b"\n", 0)
        except OSError as err:
            if err.errno in _DISK_FULL:
                raise DiskFullError(
                    f"{self.path}: cannot write the run lock: {err.strerror} (disk full)"
                ) from None
            raise OutputPathError(f"{self.path}: cannot write the run lock: {err.strerror}") from None

    def _locked(self) -> RunLockedError:
        return RunLockedError(
            f"{self.dir}: another branchbench run ({_read_holder(self.path)}) is writing this directory; "
            "wait for it to finish or use another --out"
        )

    def verify(self) -> None:
        """Check that the lock still holds: always true of a locked directory; with the lock file alone,
        the path must still name the file that was locked.

        Raises:
            RunLockedError: the lock file was removed or replaced while this run held it.
        """
        if self._fd is None or self._dir_fd is not None:
            return
        try:
            st = os.lstat(self.path)
            same = (st.st_dev, st.st_ino) == self._inode
        except OSError:
            same = False
        if not same:
            raise RunLockedError(
                f"{self.path}: the run lock was removed or replaced while this run held it; stopping, "
                "since another run may now be writing this directory (finished trials are kept)"
            )

    def release(self) -> None:
        """Release the lock (idempotent). The file stays: removing it would race a waiting process."""
        for fd in (self._fd, self._dir_fd):
            if fd is not None:
                os.close(fd)  # closing the last descriptor releases the flock
        self._fd = self._dir_fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def __enter__(self) -> Self:
        return self if self.held else self.acquire()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()


def _kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def _read_holder(path: Path) -> str:
    """``PID n[ on HOST]`` from the lock file, read without following a link or blocking on a FIFO."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return "PID unknown"
    try:
        text = os.pread(fd, 256, 0).decode("utf-8", "replace").split() if _is_file(fd) else []
    except OSError:
        text = []
    finally:
        os.close(fd)
    if not text or not text[0].isdigit():
        return "PID unknown"
    host = f" on {text[1]}" if len(text) > 1 and text[1] != socket.gethostname() else ""
    return f"PID {text[0]}{host}"


def _is_file(fd: int) -> bool:
    return stat.S_ISREG(os.fstat(fd).st_mode)
