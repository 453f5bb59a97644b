"""The branch NLP's functions compiled to C, once per user, so every solve after the first is ~3x faster.

CasADi evaluates an NLP's functions (objective, constraints, their derivatives, the Lagrangian's Hessian) in
its expression virtual machine. The same functions generated as C (``generate_dependencies``) and compiled
to a shared library give the solver the same numbers in the same order: the iterates, and so every
solution, the dense maps and the trials, are bitwise those of the virtual machine (``-ffp-contract=off``
keeps a compiler from fusing a multiply and an add where the virtual machine rounds twice;
``tests/test_safety_map.py`` compares the two). Only the time changes: a dense map's cold build, 30,000
SQP solves, takes about a third of the time.

The library lives in the user cache (:mod:`branchbench.io.user_cache`), in ``solvers/``, named by the
digest of its C source and the compiler command, so another CasADi, basis or compiler gets its own. It is
compiled on first use (about 3 s with ``cc -O1``) into a temporary file and renamed into place, so processes
compiling at once never load half a library. It is loaded only when it is a regular file owned by this
user that nobody else can write, in a directory of the same kind (code from the cache runs in-process).

Whenever that is not possible (no C compiler, a failed compile, a cache that is not private,
``BRANCHBENCH_COMPILE=0``) the solver runs in the virtual machine, with the same results, only slower.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca

from branchbench.io.progress import build_progress
from branchbench.io.user_cache import SOLVER_DIR, private_file

COMPILE_ENV = "BRANCHBENCH_COMPILE"
"""Set to 0 to keep every solver in CasADi's virtual machine (the results are the same)."""

#: -O1: the library is 2.5-3.5x faster than the virtual machine; -O2 compiles 3x longer for the same speed.
CFLAGS = ("-O1", "-fPIC", "-shared", "-ffp-contract=off")
COMPILE_TIMEOUT_S = 300.0


def _compiler() -> str | None:
    """The C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH; None when there is none or
    compiling is switched off."""
    if os.environ.get(COMPILE_ENV, "1").strip() in ("0", "no", "false", "off"):
        return None
    for name in (os.environ.get("CC", ""), "cc", "gcc", "clang"):
        found = shutil.which(name) if name else None
        if found:
            return found
    return None


@functools.cache
def _compiler_version(cc: str) -> bytes:
    """``cc --version``'s first line (part of the library's key: another compiler, another library)."""
    try:
        res = subprocess.run([cc, "--version"], capture_output=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return os.path.basename(cc).encode()
    return res.stdout.split(b"\n", 1)[0] or os.path.basename(cc).encode()


def compiled_library(solver: ca.Function, cache_dir: Path) -> Path | None:
    """The shared library of ``solver``'s NLP functions in ``cache_dir/solvers``, compiled when absent;
    None when it cannot be had (module docstring)."""
    cc = _compiler()
    if cc is None:
        return None
    try:
        code = _source(solver)
        key = hashlib.sha256(
            b"\0".join(
                [
                    code,
                    str(ca.CasadiMeta.version()).encode(),
                    _compiler_version(cc),
                    *map(str.encode, CFLAGS),
                ]
            )
        ).hexdigest()[:16]
        lib = cache_dir / SOLVER_DIR / f"branch_nlp_{key}.so"
        if not lib.exists():
            report = build_progress()
            what = "compiling the branch model's solver to C (once per machine and model basis)"
            if report:
                report(what, 0, 1)
            try:
                _compile(cc, code, lib)
            finally:
                if report:
                    report(what, 1, 1)
    except (OSError, RuntimeError, subprocess.SubprocessError):
        return None
    return lib if private_file(lib) else None


def _source(solver: ca.Function) -> bytes:
    """The C source of the NLP functions ``solver`` calls: what ``generate_dependencies`` writes (the
    oracle ``nlp`` and its derivatives), as a string rather than a file in the working directory."""
    gen = ca.CodeGenerator("branch_nlp.c", {"with_header": False})
    gen.add(solver.oracle())
    for name in solver.get_function():
        gen.add(solver.get_function(name))
    return str(gen.dump()).encode()


def _compile(cc: str, code: bytes, lib: Path) -> None:
    """Compile ``code`` into ``lib`` through a temporary file beside it (renamed when complete)."""
    lib.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{lib.name}.", suffix=".tmp", dir=lib.parent)
    os.close(fd)
    try:
        with tempfile.TemporaryDirectory(prefix="branchbench-nlp-") as src_dir:
            src = Path(src_dir) / "branch_nlp.c"
            src.write_bytes(code)
            subprocess.run(
                [cc, *CFLAGS, str(src), "-o", tmp_name, "-lm"],
                check=True,
                capture_output=True,
                timeout=COMPILE_TIMEOUT_S,
            )
        os.chmod(tmp_name, 0o700)
        os.replace(tmp_name, lib)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)


def solver_from_library(name: str, plugin: str, lib: Path, opts: dict[str, Any]) -> ca.Function | None:
    """The ``plugin`` solver over the compiled NLP ``lib`` (same options); None when CasADi cannot load it."""
    try:
        return ca.nlpsol(name, plugin, str(lib), opts)
    except RuntimeError:
        return None
