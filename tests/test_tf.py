"""robot_state_publisher: the transform core, the built tf2_msgs, and /tf in a bag equal to the forward kinematics."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from gpc_msgs_py.cdr import header_stamp_ns
from gpc_msgs_py.contract import JOINT_NAMES, JOINT_STATES_TOPIC, ROBOT_DESCRIPTION_TOPIC, TF_TOPIC, TOPIC_TYPES
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_joint_state
from gpc_msgs_py.qos import LATCHED_QOS, STATE_QOS
from puma_sim.kinematic_tree import KinematicTree, KinematicTreeError, quaternion_multiply
from puma_sim.robot import build_pinocchio_model, load_robot
from puma_sim.urdf import build_model_from_urdf, read_urdf
from rostest_utils import wait_until

LINKS = ["link1", "link2", "link3", "link4", "link5", "link6", "flange"]
N_STATES = 600          # 0.6 s of 1 kHz states
STATES_PER_TF = 10      # publish_frequency 100 Hz
MAX_MISSED_AT_START = 20  # /tf sent before its reliable match with the recorder completes is lost (seen: 10 under load)


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return read_urdf(None)


@pytest.fixture(scope="module")
def tree(urdf_text: str) -> KinematicTree:
    return KinematicTree.from_urdf(urdf_text)


def fk_reference(urdf_text: str) -> Callable[[np.ndarray], dict[str, np.ndarray]]:
    """Link poses by Pinocchio: links from the URDF model's frames, the flange from the DH build too."""
    ur = build_model_from_urdf(urdf_text, gravity_m_s2=9.81)
    dh = build_pinocchio_model(load_robot(), armature=False)
    ud, dd = ur.createData(), dh.createData()

    def poses(q: np.ndarray) -> dict[str, np.ndarray]:
        pin.framesForwardKinematics(ur, ud, q)
        pin.framesForwardKinematics(dh, dd, q)
        out = {name: ud.oMf[ur.getFrameId(name)].homogeneous for name in LINKS}
        out["flange(DH)"] = dd.oMf[dh.getFrameId("flange")].homogeneous
        return out

    return poses


def test_tree_order_and_names(tree: KinematicTree) -> None:
    assert tree.root == "base_link"
    assert tree.movable == JOINT_NAMES
    assert [(j.parent, j.child) for j in tree.joints] == list(zip(["base_link", *LINKS[:-1]], LINKS))


def test_link_poses_equal_pinocchio_and_dh(tree: KinematicTree, urdf_text: str) -> None:
    ref = fk_reference(urdf_text)
    rng = np.random.default_rng(3)
    robot = load_robot()
    for _ in range(50):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        got, want = tree.link_poses(q), ref(q)
        for name in LINKS:
            assert_allclose(got[name], want[name], rtol=0, atol=1e-12, err_msg=name)
        assert_allclose(got["flange"], want["flange(DH)"], rtol=0, atol=1e-12)
        for t in tree.transforms(q):
            assert np.linalg.norm(t.rotation) == pytest.approx(1.0, abs=1e-15)


def test_transform_values_are_the_quaternion_product_bit_for_bit(tree: KinematicTree) -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, size=len(tree.movable))
        for j, v in zip(tree.joints, tree.transform_values(q.tolist())):
            if j.type == "fixed":
                want = j.quaternion
            else:
                half = 0.5 * q[tree.movable.index(j.name)]
                want = quaternion_multiply(j.quaternion, np.array([*(j.axis * np.sin(half)), np.cos(half)]))
            np.testing.assert_array_equal(v, [*j.xyz, *want], err_msg=j.name)


def test_positions_by_name(tree: KinematicTree) -> None:
    names = list(reversed(JOINT_NAMES)) + ["extra"]
    q = tree.positions_from_names(names, [6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 9.0])
    assert_allclose(q, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert tree.positions_from_names(JOINT_NAMES[:5], [0.0] * 5) is None
    assert tree.positions_from_names(JOINT_NAMES, [0.0, 0.0, float("nan"), 0.0, 0.0, 0.0]) is None
    with pytest.raises(KinematicTreeError, match="got 5 joint positions, expected 6"):
        tree.transforms([0.0] * 5)


@pytest.mark.parametrize("mutate, match", [
    (lambda t: "<robot", "not XML"),
    (lambda t: "<model/>", "expected <robot>"),
    (lambda t: t.replace('type="revolute"', 'type="floating"', 1), "joint 'joint1' is of type 'floating'"),
    (lambda t: t.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1), "joint 'joint1' has a zero axis"),
    (lambda t: t.replace('<origin xyz="0 0 0.4331"', '<origin xyz="0 0.4331"', 1), "joint 'joint5' origin xyz"),
    (lambda t: t.replace('<parent link="base_link"/>', '<parent link="link3"/>', 1), "not connected to the root link"),
    (lambda t: t.replace('<child link="link1"/>', '<child link="link7"/>', 1), r"not a single tree \(root links: \['base_link', 'link1'\]\)"),
])
def test_bad_descriptions(urdf_text: str, mutate, match: str) -> None:
    with pytest.raises(KinematicTreeError, match=match):
        KinematicTree.from_urdf(mutate(urdf_text))


def test_header_stamp_is_read_from_the_cdr_bytes() -> None:
    from rclpy.serialization import serialize_message

    cdr = serialize_message(make_joint_state(list(JOINT_NAMES), 12_345_678_901, [0.0] * 6, [0.0] * 6, [0.0] * 6))
    assert header_stamp_ns(cdr) == 12_345_678_901
    with pytest.raises(MessageError, match="not a plain CDR message with a header"):
        header_stamp_ns(b"\x00\x00\x00")


def test_built_tf2_msgs_is_upstreams() -> None:
    """The tf2_msgs scripts/setup builds has the upstream definition: rosbags' Jazzy store gives the same RIHS01 hash."""
    from rosbags.typesys import Stores, get_typestore

    from gpc_msgs_py.bag.schema import interface_file, message_definition

    tf_type = TOPIC_TYPES[TF_TOPIC]
    doc = json.loads(interface_file(tf_type, ".json").read_text())
    built = {e["type_name"]: e["hash_string"] for e in doc["type_hashes"]}
    assert built[tf_type] == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(tf_type)
    assert message_definition(tf_type).startswith("geometry_msgs/TransformStamped[] transforms\n")


def _state_q(k: int) -> np.ndarray:
    t = 1e-3 * k
    return np.array([0.3 * np.sin(2 * t + i) + 0.1 * i for i in range(6)])


@pytest.mark.ros
def test_tf_in_a_bag_equals_forward_kinematics(rclpy_context: Any, start_node: Callable, tmp_path: Path, urdf_text: str) -> None:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    from std_msgs.msg import String

    topics = [JOINT_STATES_TOPIC, TF_TOPIC, ROBOT_DESCRIPTION_TOPIC]
    rsp = start_node([str(resolve_executable("puma_sim", "robot_state_publisher"))], name="rsp")
    out = tmp_path / "bag"
    rec = start_node([str(resolve_executable("gpc_bringup", "mcap_recorder")), "--ros-args", "-p", f"output:={out}",
                      "-p", f"topics:=[{','.join(repr(t) for t in topics)}]", "-p", "discovery_period:=0.1"], name="rec")
    node = Node("tf_test", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    try:
        pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        # standing in for the simulator, the one publisher of the latched description
        description = node.create_publisher(String, ROBOT_DESCRIPTION_TOPIC, LATCHED_QOS)
        description.publish(String(data=urdf_text))
        spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
        wait_until(lambda: pub.get_subscription_count() >= 2 or not (rsp.alive() and rec.alive()), 30.0,
                   "robot_state_publisher and the recorder to subscribe /joint_states", poll=spin)
        wait_until(lambda: "from the URDF on /robot_description" in rsp.output or not rsp.alive(), 30.0,
                   "robot_state_publisher to take the description", poll=spin)
        assert rsp.alive(), rsp.output
        wait_until(lambda: "recording 3 topics" in rec.output or not rec.alive(), 30.0, "the recorder to see /tf and /robot_description", poll=spin)
        assert rec.alive(), rec.output
        wait_until(lambda: node.count_subscribers(TF_TOPIC) >= 1, 30.0, "the recorder's /tf subscription on the graph", poll=spin)
        for k in range(N_STATES):
            pub.publish(make_joint_state(list(JOINT_NAMES), 10**6 * k, _state_q(k), [0.0] * 6, [0.0] * 6))
            if k % 100 == 99:
                assert pub.wait_for_all_acked(), "a subscriber did not acknowledge /joint_states"
        pub.publish(make_joint_state(list(JOINT_NAMES), 10**6 * (N_STATES - 1), _state_q(0), [0.0] * 6, [0.0] * 6))
        pub.publish(make_joint_state(list(JOINT_NAMES[:5]), 10**6 * N_STATES, [0.0] * 5, [0.0] * 5, [0.0] * 5))
        wait_until(lambda: "rejected incomplete" in rsp.output, 20.0, "the incomplete state to be rejected", poll=spin)
        wait_until(lambda: node.count_publishers(TF_TOPIC) == 1, 5.0, "/tf publisher", poll=spin)
    finally:
        ex.shutdown()
        node.destroy_node()
    assert rec.stop() == 0, rec.output
    assert rsp.stop() == 0, rsp.output

    store = get_typestore(Stores.ROS2_JAZZY)
    states: dict[int, np.ndarray] = {}
    tf_msgs: list[Any] = []
    descriptions: list[str] = []
    with AnyReader([out], default_typestore=store) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            t: TOPIC_TYPES[t] for t in (JOINT_STATES_TOPIC, TF_TOPIC, ROBOT_DESCRIPTION_TOPIC)}
        for conn, _t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == JOINT_STATES_TOPIC:
                states.setdefault(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, np.asarray(msg.position))
            elif conn.topic == TF_TOPIC:
                tf_msgs.append(msg)
            else:
                descriptions.append(msg.data)
    assert descriptions == [urdf_text]
    # every 10th state (stamps 0, 10, 20 ms ...), once each: the re-published last stamp and the incomplete state are
    # not sent. The first few may precede the match of the node's /tf writer with the recorder (discovery), no later one.
    stamps = [m.transforms[0].header.stamp.sec * 10**9 + m.transforms[0].header.stamp.nanosec for m in tf_msgs]
    grid = [10**6 * k for k in range(0, N_STATES, STATES_PER_TF)]
    assert stamps and stamps[0] <= grid[MAX_MISSED_AT_START], f"first /tf at {stamps[0]} ns"
    assert stamps == grid[grid.index(stamps[0]):], f"/tf stamps {stamps} are not the {STATES_PER_TF}-state grid"
    ref = fk_reference(urdf_text)
    worst = 0.0
    for stamp, msg in zip(stamps, tf_msgs):
        assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == list(zip(["base_link", *LINKS[:-1]], LINKS))
        assert all(t.header.stamp == msg.transforms[0].header.stamp for t in msg.transforms)
        pose, composed = np.eye(4), {}
        for t in msg.transforms:
            tr, r = t.transform.translation, t.transform.rotation
            m = np.eye(4)
            m[:3, :3] = pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix()
            m[:3, 3] = [tr.x, tr.y, tr.z]
            pose = pose @ m
            composed[t.child_frame_id] = pose
        want = ref(states[stamp])
        for name in LINKS:
            assert_allclose(composed[name], want[name], rtol=0, atol=1e-9, err_msg=f"{name} at {stamp} ns")
        assert_allclose(composed["flange"][:3, 3], want["flange(DH)"][:3, 3], rtol=0, atol=1e-9)
        worst = max(worst, float(np.max(np.abs(composed["flange"] - want["flange(DH)"]))))
    print(f"{len(tf_msgs)} /tf messages; worst flange pose difference from the DH forward kinematics {worst:.2e}")


@pytest.mark.ros
def test_an_unusable_description_on_the_topic_is_refused_and_a_good_one_taken(rclpy_context: Any, start_node: Callable,
                                                                               urdf_text: str) -> None:
    """States before a usable description give no /tf; a bad description is logged and counted, not used."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    rsp = start_node([str(resolve_executable("puma_sim", "robot_state_publisher"))], name="rsp")
    node = Node("tf_description_test", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    tf: list[Any] = []
    try:
        pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        description = node.create_publisher(String, ROBOT_DESCRIPTION_TOPIC, LATCHED_QOS)
        node.create_subscription(TFMessage, TF_TOPIC, tf.append, 10)
        spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
        wait_until(lambda: (pub.get_subscription_count() >= 1 and description.get_subscription_count() >= 1
                            and node.count_publishers(TF_TOPIC) == 1) or not rsp.alive(),
                   30.0, "robot_state_publisher on /joint_states, /robot_description and /tf", poll=spin)
        description.publish(String(data="<robot name='x'><joint name='j' type='floating'/></robot>"))
        wait_until(lambda: "rejected description" in rsp.output or not rsp.alive(), 20.0, "the bad description refused", poll=spin)
        assert "joint 'j' is of type 'floating'" in rsp.output and rsp.alive(), rsp.output
        pub.publish(make_joint_state(list(JOINT_NAMES), 0, _state_q(0), [0.0] * 6, [0.0] * 6))
        assert pub.wait_for_all_acked(), "robot_state_publisher did not acknowledge /joint_states"
        description.publish(String(data=urdf_text))
        wait_until(lambda: "from the URDF on /robot_description" in rsp.output, 20.0, "the good description taken", poll=spin)
        pub.publish(make_joint_state(list(JOINT_NAMES), 10_000_000, _state_q(10), [0.0] * 6, [0.0] * 6))
        wait_until(lambda: bool(tf), 20.0, "a /tf message", poll=spin)
        # one reliable writer delivers in order: a /tf of the state before the description would have come first
        stamps = [m.transforms[0].header.stamp.nanosec for m in tf]
        assert stamps == [10_000_000], stamps
    finally:
        ex.shutdown()
        node.destroy_node()
    assert rsp.stop() == 0, rsp.output


@pytest.mark.ros
def test_with_a_description_parameter_it_neither_publishes_nor_takes_the_topic(rclpy_context: Any, start_node: Callable,
                                                                                urdf_text: str) -> None:
    """``-p robot_description:=<path>`` (joint states from elsewhere, e.g. a replayed bag): /tf from that URDF,
    no publisher and no subscription of /robot_description."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage

    path = Path(__file__).resolve().parents[1] / "src" / "puma_sim" / "urdf" / "puma560.urdf"
    rsp = start_node([str(resolve_executable("puma_sim", "robot_state_publisher")), "--ros-args", "-p",
                      f"robot_description:={path}"], name="rsp")
    node = Node("tf_param_test", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    tf: list[Any] = []
    try:
        pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        node.create_subscription(TFMessage, TF_TOPIC, tf.append, 10)
        spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
        wait_until(lambda: (pub.get_subscription_count() >= 1 and node.count_publishers(TF_TOPIC) == 1) or not rsp.alive(),
                   30.0, "robot_state_publisher on /joint_states and /tf", poll=spin)
        assert rsp.alive(), rsp.output
        assert (node.count_publishers(ROBOT_DESCRIPTION_TOPIC), node.count_subscribers(ROBOT_DESCRIPTION_TOPIC)) == (0, 0)
        q = _state_q(7)
        pub.publish(make_joint_state(list(JOINT_NAMES), 7_000_000, q, [0.0] * 6, [0.0] * 6))
        wait_until(lambda: bool(tf), 20.0, "a /tf message", poll=spin)
        assert "from the robot_description parameter" in rsp.output
    finally:
        ex.shutdown()
        node.destroy_node()
    assert rsp.stop() == 0, rsp.output
    flange = np.eye(4)
    for t in tf[0].transforms:
        tr, r = t.transform.translation, t.transform.rotation
        m = np.eye(4)
        m[:3, :3] = pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix()
        m[:3, 3] = [tr.x, tr.y, tr.z]
        flange = flange @ m
    assert_allclose(flange, fk_reference(urdf_text)(q)["flange(DH)"], rtol=0, atol=1e-9)


@pytest.mark.ros
@pytest.mark.parametrize("param, match", [
    ("robot_description:=/nonexistent/arm.urdf", "parameter robot_description: robot description file '/nonexistent/arm.urdf' cannot be read"),
    ("robot_description:=<robot name='x'><joint name='j' type='floating'/></robot>", "joint 'j' is of type 'floating'"),
    ("publish_frequency:=0.0", "publish_frequency out of range"),
])
def test_bad_parameters_are_one_line_and_exit_2(start_node: Callable, param: str, match: str) -> None:
    rsp = start_node([str(resolve_executable("puma_sim", "robot_state_publisher")), "--ros-args", "-p", param], name="rsp")
    assert rsp.proc.wait(30) == 2, rsp.output
    assert match in rsp.output and "Traceback" not in rsp.output, rsp.output
