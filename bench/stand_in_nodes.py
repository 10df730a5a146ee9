"""Stand-in nodes that do no work: the lockstep stack's topology, topics, QoS and messages per step.

The ceiling of the separate-process layout: what rclpy and DDS alone cost for the messages the
stack exchanges. One role per process, like the main job::

    python bench/stand_in_nodes.py sim --steps 10000 [--clock-every 10] [--pose-every 10]
    python bench/stand_in_nodes.py controller joint1 [--status-every N]
    python bench/stand_in_nodes.py recorder | trajectory | state_publisher

- ``sim`` (``/puma_sim``): ``/robot_description`` latched once; per step one ``JointState`` of the six
  joints on ``/joint_states``, ``/clock`` every ``clock_every`` states and ``/flange_pose`` every
  ``pose_every``; steps when all six controllers answered the state (lockstep), from the command
  callback that completes the set; ``/diagnostics`` at 1 Hz. It waits for every subscriber (six
  controllers and the state publisher on the states, the recorder on every stream, every sim-time
  node on ``/clock``) and 0.2 s more, then runs ``steps`` steps and prints
  one JSON line: ``{"steps", "sim_time_s", "stepping_wall_s", "rtf"}``.
- ``controller <joint>`` (``/gpc/<joint>``): answers each state with one ``JointState`` on
  ``/effort_commands`` (stamped with the state's stamp) and one status ``JointState`` on
  ``/gpc/<joint>/status`` (the controller's layout: one per ``--status-every`` states, default the
  controllers' ``status_every``, each with the rows of its steps, θ̂ of 4); takes ``/reference_trajectory``; ``/diagnostics`` at 1 Hz. Like the real nodes,
  the simulator and controller stand-ins publish serialized messages (``gpc_msgs_py.cdr``).
- ``trajectory`` (``/trajectory_publisher``): one ``JointTrajectory`` on ``/reference_trajectory``, latched.
- ``state_publisher`` (``/robot_state_publisher``): takes ``/joint_states`` serialised and
  ``/robot_description``; sends a prebuilt ``TFMessage`` of 7 transforms on ``/tf`` every
  10th state (100 Hz of simulated time at 1 kHz); ``/diagnostics`` at 1 Hz.
- ``recorder`` (``/mcap_recorder``): discovers topics every 0.2 s and subscribes to every one in raw
  mode with rosbag2's adapted QoS (as ``mcap_recorder`` does) and drops the bytes; on stop it takes
  what is still queued, then prints one JSON line of the messages it took per topic.

Every node but the recorder runs on simulation time (``use_sim_time``), as in the main job, and
all spin as the stack's nodes do (:func:`gpc_msgs_py.node_runtime.run_node`).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from gpc_bringup.recorder_node import adapted_qos
from gpc_msgs_py.contract import (
    CLOCK_TOPIC, DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, FLANGE_POSE_TOPIC, JOINT_NAMES, JOINT_STATES_TOPIC,
    REFERENCE_TRAJECTORY_TOPIC, ROBOT_DESCRIPTION_TOPIC, TF_TOPIC, status_topic,
)
from gpc_msgs_py.node_runtime import run_node
from gpc_msgs_py.qos import CLOCK_QOS, COMMAND_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS
from gpc_msgs_py.cdr import JointStateCdr
from gpc_msgs_py.messages import EffortCommandCdr
from gpc_msgs_py.status import StatusAggregator

DT_NS = 1_000_000
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
SETTLE_S = 0.2
REPUBLISH_S = 0.5
N_TRANSFORMS = 7


def _steady_timer(node: Node, period_s: float, callback: Any) -> Any:
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def _diagnostics(node: Node) -> Any:
    pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
    name = node.get_fully_qualified_name()

    def publish() -> None:
        pub.publish(DiagnosticArray(status=[DiagnosticStatus(name=name, message="stand-in",
                                                             values=[KeyValue(key="steps", value="0")])]))
    return _steady_timer(node, 1.0, publish)


class SimStandIn(Node):
    """Lockstep source of states; steps when all six controllers answered."""

    def __init__(self, steps: int, clock_every: int, pose_every: int, **kwargs: Any) -> None:
        super().__init__("puma_sim", **kwargs)
        self.steps, self.clock_every, self.pose_every = steps, clock_every, pose_every
        self.done = False
        self.k = -1
        self.answered: set[str] = set()
        self.t0 = self.t_end = 0.0
        self.ready_at: float | None = None
        self.finished_at: float | None = None
        self.last_publish = 0.0
        desc = self.create_publisher(String, ROBOT_DESCRIPTION_TOPIC, LATCHED_QOS)
        desc.publish(String(data="<robot name='stand_in'/>"))
        self.js_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        self.clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, FLANGE_POSE_TOPIC, STATE_QOS)
        self.create_subscription(JointState, EFFORT_COMMANDS_TOPIC, self._on_command, COMMAND_QOS)
        self.js = JointStateCdr(JOINT_NAMES)  # serialized directly, as puma_sim does
        self.clock = ClockMsg()
        self.pose = PoseStamped()
        self.pose.header.frame_id = "base_link"
        self._diag = _diagnostics(self)
        self._watch = _steady_timer(self, 0.05, self._on_watchdog)

    def _publish(self) -> None:
        k = self.k
        sec, nsec = divmod(k * DT_NS, 1_000_000_000)
        x = 1e-6 * k
        msg = self.js.encode(k * DT_NS, [x, x, x, x, x, x], [x, x, x, x, x, x], [x, x, x, x, x, x])
        if k % self.clock_every == 0 or k == self.steps:
            self.clock.clock.sec, self.clock.clock.nanosec = sec, nsec
            self.clock_pub.publish(self.clock)
        self.js_pub.publish(msg)
        if self.pose_every > 0 and k % self.pose_every == 0:
            self.pose.header.stamp.sec, self.pose.header.stamp.nanosec = sec, nsec
            self.pose_pub.publish(self.pose)
        self.last_publish = time.monotonic()

    def _on_command(self, msg: JointState) -> None:
        if self.k < 0 or self.k >= self.steps:
            return
        st = msg.header.stamp
        if st.sec * 1_000_000_000 + st.nanosec != self.k * DT_NS:
            return
        self.answered.update(msg.name)
        if len(self.answered) == len(JOINT_NAMES):
            self.answered.clear()
            self.k += 1
            self._publish()
            if self.k == self.steps:
                self.t_end = time.monotonic()
                wall = self.t_end - self.t0
                sim_s = self.steps * DT_NS * 1e-9
                print(json.dumps({"steps": self.steps, "sim_time_s": sim_s, "stepping_wall_s": wall,
                                  "rtf": sim_s / wall, "started_monotonic": self.t0}), flush=True)
                self.finished_at = time.monotonic()

    def _ready(self) -> bool:
        """Every subscriber of the main job is matched: six controllers, the state publisher, the recorder."""
        def nodes_on(topic: str) -> list[str]:
            return [f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in self.get_subscriptions_info_by_topic(topic)]

        on_states = nodes_on(JOINT_STATES_TOPIC)
        if sum(n.startswith("/gpc/") for n in on_states) < len(JOINT_NAMES) or "/robot_state_publisher" not in on_states:
            return False
        if self.count_publishers(EFFORT_COMMANDS_TOPIC) < len(JOINT_NAMES):
            return False
        recorded = (JOINT_STATES_TOPIC, CLOCK_TOPIC, EFFORT_COMMANDS_TOPIC, FLANGE_POSE_TOPIC, TF_TOPIC,
                    *(status_topic(j) for j in JOINT_NAMES))
        if not all("/mcap_recorder" in nodes_on(t) for t in recorded):
            return False
        return self.count_subscribers(CLOCK_TOPIC) >= len(JOINT_NAMES) + 4  # every sim-time node, the recorder

    def _on_watchdog(self) -> None:
        now = time.monotonic()
        if self.k < 0:
            if self.ready_at is None:
                if self._ready():
                    self.ready_at = now
            elif now - self.ready_at >= SETTLE_S:
                self.k = 0
                self.t0 = now
                self._publish()
        elif self.k >= self.steps:
            if self.finished_at is not None and now - self.finished_at > 0.25:
                self.done = True
        elif now - self.last_publish >= REPUBLISH_S:
            self._publish()


class ControllerStandIn(Node):
    """Answers each state with one command and one status, computing nothing."""

    def __init__(self, joint: str, status_every: int, **kwargs: Any) -> None:
        super().__init__(joint, namespace="gpc", **kwargs)
        self.cmd = EffortCommandCdr([joint])  # serialized directly, as gpc_node does
        self.cmd_pub = self.create_publisher(JointState, EFFORT_COMMANDS_TOPIC, COMMAND_QOS)
        self.status_pub = self.create_publisher(JointState, status_topic(joint), STATUS_QOS)
        self.encode = StatusAggregator(status_every, serialized=True).add  # as gpc_node
        self.theta = [0.1, 0.2, 0.3, 0.4]
        self.create_subscription(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, lambda _m: None, LATCHED_QOS)
        self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, STATE_QOS)
        self._diag = _diagnostics(self)

    def _on_state(self, msg: JointState) -> None:
        st = msg.header.stamp
        stamp_ns = st.sec * 1_000_000_000 + st.nanosec
        self.cmd_pub.publish(self.cmd.encode(stamp_ns, (0.0,)))
        status = self.encode(stamp_ns, "nr", 0.0, 1, True, 1.0, 0.0, 0.0, 0.0, 0.0,
                             0.0, False, self.theta)
        if status is not None:
            self.status_pub.publish(status)


class TrajectoryStandIn(Node):
    """One latched reference trajectory."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("trajectory_publisher", **kwargs)
        pub = self.create_publisher(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, LATCHED_QOS)
        msg = JointTrajectory(joint_names=list(JOINT_NAMES))
        for t in (0, 4):
            p = JointTrajectoryPoint(positions=[0.0] * 6, velocities=[0.0] * 6, accelerations=[0.0] * 6)
            p.time_from_start.sec = t
            msg.points.append(p)
        pub.publish(msg)


class StatePublisherStandIn(Node):
    """A prebuilt /tf every 10th state."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("robot_state_publisher", **kwargs)
        self.n = 0
        self.tf = TFMessage(transforms=[TransformStamped() for _ in range(N_TRANSFORMS)])
        self.tf_pub = self.create_publisher(TFMessage, TF_TOPIC, TF_QOS)
        self.create_subscription(String, ROBOT_DESCRIPTION_TOPIC, lambda _m: None, LATCHED_QOS)
        self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, STATE_QOS, raw=True)
        self._diag = _diagnostics(self)

    def _on_state(self, _cdr: bytes) -> None:
        if self.n % 10 == 0:
            self.tf_pub.publish(self.tf)
        self.n += 1


class RecorderStandIn(Node):
    """Subscribes to every topic in raw mode, as mcap_recorder does, and drops the bytes."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mcap_recorder", **kwargs)
        self.subs: dict[str, Any] = {}
        self.counts: dict[str, list[int]] = {}
        self._diag = _diagnostics(self)
        self._timer = _steady_timer(self, 0.2, self._discover)
        self._discover()

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or any(part.startswith("_") for part in name.split("/")) or len(types) != 1:
                continue
            pubs = self.get_publishers_info_by_topic(name)
            if not pubs:
                continue
            pkg, ns, cls = types[0].split("/")
            msg_class = getattr(__import__(f"{pkg}.{ns}", fromlist=[cls]), cls)
            count = self.counts.setdefault(name, [0])

            def on_message(_data: bytes, count: list[int] = count) -> None:
                count[0] += 1
            self.subs[name] = self.create_subscription(msg_class, name, on_message, adapted_qos(
                [p.qos_profile for p in pubs]), raw=True)

    drain_timeout_s = 8.0

    def drain_pending(self) -> bool:
        """True while messages still arrive after a stop (run_node keeps spinning, as for mcap_recorder)."""
        total = sum(c[0] for c in self.counts.values())
        changed = total != getattr(self, "_drained", -1)
        self._drained = total
        return changed

    def close(self) -> None:
        print(json.dumps({"recorded": {t: c[0] for t, c in sorted(self.counts.items())}}), flush=True)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[:len(argv) - len(ros_args)]
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("role", choices=("sim", "controller", "recorder", "trajectory", "state_publisher"))
    p.add_argument("joint", nargs="?", choices=JOINT_NAMES)
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--clock-every", type=int, default=10)
    p.add_argument("--pose-every", type=int, default=10)
    p.add_argument("--status-every", type=int, default=None,
                   help="one status per this many steps (default: the controllers' status_every)")
    a = p.parse_args(own)
    if a.status_every is None:
        from gpc_controller.parameters import PARAMETERS as GPC_PARAMETERS  # imports numba: only when needed

        a.status_every = int(GPC_PARAMETERS["status_every"].default)
    sim_time = ["-p", "use_sim_time:=true"] if a.role != "recorder" else []
    args = [sys.argv[0], "--ros-args", *sim_time, *ros_args[1:]]
    factories = {
        "sim": lambda: SimStandIn(a.steps, a.clock_every, a.pose_every),
        "controller": lambda: ControllerStandIn(a.joint or "joint1", a.status_every),
        "recorder": RecorderStandIn,
        "trajectory": TrajectoryStandIn,
        "state_publisher": StatePublisherStandIn,
    }
    return run_node(factories[a.role], args)


if __name__ == "__main__":
    sys.exit(main())
