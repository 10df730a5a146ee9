"""``foxglove_bridge``: every topic of the ROS graph, live, on Foxglove's WebSocket protocol.

Built on ``foxglove-sdk`` (``foxglove.start_server``, subprotocol ``foxglove.sdk.v1``), it serves what the
C++ foxglove_bridge serves for the data plane, so the Foxglove app connects to ``ws://127.0.0.1:8765``
as usual:

- every non-hidden topic whose message type is importable is advertised as a channel with message
  encoding ``cdr`` and a ``ros2msg`` schema: the ``.msg`` text with its dependencies, built exactly as
  the bag writer builds it (:func:`gpc_msgs_py.bag.schema.message_definition`); the graph is re-read
  every ``--discovery-period`` seconds, and vanished topics are unadvertised;
- a ROS subscription exists only while at least one client is subscribed to its channel: with no client
  the bridge takes no message, so it adds no reader to the lockstep loop's topics. Subscriptions are raw
  (the CDR bytes are forwarded, never deserialised), with the QoS rosbag2 would request from the
  publishers' offers (:func:`gpc_bringup.recorder_node.adapted_qos`), so latched topics such as
  ``/robot_description`` reach a late client;
- with ``use_sim_time`` (``--ros-args -p use_sim_time:=true``) messages carry the ROS clock's time and
  the server broadcasts it (capability ``time``), like the C++ bridge; otherwise the receive wall time;
- the SDK keeps at most ``--backlog`` messages per client and drops the oldest for a slow client, so
  a client never holds the ROS side back.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import threading
from collections import Counter
from typing import Any, Callable, Sequence

import foxglove
from foxglove.websocket import Capability, ChannelView, Client
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from gpc_bringup.recorder_node import adapted_qos
from gpc_msgs_py.bag.errors import BagSchemaError
from gpc_msgs_py.bag.schema import SCHEMA_ENCODING, message_definition, normalize_msgtype
from gpc_msgs_py.contract import CLOCK_TOPIC
from gpc_msgs_py.node_runtime import ConfigError, run_node

BRIDGE_NODE = "/foxglove_bridge"
DEFAULT_ADDRESS = "127.0.0.1"
DEFAULT_PORT = 8765
MESSAGE_ENCODING = "cdr"
APPLY_PERIOD_S = 0.05


def _hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/"))


def _importable(msgtype: str) -> bool:
    pkg, ns, name = msgtype.split("/")
    try:
        return hasattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except ImportError:
        return False


def _message_class(msgtype: str) -> type:
    pkg, ns, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


class _Listener(foxglove.ServerListener):
    """Collects client (un)subscriptions from the SDK's threads; the node applies them on its own thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.wanted: Counter[str] = Counter()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.wanted[channel.topic] += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.wanted[channel.topic] -= 1
            if self.wanted[channel.topic] <= 0:
                del self.wanted[channel.topic]

    def topics(self) -> set[str]:
        with self.lock:
            return set(self.wanted)


class FoxgloveBridgeNode(Node):
    """Advertise the graph's topics to Foxglove clients and forward the subscribed ones as CDR."""

    def __init__(self, address: str = DEFAULT_ADDRESS, port: int = DEFAULT_PORT, discovery_period_s: float = 1.0,
                 backlog: int = 1024, **kwargs: Any) -> None:
        super().__init__(BRIDGE_NODE.lstrip("/"), **kwargs)
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self.listener = _Listener()
        self.channels: dict[str, tuple[str, foxglove.Channel]] = {}
        self.subscriptions_by_topic: dict[str, Any] = {}
        self.forwarded = 0
        capabilities = [Capability.Time] if self.sim_time else []
        try:
            self.server = foxglove.start_server(name="gpc foxglove_bridge", host=address, port=port,
                                                capabilities=capabilities, server_listener=self.listener,
                                                supported_encodings=[MESSAGE_ENCODING], message_backlog_size=backlog)
        except Exception as exc:  # the SDK raises its own error type for bind failures
            raise ConfigError(f"cannot serve on ws://{address}:{port}: {' '.join(str(exc).split())}") from None
        self.get_logger().info(f"Foxglove WebSocket server on ws://{address}:{self.server.port}")
        if self.sim_time:
            from rosgraph_msgs.msg import Clock as ClockMsg

            from gpc_msgs_py.qos import CLOCK_QOS

            self.create_subscription(ClockMsg, CLOCK_TOPIC, self._on_clock, CLOCK_QOS)
        self._discover()
        # Graph scans and (un)subscriptions run on wall time: under use_sim_time the ROS clock may stand still.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(discovery_period_s, self._discover, clock=steady)
        self.create_timer(APPLY_PERIOD_S, self._apply_subscriptions, clock=steady)

    @property
    def port(self) -> int:
        """The port actually served (``--port 0`` picks a free one)."""
        return int(self.server.port)

    def _on_clock(self, msg: Any) -> None:
        self.server.broadcast_time(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _discover(self) -> None:
        seen = set()
        for topic, types in self.get_topic_names_and_types():
            if _hidden(topic) or len(types) != 1 or not self.count_publishers(topic):
                continue
            msgtype = normalize_msgtype(types[0])
            seen.add(topic)
            known = self.channels.get(topic)
            if known is not None and known[0] == msgtype:
                continue
            if known is not None:
                self._drop(topic)
            if not _importable(msgtype):
                continue
            try:
                schema = foxglove.Schema(name=msgtype, encoding=SCHEMA_ENCODING, data=message_definition(msgtype).encode())
            except BagSchemaError as exc:
                self.get_logger().warning(f"not advertising {topic}: {exc}")
                continue
            self.channels[topic] = (msgtype, foxglove.Channel(topic, message_encoding=MESSAGE_ENCODING, schema=schema))
        for topic in set(self.channels) - seen:
            self._drop(topic)

    def _drop(self, topic: str) -> None:
        sub = self.subscriptions_by_topic.pop(topic, None)
        if sub is not None:
            self.destroy_subscription(sub)
        _msgtype, channel = self.channels.pop(topic)
        channel.close()

    def _apply_subscriptions(self) -> None:
        wanted = self.listener.topics() & set(self.channels)
        for topic in set(self.subscriptions_by_topic) - wanted:
            self.destroy_subscription(self.subscriptions_by_topic.pop(topic))
        for topic in wanted - set(self.subscriptions_by_topic):
            msgtype, channel = self.channels[topic]
            qos = adapted_qos([p.qos_profile for p in self.get_publishers_info_by_topic(topic)])
            self.subscriptions_by_topic[topic] = self.create_subscription(
                _message_class(msgtype), topic, self._forwarder(channel), qos, raw=True)

    def _forwarder(self, channel: foxglove.Channel) -> Callable[[bytes], None]:
        clock = self.get_clock()

        def forward(cdr: bytes) -> None:
            channel.log(cdr, log_time=clock.now().nanoseconds)
            self.forwarded += 1

        return forward

    def close(self) -> None:
        """Stop the WebSocket server (``run_node`` calls this on every exit path)."""
        self.server.stop()


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    """The bridge's own options (ROS arguments removed first)."""
    parser = argparse.ArgumentParser(prog="foxglove_bridge", description=__doc__.split("\n\n")[0])
    parser.add_argument("--address", default=DEFAULT_ADDRESS, help=f"interface to listen on (default {DEFAULT_ADDRESS})")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"TCP port; 0 picks a free one (default {DEFAULT_PORT})")
    parser.add_argument("--discovery-period", type=float, default=1.0, metavar="S", help="seconds between graph scans (default 1)")
    parser.add_argument("--backlog", type=int, default=1024, help="messages buffered per client before the oldest is dropped")
    args = parser.parse_args(list(argv))
    if not 0 <= args.port <= 65535:
        parser.error(f"--port={args.port} must be in 0..65535")
    if not args.discovery_period > 0:
        parser.error(f"--discovery-period={args.discovery_period} must be > 0")
    if args.backlog < 1:
        parser.error(f"--backlog={args.backlog} must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``foxglove_bridge`` executable."""
    full = list(sys.argv if argv is None else argv)
    args = parse_args(remove_ros_args(full)[1:])
    foxglove.set_log_level("WARN")

    def factory() -> FoxgloveBridgeNode:
        return FoxgloveBridgeNode(args.address, args.port, args.discovery_period, args.backlog)

    factory.__name__ = "foxglove_bridge"
    return run_node(factory, full)


if __name__ == "__main__":
    sys.exit(main())
