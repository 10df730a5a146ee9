"""Bags written by gpc_msgs_py.bag read back equal by readers we did not write (rosbags, mcap_ros2, mcap).

CDR for the tests comes from ``rclpy.serialization.serialize_message``, which returns up to 12 bytes
of slack past the real size (with unzeroed padding). :func:`exact_cdr` trims it to the shortest
prefix that still deserialises to an equal message — the exact CDR size — so that ``rosbags``
(which rejects more than 3 trailing bytes) accepts it. Bytes are never compared, only messages.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from gpc_msgs_py.bag import BagError, BagExistsError, BagReader, BagTopicError, BagWriter, make_qos_dict
from gpc_msgs_py.bag.schema import SEPARATOR, message_definition, type_hash
from gpc_msgs_py.contract import (
    CLOCK_TOPIC, DIAGNOSTICS_TOPIC, FLANGE_POSE_TOPIC, JOINT_STATE_TYPE, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
    TOPIC_TYPES,
)

TOPICS = {t: TOPIC_TYPES[t] for t in (JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC, CLOCK_TOPIC, DIAGNOSTICS_TOPIC,
                                      FLANGE_POSE_TOPIC)}
CLOCK_TYPE = TOPIC_TYPES[CLOCK_TOPIC]


def exact_cdr(msg: Any) -> bytes:
    """CDR of ``msg`` trimmed to its exact size (binary search on the shortest equal prefix)."""
    data = serialize_message(msg)
    lo, hi = 4, len(data)
    while lo < hi:
        mid = (lo + hi) // 2
        try:
            ok = deserialize_message(data[:mid], type(msg)) == msg
        except Exception:
            ok = False
        lo, hi = (lo, mid) if ok else (mid + 1, hi)
    assert deserialize_message(data[:lo], type(msg)) == msg
    return data[:lo]


def sample_messages(k: int) -> dict[str, Any]:
    """One message per topic for index ``k``, with non-trivial content (strings, arrays, nesting)."""
    t = Time(sec=100 + k, nanosec=(k * 1_000_003) % 1_000_000_000)
    names = [f"joint{i}" for i in range(1, 7)]
    js = JointState(name=names, position=[0.1 * k + i for i in range(6)], velocity=[-1.5 * i for i in range(6)],
                    effort=[] if k % 3 else [2.0 * i + k for i in range(6)])
    js.header.stamp = t
    js.header.frame_id = "base_link" if k % 2 else ""
    tr = JointTrajectory(joint_names=names[: 1 + k % 6])
    tr.header.stamp = t
    tr.points = [JointTrajectoryPoint(positions=[float(j + k)] * len(tr.joint_names), velocities=[0.5] * len(tr.joint_names),
                                      time_from_start=Duration(sec=j, nanosec=250_000_000)) for j in range(1 + k % 4)]
    clock = Clock(clock=t)
    diag = DiagnosticArray(status=[DiagnosticStatus(level=bytes([k % 3]), name=f"node{k}", message="ok" * (k % 5),
                                                    hardware_id="", values=[KeyValue(key="k", value=str(k))] * (k % 3))])
    diag.header.stamp = t
    pose = PoseStamped()
    pose.header.stamp = t
    pose.header.frame_id = "base_link"
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 0.1 * k, -0.2, 0.3
    pose.pose.orientation.w = 1.0
    return {JOINT_STATES_TOPIC: js, REFERENCE_TRAJECTORY_TOPIC: tr, CLOCK_TOPIC: clock, DIAGNOSTICS_TOPIC: diag,
            FLANGE_POSE_TOPIC: pose}


def write_bag(path: Path, n: int, **kwargs: Any) -> list[tuple[str, Any, int, int]]:
    """Write ``n`` rounds of :func:`sample_messages`; return what was written, in log-time order."""
    written = []
    qos = {REFERENCE_TRAJECTORY_TOPIC: [make_qos_dict(depth=1, durability="transient_local")]}
    with BagWriter(path, **kwargs) as bag:
        for name, msgtype in TOPICS.items():
            bag.add_topic(name, msgtype, qos.get(name))
        for k in range(n):
            for j, (topic, msg) in enumerate(sample_messages(k).items()):
                log_ns = 1_000_000_000 + k * 1_000_000 + j * 1000
                bag.write(topic, exact_cdr(msg), log_ns, log_ns - 500)
                written.append((topic, msg, log_ns, log_ns - 500))
    return written


def assert_same(expected: Any, actual: Any, where: str = "msg") -> None:
    """Field-by-field comparison of an rclpy message with any reader's message object."""
    for field, ftype in expected.get_fields_and_field_types().items():
        e, a = getattr(expected, field), getattr(actual, field)
        if hasattr(e, "get_fields_and_field_types"):
            assert_same(e, a, f"{where}.{field}")
        elif isinstance(e, (list, tuple)) and e and hasattr(e[0], "get_fields_and_field_types"):
            assert len(e) == len(a), f"{where}.{field}: {len(e)} != {len(a)} elements"
            for i, (ei, ai) in enumerate(zip(e, a)):
                assert_same(ei, ai, f"{where}.{field}[{i}]")
        elif isinstance(e, bytes):  # byte/char fields (e.g. DiagnosticStatus.level)
            assert int.from_bytes(e, "little") == int(a if not isinstance(a, bytes) else int.from_bytes(a, "little")), where
        elif isinstance(e, str):
            assert e == a, f"{where}.{field}: {e!r} != {a!r}"
        else:
            np.testing.assert_array_equal(np.asarray(e), np.asarray(a), err_msg=f"{where}.{field}")


N_ROUNDS = 24
SPLITS = {"single": {}, "split_size": {"split_size_bytes": 4096, "chunk_size": 2048},
          "split_duration": {"split_duration_s": 0.01, "chunk_size": 2048}}


@pytest.fixture(params=[None, "zstd", "lz4"])
def compression(request: pytest.FixtureRequest) -> str | None:
    return request.param


@pytest.fixture(params=sorted(SPLITS))
def bag(tmp_path: Path, compression: str | None, request: pytest.FixtureRequest) -> tuple[Path, list]:
    path = tmp_path / "run1"
    return path, write_bag(path, N_ROUNDS, compression=compression, **SPLITS[request.param])


def test_rosbags_reads_every_message_back(bag: tuple[Path, list]) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    path, written = bag
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TOPICS
        got = [(c.topic, store.deserialize_cdr(raw, c.msgtype), t) for c, t, raw in reader.messages()]
    assert len(got) == len(written)
    for (topic, msg, log_ns, _), (rtopic, rmsg, rt) in zip(written, got):
        assert (rtopic, rt) == (topic, log_ns)
        assert_same(msg, rmsg, topic)


def test_mcap_ros2_reads_every_message_back(bag: tuple[Path, list]) -> None:
    from mcap_ros2.reader import read_ros2_messages

    path, written = bag
    files = sorted(path.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    got = [m for f in files for m in read_ros2_messages(str(f))]
    assert len(got) == len(written)
    for (topic, msg, log_ns, pub_ns), m in zip(sorted(written, key=lambda w: w[2]), sorted(got, key=lambda m: m.log_time_ns)):
        assert (m.channel.topic, m.log_time_ns, m.publish_time_ns) == (topic, log_ns, pub_ns)
        assert m.schema.encoding == "ros2msg" and m.schema.name == TOPICS[topic]
        assert_same(msg, m.ros_msg, topic)


def test_mcap_reader_with_crc_validation_accepts_every_file(bag: tuple[Path, list]) -> None:
    from mcap.reader import NonSeekingReader, make_reader

    path, written = bag
    total = 0
    for f in path.glob("*.mcap"):
        with open(f, "rb") as fh:
            reader = make_reader(fh, validate_crcs=True)
            assert reader.get_header().profile == "ros2"
            summary = reader.get_summary()
            assert summary is not None and summary.chunk_indexes
            assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
            n = sum(1 for _ in reader.iter_messages())
            assert n == summary.statistics.message_count
            meta = list(reader.iter_metadata())
            assert [m.name for m in meta] == ["rosbag2"] and "serialized_metadata" in meta[0].metadata
            total += n
        with open(f, "rb") as fh:
            assert sum(1 for _ in NonSeekingReader(fh, validate_crcs=True).iter_messages()) == n
    assert total == len(written)


def test_own_reader_round_trip_and_joint_state_arrays(bag: tuple[Path, list]) -> None:
    path, written = bag
    with BagReader(path) as reader:
        assert {n: t.msgtype for n, t in reader.topics.items()} == TOPICS
        assert all(t.count == N_ROUNDS for t in reader.topics.values())
        got = list(reader.messages())
        assert [(t, lg, pb) for t, _m, lg, pb in got] == [(t, lg, pb) for t, _m, lg, pb in written]
        assert all(m == w[1] for (_t, m, _l, _p), w in zip(got, written))
        raw = list(reader.messages([CLOCK_TOPIC], raw=True))
        assert len(raw) == N_ROUNDS and all(isinstance(r[1], bytes) for r in raw)
        js = reader.joint_states(JOINT_STATES_TOPIC)
    expected = [w[1] for w in written if w[0] == JOINT_STATES_TOPIC]
    assert js.names == tuple(f"joint{i}" for i in range(1, 7))
    assert js.position.shape == (N_ROUNDS, 6)
    np.testing.assert_allclose(js.position, [m.position for m in expected])
    np.testing.assert_array_equal(js.t_ns, [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in expected])
    assert np.isnan(js.effort[1]).all() and np.isfinite(js.effort[0]).all()


def test_split_files_are_named_and_listed_like_rosbag2(tmp_path: Path) -> None:
    path = tmp_path / "exp"
    write_bag(path, 40, split_size_bytes=4096, chunk_size=2048)
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    names = meta["relative_file_paths"]
    assert len(names) > 2 and names == [f"exp_{k}.mcap" for k in range(len(names))]
    assert sorted(p.name for p in path.glob("*.mcap")) == sorted(names)
    assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"] == 200


def test_metadata_yaml_is_rosbag2_v9(tmp_path: Path) -> None:
    path = tmp_path / "meta"
    write_bag(path, 3)
    text = (path / "metadata.yaml").read_text()
    assert "&id" not in text and "*id" not in text
    info = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert list(info) == ["version", "storage_identifier", "duration", "starting_time", "message_count",
                          "topics_with_message_count", "compression_format", "compression_mode",
                          "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert (info["version"], info["storage_identifier"], info["ros_distro"]) == (9, "mcap", "jazzy")
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert info["duration"]["nanoseconds"] == 2 * 1_000_000 + 4 * 1000
    from mcap.reader import make_reader

    with open(path / "meta_0.mcap", "rb") as fh:
        channels = {c.topic: c for c in make_reader(fh).get_summary().channels.values()}
    for entry in info["topics_with_message_count"]:
        tm = entry["topic_metadata"]
        assert list(tm) == ["name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"]
        assert tm["type_description_hash"] == type_hash(tm["type"]).strip() and tm["type_description_hash"].startswith("RIHS01_")
        qos = tm["offered_qos_profiles"]
        assert qos[0]["reliability"] == "reliable" and qos[0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        ch = channels[tm["name"]]
        assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == qos
        assert ch.metadata["topic_type_hash"] == tm["type_description_hash"]
        assert ch.message_encoding == "cdr"
    latched = next(e for e in info["topics_with_message_count"] if e["topic_metadata"]["name"] == REFERENCE_TRAJECTORY_TOPIC)
    assert latched["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"


def test_schema_text_has_dependencies_once_depth_first_sorted() -> None:
    text = message_definition("trajectory_msgs/msg/JointTrajectory")
    headers = [line for line in text.split("\n") if line.startswith("MSG: ")]
    assert headers == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                       "MSG: trajectory_msgs/JointTrajectoryPoint", "MSG: builtin_interfaces/Duration"]
    assert text.count(SEPARATOR + "\n") == 4
    assert text.startswith(Path(__import__("sys").prefix, "share/trajectory_msgs/msg/JointTrajectory.msg").read_text())


def test_writer_refuses_to_overwrite(tmp_path: Path) -> None:
    write_bag(tmp_path / "b", 1)
    before = sorted(p.name for p in (tmp_path / "b").iterdir())
    with pytest.raises(BagExistsError, match="already exists"):
        BagWriter(tmp_path / "b")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagExistsError, match="refusing to overwrite"):
        BagWriter(tmp_path / "empty")
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == before


@pytest.mark.parametrize("kwargs, match", [
    ({"compression": "gzip"}, "compression='gzip'"),
    ({"chunk_size": 0}, "chunk_size=0"),
    ({"split_size_bytes": 10}, "split_size_bytes=10 must be >= 1024"),
    ({"split_duration_s": 0.0}, "split_duration_s=0.0 must be > 0"),
])
def test_writer_rejects_bad_options(tmp_path: Path, kwargs: dict, match: str) -> None:
    with pytest.raises(BagError, match=match):
        BagWriter(tmp_path / "x", **kwargs)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("name, msgtype, match", [
    ("no_slash", "std_msgs/msg/String", "must be an absolute name"),
    ("/a", "std_msgs/msg/NoSuchType", "no .msg file"),
    ("/a", "not a type", "not of the form"),
])
def test_add_topic_rejects_bad_topics(tmp_path: Path, name: str, msgtype: str, match: str) -> None:
    with BagWriter(tmp_path / "x") as bag, pytest.raises(BagError, match=match):
        bag.add_topic(name, msgtype)


def test_write_rejects_unknown_topic_and_type_change(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "x") as bag:
        bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE)
        bag.add_topic(CLOCK_TOPIC, CLOCK_TYPE)
        with pytest.raises(BagTopicError, match=f"already registered as '{CLOCK_TYPE}'"):
            bag.add_topic(CLOCK_TOPIC, "std_msgs/msg/String")
        with pytest.raises(BagTopicError, match="'/nope' is not registered"):
            bag.write("/nope", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagError, match="is closed"):
        bag.write(CLOCK_TOPIC, exact_cdr(Clock()), 1)


def test_joint_states_mismatched_names_raise_or_skip(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "x") as bag:
        bag.add_topic("/js", JOINT_STATE_TYPE)
        for k, names in enumerate([["a", "b"], ["a", "b"], ["c"], ["a", "b"]]):
            bag.write("/js", exact_cdr(JointState(name=names, position=[1.0 * k] * len(names))), 10 + k)
    with BagReader(tmp_path / "x") as reader:
        with pytest.raises(BagTopicError, match=r"message #2 on '/js' has names \['c'\]"):
            reader.joint_states("/js")
        js = reader.joint_states("/js", skip_mismatched=True)
        with pytest.raises(BagTopicError, match=f"not '{JOINT_STATE_TYPE}'"):
            reader.topics["/js"].msgtype = "std_msgs/msg/String"
            reader.joint_states("/js")
    np.testing.assert_allclose(js.position[:, 0], [0.0, 1.0, 3.0])
