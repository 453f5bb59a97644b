"""Atomic writes: the destination holds the old or the new content, never a partial file."""

from __future__ import annotations

from pathlib import Path

import pytest

from branchbench.atomic import write_bytes, write_text


def test_replaces_and_leaves_no_temp_file(tmp_path: Path) -> None:
    p = tmp_path / "out.csv"
    write_text(p, "old\n")
    write_bytes(p, b"new\n")
    assert p.read_text() == "new\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.csv"]
    assert p.stat().st_mode & 0o777 == 0o644


def test_failure_keeps_the_old_file(tmp_path: Path) -> None:
    p = tmp_path / "out.txt"
    write_text(p, "old")

    with pytest.raises(TypeError):
        write_bytes(p, "not bytes")  # type: ignore[arg-type]  # the write fails mid-way
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.txt"]


def test_missing_directory_raises(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_text(tmp_path / "nope" / "x.txt", "x")
