"""foxglove_bridge: a real WebSocket client speaking Foxglove's protocol sees the graph and decodes CDR with rosbags."""
from __future__ import annotations

import json
import socket
import struct
import time
from typing import Any, Callable

import pytest
from numpy.testing import assert_allclose

from gpc_bringup.foxglove_bridge import parse_args
from gpc_msgs_py.bag.schema import message_definition
from gpc_msgs_py.contract import JOINT_NAMES, JOINT_STATES_TOPIC, ROBOT_DESCRIPTION_TOPIC, TF_TOPIC, TOPIC_TYPES
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_joint_state
from gpc_msgs_py.qos import STATE_QOS
from puma_sim.urdf import read_urdf
from rostest_utils import wait_until

SUBPROTOCOL = "foxglove.sdk.v1"
N_STATES = 300
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class FoxgloveClient:
    """A minimal client of the Foxglove WebSocket protocol (JSON control ops, binary message frames)."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.messages: dict[int, list[tuple[int, bytes]]] = {}
        self.times: list[int] = []

    def pump(self, timeout_s: float = 0.05) -> None:
        """Handle every frame that arrives within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                frame = self.ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                return
            if isinstance(frame, bytes):
                if frame[0] == OP_TIME:
                    self.times.append(struct.unpack_from("<Q", frame, 1)[0])
                    continue
                assert frame[0] == OP_MESSAGE_DATA, f"unexpected binary opcode {frame[0]}"
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                self.messages.setdefault(sub_id, []).append((log_time, frame[13:]))
                continue
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                for ch in op["channels"]:
                    self.channels[ch["topic"]] = ch
            elif op["op"] == "unadvertise":
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in op["channelIds"]}

    def subscribe(self, sub_id: int, topic: str) -> None:
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": self.channels[topic]["id"]}]}))

    def unsubscribe(self, sub_id: int) -> None:
        self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [sub_id]}))



@pytest.mark.parametrize("argv, match", [
    (["--port", "70000"], "--port=70000 must be in 0..65535"),
    (["--discovery-period", "0"], "--discovery-period=0.0 must be > 0"),
    (["--backlog", "0"], "--backlog=0 must be >= 1"),
])
def test_bad_options(argv: list[str], match: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == 2
    assert match in capsys.readouterr().err


@pytest.mark.ros
def test_port_in_use_is_one_clear_line(start_node: Callable) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        bridge = start_node([str(resolve_executable("gpc_bringup", "foxglove_bridge")), "--port", str(port)], name="bridge")
        assert bridge.proc.wait(30) == 2, bridge.output
    assert f"cannot serve on ws://127.0.0.1:{port}" in bridge.output and "Traceback" not in bridge.output


@pytest.mark.ros
def test_client_sees_the_graph_and_decodes_joint_states(rclpy_context: Any, start_node: Callable) -> None:
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from websockets.sync.client import connect

    port = _free_port()
    from std_msgs.msg import String

    from gpc_msgs_py.qos import LATCHED_QOS

    node = Node("foxglove_test", context=rclpy_context)
    pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
    # standing in for the simulator, the one publisher of the latched description (robot_state_publisher takes it)
    description = node.create_publisher(String, ROBOT_DESCRIPTION_TOPIC, LATCHED_QOS)
    description.publish(String(data=read_urdf(None)))
    rsp = start_node([str(resolve_executable("puma_sim", "robot_state_publisher"))], name="rsp")
    bridge = start_node([str(resolve_executable("gpc_bringup", "foxglove_bridge")), "--port", str(port),
                         "--discovery-period", "0.2"], name="bridge")
    try:
        wait_until(lambda: pub.get_subscription_count() >= 1 or not rsp.alive(), 30.0, "robot_state_publisher on /joint_states")
        assert rsp.alive(), rsp.output
        wait_until(lambda: "Foxglove WebSocket server on" in bridge.output or not bridge.alive(), 30.0, "the bridge's server")
        assert bridge.alive(), bridge.output
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10, max_size=None) as ws:
            _check_session(FoxgloveClient(ws), pub)
    finally:
        node.destroy_node()
    assert bridge.stop() == 0, bridge.output


def _check_session(client: FoxgloveClient, pub: Any) -> None:
    """Advertised channels and schemas, subscribe-on-demand, >= 100 states decoded by rosbags, unsubscribe."""
    from rosbags.typesys import Stores, get_typestore

    assert client.ws.subprotocol == SUBPROTOCOL
    wanted = {JOINT_STATES_TOPIC, TF_TOPIC, ROBOT_DESCRIPTION_TOPIC}
    wait_until(lambda: wanted <= set(client.channels), 30.0, "the bridge to advertise /joint_states, /tf and /robot_description",
               poll=client.pump)
    assert client.server_info.get("name") == "gpc foxglove_bridge"
    for topic in sorted(wanted):
        msgtype = TOPIC_TYPES[topic]
        ch = client.channels[topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", msgtype, "ros2msg")
        assert ch["schema"] == message_definition(msgtype)
    # no client subscription yet: the bridge holds no ROS subscription to /joint_states
    assert pub.get_subscription_count() == 1
    client.subscribe(1, JOINT_STATES_TOPIC)
    client.subscribe(2, ROBOT_DESCRIPTION_TOPIC)
    wait_until(lambda: pub.get_subscription_count() == 2, 20.0, "the bridge to subscribe /joint_states", poll=client.pump)
    sent = []
    for k in range(N_STATES):
        q = [0.001 * k + 0.1 * i for i in range(6)]
        sent.append(q)
        pub.publish(make_joint_state(list(JOINT_NAMES), 10**6 * k, q, [0.0] * 6, [0.0] * 6))
    assert pub.wait_for_all_acked(), "a subscriber did not acknowledge /joint_states"
    wait_until(lambda: len(client.messages.get(1, [])) >= N_STATES and client.messages.get(2), 30.0,
               f"{N_STATES} joint states and the robot description at the client", poll=client.pump)
    store = get_typestore(Stores.ROS2_JAZZY)
    states = [store.deserialize_cdr(payload, TOPIC_TYPES[JOINT_STATES_TOPIC]) for _t, payload in client.messages[1]]
    assert len(states) == N_STATES
    assert [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in states] == [10**6 * k for k in range(N_STATES)]
    assert all(list(s.name) == list(JOINT_NAMES) for s in states)
    assert_allclose([s.position for s in states], sent, rtol=0, atol=0)
    (_t, payload), = client.messages[2]
    assert store.deserialize_cdr(payload, "std_msgs/msg/String").data == read_urdf(None)
    # the last client unsubscribes: the bridge drops its ROS subscription
    client.unsubscribe(1)
    wait_until(lambda: pub.get_subscription_count() == 1, 20.0, "the bridge to unsubscribe /joint_states", poll=client.pump)


@pytest.mark.ros
def test_sim_time_is_broadcast_and_stamps_the_messages(rclpy_context: Any, start_node: Callable) -> None:
    from builtin_interfaces.msg import Time
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from websockets.sync.client import connect

    from gpc_msgs_py.contract import CLOCK_TOPIC
    from gpc_msgs_py.qos import CLOCK_QOS

    port = _free_port()
    node = Node("foxglove_time_test", context=rclpy_context)
    clock = node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
    pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
    bridge = start_node([str(resolve_executable("gpc_bringup", "foxglove_bridge")), "--port", str(port), "--discovery-period", "0.2",
                         "--ros-args", "-p", "use_sim_time:=true"], name="bridge")
    try:
        wait_until(lambda: clock.get_subscription_count() >= 1 or not bridge.alive(), 30.0, "the bridge on /clock")
        assert bridge.alive(), bridge.output
        wait_until(lambda: "Foxglove WebSocket server on" in bridge.output, 30.0, "the bridge's server")
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10) as ws:
            client = FoxgloveClient(ws)
            wait_until(lambda: JOINT_STATES_TOPIC in client.channels, 30.0, "/joint_states advertised", poll=client.pump)
            assert "time" in client.server_info["capabilities"]
            client.subscribe(1, JOINT_STATES_TOPIC)
            wait_until(lambda: pub.get_subscription_count() == 1, 20.0, "the bridge to subscribe /joint_states", poll=client.pump)
            clock.publish(Clock(clock=Time(sec=7, nanosec=250_000_000)))
            wait_until(lambda: 7_250_000_000 in client.times, 20.0, "the time broadcast", poll=client.pump)
            for k in range(5):
                pub.publish(make_joint_state(list(JOINT_NAMES), 7_250_000_000 + k, [0.0] * 6, [0.0] * 6, [0.0] * 6))
            wait_until(lambda: len(client.messages.get(1, [])) >= 5, 20.0, "5 joint states", poll=client.pump)
            assert [t for t, _payload in client.messages[1]] == [7_250_000_000] * 5
    finally:
        node.destroy_node()
    assert bridge.stop() == 0, bridge.output
