"""Adversarial report inputs and robot bags (issue 10, item 4): the report never guesses silently.

Several wrench topics, tool-pose-only bags, --out inside or above the input, unreadable and zero-byte bags,
damaged or duplicated rows, LaTeX special characters. Each case asserts the exit code and the message, or
the number the report derived.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from bad_input_helpers import assert_one_line, invoke, lines_of
from mcap_ros2.writer import Writer as Ros2Writer
from test_report import _make_run

from branchbench.io.msgdefs import msgdef
from branchbench.io.topics import (
    GRASP_POSE_TOPIC,
    JOINT_STATE_TYPE,
    JOINT_STATES_TOPIC,
    POSE_TYPE,
    TOOL_POSE_TOPIC,
    WRENCH_TOPIC,
    WRENCH_TYPE,
)
from branchbench.report import paper_data
from branchbench.report.table_i import _TEX, _tex_escape

GOAL = np.array(paper_data.PAPER_GOAL_M)
START_1 = np.array(paper_data.TABLE_I[0].xyz_m)
Q_DOWN = np.array([0.0, 0.70710678, 0.0, 0.70710678])  # tool0 z axis along base +x


def _hdr(t: float, frame: str) -> dict:
    sec = int(t)
    return {"stamp": {"sec": sec, "nanosec": int(round((t - sec) * 1e9))}, "frame_id": frame}


def write_bag(
    path: Path,
    wrenches: dict[str, float],
    pose_topic: str | None = GRASP_POSE_TOPIC,
    end: np.ndarray = GOAL,
    n: int = 50,
) -> Path:
    """A bag like a real robot's: per wrench topic a force rising to ``peak`` N on x, and a straight
    path from start 1 to ``end`` on ``pose_topic`` (PoseStamped, tool0 pointing along +x)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0.0, 2.0, n)
    p = START_1 + (t / t[-1])[:, None] * (end - START_1)
    with path.open("wb") as f, Ros2Writer(f) as w:
        ws = w.register_msgdef(WRENCH_TYPE, msgdef(WRENCH_TYPE))
        ps = w.register_msgdef(POSE_TYPE, msgdef(POSE_TYPE))
        for i, ti in enumerate(t):
            ns = int(round(ti * 1e9))
            for topic, peak in wrenches.items():
                force = {"x": peak * ti / t[-1], "y": 0.0, "z": 0.0}
                msg = {
                    "header": _hdr(ti, "tool0"),
                    "wrench": {"force": force, "torque": {"x": 0, "y": 0, "z": 0}},
                }
                w.write_message(topic, ws, msg, log_time=ns)
            if pose_topic:
                pose = {
                    "position": dict(zip("xyz", map(float, p[i]), strict=True)),
                    "orientation": dict(zip("xyzw", map(float, Q_DOWN), strict=True)),
                }
                w.write_message(pose_topic, ps, {"header": _hdr(ti, "base_link"), "pose": pose}, log_time=ns)
    return path


def derived(out: Path) -> pd.DataFrame:
    return pd.read_csv(out / "trials_derived.csv", keep_default_na=False)


def warnings_of(res) -> list[str]:
    return [ln for ln in lines_of(res.output) if ln.startswith("branchbench: warning:")]


# --- bags -------------------------------------------------------------------------------------------


def test_unreadable_bags_are_skipped_and_counted(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "good-1.mcap", {WRENCH_TOPIC: 30.0})
    write_bag(bags / "good-2.mcap", {WRENCH_TOPIC: 35.0})
    (bags / "empty.mcap").write_bytes(b"")
    (bags / "notes.mcap").write_text("this is not a bag\n")
    (bags / "cut.mcap").write_bytes(b"\x89MCAP0\r\n")  # a writer killed right after the magic
    res = invoke("report", bags, "--variant", "force-aware")
    assert res.exit_code == 0, res.output
    (warning,) = warnings_of(res)
    assert "skipped 3 of 5 bags" in warning
    for needle in ("empty.mcap (zero bytes)", "notes.mcap (not an MCAP file)", "cut.mcap (no wrench"):
        assert needle in warning
    assert "report of 2 trials" in res.output and len(derived(bags / "report")) == 2
    assert "skipped 3 of 5 bags" in (bags / "report" / "summary.md").read_text()


def test_no_readable_bag_is_one_line(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    bags.mkdir()
    (bags / "a.mcap").write_bytes(b"")
    (bags / "b.mcap").write_bytes(b"garbage")
    assert_one_line(invoke("report", bags), 2, "no readable MCAP bag: 2 skipped")


def test_two_wrench_topics_without_a_choice_are_refused(tmp_path: Path) -> None:
    """Raw and filtered wrench topics: the old reader read neither and reported '0/1 within +-40 N'."""
    bags = tmp_path / "bags"
    write_bag(bags / "robot.mcap", {"/ft/raw": 80.0, "/ft/filtered": 30.0})
    assert_one_line(
        invoke("report", bags), 2, "2 WrenchStamped topics (/ft/filtered, /ft/raw)", "--wrench-topic"
    )
    assert not (bags / "report" / "table.md").exists()


@pytest.mark.parametrize("topic, peak", [("/ft/filtered", 30.0), ("/ft/raw", 80.0)])
def test_wrench_topic_flag_chooses_and_says_so(tmp_path: Path, topic: str, peak: float) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "robot.mcap", {"/ft/raw": 80.0, "/ft/filtered": 30.0})
    res = invoke("report", bags, "--wrench-topic", topic, "--variant", "force-aware")
    assert res.exit_code == 0, res.output
    assert f"note: Force read from {topic} in 1 of 1 bags." in res.output
    row = derived(bags / "report").iloc[0]
    assert row["wrench_topic"] == topic
    assert row["peak_fx_n"] == pytest.approx(peak, abs=1e-9)  # the ramp ends exactly at its peak


def test_the_default_wrench_topic_wins_over_others(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "robot.mcap", {WRENCH_TOPIC: 25.0, "/ft/raw": 90.0})
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    assert f"Force read from {WRENCH_TOPIC}" in res.output
    assert derived(bags / "report").iloc[0]["peak_fx_n"] == pytest.approx(25.0, abs=1e-9)


def test_a_chosen_topic_missing_from_a_bag_is_a_warning(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "robot.mcap", {WRENCH_TOPIC: 25.0})
    res = invoke("report", bags, "--wrench-topic", "/nope")
    assert res.exit_code == 0, res.output
    (warning,) = warnings_of(res)
    assert "1 of 1 bags cannot be judged" in warning and "no force (no WrenchStamped messages)" in warning
    row = derived(bags / "report").iloc[0]
    assert row["peak_fx_n"] == "" and row["outcome"] == "unjudged"  # empty, not a silent 0 N


def test_tool_pose_only_bag_gets_the_grasp_offset(tmp_path: Path) -> None:
    """tool0 ends 0.15 m (the grasp offset) behind the goal along its z axis (+x): the grasp point is at the
    goal, a success. Judged without the offset it was 0.15 m off, a failure."""
    bags = tmp_path / "bags"
    offset = 0.15
    write_bag(bags / "robot.mcap", {WRENCH_TOPIC: 20.0}, TOOL_POSE_TOPIC, GOAL - [offset, 0.0, 0.0])
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    row = derived(bags / "report").iloc[0]
    assert row["pose_topic"] == "tool"
    # Quaternion Q_DOWN is given to 8 digits: its z axis is +x within 1e-8, so 0.15 m lands within 2e-9 m.
    assert row["goal_offset_m"] == pytest.approx(0.0, abs=1e-8)
    assert row["outcome"] == "success"
    assert "plus 0.15 m along tool0 z" in res.output


@pytest.mark.parametrize("where", ["same", "inside", "above"])
def test_out_inside_or_above_the_input(tmp_path: Path, where: str) -> None:
    """`report BAGS --out BAGS` used to find nothing."""
    bags = tmp_path / "bags"
    write_bag(bags / "robot" / "a.mcap", {WRENCH_TOPIC: 20.0})
    write_bag(bags / "robot" / "b.mcap", {WRENCH_TOPIC: 30.0})
    run_dir, out = {
        "same": (bags, bags),
        "inside": (bags, bags / "deep" / "report"),
        "above": (bags / "robot", bags),
    }[where]
    res = invoke("report", run_dir, "--out", out)
    assert res.exit_code == 0, res.output
    assert "report of 2 trials (from mcap)" in res.output
    assert len(derived(out)) == 2 and (out / "table.tex").is_file()
    again = invoke("report", run_dir, "--out", out)  # the report's own outputs are not read as inputs
    assert again.exit_code == 0 and "report of 2 trials" in again.output


def test_two_bags_claiming_the_same_trial_are_refused(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "day1" / "informed-s1-t1.mcap", {WRENCH_TOPIC: 20.0})
    write_bag(bags / "copy" / "informed-s1-t1.mcap", {WRENCH_TOPIC: 20.0})
    assert_one_line(invoke("report", bags), 2, "trial informed-s1-t1 is in 2 bags", "copy", "day1")


def test_latex_is_fully_escaped(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "robot.mcap", {WRENCH_TOPIC: 20.0})
    name = r"my_var & {50%} #1 $x$ ~^\ <|>"
    res = invoke("report", bags, "--variant", name)
    assert res.exit_code == 0, res.output
    tex = (bags / "report" / "table.tex").read_text()
    assert _tex_escape(name) in tex
    line = next(ln for ln in tex.splitlines() if "my" in ln and "var" in ln)
    cell = line[line.index("my") :]
    # Remove every escape sequence the escaper emits: no LaTeX special character may remain raw.
    for seq in sorted(set(_TEX.values()), key=len, reverse=True):
        cell = cell.replace(seq, "")
    cell = re.sub(r"\}+ \\\\ \\hline$", "", cell)  # the cell's own closing braces and row end
    assert not set(cell) & set("\\{}$&#^_~%<>|"), cell


def test_escaper_round_trips_every_special_character() -> None:
    text = " ".join(_TEX) + " plain text 123"  # spaced: "--" and "---" are dashes of two lengths
    out = _tex_escape(text)
    back = out
    for ch, seq in sorted(_TEX.items(), key=lambda kv: len(kv[1]), reverse=True):
        back = back.replace(seq, f"\0{ord(ch)}\0")
    back = re.sub("\0(\\d+)\0", lambda m: chr(int(m.group(1))), back)
    assert back == text


# --- trials.csv -------------------------------------------------------------------------------------


@pytest.fixture
def run(tmp_path: Path) -> Path:
    return _make_run(tmp_path / "run", starts=(1,), trials=2)


def _edit_csv(run: Path, fn) -> None:
    lines = (run / "trials.csv").read_text().splitlines(keepends=True)
    (run / "trials.csv").write_text("".join(fn(lines)))


def _set(line: str, header: str, column: str, value: str) -> str:
    cols = header.strip().split(",")
    cells = line.rstrip("\n").split(",")
    cells[cols.index(column)] = value
    return ",".join(cells) + "\n"


CSV_CASES = {
    "duplicated-row": (
        lambda ls: [*ls, ls[2]],
        "line 8: trial baseline-s1-t1 also on line 3 (duplicated row)",
    ),
    "half-written-row": (
        lambda ls: [*ls, ls[2][:25] + "\n"],
        "line 8: 6 fields for 21 columns (a damaged row)",
    ),
    "unknown-outcome": (
        lambda ls: [ls[0], _set(ls[1], ls[0], "outcome", "exploded"), *ls[2:]],
        "unknown outcome",
    ),
    "text-in-number": (
        lambda ls: [ls[0], _set(ls[1], ls[0], "peak_fx_n", "lots"), *ls[2:]],
        "peak_fx_n is 'lots'",
    ),
    "bad-boolean": (
        lambda ls: [ls[0], _set(ls[1], ls[0], "success", "maybe"), *ls[2:]],
        "success is 'maybe'",
    ),
    "fractional-trial": (lambda ls: [ls[0], _set(ls[1], ls[0], "trial", "1.5"), *ls[2:]], "trial is '1.5'"),
    "empty-variant": (
        lambda ls: [ls[0], _set(ls[1], ls[0], "variant", ""), *ls[2:]],
        "line 2: empty variant",
    ),
    "repeated-column": (
        lambda ls: [ls[0].rstrip("\n") + ",slip\n", *(x.rstrip("\n") + ",0\n" for x in ls[1:])],
        "'slip' appears twice",
    ),
}


@pytest.mark.parametrize("edit, needle", CSV_CASES.values(), ids=CSV_CASES.keys())
def test_damaged_trials_table(run: Path, edit, needle: str) -> None:
    _edit_csv(run, edit)
    assert_one_line(invoke("report", run), 2, str(run / "trials.csv"), needle)
    assert not (run / "report" / "table.md").exists()


def test_trials_table_not_utf8(run: Path) -> None:
    (run / "trials.csv").write_bytes(b"variant,start\n\xff\xfe,1\n")
    assert_one_line(invoke("report", run), 2, "not UTF-8")


def test_zero_byte_log_of_a_row_is_skipped_with_a_warning(run: Path) -> None:
    (run / "mcap" / "informed-s1-t0.mcap").write_bytes(b"")
    (run / "mcap" / "baseline-s1-t1.mcap").write_text("not an mcap")
    res = invoke("report", run)
    assert res.exit_code == 0, res.output
    (warning,) = warnings_of(res)
    assert "skipped 2 unreadable MCAP log(s)" in warning
    assert (
        "informed-s1-t0.mcap (zero bytes)" in warning and "baseline-s1-t1.mcap (not an MCAP file)" in warning
    )
    assert "report of 6 trials" in res.output  # the rows stay; only their figures lose the trace


def test_damaged_run_json(run: Path) -> None:
    (run / "run.json").write_text('{"config": {"campaign": ')
    assert_one_line(invoke("report", run), 2, "run.json: cannot read run record")


def test_run_dir_is_a_file(tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_text("x")
    assert_one_line(invoke("report", f), 2, "run directory not found")


# --- issue 17: non-finite forces, bags that cannot be judged, damage named, bounded memory -------------


def write_force_bag(
    path: Path,
    forces: np.ndarray,
    pose_topic: str | None = GRASP_POSE_TOPIC,
    joint_names: tuple[str, ...] = (),
    compression: str = "zstd",
) -> Path:
    """A bag with the wrench samples ``forces`` (n, 3) [N] over 2 s on /wrench, a straight path from start 1
    to the goal on ``pose_topic``, and (``joint_names``) joint states of those joints."""
    from mcap.writer import CompressionType

    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(forces)
    t = np.linspace(0.0, 2.0, n)
    p = START_1 + (t / t[-1])[:, None] * (GOAL - START_1)
    comp = CompressionType.NONE if compression == "none" else CompressionType.ZSTD
    with path.open("wb") as f, Ros2Writer(f, compression=comp) as w:
        ws = w.register_msgdef(WRENCH_TYPE, msgdef(WRENCH_TYPE))
        ps = w.register_msgdef(POSE_TYPE, msgdef(POSE_TYPE))
        js = w.register_msgdef(JOINT_STATE_TYPE, msgdef(JOINT_STATE_TYPE))
        for i, ti in enumerate(t):
            ns = int(round(ti * 1e9))
            force = dict(zip("xyz", map(float, forces[i]), strict=True))
            msg = {
                "header": _hdr(ti, "tool0"),
                "wrench": {"force": force, "torque": {"x": 0, "y": 0, "z": 0}},
            }
            w.write_message(WRENCH_TOPIC, ws, msg, log_time=ns)
            if pose_topic:
                pose = {
                    "position": dict(zip("xyz", map(float, p[i]), strict=True)),
                    "orientation": dict(zip("xyzw", map(float, Q_DOWN), strict=True)),
                }
                w.write_message(pose_topic, ps, {"header": _hdr(ti, "base_link"), "pose": pose}, log_time=ns)
            if joint_names:
                q = [0.1 * ti] * len(joint_names)
                msg = {
                    "header": _hdr(ti, ""),
                    "name": list(joint_names),
                    "position": q,
                    "velocity": q,
                    "effort": q,
                }
                w.write_message(JOINT_STATES_TOPIC, js, msg, log_time=ns)
    return path


def ramp(peak: float = 30.0, n: int = 50) -> np.ndarray:
    f = np.zeros((n, 3))
    f[:, 0] = np.linspace(0.0, peak, n)
    return f


def summary_of(bags: Path) -> str:
    return (bags / "report" / "summary.md").read_text()


def test_one_nan_force_sample_is_unjudged_not_within_the_bound(tmp_path: Path) -> None:
    """One NaN emptied the peak, and the summary still counted the trial 'within +-40 N'."""
    bags = tmp_path / "bags"
    f = ramp(30.0)
    f[10, 1] = np.nan
    write_force_bag(bags / "force-aware-s1-t0.mcap", f)
    write_force_bag(bags / "force-aware-s1-t1.mcap", ramp(30.0))
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    rows = derived(bags / "report").set_index("trial")
    assert rows.at[0, "outcome"] == "unjudged" and rows.at[1, "outcome"] == "success"
    assert "1 of 50 force samples are NaN, Inf" in rows.at[0, "unjudged_reason"]
    assert rows.at[0, "unreadable_force_samples"] == 1
    text = summary_of(bags)
    assert "1/1 force-aware trials stayed within ±40 N" in text
    assert "Judged on 1 of 2 force-aware trials: 1 left out" in text
    assert "force-aware: 2 trials, 1 successes, 1 unjudged" in text
    assert "unreadable force samples (NaN, Inf or implausible): 1 in 1 of 2 bags" in text
    (warning,) = warnings_of(res)
    assert "1 of 2 bags cannot be judged" in warning and "force-aware-s1-t0.mcap" in warning


def test_all_nan_forces_are_not_a_disagreeing_claim(tmp_path: Path) -> None:
    """All-NaN forces turned the claim into 'disagrees' with no warning."""
    bags = tmp_path / "bags"
    write_force_bag(bags / "force-aware-s1-t0.mcap", np.full((50, 3), np.nan))
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    assert "1 of 1 bags cannot be judged" in warnings_of(res)[0]
    text = summary_of(bags)
    assert "## force_aware_within_40: not tested" in text and "none of the 1 force-aware trials can" in text
    assert "disagrees" not in text.split("## force_aware_within_40")[1].split("##")[0]


@pytest.mark.parametrize("spike", [np.inf, 1e300], ids=["inf", "1e300"])
def test_one_absurd_force_sample_is_not_a_slip(tmp_path: Path, spike: float) -> None:
    """One Inf or 1e300 sample turned a success into a slip; with Inf the report also stopped with exit 1."""
    bags = tmp_path / "bags"
    f = ramp(30.0)
    f[-5, 0] = spike
    write_force_bag(bags / "force-aware-s1-t0.mcap", f)
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    row = derived(bags / "report").iloc[0]
    assert row["outcome"] == "unjudged" and str(row["slip"]) == "False"
    assert row["peak_fx_n"] == pytest.approx(30.0, rel=1e-9)  # the readable samples' peak


def test_a_force_topic_that_cannot_be_decoded_is_not_read_from(tmp_path: Path) -> None:
    """It was still noted as 'Force read from /wrench'."""
    bags = tmp_path / "bags"
    bad = bags / "force-aware-s1-t0.mcap"
    bad.parent.mkdir(parents=True)
    with bad.open("wb") as f, Ros2Writer(f) as w:
        ws = w.register_msgdef(WRENCH_TYPE, "string only\n")  # a WrenchStamped by name only
        ps = w.register_msgdef(POSE_TYPE, msgdef(POSE_TYPE))
        for i in range(5):
            w.write_message(WRENCH_TOPIC, ws, {"only": "x"}, log_time=i)
            pose = {"position": dict(zip("xyz", map(float, GOAL), strict=True)), "orientation": {"w": 1.0}}
            w.write_message(GRASP_POSE_TOPIC, ps, {"header": _hdr(i, "base_link"), "pose": pose}, log_time=i)
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    assert "Force read from" not in res.output
    row = derived(bags / "report").iloc[0]
    assert (
        row["outcome"] == "unjudged"
        and "none of the 5 force messages could be decoded" in row["unjudged_reason"]
    )


@pytest.mark.parametrize(
    "what, kwargs, reason",
    [
        ("no-pose", {"pose_topic": None}, "no pose (/grasp_pose, /tool_pose or /joint_states)"),
        (
            "bad-joint-states",
            {"pose_topic": None, "joint_names": ("a", "b")},
            "no readable joint states of the arm's six joints",
        ),
    ],
)
def test_a_bag_without_what_the_outcome_needs_is_unjudged(
    tmp_path: Path, what: str, kwargs, reason: str
) -> None:
    """No pose, or bad joint states, gave outcome 'failure', an empty goal offset and no note."""
    bags = tmp_path / "bags"
    write_force_bag(bags / "force-aware-s1-t0.mcap", ramp(30.0), **kwargs)
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    row = derived(bags / "report").iloc[0]
    assert row["outcome"] == "unjudged" and reason in row["unjudged_reason"]
    assert reason in warnings_of(res)[0]
    assert "Judged on 0" not in summary_of(bags) and "none of the 1 force-aware trials" in summary_of(bags)


def test_a_crc_error_is_called_a_crc_error(tmp_path: Path) -> None:
    """A CRC or decompression error was called 'truncated'."""
    bags = tmp_path / "bags"
    write_force_bag(bags / "good.mcap", ramp(30.0))
    f = ramp(30.0)
    f[3, 2] = 12345.5
    bad = write_force_bag(bags / "bad.mcap", f, compression="none")
    data = bytearray(bad.read_bytes())
    at = data.index(struct.pack("<d", 12345.5))
    data[at : at + 8] = struct.pack("<d", 1.5)
    bad.write_bytes(bytes(data))
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    (warning,) = warnings_of(res)
    assert (
        "bad.mcap (no wrench, pose, joint-state or event messages (CRC mismatch in the chunk at byte"
        in warning
    )


def test_20000_force_topics_give_a_short_message(tmp_path: Path) -> None:
    """The one-line error listed all 20,000 topics: 329 KB."""
    bags = tmp_path / "bags"
    write_bag(bags / "robot.mcap", {f"/ft/{i:05d}": 1.0 for i in range(20_000)}, n=2)
    res = invoke("report", bags)
    assert_one_line(res, 2, "20000 WrenchStamped topics (/ft/00000, ", "and 19995 more", "--wrench-topic")
    assert len(res.output) < 400


def test_reading_a_large_bag_holds_no_copy_of_it(tmp_path: Path) -> None:
    """report held the whole file: 2.3 GB resident for a 2 GB sparse file. A bag with a 300 MB attachment
    (sparse on disk) before its messages is read in memory that does not depend on the attachment."""
    import tracemalloc

    from branchbench.io.log_reader import read_log

    bag = write_force_bag(tmp_path / "big.mcap", ramp(30.0))
    head = bag.read_bytes()
    magic, rest = head[:8], head[8:]
    n_att = 300 * 2**20
    with bag.open("wb") as f:  # magic, a sparse attachment record (opcode 0x09), then the original records
        f.write(magic + struct.pack("<BQ", 0x09, n_att))
        f.seek(n_att, 1)
        f.write(rest)
    tracemalloc.start()
    try:
        rec = read_log(bag)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert rec.wrench["fx"].tolist() == pytest.approx(ramp(30.0)[:, 0].tolist()) and not rec.damage
    assert peak < 32 * 2**20, f"{peak / 2**20:.0f} MiB for a 300 MiB attachment"


def test_a_byte_order_mark_in_trials_csv_is_accepted(run: Path) -> None:
    """Excel's UTF-8 byte-order mark gave 'missing columns: variant'."""
    (run / "trials.csv").write_bytes(b"\xef\xbb\xbf" + (run / "trials.csv").read_bytes())
    res = invoke("report", run)
    assert res.exit_code == 0, res.output
    assert "report of 6 trials" in res.output


def test_nan_and_inf_in_trials_csv_are_counted_and_left_out(run: Path) -> None:
    def edit(ls: list[str]) -> list[str]:
        rows = [i for i, ln in enumerate(ls) if ln.startswith("force-aware,")]
        ls[rows[0]] = _set(ls[rows[0]], ls[0], "peak_fx_n", "inf")
        ls[rows[0]] = _set(ls[rows[0]], ls[0], "peak_force_norm_n", "inf")
        ls[rows[1]] = _set(ls[rows[1]], ls[0], "peak_fy_n", "nan")
        return ls

    _edit_csv(run, edit)
    res = invoke("report", run)
    assert res.exit_code == 0, res.output
    (warning,) = warnings_of(res)
    assert (
        "trials.csv holds 3 NaN or Inf values (peak_force_norm_n: 1, peak_fx_n: 1, peak_fy_n: 1)" in warning
    )
    text = (run / "report" / "summary.md").read_text()
    assert "- NaN or Inf values in the trials table: 3" in text
    assert "none of the 2 force-aware trials can be judged" in text


def test_a_long_list_of_skipped_bags_is_capped(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(bags / "good.mcap", {WRENCH_TOPIC: 30.0})
    for i in range(20):
        (bags / f"junk-{i:02d}.mcap").write_text("not a bag\n")
    res = invoke("report", bags)
    assert res.exit_code == 0, res.output
    (warning,) = warnings_of(res)
    assert "skipped 20 of 21 bags" in warning and "junk-04.mcap" in warning and "and 15 more" in warning
    assert "junk-05.mcap" not in warning
