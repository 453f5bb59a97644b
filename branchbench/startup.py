"""Ctrl-C at any moment of the command line: one line and exit 130, never a traceback.

A KeyboardInterrupt raised inside an import prints a traceback from deep in importlib, and one raised while
a C extension initialises (mujoco, casadi) comes out as ``ImportError: initialization failed``. So when
the process was started as the ``branchbench`` command (never when the package is imported as a library,
so a notebook's Ctrl-C is left alone), ``branchbench/__init__.py`` calls :func:`guard`, which replaces
Python's SIGINT handler by one that

- during an import (an ``importlib`` frame on the main thread's stack), or in ``runpy`` itself between the
  package's import and ``__main__`` (``python -m branchbench``), writes one line and exits 130 at once:
  nothing has been written yet that needs cleaning up;
- anywhere else raises KeyboardInterrupt as Python's own handler does, so that the campaign can stop its
  workers and keep its finished rows; typer turns it into exit 130 and the CLI prints the same line.

Limit: a Ctrl-C before Python has run this package's first line (interpreter start-up, the first ~30 ms)
is Python's to handle.

**The window a test can aim at** (never used otherwise): with ``BRANCHBENCH_STARTUP_FD=N`` in the
environment, :func:`guard` writes one byte to the inherited file descriptor N once the handler is
installed, so a test sends its SIGINT only when it is ours to handle, however slow the machine; with
``BRANCHBENCH_STARTUP_HOLD=1`` as well it then waits there, inside the package's import, for up to
:data:`HOLD_S` seconds (a signal ends the wait), so the signal lands mid-import on any machine.
"""

from __future__ import annotations

import os
import signal
import sys
from types import FrameType

MESSAGE = "branchbench: interrupted"
EXIT_INTERRUPTED = 130
READY_FD_ENV = "BRANCHBENCH_STARTUP_FD"
HOLD_ENV = "BRANCHBENCH_STARTUP_HOLD"
HOLD_S = 30.0


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    if frame is not None and frame.f_code.co_filename.startswith("<frozen runpy"):
        os.write(2, (MESSAGE + "\n").encode())  # between the package's import and __main__: nothing to clean
        os._exit(EXIT_INTERRUPTED)
    f = frame
    while f is not None:
        if f.f_code.co_filename.startswith("<frozen importlib"):
            os.write(2, (MESSAGE + "\n").encode())
            os._exit(EXIT_INTERRUPTED)
        f = f.f_back
    raise KeyboardInterrupt


def started_as_cli() -> bool:
    """Whether this process is the ``branchbench`` command (console script or ``python -m branchbench``)."""
    if os.path.basename(sys.argv[0]) in ("branchbench", "branchbench.exe"):
        return True
    argv = getattr(sys, "orig_argv", sys.argv)
    pairs = zip(argv, argv[1:], strict=False)
    return any(a == "-m" and b in ("branchbench", "branchbench.__main__") for a, b in pairs)


def guard() -> None:
    """Install the handler of the module docstring, if SIGINT has Python's default handler (a shell that
    started us with SIGINT ignored keeps it ignored)."""
    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            signal.signal(signal.SIGINT, _on_sigint)
    except ValueError:  # not the main thread
        return
    _test_window()


def _test_window() -> None:
    """The window of the module docstring, when a test asked for it."""
    fd = os.environ.pop(READY_FD_ENV, "")
    if not fd.isdigit():
        return
    hold = os.environ.pop(HOLD_ENV, "") == "1"
    try:
        os.write(int(fd), b"r")
        os.close(int(fd))
    except OSError:
        return
    if hold:
        import time

        time.sleep(HOLD_S)
