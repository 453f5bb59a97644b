"""Strict CSV reading for the tables users and crashes can damage (``trials.csv``).

pandas fills a short line with NaN and takes a long one as extra index columns; here every line must have
one field per column, and a problem is named by its line number, so the message can point at the row.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

from branchbench.errors import InputFileError


def read_csv_lines(path: Path, required: Sequence[str]) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Read a CSV strictly: (header, [(line number, fields)]), every line with one field per column.

    Raises:
        InputFileError: unreadable, not UTF-8, no header, a repeated or missing column, or a line with the
            wrong number of fields (named by its line number).
    """
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: a byte-order mark (Excel) is not a column name
    except UnicodeDecodeError as err:
        raise InputFileError(f"{path}: not UTF-8 text (byte {err.start})") from None
    except OSError as err:
        raise InputFileError(f"{path}: cannot read: {err.strerror}") from None
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        header = next(reader, None)
        if not header:
            raise InputFileError(f"{path}: empty file (no header line)")
        rows = [(reader.line_num, fields) for fields in reader if fields]
    except csv.Error as err:
        raise InputFileError(f"{path} line {reader.line_num}: malformed CSV: {err}") from None
    repeated = sorted({c for c in header if header.count(c) > 1})
    if repeated:
        raise InputFileError(f"{path}: column {repeated[0]!r} appears twice")
    missing = [c for c in required if c not in header]
    if missing:
        raise InputFileError(f"{path}: missing columns: {', '.join(missing)}")
    for line, fields in rows:
        if len(fields) != len(header):
            raise InputFileError(
                f"{path} line {line}: {len(fields)} fields for {len(header)} columns (a damaged row)"
            )
    return header, rows
