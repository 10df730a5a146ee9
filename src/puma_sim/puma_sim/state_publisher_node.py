"""``robot_state_publisher``: /tf from /joint_states and the URDF of the simulated arm.

Thin node over :class:`puma_sim.kinematic_tree.KinematicTree`, doing what ROS 2's
robot_state_publisher does for this stack, with one difference: it does not publish
``/robot_description``. The simulator publishes the URDF it runs there (latched), and one topic has one
publisher, so a late subscriber (Foxglove, the recorder) never sees two descriptions that disagree:

- with ``robot_description`` empty (the default) it subscribes to ``/robot_description`` (reliable,
  transient local, depth 1) and computes /tf from the description received; until one arrives, states
  are counted and dropped. A later, different description (a restarted simulator) replaces it; an
  unusable one is logged and counted, and the previous one kept;
- with ``robot_description`` set (URDF text or a path; for joint states that come from elsewhere, e.g.
  a replayed bag that holds its own ``/robot_description``) it uses that URDF and does not subscribe;
- subscribes ``/joint_states`` in raw mode and reads only the header stamp from the CDR bytes; a state
  whose stamp enters a new ``1/publish_frequency`` interval is deserialised and its transforms are sent on
  ``/tf`` (tf2_msgs/TFMessage, one message holding every joint's parent-to-child transform, stamped with
  the state's stamp). Re-published lockstep states (same stamp) are not sent twice;
- the fixed ``flange`` joint is sent on ``/tf`` with every message too (robot_state_publisher would
  put it on ``/tf_static``), so each /tf message holds the whole chain ``base_link`` … ``flange``;
- a state missing a joint of the description is counted and logged (throttled), never published;
- in-loop (``StatePublisherNode(in_loop=True)``, the composed layout) it subscribes to no
  ``/joint_states``: the simulator's loop in the same process hands it each state
  (:meth:`StatePublisherNode.observe_state`), with the same interval rule;
- ``/diagnostics`` at 1 Hz: states received, /tf messages sent, states rejected.
"""
from __future__ import annotations

import sys
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from gpc_msgs_py.cdr import TFMessageCdr, header_stamp_ns
from gpc_msgs_py.contract import DIAGNOSTICS_TOPIC, JOINT_STATES_TOPIC, ROBOT_DESCRIPTION_TOPIC, TF_TOPIC
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.node_runtime import ConfigError, Rejections, call_now, check_overrides, declare_parameters, run_node
from gpc_msgs_py.qos import LATCHED_QOS, STATE_QOS, STATUS_QOS
from puma_sim.kinematic_tree import KinematicTree, KinematicTreeError
from puma_sim.state_publisher_parameters import PARAMETERS
from puma_sim.urdf import UrdfError, read_urdf

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - scripts/setup builds tf2_msgs when no ROS install provides it
    TFMessage = None

TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
"""/tf as tf2's TransformBroadcaster offers it (reliable, volatile, depth 100)."""
JOINT_STATES_QOS = STATE_QOS
"""The simulator's own profile (depth 2000): a burst of states while this process is descheduled is
queued, not overwritten. Every state is taken, a callback each (taking the queue from a timer instead
measured no cheaper: the middleware's receive thread wakes per message either way)."""
DIAGNOSTICS_PERIOD_S = 1.0


class StatePublisherNode(Node):
    """Publish the arm's /tf from /joint_states and the URDF (the simulator's /robot_description, or a parameter)."""

    def __init__(self, *, in_loop: bool = False, **kwargs: Any) -> None:
        super().__init__(PARAMETERS.label.lstrip("/"), **kwargs)
        self.in_loop = bool(in_loop)
        self.call_in_loop: Callable[[Callable[[], None]], None] = call_now
        """Where a new description is applied: at once, or between the in-loop simulator's steps."""
        declare_parameters(self, PARAMETERS)
        check_overrides(self)
        if TFMessage is None:
            raise ConfigError("tf2_msgs is not importable: run scripts/setup (it builds tf2_msgs) or source a ROS install")
        source = str(self.get_parameter("robot_description").value)
        self.urdf: str | None = None
        self.tree: KinematicTree | None = None
        self.from_topic = source.strip() == ""
        if not self.from_topic:
            try:
                self._use(read_urdf(source))
            except (UrdfError, KinematicTreeError) as exc:
                raise ConfigError(f"parameter robot_description: {exc}") from None
        self.period_ns = max(1, round(1e9 / float(self.get_parameter("publish_frequency").value)))
        self._last_bucket: int | None = None
        self.received = 0
        self.sent = 0
        self.descriptions = 0
        self.rejections = Rejections(self)

        self.tf_pub = self.create_publisher(TFMessage, TF_TOPIC, TF_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
        if self.from_topic:
            self.create_subscription(String, ROBOT_DESCRIPTION_TOPIC, self._on_description, LATCHED_QOS)
            self.get_logger().info(f"waiting for the URDF on {ROBOT_DESCRIPTION_TOPIC}")
        if not self.in_loop:
            self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, JOINT_STATES_QOS, raw=True)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        if self.tree is not None:
            self._log_tree("robot_description parameter")

    def _use(self, urdf: str) -> None:
        """Compute /tf from ``urdf`` from now on (raises :class:`KinematicTreeError` if it is unusable)."""
        tree = KinematicTree.from_urdf(urdf)
        self.urdf, self.tree = urdf, tree
        self._tf_cdr = TFMessageCdr([(joint.parent, joint.child) for joint in tree.joints])
        self._last_bucket = None

    def _log_tree(self, origin: str) -> None:
        tree = self.tree
        self.get_logger().info(
            f"publishing /tf of {len(tree.joints)} joints ({tree.root} -> {tree.joints[-1].child}) from the {origin}, "
            f"at {1e9 / self.period_ns:g} Hz of state time")

    def _on_description(self, msg: String) -> None:
        self.call_in_loop(lambda: self._take_description(msg))

    def _take_description(self, msg: String) -> None:
        if msg.data == self.urdf:
            return
        try:
            self._use(msg.data)
        except KinematicTreeError as exc:
            self.rejections.reject("description", f"{ROBOT_DESCRIPTION_TOPIC} is unusable, keeping the previous one: {exc}")
            return
        self.descriptions += 1
        self._log_tree(f"URDF on {ROBOT_DESCRIPTION_TOPIC}")

    def _on_state(self, cdr: bytes) -> None:
        self.received += 1
        if self.tree is None:
            return
        try:
            stamp_ns = header_stamp_ns(cdr)
        except MessageError as exc:
            self.rejections.reject(exc.kind, str(exc))
            return
        bucket = stamp_ns // self.period_ns
        if bucket == self._last_bucket:
            return
        msg = deserialize_message(cdr, JointState)
        self._send(stamp_ns, bucket, msg.name, msg.position)

    def observe_state(self, stamp_ns: int, names: Sequence[str], position_rad: Sequence[float]) -> None:
        """In-loop: take the state ``stamp_ns`` directly (what ``/joint_states`` carries)."""
        self.received += 1
        if self.tree is None:
            return
        bucket = stamp_ns // self.period_ns
        if bucket != self._last_bucket:
            self._send(stamp_ns, bucket, names, position_rad)

    def _send(self, stamp_ns: int, bucket: int, names: Sequence[str], position_rad: Sequence[float]) -> None:
        tree = self.tree
        assert tree is not None
        q = tree.positions_from_names(names, position_rad)
        if q is None:
            self.rejections.reject("incomplete", f"state at {stamp_ns} ns lacks a finite position of one of {list(tree.movable)}")
            return
        self._last_bucket = bucket
        # Serialized directly (gpc_msgs_py.cdr): building the nested TFMessage cost most of the publish.
        self.tf_pub.publish(self._tf_cdr.encode(stamp_ns, tree.transform_values(q)))
        self.sent += 1

    def _publish_diagnostics(self) -> None:
        values = {"states_received": self.received, "tf_published": self.sent, "rejected": self.rejections.total,
                  "descriptions_received": self.descriptions}
        waiting = self.tree is None
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if waiting else DiagnosticStatus.OK,
                                  name=self.get_fully_qualified_name(),
                                  message=f"waiting for {ROBOT_DESCRIPTION_TOPIC}" if waiting else f"{self.sent} /tf messages",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


def main(args: list[str] | None = None) -> int:
    """Entry point of the ``robot_state_publisher`` executable."""
    return run_node(StatePublisherNode, args)


if __name__ == "__main__":
    sys.exit(main())
