"""Typed errors. Only ``cli.py`` turns these into one-line messages and exit codes."""

from __future__ import annotations


class BranchbenchError(Exception):
    """Base class for every error a user can cause or act on."""

    exit_code: int = 1


class ConfigError(BranchbenchError):
    """A config file or a command-line override is invalid (missing, bad TOML, unknown key, bad value)."""

    exit_code = 2


class InputFileError(BranchbenchError):
    """An input file other than the config (plan JSON, MCAP, CSV) is missing or malformed."""

    exit_code = 2


class SolverError(BranchbenchError):
    """A numerical solver failed unrecoverably; the message carries what is needed to inspect it."""

    exit_code = 3


class NoPlanError(BranchbenchError):
    """The planner found no path within its budget."""

    exit_code = 4


class SimulationError(BranchbenchError):
    """MuJoCo reported a warning or produced non-finite state during a trial."""

    exit_code = 5
