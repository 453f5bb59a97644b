"""Helpers of the adversarial tests (test_bad_inputs.py, test_bad_reports.py, test_faults.py)."""

from __future__ import annotations

import hashlib
import os
import re
import stat
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from branchbench.cli import app

SMOKE = Path("configs/smoke.toml").resolve()
Q_DOWN = [0.0, 0.70710678, 0.0, 0.70710678]

runner = CliRunner()


def invoke(*args: Any) -> Any:
    """Run the CLI in-process with ``args`` (paths become strings)."""
    return runner.invoke(app, [str(a) for a in args])


def lines_of(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


#: The lines a command prints while it works (branchbench.io.progress: a campaign's plain progress line,
#: a long build's), which come whenever a trial or a build outlasts the progress interval.
PROGRESS_LINE = re.compile(
    r"^(trials \d+/\d+ \(\d+ %\)|solving dense safety map |compiling the branch model)"
)


def assert_one_line(res: Any, code: int, *needles: str, progress_ok: bool = False) -> str:
    """Exit ``code``, exactly one non-empty line of output, an error line holding every needle, no
    traceback, no exception other than the exit. Returns the line. ``progress_ok``: the error came after
    the work had started, so progress lines (:data:`PROGRESS_LINE`, as many as the machine's speed makes)
    may precede it; they are dropped first."""
    lines = lines_of(res.output)
    if progress_ok:
        lines = [ln for ln in lines if not PROGRESS_LINE.match(ln)]
    assert res.exit_code == code, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    assert len(lines) == 1, res.output
    assert lines[0].startswith("branchbench: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def smoke_config(tmp: Path, body: str = "", name: str = "smoke.toml") -> Path:
    """A config extending configs/smoke.toml with its caches in ``tmp`` (plus ``body``)."""
    path = tmp / name
    path.write_text(f'extends = "{SMOKE}"\n{body}\n[model]\ncache_dir = "{tmp / "cache"}"\n')
    return path


def tree_state(root: Path) -> dict[str, tuple[Any, ...]]:
    """Everything under ``root`` (links not followed): kind, mode and content digest or link target."""
    state: dict[str, tuple[Any, ...]] = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        for name in [*dirnames, *filenames]:
            p = Path(dirpath) / name
            st = os.lstat(p)
            if stat.S_ISLNK(st.st_mode):
                state[str(p)] = ("link", os.readlink(p))
            elif stat.S_ISREG(st.st_mode):
                state[str(p)] = ("file", stat.S_IMODE(st.st_mode), hashlib.sha256(p.read_bytes()).hexdigest())
            else:
                state[str(p)] = ("other", stat.S_IFMT(st.st_mode), stat.S_IMODE(st.st_mode))
    return state


def make_outside(tmp: Path) -> Path:
    """A directory outside every --out of a test, with files a hostile layout might point at."""
    outside = tmp / "outside"
    (outside / "recordings").mkdir(parents=True)
    (outside / "precious.txt").write_text("keep me\n")
    (outside / "recordings" / "baseline-s1-t1.mcap").write_bytes(b"\x89MCAP0\r\nnot really")
    (outside / "recordings" / "notes.txt").write_text("field notes\n")
    return outside
