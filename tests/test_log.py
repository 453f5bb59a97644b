"""Tests for the MCAP trial log (branchbench.log): ROS 2 compatibility, round trip, crash safety."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from branchbench import log
from branchbench.errors import InputFileError
from branchbench.kinematics import ARM_JOINTS

JOINTS = list(ARM_JOINTS)


@pytest.fixture(scope="module")
def encoders():
    """mcap-ros2-support's own CDR encoders for our message definitions (the reference)."""
    return {t: serialize_dynamic(t, text)[t] for t, text in log.MSGDEFS.items()}


def _hdr(sec: int, nsec: int, frame: str) -> dict:
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}


def _pose(p, q) -> dict:
    return {
        "position": dict(zip("xyz", map(float, p), strict=True)),
        "orientation": dict(zip("xyzw", map(float, q), strict=True)),
    }


def _messages_by_topic(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(decoded)
    return out


def _trial(rng: np.random.Generator, n: int = 300):
    t = np.arange(n) * 0.01 + 0.5
    return dict(
        t=t,
        f=rng.normal(0, 30, (n, 3)),
        tq=rng.normal(0, 3, (n, 3)),
        p=rng.uniform(-1, 1, (n, 3)),
        q=rng.normal(size=(n, 4)),
        j=rng.normal(size=(n, 6)),
    )


def _write_trial(path: Path, d: dict, **kw) -> None:
    with log.TrialLog(path, **kw) as lg:
        lg.write_event(0.5, log.EVENT_SETTLED)
        lg.write_path(log.PLAN_TOPIC, 0.5, d["p"][:20], d["q"][:20], "base_link")
        lg.write_wrenches(d["t"], d["f"], d["tq"], "ft300_sensor")
        lg.write_poses(log.TOOL_POSE_TOPIC, d["t"], d["p"], d["q"], "base_link")
        lg.write_poses(log.GRASP_POSE_TOPIC, d["t"], d["p"] + 0.1, d["q"], "base_link")
        lg.write_joint_states(d["t"], JOINTS, d["j"], d["j"] * 2, d["j"] * 3)
        lg.write_event(1.0, log.event_replan(1))
        lg.write_path(log.PLAN_TOPIC, 1.0, d["p"][20:50], d["q"][20:50], "base_link")
        lg.write_event(3.0, log.event_outcome("success"))
        lg.write_metadata("trial", {"variant": "force-aware", "start": 1})


# --- encoding ----------------------------------------------------------------------------------------------


def test_bytes_equal_mcap_ros2_encoder(encoders) -> None:
    """Our vectorized CDR equals the reference encoder byte for byte, for every type we write."""
    rng = np.random.default_rng(1)
    t = np.array([0.0, 0.123456789, 12.5, 399.999])
    _, sec, nsec = log._stamps(t)
    f, tq, p, q, j = (rng.normal(size=(4, k)) for k in (3, 3, 3, 4, 6))
    for frame in ("", "a", "tool0", "ft300_sensor_frame"):  # string lengths shift the alignment padding
        w = log._fill(log._stamped_template(frame, 6), sec, nsec, [np.hstack([f, tq])])
        ps = log._fill(log._stamped_template(frame, 7), sec, nsec, [np.hstack([p, q])])
        js = log._fill(log._joint_template(frame, JOINTS, (6, 6, 0)), sec, nsec, [j, j, np.zeros((4, 0))])
        for i in range(4):
            h = _hdr(int(sec[i]), int(nsec[i]), frame)
            ref = encoders[log.WRENCH_TYPE](
                {
                    "header": h,
                    "wrench": {
                        "force": dict(zip("xyz", f[i].tolist(), strict=True)),
                        "torque": dict(zip("xyz", tq[i].tolist(), strict=True)),
                    },
                }
            )
            assert w[i].tobytes() == ref
            assert ps[i].tobytes() == encoders[log.POSE_TYPE]({"header": h, "pose": _pose(p[i], q[i])})
            ref = encoders[log.JOINT_STATE_TYPE](
                {
                    "header": h,
                    "name": JOINTS,
                    "position": j[i].tolist(),
                    "velocity": j[i].tolist(),
                    "effort": [],
                }
            )
            assert js[i].tobytes() == ref
        path_ref = encoders[log.PATH_TYPE](
            {
                "header": _hdr(3, 7, frame),
                "poses": [{"header": _hdr(3, 7, frame), "pose": _pose(p[i], q[i])} for i in range(4)],
            }
        )
        assert log._encode_path(3, 7, frame, p, q) == path_ref
        assert log._encode_string(frame + " événement") == encoders[log.STRING_TYPE](
            {"data": frame + " événement"}
        )


def test_msgdefs_are_complete_ros2_definitions() -> None:
    text = log.msgdef(log.PATH_TYPE)
    for dep in (
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/PoseStamped",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
    ):
        assert f"MSG: {dep}\n" in text
    assert text.count("=" * 80) == 6


# --- round trip ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip(tmp_path: Path, compression: str) -> None:
    d = _trial(np.random.default_rng(0))
    path = tmp_path / "trial.mcap"
    _write_trial(path, d, compression=compression)
    rec = log.read_log(path)
    assert not rec.truncated and rec.skipped_messages == 0
    assert list(rec.wrench.columns) == list(log.WRENCH_COLUMNS)
    # Doubles are stored bit-exact; stamps go through integer nanoseconds: error <= 0.5 ns + float rounding.
    np.testing.assert_allclose(rec.wrench["t_s"], d["t"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rec.wrench[["fx", "fy", "fz"]], d["f"])
    np.testing.assert_array_equal(rec.wrench[["tx", "ty", "tz"]], d["tq"])
    assert set(rec.wrench["frame_id"]) == {"ft300_sensor"}
    np.testing.assert_array_equal(rec.tool_pose[["x", "y", "z"]], d["p"])
    np.testing.assert_array_equal(rec.grasp_pose[["qx", "qy", "qz", "qw"]], d["q"])
    np.testing.assert_array_equal(rec.grasp_pose[["x", "y", "z"]], d["p"] + 0.1)
    np.testing.assert_array_equal(rec.joint_states[[f"qd_{n}" for n in JOINTS]], d["j"] * 2)
    np.testing.assert_array_equal(rec.joint_states[[f"effort_{n}" for n in JOINTS]], d["j"] * 3)
    assert [t for t, _ in rec.paths] == [0.5, 1.0]
    np.testing.assert_array_equal(rec.paths[1][1][["x", "y", "z"]], d["p"][20:50])
    assert list(rec.events["text"]) == ["settled", "replan 1", "outcome: success"]
    assert [e.kind for _, e in rec.parsed_events()] == ["settled", "replan", "outcome"]
    assert rec.metadata == {"trial": {"variant": "force-aware", "start": "1"}}
    assert rec.topics == log.TOPIC_TYPES
    assert rec.start_time_s == pytest.approx(0.5, abs=1e-12)  # first wrench stamp, exact in ns


def test_file_opens_in_standard_ros2_reader(tmp_path: Path) -> None:
    """mcap + mcap-ros2-support (what Foxglove and ros2 bag use, in Python) read our file like a bag."""
    d = _trial(np.random.default_rng(2), n=50)
    path = tmp_path / "trial.mcap"
    _write_trial(path, d)
    with path.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert {s.name for s in summary.schemas.values()} == set(log.MSGDEFS)
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert summary.statistics.message_count == 4 * 50 + 2 + 3
    msgs = _messages_by_topic(path)
    w = msgs[log.WRENCH_TOPIC][7]
    assert (w.header.stamp.sec, w.header.stamp.nanosec) == (0, 570_000_000)
    assert w.wrench.force.y == d["f"][7, 1] and w.header.frame_id == "ft300_sensor"
    js = msgs[log.JOINT_STATES_TOPIC][3]
    assert list(js.name) == JOINTS and list(js.velocity) == (d["j"][3] * 2).tolist()
    assert len(msgs[log.PLAN_TOPIC][1].poses) == 30
    assert msgs[log.EVENTS_TOPIC][1].data == "replan 1"


def test_optional_joint_arrays_and_single_writes(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with log.TrialLog(path, compression="none") as lg:
        lg.write_joint_states(np.array([0.0, 0.1]), JOINTS, np.ones((2, 6)))
        lg.write_wrench(0.2, [1.0, 2.0, 3.0], [0.1, 0.2, 0.3], "s")
        lg.write_pose(log.GRASP_POSE_TOPIC, 0.2, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0], "base_link")
    rec = log.read_log(path)
    assert rec.joint_states[f"q_{JOINTS[0]}"].tolist() == [1.0, 1.0]
    assert rec.joint_states[f"qd_{JOINTS[0]}"].isna().all()  # absent velocity -> NaN, not 0
    assert rec.wrench["fz"].tolist() == [3.0] and rec.grasp_pose["qw"].tolist() == [1.0]
    assert rec.tool_pose.empty and list(rec.tool_pose.columns) == list(log.POSE_COLUMNS)


def test_out_of_order_and_frame_changes(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with log.TrialLog(path) as lg:
        lg.write_wrenches(np.array([2.0, 3.0]), np.ones((2, 3)), np.zeros((2, 3)), "a")
        lg.write_wrenches(np.array([0.0, 1.0]), np.full((2, 3), 2.0), np.zeros((2, 3)), "b")  # same length
        lg.write_wrenches(np.array([1.5]), np.full((1, 3), 3.0), np.zeros((1, 3)), "long_frame")
    rec = log.read_log(path)
    assert rec.wrench["t_s"].tolist() == [0.0, 1.0, 1.5, 2.0, 3.0]
    assert rec.wrench["frame_id"].tolist() == ["b", "b", "long_frame", "a", "a"]
    assert rec.wrench["fx"].tolist() == [2.0, 2.0, 3.0, 1.0, 1.0]


def test_topic_filter(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    _write_trial(path, _trial(np.random.default_rng(3), n=20))
    rec = log.read_log(path, topics=[log.GRASP_POSE_TOPIC, log.EVENTS_TOPIC])
    assert len(rec.grasp_pose) == 20 and len(rec.events) == 3
    assert rec.wrench.empty and rec.tool_pose.empty and rec.paths == [] and rec.joint_states.empty


def test_input_validation(tmp_path: Path) -> None:
    with log.TrialLog(tmp_path / "t.mcap") as lg:
        with pytest.raises(ValueError, match="shape"):
            lg.write_wrenches(np.zeros(3), np.zeros((2, 3)), np.zeros((3, 3)), "s")
        with pytest.raises(ValueError, match=">= 0"):
            lg.write_event(-1.0, "x")
        lg.write_event(0.0, "x")
        with pytest.raises(ValueError, match="already carries"):
            lg.write_poses(log.EVENTS_TOPIC, np.zeros(1), np.zeros((1, 3)), np.zeros((1, 4)), "b")
    with pytest.raises(InputFileError, match="cannot write log"):
        log.TrialLog(tmp_path / "no" / "t.mcap")
    with pytest.raises(InputFileError, match="MCAP file not found"):
        log.read_log(tmp_path / "missing.mcap")
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(InputFileError, match="not an MCAP file"):
        log.read_log(tmp_path / "x.mcap")


@pytest.mark.parametrize(
    ("text", "kind", "value"),
    [
        ("slip", "slip", ""),
        (" Goal_Reached ", "goal_reached", ""),
        ("replan 12", "replan", "12"),
        ("plan 0", "plan", "0"),
        ("failure: servo stuck at waypoint 3", "failure", "servo stuck at waypoint 3"),
        ("Outcome: success", "outcome", "success"),
        ("something else", "other", "something else"),
    ],
)
def test_parse_event(text: str, kind: str, value: str) -> None:
    assert log.parse_event(text) == log.Event(kind, value)


def test_event_builders_round_trip() -> None:
    assert log.parse_event(log.event_failure("multi\nline  reason")) == log.Event(
        "failure", "multi line reason"
    )
    assert log.parse_event(log.event_outcome("no-plan")) == log.Event("outcome", "no-plan")
    assert log.parse_event(log.event_replan(3)) == log.Event("replan", "3")


# --- real-robot bags ---------------------------------------------------------------------------------------

# Definitions as rosbag2 stores them (comments, double spaces), to be sure we parse a real bag.
_REAL_WRENCH_DEF = """# A wrench with reference coordinate frame and timestamp
std_msgs/Header header
Wrench wrench

================================================================================
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id

================================================================================
MSG: builtin_interfaces/Time
# This message communicates ROS Time defined here:
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec

================================================================================
MSG: geometry_msgs/Wrench
# This represents force in free space, separated into
# its linear and angular parts.
Vector3  force
Vector3  torque

================================================================================
MSG: geometry_msgs/Vector3
# This represents a vector in free space.
float64 x
float64 y
float64 z
"""


def test_reads_bag_written_by_another_ros2_writer(tmp_path: Path) -> None:
    """A bag from mcap-ros2-support's writer with rosbag2-style definitions, the UR driver's joint order, wall
    clock stamps and the wrench on another topic name (found by its type)."""
    path = tmp_path / "real.mcap"
    t0 = 1_734_000_000
    ur_order = [
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
        "shoulder_pan_joint",
    ]
    with path.open("wb") as f, Ros2Writer(f) as w:
        ws = w.register_msgdef(log.WRENCH_TYPE, _REAL_WRENCH_DEF)
        js = w.register_msgdef(log.JOINT_STATE_TYPE, log.msgdef(log.JOINT_STATE_TYPE))
        for i in range(100):
            ns = t0 * 10**9 + i * 2_000_000
            h = _hdr(t0, i * 2_000_000, "tool0")
            w.write_message(
                "/ft300/wrench",
                ws,
                {
                    "header": h,
                    "wrench": {
                        "force": {"x": float(i), "y": 0.0, "z": -1.0},
                        "torque": {"x": 0.0, "y": 0.0, "z": 0.0},
                    },
                },
                log_time=ns,
            )
            w.write_message(
                "/joint_states",
                js,
                {"header": h, "name": ur_order, "position": [float(i)] * 6, "velocity": [], "effort": []},
                log_time=ns,
            )
    rec = log.read_log(path)
    assert len(rec.wrench) == 100 and rec.wrench["fx"].iloc[-1] == 99.0
    assert len(log.read_log(path, topics=[log.WRENCH_TOPIC]).wrench) == 100  # found by type with a filter too
    assert rec.start_time_s == pytest.approx(t0, abs=1e-6)  # float64 at 1.7e9 s: resolution 2.4e-7 s
    assert rec.joint_states["q_shoulder_pan_joint"].iloc[5] == 5.0
    assert rec.tool_pose.empty and rec.events.empty


def test_big_endian_messages_use_fallback_decoder(tmp_path: Path) -> None:
    """A big-endian CDR message (legal, rare) is decoded by mcap-ros2-support's generic decoder."""
    be = (
        b"\x00\x00\x00\x00"
        + struct.pack(">iII", 1, 5, 2)
        + b"s\x00"
        + b"\x00" * 2
        + struct.pack(">6d", *range(6))
    )
    path = tmp_path / "be.mcap"
    with path.open("wb") as f:
        from mcap.writer import Writer

        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(log.WRENCH_TYPE, "ros2msg", log.msgdef(log.WRENCH_TYPE).encode())
        cid = w.register_channel(log.WRENCH_TOPIC, "cdr", sid)
        w.add_message(cid, log_time=1, data=be, publish_time=1)
        w.add_message(cid, log_time=2, data=b"\x00\x01", publish_time=2)  # garbage: skipped, counted
        w.finish()
    rec = log.read_log(path)
    assert rec.wrench["fy"].tolist() == [1.0] and rec.wrench["frame_id"].tolist() == ["s"]
    assert rec.skipped_messages == 1


# --- crash safety -------------------------------------------------------------------------------------------


def test_truncated_files_read_up_to_the_cut(tmp_path: Path) -> None:
    d = _trial(np.random.default_rng(4), n=400)
    full = tmp_path / "full.mcap"
    _write_trial(full, d, chunk_size=2048)
    blob = full.read_bytes()
    n_prev = 0
    for cut in np.linspace(8, len(blob), 25).astype(int):
        part = tmp_path / "part.mcap"
        part.write_bytes(blob[:cut])
        rec = log.read_log(part)
        n = len(rec.wrench)
        # A prefix: the rows read are the first rows written, exactly.
        np.testing.assert_array_equal(rec.wrench[["fx", "fy", "fz"]], d["f"][:n])
        assert n >= n_prev
        n_prev = n
    assert n_prev == 400


_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from branchbench import log
    lg = log.TrialLog(sys.argv[1], chunk_size=4096)
    for i in range(5000):
        lg.write_wrench(i * 0.01, [float(i), 0.0, 0.0], [0.0, 0.0, 0.0], "ft")
        lg.write_pose(log.GRASP_POSE_TOPIC, i * 0.01, [float(i), 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], "base_link")
    print("written", flush=True)
    time.sleep(60)
    """
)


def test_sigkill_mid_trial_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    rec = log.read_log(path)
    assert rec.truncated
    n = len(rec.wrench)
    # Lost at most the chunk in progress: 4 KiB of ~100-byte messages over two topics, < 40 wrench rows.
    assert 5000 - 40 <= n < 5000
    np.testing.assert_array_equal(rec.wrench["fx"], np.arange(n, dtype=float))
    assert abs(len(rec.grasp_pose) - n) <= 1


def test_write_speed_smoke(tmp_path: Path) -> None:
    """Not a benchmark (see scripts/bench_log.py): only guards against a per-message slow path creeping in."""
    d = _trial(np.random.default_rng(5), n=6000)
    start = time.perf_counter()
    _write_trial(tmp_path / "speed.mcap", d)
    # 60 s at 100 Hz, 4 topics: ~0.1 s measured; 5 s bound only catches a 50x regression on a loaded machine.
    assert time.perf_counter() - start < 5.0
