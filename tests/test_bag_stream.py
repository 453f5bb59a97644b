"""A bag's row from its streamed reduction (branchbench.report.bag_stream, bag_reduce, bounded; issue 17,
item 5): the same row as the full-array rules on bags of the project's writer, long and short, in and out
of order; bounded summaries that keep what they promise; memory that does not grow with the samples."""

from __future__ import annotations

import dataclasses
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_report import GOAL, Q_DOWN, UR5_JOINTS, _make_run

from branchbench.io.log_reader import TrialRecord, read_log, stream_log
from branchbench.io.log_writer import TrialLog
from branchbench.io.topics import GRASP_POSE_TOPIC, TOOL_POSE_TOPIC
from branchbench.report import paper_data
from branchbench.report.bag_reduce import reduce_bag
from branchbench.report.bag_stream import BAG_TOPICS, ForceStats, PathStats
from branchbench.report.bags import (
    MAX_PLAUSIBLE_FORCE_N,
    SLIP_COLLAPSE_FRACTION,
    executed_path_in_base,
    find_logs,
    post_slip_force_n,
    trial_row_from_bag,
)
from branchbench.report.bounded import CountMedian, Envelope, Thinned
from branchbench.report.context import RunContext, load_context

START_1 = np.array(paper_data.TABLE_I[0].xyz_m)

# Sums over samples (time above the bound, path length) are summed batch by batch in the stream and
# pairwise over the whole array in the reference: they agree to float rounding of ~1e5 terms.
SUM_RTOL = 1e-12


def reference_row(rec: TrialRecord, ctx: RunContext) -> dict[str, float | bool | str | int]:
    """The row's numbers by the full-array rules of the report before streaming (main at 507a072)."""
    f = rec.wrench[["fx", "fy", "fz"]].to_numpy(dtype=float)
    tw = rec.wrench["t_s"].to_numpy(dtype=float)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(f).all(axis=1) & (np.abs(f) <= MAX_PLAUSIBLE_FORCE_N).all(axis=1) & np.isfinite(tw)
    tw, f = tw[ok], f[ok]
    norm = np.linalg.norm(f, axis=1)
    above = norm > ctx.threshold_n if ctx.threshold_mode == "norm" else (np.abs(f) > ctx.threshold_n).any(1)
    time_above = 0.0
    if tw.size >= 2:
        dt = np.diff(tw, append=tw[-1] + np.median(np.diff(tw)))
        time_above = float(dt[above].sum())
    _, p, _ = executed_path_in_base(rec, ctx)
    events = rec.parsed_events()
    peak = float(norm.max()) if norm.size else math.nan
    slip = any(e.kind == "slip" for _, e in events)
    if not slip and not events and norm.size and peak >= ctx.slip_force_n and not (~ok).sum():
        slip = bool(np.median(norm[tw >= tw[-1] - 1.0]) < SLIP_COLLAPSE_FRACTION * peak)
    return {
        "peak_fx_n": float(np.abs(f[:, 0]).max()) if len(f) else math.nan,
        "peak_fy_n": float(np.abs(f[:, 1]).max()) if len(f) else math.nan,
        "peak_fz_n": float(np.abs(f[:, 2]).max()) if len(f) else math.nan,
        "peak_force_norm_n": peak,
        "time_above_threshold_s": time_above,
        "path_length_m": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else math.nan,
        "goal_offset_m": float(np.linalg.norm(p[-1] - ctx.goal_m)) if len(p) else math.nan,
        "start_x": float(p[0, 0]) if len(p) else math.nan,
        "start_z": float(p[0, 2]) if len(p) else math.nan,
        "slip": slip,
        "unreadable_force_samples": int((~ok).sum()),
        "replans": max([int(e.value) for _, e in events if e.kind == "replan"], default=0),
        "trial_time_s": float(max(df["t_s"].max() for df in (rec.wrench, rec.grasp_pose) if len(df)))
        - rec.start_time_s
        if not any(e.kind == "outcome" for _, e in events)
        else [t for t, e in events if e.kind == "outcome"][-1] - rec.start_time_s,
    }


def assert_row_equals_reference(path: Path, ctx: RunContext) -> None:
    row = trial_row_from_bag(reduce_bag(path, ctx), ctx, "robot")
    ref = reference_row(read_log(path, topics=BAG_TOPICS), ctx)
    for key, want in ref.items():
        got = row[key]
        if key in ("time_above_threshold_s", "path_length_m"):
            assert got == pytest.approx(want, rel=SUM_RTOL, nan_ok=True), (path.name, key)
        elif isinstance(want, float) and math.isnan(want):
            assert math.isnan(got), (path.name, key)
        else:
            assert got == want, (path.name, key, got, want)


def test_rows_of_the_writers_trials_equal_the_full_array_rules(tmp_path: Path) -> None:
    """18 trials of the project's writer: replans, slips, forces above the bound, both threshold modes."""
    run = _make_run(tmp_path / "run")
    ctx = load_context(run)
    for mode in ("per_axis", "norm"):
        for path in find_logs(run):
            assert_row_equals_reference(path, dataclasses.replace(ctx, threshold_mode=mode))


def write_long_bag(path: Path, n: int, *, shuffle: int = 0, late_block: int = 0) -> None:
    """n wrench and grasp-pose samples at 500 Hz: a noisy force crossing the 40 N bound many times and
    reaching the 100 N slip force, then collapsing in the last 0.8 s (an inferred slip: no events).
    ``shuffle``: the wrench messages are written reversed in blocks of this many (out of order, within the
    reader's hold); ``late_block``: the first this many wrench samples are written last (out of order
    beyond the hold)."""
    rng = np.random.default_rng(7)
    t = np.arange(n) / 500.0
    s = t / t[-1]
    f = np.column_stack([45.0 * np.sin(40 * s) ** 2, rng.normal(0.0, 8.0, n), 110.0 * s])
    f[t > t[-1] - 0.8] = rng.normal(0.0, 0.5, (int((t > t[-1] - 0.8).sum()), 3))
    p = START_1 + s[:, None] * (GOAL - START_1) + 0.002 * np.sin(300 * s)[:, None]
    order = np.arange(n)
    if shuffle:
        order = np.concatenate([blk[::-1] for blk in np.array_split(order, max(1, n // shuffle))])
    if late_block:
        order = np.r_[order[late_block:], order[:late_block]]
    with TrialLog(path) as lg:
        lg.write_wrenches(t[order], f[order], np.zeros((n, 3)), "ft300_sensor")
        lg.write_poses(GRASP_POSE_TOPIC, t, p, np.tile(Q_DOWN, (n, 1)), "base_link")


@pytest.mark.parametrize(
    ("shuffle", "late_block", "late"), [(0, 0, False), (5000, 0, False), (0, 20_000, True)]
)
def test_a_long_bag_gives_the_row_of_its_full_arrays(
    tmp_path: Path, shuffle: int, late_block: int, late: bool
) -> None:
    """150,000 samples (9 decode batches, twice the trace's buckets): the streamed row equals the
    full-array one, in order, out of order within the hold, and out of order beyond it (read whole)."""
    path = tmp_path / "long.mcap"
    write_long_bag(path, 150_000, shuffle=shuffle, late_block=late_block)
    streamed = stream_log(path, BAG_TOPICS, lambda *_: None)
    assert (streamed.late > 0) == late
    ctx = load_context(tmp_path)
    for mode in ("per_axis", "norm"):
        assert_row_equals_reference(path, dataclasses.replace(ctx, threshold_mode=mode))
    row = trial_row_from_bag(reduce_bag(path, ctx), ctx, "robot")
    assert row["slip"] and row["time_above_threshold_s"] > 10.0  # the rule is exercised, not vacuous


def test_the_path_from_tool_poses_and_joint_states_streams_the_same(tmp_path: Path) -> None:
    n = 40_000
    t = np.arange(n) / 500.0
    q = np.column_stack([np.linspace(0.0, 0.3, n), *[np.full(n, v) for v in (-1.2, 1.4, -1.8, -1.57, 0.0)]])
    p = START_1 + (t / t[-1])[:, None] * (GOAL - START_1)
    f = np.column_stack([np.linspace(0, 50, n), np.zeros(n), np.zeros(n)])
    for name, tool in (("tool", True), ("joints", False)):
        path = tmp_path / f"{name}.mcap"
        with TrialLog(path) as lg:
            lg.write_wrenches(t, f, np.zeros((n, 3)), "ft300_sensor")
            if tool:
                lg.write_poses(TOOL_POSE_TOPIC, t, p, np.tile(Q_DOWN, (n, 1)), "base_link")
            lg.write_joint_states(t[::8], UR5_JOINTS, q[::8])
        ctx = dataclasses.replace(load_context(tmp_path), grasp_offset_m=0.12)
        assert_row_equals_reference(path, ctx)
        assert trial_row_from_bag(reduce_bag(path, ctx), ctx, "r")["pose_topic"] == (
            "tool" if tool else "joint_states"
        )


def test_the_post_slip_force_is_the_median_after_the_slip(tmp_path: Path) -> None:
    run = _make_run(tmp_path / "run", starts=(1,), trials=1)
    path = run / "mcap" / "baseline-s1-t0.mcap"
    rec = read_log(path)
    t_slip = [t for t, e in rec.parsed_events() if e.kind == "slip"][0]
    after = rec.wrench[rec.wrench["t_s"] >= t_slip + 0.2][["fx", "fy", "fz"]].to_numpy()
    assert post_slip_force_n(path) == float(np.median(np.linalg.norm(after, axis=1)))
    assert math.isnan(post_slip_force_n(run / "mcap" / "informed-s1-t0.mcap"))  # no slip event


# --- bounded summaries --------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_count_median_is_numpys_median_while_values_are_few(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 300, 10_001 + seed) * 0.002  # gaps of a recording: few distinct values
    med = CountMedian()
    for part in np.array_split(x, 7):
        med.add(part)
    assert med.median() == float(np.median(x)) and med.bits == 0


def test_count_median_of_many_distinct_values_is_rounded_down_by_its_dropped_bits() -> None:
    x = np.random.default_rng(1).lognormal(0.0, 1.0, 20_000)
    med = CountMedian(cap=256)
    for part in np.array_split(x, 13):
        med.add(part)
    assert med.counts.size <= 256 and med.n == x.size
    true = float(np.median(x))
    # Dropping b mantissa bits rounds toward zero by less than 2**-(52 - b) of the value.
    assert true * (1 - 2.0 ** -(52 - med.bits)) <= med.median() <= true
    assert math.isnan((m := CountMedian(), m.add(np.array([1.0, np.nan])), m.median())[2])


@pytest.mark.parametrize("seed", range(3))
def test_envelope_keeps_every_extreme_in_at_most_its_buckets(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, cap = 10_000, 64
    t = np.cumsum(rng.uniform(0.001, 0.003, n))
    v = rng.normal(0.0, 1.0, (n, 2)) * np.array([1.0, 100.0])
    env = Envelope(2, cap=cap)
    for lo, hi in zip(
        *(lambda c: (c[:-1], c[1:]))(np.r_[0, np.sort(rng.choice(n, 40, False)), n]), strict=True
    ):
        env.add(t[lo:hi], v[lo:hi])
    assert len(env.t_first) <= cap and env.width & (env.width - 1) == 0 and env.n == n
    for b in range(len(env.t_first)):  # each bucket is the min and max of its samples
        seg = slice(b * env.width, min(n, (b + 1) * env.width))
        np.testing.assert_array_equal(env.lo[b], v[seg].min(axis=0))
        np.testing.assert_array_equal(env.hi[b], v[seg].max(axis=0))
        assert (env.t_first[b], env.t_last[b]) == (t[seg][0], t[seg][-1])
    tp, vp = env.points()
    assert len(tp) <= 2 * cap and vp.max(axis=0).tolist() == v.max(axis=0).tolist()
    assert vp.min(axis=0).tolist() == v.min(axis=0).tolist()


def test_envelope_and_thinned_path_of_a_short_trace_are_the_trace() -> None:
    t = np.arange(100) * 0.01
    v = np.column_stack([np.sin(t), np.cos(t), t])
    env, thin = Envelope(3, cap=100), Thinned(3, cap=100)
    env.add(t[:30], v[:30])
    env.add(t[30:], v[30:])
    thin.add(v[:55])
    thin.add(v[55:])
    tp, vp = env.points()
    np.testing.assert_array_equal(tp, t)
    np.testing.assert_array_equal(vp, v)
    np.testing.assert_array_equal(thin.points(), v)


def test_thinned_path_is_evenly_spaced_with_both_ends() -> None:
    p = np.arange(3 * 1001, dtype=float).reshape(1001, 3)
    thin = Thinned(3, cap=64)
    for part in np.array_split(p, 9):
        thin.add(part)
    pts = thin.points()
    assert len(pts) <= 65 and pts[0].tolist() == p[0].tolist() and pts[-1].tolist() == p[-1].tolist()
    np.testing.assert_array_equal(pts[:-1], p[:: thin.stride])


def _peak_traced(batches: int) -> int:
    """Peak traced memory [bytes] of the force and path reductions (with their traces) over ``batches``
    batches of 16,384 samples at 500 Hz, each batch made and dropped in turn."""
    forces, path = ForceStats(40.0, "per_axis", trace=True), PathStats(trace=True)
    rng = np.random.default_rng(0)
    tracemalloc.start()
    try:
        for k in range(batches):
            i = np.arange(k * 16_384, (k + 1) * 16_384)
            t = i / 500.0
            df = pd.DataFrame({"t_s": t, "fx": 50 * np.sin(t), "fy": rng.normal(0, 5, i.size), "fz": 0.0})
            forces.add(df)
            path.add_points(np.column_stack([np.sin(t), np.cos(t), t]))
            del df
        forces.result(), path.result("grasp")
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_reduction_memory_does_not_grow_with_the_samples() -> None:
    """10x the samples (0.33 -> 3.3 million, both past the trace's 65,536 buckets): the peak grows by less
    than 1 MiB; a full table of the 3 million extra samples would take ~110 MiB (4 doubles each)."""
    small, large = _peak_traced(20), _peak_traced(200)
    assert large - small < 2**20, f"{small / 2**20:.1f} -> {large / 2**20:.1f} MiB"
