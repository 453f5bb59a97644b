"""Typed errors. Only the command line (:mod:`branchbench.cli_errors`) turns these into one-line messages
and exit codes."""

from __future__ import annotations

from collections.abc import Iterable


class BranchbenchError(Exception):
    """Base class for every error a user can cause or act on."""

    exit_code: int = 1


class ConfigError(BranchbenchError):
    """A config file or a command-line override is invalid (missing, bad TOML, unknown key, bad value)."""

    exit_code = 2


class InputFileError(BranchbenchError):
    """An input file other than the config (plan JSON, MCAP, CSV) is missing or malformed."""

    exit_code = 2


class AmbiguousInputError(InputFileError):
    """An input admits several readings and a flag must choose one (e.g. two wrench topics in a bag)."""


class OutputPathError(BranchbenchError):
    """An output path cannot be written safely: a directory, device, FIFO, socket or symbolic link sits
    where a file would be written, a parent is a file, or the directory is not writable."""

    exit_code = 2


class RunLockedError(BranchbenchError):
    """Another process holds the run directory's lock (one writer per run directory)."""

    exit_code = 2


class SchedulerError(BranchbenchError):
    """The Dask scheduler named by ``--address`` is malformed, unreachable, silent or not a Dask scheduler."""

    exit_code = 2


class SolverError(BranchbenchError):
    """A numerical solver failed unrecoverably; the message carries what is needed to inspect it."""

    exit_code = 3


class NoPlanError(BranchbenchError):
    """The planner found no path within its budget.

    Attributes:
        iterations: The search iterations spent before giving up (0: refused before searching); a trial's
            time limit counts them.
    """

    exit_code = 4

    def __init__(self, message: str, iterations: int = 0) -> None:
        super().__init__(message)
        self.iterations = iterations


class SimulationError(BranchbenchError):
    """MuJoCo reported a warning or produced non-finite state during a trial."""

    exit_code = 5


class DiskFullError(BranchbenchError):
    """An output could not be written because the disk (or the user's quota) is full. Files finished
    before stay as they were: every output is replaced atomically."""

    exit_code = 5


def few(names: Iterable[object], limit: int = 5) -> str:
    """``a, b, c, d, e and 19,995 more``: a list for a message, capped at ``limit`` names and a count, so
    that one line stays one readable line whatever the input holds."""
    items = [str(n) for n in names]
    if len(items) <= limit:
        return ", ".join(items)
    return f"{', '.join(items[:limit])} and {len(items) - limit:,} more"
