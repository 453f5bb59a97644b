"""Progress on stderr: a rich bar on a terminal, one plain line every few seconds anywhere else.

A bar redrawn in place is unreadable in a log file or a CI job (it comes out as ``trials ━━━ 15… 0:…``), so
when stderr is not a terminal the campaign prints ``trials 15/30 (50 %): baseline 4/5 ok, ... ETA 0:01:20``
every :data:`PLAIN_INTERVAL_S` seconds and once when all trials are done. Nothing is printed before the
first update, which comes after the run directory has been checked, so a refusal stays one line.

Long builds that any command may meet (a dense safety map solved for the first time, the model's solver
compiled to C) report through :func:`build_progress`, which the command line installs around every command
(:func:`reporting_builds`): plain lines on stderr, on a terminal and off one (they print above a trials bar),
one when the build starts, one every :data:`PLAIN_INTERVAL_S` seconds and one when it ends. A library call
installs nothing and hears nothing.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, TextIO

PLAIN_INTERVAL_S = 10.0
"""Seconds between two plain progress lines."""

#: (done, total, successes per variant, finished per variant): campaign.CampaignProgress.
CampaignProgress = Callable[[int, int, dict[str, int], dict[str, int]], None]
PhaseProgress = Callable[[str, int, int], None]


def _clock_text(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def _successes(succ: dict[str, int], done_v: dict[str, int]) -> str:
    return ", ".join(f"{v} {succ.get(v, 0)}/{n} ok" for v, n in sorted(done_v.items()))


class PlainProgress:
    """Campaign progress as plain lines: one per ``interval_s`` and a last one when ``done == total``.

    Args:
        stream: Where to write (stderr).
        label: First word of each line (``trials``, or a sweep point's name).
        interval_s: Seconds between lines [s].
        clock: Monotonic clock [s] (a test passes a fake one).
    """

    def __init__(
        self,
        stream: TextIO,
        label: str = "trials",
        interval_s: float = PLAIN_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream, self.label, self.interval_s, self.clock = stream, label, interval_s, clock
        self._t0: float | None = None
        self._done0 = 0
        self._last = 0.0

    def __call__(self, done: int, total: int, succ: dict[str, int], done_v: dict[str, int]) -> None:
        now = self.clock()
        if self._t0 is None:  # the first update: trials already done (a resume) do not count for the ETA
            self._t0, self._done0, self._last = now, done, now
            return
        if done < total and now - self._last < self.interval_s:
            return
        self._last = now
        self.stream.write(self.line(done, total, succ, done_v, now) + "\n")
        self.stream.flush()

    def line(self, done: int, total: int, succ: dict[str, int], done_v: dict[str, int], now: float) -> str:
        """The progress line at time ``now``."""
        assert self._t0 is not None
        elapsed = now - self._t0
        ran = done - self._done0
        if done >= total:
            when = f"done in {_clock_text(elapsed)}"
        elif ran > 0:
            when = f"ETA {_clock_text(elapsed / ran * (total - done))}"
        else:
            when = "ETA unknown"
        pct = 100.0 * done / total if total else 100.0
        ok = _successes(succ, done_v)
        return f"{self.label} {done}/{total} ({pct:.0f} %){': ' + ok if ok else ''}; {when}"


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


@contextmanager
def campaign_progress(label: str = "trials") -> Iterator[CampaignProgress]:
    """Trials progress on stderr: a rich bar with per-variant successes on a terminal, else plain lines."""
    if not _is_terminal(sys.stderr):
        yield PlainProgress(sys.stderr, label)
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[succ]}"),
        console=Console(stderr=True),
    )
    tasks: list[Any] = []

    def progress(done: int, total: int, succ: dict[str, int], done_v: dict[str, int]) -> None:
        if not tasks:
            bar.start()
            tasks.append(bar.add_task(label, total=total, succ=""))
        text = "  ".join(f"{v}: {succ.get(v, 0)}/{n} ok" for v, n in sorted(done_v.items()))
        bar.update(tasks[0], completed=done, total=total, succ=text)

    try:
        yield progress
    except BaseException:
        if tasks:  # leave the error (or "interrupted") as the only line: drop the bar
            bar.live.transient = True
            bar.remove_task(tasks[0])
        raise
    finally:
        if tasks:
            bar.stop()


@contextmanager
def phase_progress() -> Iterator[PhaseProgress]:
    """Progress of named phases (``callback(phase, done, total)``) on stderr: a transient rich bar on a
    terminal; elsewhere a plain ``phase done/total`` line when a phase has run for :data:`PLAIN_INTERVAL_S`
    since the last line."""
    if not _is_terminal(sys.stderr):
        last = [time.monotonic()]

        def plain(phase: str, done: int, total: int) -> None:
            now = time.monotonic()
            if now - last[0] >= PLAIN_INTERVAL_S and done < total:
                last[0] = now
                sys.stderr.write(f"{phase} {done}/{total}\n")
                sys.stderr.flush()

        yield plain
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    tasks: dict[str, Any] = {}

    def update(phase: str, done: int, total: int) -> None:
        if phase not in tasks:
            tasks[phase] = bar.add_task(phase, total=total)
        bar.update(tasks[phase], completed=done, total=total)

    with bar:
        yield update


class BuildLines:
    """Progress of long builds as plain lines (module docstring): ``callback(what, done, total)``, with
    ``done == 0`` when a build starts and ``done == total`` when it ends.

    Args:
        stream: Where to write (None: ``sys.stderr`` at each call).
        interval_s: Seconds between two lines of one build [s].
        clock: Monotonic clock [s] (a test passes a fake one).
    """

    def __init__(
        self,
        stream: TextIO | None = None,
        interval_s: float = PLAIN_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream, self.interval_s, self.clock = stream, interval_s, clock
        self._started: dict[str, float] = {}
        self._last: dict[str, float] = {}

    def __call__(self, what: str, done: int, total: int) -> None:
        now = self.clock()
        if what not in self._started:
            self._started[what] = self._last[what] = now
            self._write(f"{what} ...")
            if done < total:
                return
        elapsed = now - self._started[what]
        if done >= total:
            self._write(f"{what}: done in {_clock_text(elapsed)}")
            del self._started[what], self._last[what]
        elif now - self._last[what] >= self.interval_s:
            self._last[what] = now
            pct = 100.0 * done / total if total else 100.0
            self._write(f"{what}: {pct:.0f} % after {_clock_text(elapsed)}")

    def _write(self, line: str) -> None:
        stream = self.stream or sys.stderr
        stream.write(line + "\n")
        stream.flush()


_BUILDS: ContextVar[PhaseProgress | None] = ContextVar("branchbench_builds", default=None)


def build_progress() -> PhaseProgress | None:
    """The reporter of long builds that the command line installed (:func:`reporting_builds`); None in a
    library call."""
    return _BUILDS.get()


@contextmanager
def reporting_builds(reporter: PhaseProgress | None = None) -> Iterator[PhaseProgress]:
    """Report long builds inside the block (default: :class:`BuildLines` on stderr)."""
    reporter = reporter or BuildLines()
    token = _BUILDS.set(reporter)
    try:
        yield reporter
    finally:
        _BUILDS.reset(token)
