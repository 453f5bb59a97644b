"""The wall times of the last runs on this machine, kept in the user cache (``history.jsonl``), from which
``run-trials --dry-run`` and ``sweep --dry-run`` estimate what a campaign will cost.

One JSON object per line: ``{"kind": "campaign", "host": ..., "cores": ..., "workers": w, "ran": n,
"wall_s": t}`` after each campaign that ran trials (so one trial costs ``t * min(w, n) / n`` worker-seconds
there, its share of any map solved on the way included), and
``{"kind": "dense_map", "host": ..., "seconds": t}`` after each dense map solved. Only the last
:data:`KEEP` lines are kept. The file is derived data like the rest of the cache: a damaged line is
skipped, and losing the file only loses the estimate. Nothing is ever sent anywhere.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
from pathlib import Path
from typing import Any

from branchbench.io.user_cache import HISTORY_FILE

KEEP = 200


def _host() -> str:
    return platform.node() or "unknown"


def append_record(cache_dir: Path, record: dict[str, Any]) -> None:
    """Add ``record`` (with this host and core count) to the history in ``cache_dir``; never raises for an
    unwritable cache (the estimate is a convenience, a run must not fail for it)."""
    path = cache_dir / HISTORY_FILE
    line = json.dumps({**record, "host": _host(), "cores": os.cpu_count() or 1}, sort_keys=True)
    try:
        old = path.read_text().splitlines()[-(KEEP - 1) :] if path.is_file() else []
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text("\n".join([*old, line]) + "\n")
        os.replace(tmp, path)
    except OSError:
        pass


def read_records(cache_dir: Path, kind: str) -> list[dict[str, Any]]:
    """This host's records of ``kind``, oldest first (damaged lines skipped)."""
    path = cache_dir / HISTORY_FILE
    try:
        lines = path.read_text().splitlines() if path.is_file() else []
    except OSError:
        return []
    out = []
    for ln in lines:
        try:
            rec = json.loads(ln)
        except ValueError:
            continue
        if isinstance(rec, dict) and rec.get("kind") == kind and rec.get("host") == _host():
            out.append(rec)
    return out


def trial_seconds(cache_dir: Path, last: int = 5) -> float | None:
    """Worker-seconds per trial: the median over this host's last ``last`` campaigns [s]; None when there
    is none."""
    per = []
    for rec in read_records(cache_dir, "campaign")[-last:]:
        try:
            ran, wall, workers = int(rec["ran"]), float(rec["wall_s"]), int(rec["workers"])
        except (KeyError, TypeError, ValueError):
            continue
        if ran > 0 and wall > 0 and workers > 0:
            per.append(wall * min(workers, ran) / ran)
    return statistics.median(per) if per else None


def map_seconds(cache_dir: Path, last: int = 5) -> float | None:
    """The median wall time of this host's last ``last`` dense-map builds [s]; None when there is none."""
    ts = [float(r["seconds"]) for r in read_records(cache_dir, "dense_map")[-last:] if "seconds" in r]
    return statistics.median(ts) if ts else None
