"""README's command blocks run as written, with README's names and folders, in an empty directory.

Every ```bash block of README.md is read; each ``branchbench ...`` line (continuations joined, comments
dropped) and the plugin's ``pip install ./bbwire`` run in order, in one temp directory, as new processes of
this venv's ``branchbench``, after README's plugin files are written where README says (``bbwire/...``).
What the test changes, and why:

- campaigns run at a tiny size: ``run-trials`` and ``sweep`` get ``--trials 1 --starts 1`` (replacing a
  ``--trials N``), a sweep ``--variants baseline`` too, all ``--workers 2``, so the whole README runs in
  minutes; README's own sizes are what scripts/reproduce.sh runs;
- ``pip install`` gets ``--no-build-isolation --no-deps`` (no network here) and the plugin is uninstalled
  at the end;
- lines that are not commands (``python3 -m venv``, ``. .venv/bin/activate``, ``pip install -e .``: the
  suite runs in that venv already), the scripts (scripts/reproduce.sh, scripts/test.sh: long jobs run on
  their own), the Dask lines (they need a cluster) and the synopsis lines with placeholders (``C``,
  ``KEY=V1,V2,...``, ``DIR``, ``HOST``) are skipped, and counted, so that a new block cannot slip out
  unnoticed.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLACEHOLDER = re.compile(r"(^|\s)(C|DIR|KEY=V1,V2,\.\.\.|\[--set|tcp://HOST)(\s|$|:)")
SKIPPED = ("python3 -m venv", "pip install -e .", "scripts/", "dask ", ". .venv")


def readme_lines() -> list[str]:
    """The lines of README's bash blocks, continuations joined, comments dropped, blank lines out."""
    text = (ROOT / "README.md").read_text()
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


def tiny(argv: list[str]) -> list[str]:
    """A campaign at the tiny size of the module docstring."""
    if argv[1] not in ("run-trials", "sweep"):
        return argv
    argv = list(argv)
    if "--trials" in argv:
        argv[argv.index("--trials") + 1] = "1"
    else:
        argv += ["--trials", "1"]
    if "--starts" not in argv:
        argv += ["--starts", "1"]
    if argv[1] == "sweep" and "--variants" not in argv:
        argv += ["--variants", "baseline"]
    return [*argv, "--workers", "2"]


def _plugin_files(cwd: Path) -> None:
    text = (ROOT / "README.md").read_text()
    for rel, body in re.findall(r"<!-- plugin-example: (\S+) -->\n```\w+\n(.*?)```", text, flags=re.S):
        (cwd / rel).parent.mkdir(parents=True, exist_ok=True)
        (cwd / rel).write_text(body)


def test_readme_lines_are_found_and_sorted() -> None:
    lines = readme_lines()
    runs = [ln for ln in lines if ln.startswith("branchbench ")]
    assert len(runs) >= 20 and "branchbench safety-map" in runs
    skipped = [ln for ln in lines if ln.startswith(SKIPPED) or PLACEHOLDER.search(ln)]
    assert {ln.split()[0] for ln in lines if ln not in runs and ln not in skipped} <= {"pip"}


@pytest.mark.slow
def test_every_readme_command_runs_as_written(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("branchbench")
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    _plugin_files(tmp_path)
    ran, installed = [], False
    try:
        for line in readme_lines():
            if line.startswith(SKIPPED) or PLACEHOLDER.search(line):
                continue
            argv = shlex.split(line)
            if argv[:2] == ["pip", "install"]:
                cmd = [*pip, "install", "--no-build-isolation", "--no-deps", *argv[2:]]
                installed = True
            else:
                assert argv[0] == "branchbench", line
                cmd = [str(exe), *tiny(argv)[1:]]
            res = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=1800)
            assert res.returncode == 0, (line, res.stdout[-2000:], res.stderr[-2000:])
            assert "Traceback" not in res.stderr, (line, res.stderr[-2000:])
            ran.append(line)
    finally:
        if installed:
            subprocess.run([*pip, "uninstall", "-y", "bbwire"], check=False, timeout=300)
    assert len(ran) >= 20
    # what README says the commands write is there, under README's names
    written = (
        "results/safety-map/safety_map.csv", "plan.json", "plan.png", "run.gif", "results/paper/trials.csv",
        "results/paper/report/summary.md", "my-configs/paper.toml", "wire.json", "results/wire/trials.csv",
        "slip.png", "force-aware-s1-t1.png", "results/compare-soft/compare.md", "compare/compare.md",
        "results/sweep-stiffness/report/sweep.png",
    )  # fmt: skip
    for rel in written:
        assert (tmp_path / rel).exists(), rel
