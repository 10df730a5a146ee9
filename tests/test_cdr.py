"""``JointStateCdr`` against two independent CDR implementations (rosbags bit for bit, rclpy), and the serialized effort command against the contract's."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from gpc_msgs_py.cdr import JointStateCdr, TFMessageCdr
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
