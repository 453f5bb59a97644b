"""How the command line fails: always one line on stderr and an exit code, never a traceback.

- A :class:`~branchbench.errors.BranchbenchError` inside a command (:func:`user_errors`): its message and
  its exit code (bad input: 2).
- An ``OSError`` the system raised about a path (a name too long, a loop of links: exit 2) or a full disk
  (exit 5), wherever it comes from; any other ``OSError``: exit 1. One line each.
- A plugin's exception or ``sys.exit`` inside a command: one line naming the plugin and its entry point,
  exit 2; a ``sys.exit`` from anywhere else inside a command: one line, exit 1. Nothing exits 0 that did
  not finish its work.
- A usage error from click (bad flag value, unknown option; :class:`OneLineErrors`): its message, exit 2.
- Ctrl-C at any moment: while the command line is built (:class:`OneLineTyper`), while a command runs
  (typer makes it exit 130, :class:`OneLineErrors` says so), start-up included (:mod:`branchbench.startup`):
  ``branchbench: interrupted``, exit 130.

Only :mod:`branchbench.cli` uses it; nothing heavy is imported here either.
"""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import typer
from typer.core import TyperGroup

from branchbench.errors import BranchbenchError
from branchbench.startup import EXIT_INTERRUPTED, MESSAGE


def _click_exceptions() -> list[Any]:
    """The exception modules of the click that typer runs on (vendored as typer._click since 0.2x)."""
    import importlib

    mods = []
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            mods.append(importlib.import_module(name))
        except ImportError:
            pass
    return mods


def _keep_hyphenated_words_whole() -> None:
    """Make the help's line wrapping break lines at spaces only: click's wrapper also breaks at hyphens, which
    cut variant names and keys (``force-`` / ``aware``) that a reader copies. Click (vendored by typer) builds
    its wrapper from ``_textwrap.TextWrapper`` at each call; a newer typer without it keeps its wrapping."""
    import importlib

    try:
        mod = importlib.import_module("typer._click._textwrap")
    except ImportError:
        return
    base = mod.TextWrapper
    if getattr(base, "branchbench_whole_words", False):
        return

    class WholeWords(base):  # type: ignore[misc, valid-type]
        branchbench_whole_words = True

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            kwargs["break_on_hyphens"] = False
            super().__init__(*args, **kwargs)

    mod.TextWrapper = WholeWords  # type: ignore[attr-defined]


_keep_hyphenated_words_whole()


class OneLineErrors(TyperGroup):
    """Click's usage errors (bad flag values, unknown options) as one line, like BranchbenchError; Ctrl-C
    anywhere (typer turns it into exit 130) as one line too."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        try:
            rv = super().main(args, prog_name, complete_var, False, windows_expand_args, **extra)
        except Exception as err:
            mods = _click_exceptions()
            if isinstance(err, tuple(getattr(m, "NoArgsIsHelpError", ()) for m in mods)):
                err.show()  # type: ignore[attr-defined]  # the help text, as asked for
                sys.exit(err.exit_code)  # type: ignore[attr-defined]
            if isinstance(err, tuple(m.ClickException for m in mods)):
                message = " ".join(err.format_message().split())  # type: ignore[attr-defined]
                typer.echo(f"branchbench: error: {message}", err=True)
                sys.exit(err.exit_code)  # type: ignore[attr-defined]
            if not isinstance(err, (*(getattr(m, "Abort", ()) for m in mods), typer.Abort)):
                raise
            rv = EXIT_INTERRUPTED  # EOF on a prompt, or Ctrl-C seen by click
        if rv == EXIT_INTERRUPTED:
            typer.echo(MESSAGE, err=True)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)


class OneLineTyper(typer.Typer):
    """Typer, with Ctrl-C while it builds the command line (before click's main runs, so outside
    :class:`OneLineErrors`) as the same one line and exit 130. Nothing has run yet that needs cleaning
    up, so it exits at once, as :mod:`branchbench.startup` does during imports (``sys.exit`` there could
    still end in CPython's kill-by-SIGINT for an interrupt it saw as unhandled)."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().__call__(*args, **kwargs)
        except KeyboardInterrupt:
            sys.stdout.flush()
            os.write(2, (MESSAGE + "\n").encode())
            os._exit(EXIT_INTERRUPTED)


_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
_BAD_PATH = (
    errno.ENAMETOOLONG,
    errno.ELOOP,
    errno.ENOTDIR,
    errno.EISDIR,
    errno.ENOENT,
    errno.EEXIST,
    errno.EACCES,
    errno.EPERM,
    errno.EROFS,
    errno.EMLINK,
    errno.ENXIO,
    errno.ETXTBSY,
)


def _command() -> str:
    """The name of the command running (``plan``), for messages; "the command" when click cannot say."""
    import importlib

    for name in ("typer._click.globals", "click.globals"):
        try:
            ctx = importlib.import_module(name).get_current_context(silent=True)
        except ImportError:
            continue
        if ctx is not None and ctx.info_name:
            return str(ctx.info_name)
    return "the command"


def _fail(message: str, code: int) -> typer.Exit:
    typer.echo(f"branchbench: error: {' '.join(message.split())}", err=True)
    return typer.Exit(code)


def _os_error(err: OSError) -> typer.Exit:
    where = f"{err.filename}: " if err.filename else ""
    reason = err.strerror or str(err)
    if err.errno in _DISK_FULL:
        return _fail(f"{where}{reason} (disk full; finished files were kept)", 5)
    return _fail(f"{where}{reason}", 2 if err.errno in _BAD_PATH else 1)


@contextmanager
def user_errors() -> Iterator[None]:
    """Turn BranchbenchError into a one-line message and its exit code; the same for an OSError, and for
    a plugin's exception or ``sys.exit`` (the module docstring). (Ctrl-C: typer makes it exit 130, and
    :class:`OneLineErrors` says so in one line.) Long builds inside (a dense map solved the first time, the
    solver compiled) report progress on stderr (:func:`~branchbench.io.progress.reporting_builds`).
    """
    from branchbench.io.progress import reporting_builds

    try:
        with reporting_builds():
            yield
    except BranchbenchError as err:
        raise _fail(str(err), err.exit_code) from None
    except OSError as err:
        raise _os_error(err) from None
    except SystemExit as err:  # typer.Exit is not a SystemExit: this is a sys.exit() inside the command
        from branchbench.config.variants import plugin_failure

        blamed = plugin_failure(err, _command())
        if blamed is not None:
            raise _fail(str(blamed), blamed.exit_code) from None
        raise _fail(f"sys.exit({err.code!r}) was called inside {_command()} before it finished", 1) from None
    except Exception as err:
        from branchbench.config.variants import plugin_failure

        blamed = plugin_failure(err, _command())
        if blamed is None:
            raise  # a bug of branchbench's own: its traceback is what a report needs
        raise _fail(str(blamed), blamed.exit_code) from None
