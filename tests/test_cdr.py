"""``JointStateCdr`` against two independent CDR implementations (rosbags bit for bit, rclpy), and the serialized effort command against the contract's."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from gpc_msgs_py.cdr import JointStateCdr, JointStateDecoder, JointStateView, PoseStampedCdr, TFMessageCdr
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import EffortCommandCdr, make_effort_command, parse_effort_command

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"


def rosbags_cdr(names: list[str], frame_id: str, stamp_ns: int, seqs: list[np.ndarray]) -> bytes:
    t = TYPESTORE.types
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    msg = t[JOINT_STATE](header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                                         frame_id=frame_id),
                         name=names, position=seqs[0], velocity=seqs[1], effort=seqs[2])
    return bytes(TYPESTORE.serialize_cdr(msg, JOINT_STATE))


def random_case(rng: np.random.Generator) -> tuple[list[str], str, int, list[np.ndarray]]:
    names = ["j" * int(rng.integers(1, 9)) + str(i) for i in range(int(rng.integers(0, 8)))]
    frame_id = "f" * int(rng.integers(0, 6))
    stamp_ns = int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 1_000_000_000))
    seqs = [rng.normal(size=int(rng.integers(0, 8))) * 10.0 ** rng.integers(-300, 300) for _ in range(3)]
    return names, frame_id, stamp_ns, seqs


@pytest.mark.parametrize("seed", range(40))
def test_bytes_equal_rosbags_and_decode_in_rclpy(seed: int) -> None:
    names, frame_id, stamp_ns, seqs = random_case(np.random.default_rng(seed))
    data = JointStateCdr(names, frame_id).encode(stamp_ns, *(x.tolist() for x in seqs))
    assert data == rosbags_cdr(names, frame_id, stamp_ns, seqs)
    msg = deserialize_message(data, JointState)
    assert (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.header.frame_id, list(msg.name)) == \
        (stamp_ns, frame_id, names)
    for got, want in zip((msg.position, msg.velocity, msg.effort), seqs):
        np.testing.assert_array_equal(np.asarray(got, dtype=float), want)


@pytest.mark.parametrize("stamp_ns", [-1, -(2**31) * 1_000_000_000, (2**31) * 1_000_000_000 - 1])
def test_stamps_across_the_int32_seconds_range(stamp_ns: int) -> None:
    msg = deserialize_message(JointStateCdr(["a"]).encode(stamp_ns, [1.0]), JointState)
    assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp_ns


def test_special_values_and_lists_are_carried_exactly() -> None:
    values = [0.0, -0.0, np.inf, -np.inf, 5e-324, np.nan]
    data = JointStateCdr(["a", "b"]).encode(0, values, [1.0, 2.0])
    msg = deserialize_message(data, JointState)
    np.testing.assert_array_equal(np.asarray(msg.position), values)
    assert np.signbit(msg.position[1]) and list(msg.velocity) == [1.0, 2.0] and list(msg.effort) == []


@pytest.mark.parametrize(("names", "stamp_ns", "position", "match"), [
    (["a"], -(2**31) * 1_000_000_000 - 1, [0.0],
     r"stamp -2147483648000000001 ns is outside builtin_interfaces/Time's int32 seconds -2147483648\.\.2147483647 s"),
    (["a"], 2**31 * 1_000_000_000, [0.0], "stamp 2147483648000000000 ns is outside"),
    (["a"], 0, [[0.0, 1.0]], "JointState sequences must hold numbers"),
    (["a"], 0, ["0.5"], "JointState sequences must hold numbers"),
    (["a\x00b"], 0, [0.0], "holds a NUL character"),
])
def test_bad_input_is_refused(names: list[str], stamp_ns: int, position: list, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        JointStateCdr(names).encode(stamp_ns, position)


def test_serialized_effort_command_is_the_contracts_command() -> None:
    names, effort, stamp_ns = ["joint2", "joint5"], [1.5, -40.25], 3_000_001_000
    msg = deserialize_message(EffortCommandCdr(names).encode(stamp_ns, effort), JointState)
    ref = make_effort_command(names, effort, stamp_ns)
    assert (msg.header, list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort)) == \
        (ref.header, list(ref.name), list(ref.position), list(ref.velocity), list(ref.effort))
    parsed = parse_effort_command(msg, known_joints=JOINT_NAMES)
    np.testing.assert_array_equal(parsed.effort_nm, effort)


def rosbags_tf_cdr(frames: list[tuple[str, str]], stamp_ns: int, values: np.ndarray) -> bytes:
    t = TYPESTORE.types
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    transforms = [
        t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=parent),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6])))
        for (parent, child), v in zip(frames, values)]
    return bytes(TYPESTORE.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=transforms), "tf2_msgs/msg/TFMessage"))


@pytest.mark.parametrize("seed", range(30))
def test_tf_bytes_equal_rosbags_and_decode_in_rclpy(seed: int) -> None:
    from tf2_msgs.msg import TFMessage

    rng = np.random.default_rng(seed)
    frames = [("p" * int(rng.integers(0, 7)) + str(i), "c" * int(rng.integers(0, 7)) + str(i))
              for i in range(int(rng.integers(0, 8)))]
    stamp_ns = int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 1_000_000_000))
    values = rng.normal(size=(len(frames), 7))
    data = TFMessageCdr(frames).encode(stamp_ns, values.tolist())
    assert data == rosbags_tf_cdr(frames, stamp_ns, values)
    msg = deserialize_message(data, TFMessage)
    assert [(ts.header.frame_id, ts.child_frame_id) for ts in msg.transforms] == frames
    for ts, v in zip(msg.transforms, values):
        assert ts.header.stamp.sec * 1_000_000_000 + ts.header.stamp.nanosec == stamp_ns
        tr, rot = ts.transform.translation, ts.transform.rotation
        np.testing.assert_array_equal([tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w], v)


@pytest.mark.parametrize(("transforms", "match"), [
    ([], "0 transforms for 1 frame pairs"),
    ([[0.0] * 6], "got 6 numbers"),
    ([["x"] * 7], "must hold numbers"),
])
def test_bad_tf_transforms_are_refused(transforms: list, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        TFMessageCdr([("a", "b")]).encode(0, transforms)


@pytest.mark.parametrize("seed", range(20))
def test_pose_bytes_equal_rosbags_and_decode_in_rclpy(seed: int) -> None:
    from geometry_msgs.msg import PoseStamped

    rng = np.random.default_rng(seed)
    frame_id = "b" * int(rng.integers(0, 12))
    stamp_ns = int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 1_000_000_000))
    v = rng.normal(size=7)
    data = PoseStampedCdr(frame_id).encode(stamp_ns, v[:3].tolist(), v[3:].tolist())
    t = TYPESTORE.types
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    ref = t["geometry_msgs/msg/PoseStamped"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id),
        pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=v[0], y=v[1], z=v[2]),
                                         orientation=t["geometry_msgs/msg/Quaternion"](x=v[3], y=v[4], z=v[5], w=v[6])))
    assert data == bytes(TYPESTORE.serialize_cdr(ref, "geometry_msgs/msg/PoseStamped"))
    msg = deserialize_message(data, PoseStamped)
    assert msg.header.frame_id == frame_id and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (sec, nanosec)
    p, o = msg.pose.position, msg.pose.orientation
    np.testing.assert_array_equal([p.x, p.y, p.z, o.x, o.y, o.z, o.w], v)


@pytest.mark.parametrize(("position", "orientation", "match"), [
    ([0.0, 0.0], [0.0, 0.0, 0.0, 1.0], "got 2 and 4"),
    ([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], "got 3 and 3"),
    ([0.0, "x", 0.0], [0.0, 0.0, 0.0, 1.0], "must be numbers"),
])
def test_bad_poses_are_refused(position: list, orientation: list, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        PoseStampedCdr("base_link").encode(0, position, orientation)


def test_pose_stamp_beyond_int32_seconds_is_refused() -> None:
    with pytest.raises(MessageError, match="outside builtin_interfaces/Time's int32 seconds"):
        PoseStampedCdr("base_link").encode(2**31 * 1_000_000_000, [0.0] * 3, [0.0] * 4)


def _same_as_rclpy(view: JointStateView, msg: JointState) -> None:
    assert view.header.stamp == (msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert view.header.frame_id == msg.header.frame_id and view.name == tuple(msg.name)
    for got, want in zip((view.position, view.velocity, view.effort), (msg.position, msg.velocity, msg.effort)):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, np.asarray(want, dtype=float))


@pytest.mark.parametrize("seed", range(40))
def test_decoder_reads_what_rclpy_and_rosbags_write(seed: int) -> None:
    """Our bytes, rclpy's (unzeroed padding) and rosbags' big-endian bytes decode as rclpy deserializes them."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(seed)
    decoder = JointStateDecoder()
    for _ in range(3):  # the same decoder over several streams: its remembered name blocks must not mix them up
        names, frame_id, stamp_ns, seqs = random_case(rng)
        data = JointStateCdr(names, frame_id).encode(stamp_ns, *(x.tolist() for x in seqs))
        msg = deserialize_message(data, JointState)
        _same_as_rclpy(decoder.decode(data), msg)
        _same_as_rclpy(decoder.decode(serialize_message(msg)), msg)
        t = TYPESTORE.types
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        big = t[JOINT_STATE](header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                                             frame_id=frame_id),
                             name=names, position=seqs[0], velocity=seqs[1], effort=seqs[2])
        _same_as_rclpy(decoder.decode(bytes(TYPESTORE.serialize_cdr(big, JOINT_STATE, little_endian=False))), msg)


def test_decoder_tells_apart_names_that_share_a_prefix() -> None:
    decoder = JointStateDecoder()
    for names in (["ab"], ["ab", "c"], ["abc"], ["ab"], ["a", "b"], ["ab", "c"]):
        assert decoder.decode(JointStateCdr(names).encode(7, [1.0] * len(names))).name == tuple(names)


def test_truncated_or_garbage_bytes_raise_message_error() -> None:
    data = JointStateCdr(["joint1", "joint2"], "base").encode(5, [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    for cut in range(len(data)):
        with pytest.raises(MessageError):
            JointStateDecoder().decode(data[:cut])
    padded = JointStateDecoder().decode(data + b"\xff" * 16)  # as rclpy: what follows the message is not read
    _same_as_rclpy(padded, deserialize_message(data + b"\xff" * 16, JointState))
    with pytest.raises(MessageError, match="not a plain CDR message"):
        JointStateDecoder().decode(b"\x00\x03\x00\x00" + data[4:])
    bad_utf8 = data.replace(b"joint2", b"joint\xff")
    with pytest.raises(MessageError, match="not UTF-8"):
        JointStateDecoder().decode(bad_utf8)
    rng = np.random.default_rng(3)
    for _ in range(300):  # random bytes with a valid header: a MessageError or a view, never another exception
        junk = b"\x00\x01\x00\x00" + rng.integers(0, 256, size=int(rng.integers(0, 80)), dtype=np.uint8).tobytes()
        try:
            JointStateDecoder().decode(junk)
        except MessageError:
            pass
