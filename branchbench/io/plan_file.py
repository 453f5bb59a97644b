"""The waypoint file: a plan of grasp-point poses, shared by the planner and ``branchbench execute``.

Format (JSON, UTF-8)::

    {
      "frame": "base_link",
      "variant": "force-aware",
      "waypoints": [
        {"p": [0.660000000, 0.046000000, 0.520000000],
         "q": [0.000000000, 0.707106781, 0.000000000, 0.707106781]},
        ...
      ],
      "meta": {"seed": 3, "start": 1}
    }

``p`` is the grasp point's position in the robot base frame [m]; ``q`` the gripper (tool0) orientation as a
unit quaternion x, y, z, w in the same frame. ``meta`` is free-form JSON (planner settings, seed, costs).

:func:`save_plan` writes deterministic bytes (fixed 9-decimal floats, sorted ``meta`` keys, ``\\n`` line
ends) atomically, so the same plan always gives the same file and a crash never leaves half a file.
:func:`load_plan` validates everything and raises :class:`~branchbench.errors.InputFileError` with one
line naming the file and the problem.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from branchbench.errors import InputFileError
from branchbench.io.atomic import write_text

KNOWN_FRAMES: tuple[str, ...] = ("base_link",)
"""Frames a plan may be expressed in. Only the robot base frame for now."""

MIN_WAYPOINTS = 2
"""A plan needs a start and an end."""

QUAT_NORM_TOLERANCE = 1e-3
"""Accepted deviation of |q| from 1 on load (the same bound as the config's quaternions); hand-written files
with 4-digit quaternions (0.7071) are off by ~2e-5 and are renormalized."""

_RENORMALIZE_ABOVE = 1e-8

FLOAT_DECIMALS = 9
"""Decimals written per coordinate: 1 nm in position, ~1e-9 in a quaternion component."""

_TOP_KEYS = ("frame", "variant", "waypoints", "meta")


@dataclass(frozen=True)
class PlanFile:
    """A plan as stored in a waypoint file. Arrays are copied and made read-only.

    Attributes:
        frame: Frame of the positions and orientations (one of :data:`KNOWN_FRAMES`).
        variant: Planner variant that produced it ("baseline", "informed", "force-aware", or any label).
        p_grasp_in_base: Grasp-point positions, (n, 3) [m].
        quat_xyzw: Gripper orientations, unit quaternions x, y, z, w, (n, 4).
        meta: Free-form JSON-serializable metadata.
    """

    frame: str
    variant: str
    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = np.array(self.p_grasp_in_base, dtype=float)  # (n, 3) [m]
        q = np.array(self.quat_xyzw, dtype=float)  # (n, 4)
        problem = _check_arrays(p, q) or _check_labels(self.frame, self.variant)
        if problem:
            raise ValueError(f"PlanFile: {problem}")
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        # Renormalize only what is visibly off (hand-written files): a file written by save_plan has
        # |q| within 2e-9 of 1 and is kept as is, so load -> save reproduces its bytes.
        q = np.where(np.abs(norm - 1.0) > _RENORMALIZE_ABOVE, q / norm, q)
        p.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "p_grasp_in_base", p)
        object.__setattr__(self, "quat_xyzw", q)
        object.__setattr__(self, "meta", dict(self.meta))

    @property
    def n_waypoints(self) -> int:
        """Number of waypoints."""
        return int(self.p_grasp_in_base.shape[0])

    def path_length_m(self) -> float:
        """Length of the polyline through the waypoint positions [m]."""
        return float(np.linalg.norm(np.diff(self.p_grasp_in_base, axis=0), axis=1).sum())


def _check_labels(frame: Any, variant: Any) -> str | None:
    if not isinstance(frame, str) or frame not in KNOWN_FRAMES:
        return f"unknown frame {frame!r} (valid: {', '.join(KNOWN_FRAMES)})"
    if not isinstance(variant, str) or not variant.strip():
        return f"variant must be a non-empty string, got {variant!r}"
    return None


def _check_arrays(p: np.ndarray, q: np.ndarray) -> str | None:
    if p.ndim != 2 or p.shape[1] != 3:
        return f"positions must have shape (n, 3), got {p.shape}"
    if q.ndim != 2 or q.shape[1] != 4:
        return f"quaternions must have shape (n, 4), got {q.shape}"
    if p.shape[0] != q.shape[0]:
        return f"{p.shape[0]} positions but {q.shape[0]} quaternions"
    if p.shape[0] < MIN_WAYPOINTS:
        return f"needs at least {MIN_WAYPOINTS} waypoints, got {p.shape[0]}"
    for name, a in (("p", p), ("q", q)):
        bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
        if bad.size:
            return f"waypoint {bad[0]}: non-finite number in {name!r}"
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE)
    if bad.size:
        return f"waypoint {bad[0]}: 'q' is not a unit quaternion (norm {norm[bad[0]]:.6g})"
    return None


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} (not valid JSON)")


def _vector(value: Any, size: int, where: str) -> list[float]:
    if not isinstance(value, list) or len(value) != size:
        got = f"{len(value)} numbers" if isinstance(value, list) else type(value).__name__
        raise ValueError(f"{where} must be a list of {size} numbers, got {got}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise ValueError(f"{where} must hold numbers, got {x!r}")
        if not math.isfinite(x):
            raise ValueError(f"{where}: non-finite number")
        out.append(float(x))
    return out


def _parse(data: Any) -> PlanFile:
    if not isinstance(data, dict):
        raise ValueError(f"top level must be a JSON object, got {type(data).__name__}")
    missing = [k for k in _TOP_KEYS if k not in data and k != "meta"]
    if missing:
        raise ValueError(f"missing key {missing[0]!r}")
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} (valid: {', '.join(_TOP_KEYS)})")
    problem = _check_labels(data["frame"], data["variant"])
    if problem:
        raise ValueError(problem)
    meta = data.get("meta", {})
    if not isinstance(meta, dict):
        raise ValueError(f"'meta' must be a JSON object, got {type(meta).__name__}")
    wps = data["waypoints"]
    if not isinstance(wps, list):
        raise ValueError(f"'waypoints' must be a list, got {type(wps).__name__}")
    if len(wps) < MIN_WAYPOINTS:
        raise ValueError(f"needs at least {MIN_WAYPOINTS} waypoints, got {len(wps)}")
    ps, qs = [], []
    for i, wp in enumerate(wps):
        if not isinstance(wp, dict):
            raise ValueError(f"waypoint {i} must be an object with 'p' and 'q'")
        for key in ("p", "q"):
            if key not in wp:
                raise ValueError(f"waypoint {i}: missing key {key!r}")
        extra = sorted(set(wp) - {"p", "q"})
        if extra:
            raise ValueError(f"waypoint {i}: unknown key {extra[0]!r} (valid: p, q)")
        ps.append(_vector(wp["p"], 3, f"waypoint {i}: 'p'"))
        qs.append(_vector(wp["q"], 4, f"waypoint {i}: 'q'"))
    p, q = np.array(ps), np.array(qs)
    problem = _check_arrays(p, q)
    if problem:
        raise ValueError(problem)
    return PlanFile(frame=data["frame"], variant=data["variant"], p_grasp_in_base=p, quat_xyzw=q, meta=meta)


def load_plan(path: str | Path) -> PlanFile:
    """Read and validate a waypoint file.

    Args:
        path: JSON file in the format of this module's docstring.

    Returns:
        The plan, quaternions renormalized.

    Raises:
        InputFileError: missing or unreadable file, bad JSON, missing or unknown keys, wrong vector lengths,
            non-finite numbers, non-unit quaternions, fewer than two waypoints or an unknown frame; the
            message names the file and the problem.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: plan file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(f"{path}: cannot read plan file: {err}") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as err:
        raise InputFileError(
            f"{path}: invalid JSON: {err.msg} (line {err.lineno}, column {err.colno})"
        ) from None
    except ValueError as err:
        raise InputFileError(f"{path}: invalid JSON: {err}") from None
    except RecursionError:  # 100,000 nested '[': Python's JSON parser recurses once per level
        raise InputFileError(f"{path}: invalid JSON: nested too deeply for a plan file") from None
    try:
        return _parse(data)
    except ValueError as err:
        raise InputFileError(f"{path}: {err}") from None


def _fmt(x: float) -> str:
    # + 0.0 turns -0.0 into 0.0, so a sign flip of zero cannot change the bytes.
    return f"{float(x) + 0.0:.{FLOAT_DECIMALS}f}"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"meta value of type {type(obj).__name__} is not JSON-serializable")


def dumps_plan(pf: PlanFile) -> str:
    """The exact text :func:`save_plan` writes (deterministic for a given plan)."""
    try:
        meta = json.dumps(pf.meta, sort_keys=True, indent=2, allow_nan=False, default=_json_default)
    except (TypeError, ValueError) as err:
        raise ValueError(f"PlanFile.meta: {err}") from None
    rows = []
    for p, q in zip(pf.p_grasp_in_base, pf.quat_xyzw, strict=True):
        rows.append(f'    {{"p": [{", ".join(_fmt(v) for v in p)}], "q": [{", ".join(_fmt(v) for v in q)}]}}')
    meta = meta.replace("\n", "\n  ")
    return (
        "{\n"
        f"  {json.dumps('frame')}: {json.dumps(pf.frame)},\n"
        f"  {json.dumps('variant')}: {json.dumps(pf.variant)},\n"
        '  "waypoints": [\n' + ",\n".join(rows) + "\n  ],\n"
        f'  "meta": {meta}\n'
        "}\n"
    )


def save_plan(path: str | Path, pf: PlanFile) -> Path:
    """Write ``pf`` to ``path`` atomically (temporary file in the same directory, then ``os.replace``).

    Args:
        path: Destination JSON file; its directory must exist.
        pf: The plan.

    Returns:
        ``path`` as a Path.

    Raises:
        OutputPathError: the directory does not exist or is not writable, or something other than a
            regular file (a link, directory, device) is at ``path``.
        DiskFullError: no space left (an existing file is kept).
        ValueError: ``pf.meta`` holds something that is not JSON-serializable or a non-finite float.
    """
    return write_text(Path(path), dumps_plan(pf))
