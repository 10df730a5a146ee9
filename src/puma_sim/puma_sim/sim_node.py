"""The ``puma_sim`` node: wires parameters, topics, timers and a service to the simulator core.

Publishes ``/joint_states`` (measured position and velocity; effort = torque applied in the step that
led to this state; ``header.stamp`` = ``k * dt`` of state k), ``/clock`` (every state), ``/flange_pose``
(every ``flange_pose_every`` states), ``/sim/true_joint_states`` (only with the measurement model on) and
``/diagnostics`` (1 Hz, plus one message at each timeout start and end). Serves ``/puma_sim/reset``.
Takes ``/effort_commands`` by the contract (:func:`gpc_msgs_py.messages.make_effort_command`).

Stepping, timeouts and the safe policy are in :mod:`puma_sim.stepping`. In ``lockstep`` the step runs
inside the command callback that completes the set of answers, so the loop costs one callback per
command. After the last of ``round(duration / dt)`` steps the final state is published, stepping stops,
and ``done`` is set about 0.25 s later so that the last messages reach their subscribers.

A reset (``/puma_sim/reset``) puts the arm back at ``initial_positions`` at rest; simulation time keeps
running, the pending state is re-published with the reset content and answers must come again.
"""
from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from gpc_msgs_py.contract import (
    BASE_FRAME, CLOCK_TOPIC, DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, FLANGE_POSE_TOPIC, JOINT_NAMES,
    JOINT_STATES_TOPIC, SIM_RESET_SERVICE, TRUE_JOINT_STATES_TOPIC,
)
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import parse_effort_command
from gpc_msgs_py.node_runtime import ConfigError, Rejections, check_overrides, declare_parameters, run_node
from gpc_msgs_py.qos import CLOCK_QOS, COMMAND_QOS, STATE_QOS, STATUS_QOS
from puma_sim.parameters import MODEL_PARAMETERS, PARAMETERS
from puma_sim.setup_from_parameters import SimParameterError, simulator_from_parameters
from puma_sim.stepping import SimStepper, TimeoutEvent

WATCHDOG_PERIOD_S = 0.01
FINISH_LINGER_S = 0.25
MAX_FREE_RUN_STEPS_PER_TICK = 200


def classify_message_error(text: str) -> str:
    """Map a :class:`MessageError` text from :mod:`gpc_msgs_py.messages` to a rejection kind."""
    if "unknown joint" in text:
        return "unknown_joint"
    if "values but name has" in text or "is empty but required" in text:
        return "length_mismatch"
    if "not finite" in text:
        return "non_finite"
    if "exceeds the limit" in text:
        return "out_of_limit"
    return "malformed"


class PumaSimNode(Node):
    """PUMA 560 simulator node (see the module docstring); ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("puma_sim", **kwargs)
        self.done = False
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        declare_parameters(self, PARAMETERS)
        check_overrides(self)
        self._configure()
        self.rejections = Rejections(self)
        self._republished = 0
        self._finished_at: float | None = None
        self._gate_open_at: float | None = None
        self._last_publish_s = 0.0
        self._last_rejections_total = 0

        self._js_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self._pose_pub = self.create_publisher(PoseStamped, FLANGE_POSE_TOPIC, STATE_QOS)
        self._true_pub = self.create_publisher(JointState, TRUE_JOINT_STATES_TOPIC, STATE_QOS) if self.measurement_on else None
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
        self.create_subscription(JointState, EFFORT_COMMANDS_TOPIC, self._on_command, COMMAND_QOS)
        self.create_service(Trigger, SIM_RESET_SERVICE, self._on_reset)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._js_msg = JointState()
        self._js_msg.name = list(self.robot.joint_names)
        self._true_msg = JointState()
        self._true_msg.name = list(self.robot.joint_names)
        self._clock_msg = ClockMsg()

        self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog, clock=self._steady)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self._rt_timer = None
        self.get_logger().info(
            f"puma_sim ready: {self.stepping}, dt={self.sim.dt_s:g} s, {self.stepper.total_steps} steps, "
            f"payload {self.robot.payload_mass_kg:g} kg, controlled {list(self.stepper.controlled)}")

    # ---------------------------------------------------------------------------------------------- setup
    def _p(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _configure(self) -> None:
        dt = float(self._p("dt"))
        duration = float(self._p("duration"))
        steps = round(duration / dt)
        if duration > 0.0 and abs(steps * dt - duration) > 1e-9 * max(1.0, duration):
            self.get_logger().warning(f"duration={duration:g} s is not a multiple of dt={dt:g} s; running {steps} steps")
        try:
            self.sim = simulator_from_parameters({name: self._p(name) for name in MODEL_PARAMETERS})
        except SimParameterError as exc:
            raise ConfigError(str(exc)) from None
        self.dynamics = self.sim.dynamics
        self.robot = self.dynamics.robot
        self.measurement_on = self.sim.measurement is not None
        self.stepping = self._p("stepping")
        controlled = list(self._p("controlled_joints"))
        bad = [j for j in controlled if j not in JOINT_NAMES]
        if bad or not controlled or len(set(controlled)) != len(controlled):
            raise ConfigError(f"controlled_joints={controlled!r} must be distinct names among {list(JOINT_NAMES)}, at least one")
        self.gate = self._parse_gate(self._p("wait_for_subscribers"))

        self.stepper = SimStepper(
            self.sim, joint_names=JOINT_NAMES, controlled=controlled, total_steps=steps,
            lockstep=self.stepping == "lockstep", command_timeout_s=float(self._p("command_timeout")),
            hold_steps=int(self._p("hold_steps")))
        self.republish_period = float(self._p("republish_period"))
        self.start_settle = float(self._p("start_settle"))
        self.flange_pose_every = int(self._p("flange_pose_every"))
        self.clock_every = int(self._p("clock_every"))
        self._tau_limits = [float(x) for x in self.robot.tau_max_nm]

    @staticmethod
    def _parse_gate(value: Any) -> list[tuple[str, int]]:
        if isinstance(value, (bytes, bytearray)) or value is None:
            value = list(value or [])
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"wait_for_subscribers={value!r} must be a list of 'topic:count' strings")
        gate = []
        for entry in value:
            topic, sep, count = entry.rpartition(":")
            if not sep or not topic.startswith("/") or not count.isdigit() or int(count) < 1:
                raise ConfigError(f"wait_for_subscribers entry {entry!r} must be '/topic:count' with count >= 1")
            gate.append((topic, int(count)))
        return gate

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        # Types and ranges are enforced by the descriptors (puma_sim.parameters) before this runs.
        for p in params:
            if p.name == "command_timeout":
                self.stepper.command_timeout_s = float(p.value)
            elif p.name == "hold_steps":
                self.stepper.hold_steps = int(p.value)
            elif p.name == "republish_period":
                self.republish_period = float(p.value)
            elif p.name == "flange_pose_every":
                self.flange_pose_every = int(p.value)
            elif p.name == "clock_every":
                self.clock_every = int(p.value)
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------------------------------------- publishing
    def _now_s(self) -> float:
        return time.monotonic()

    def _publish_state(self) -> None:
        sim = self.sim
        t_ns = sim.t_ns
        sec, nsec = divmod(t_ns, 1_000_000_000)
        q, qd = sim.measured()
        effort = sim.last_tau_applied_nm.tolist()
        msg = self._js_msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        msg.position, msg.velocity, msg.effort = q.tolist(), qd.tolist(), effort
        if sim.step_index % self.clock_every == 0 or self.stepper.finished:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nsec
            self._clock_pub.publish(self._clock_msg)
        self._js_pub.publish(msg)
        if self._true_pub is not None:
            tm = self._true_msg
            tm.header.stamp.sec, tm.header.stamp.nanosec = sec, nsec
            tm.position, tm.velocity, tm.effort = sim.q_rad.tolist(), sim.qd_rad.tolist(), effort
            self._true_pub.publish(tm)
        every = self.flange_pose_every
        if every > 0 and sim.step_index % every == 0:
            self._publish_pose(sec, nsec)
        self._last_publish_s = self._now_s()

    def _publish_pose(self, sec: int, nsec: int) -> None:
        import pinocchio as pin

        rot, pos = self.dynamics.flange_pose(self.sim.q_rad)
        quat = pin.Quaternion(rot)
        msg = PoseStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        msg.header.frame_id = BASE_FRAME
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos)
        msg.pose.orientation.x, msg.pose.orientation.y = float(quat.x), float(quat.y)
        msg.pose.orientation.z, msg.pose.orientation.w = float(quat.z), float(quat.w)
        self._pose_pub.publish(msg)

    def _status(self) -> DiagnosticStatus:
        st = self.stepper
        counts = st.counts()
        timed_out = st.timed_out
        braking = [j for j in timed_out if st.joints[st.index[j]].brake]
        rej_total = self.rejections.total
        if braking:
            level, message = DiagnosticStatus.ERROR, f"braking timed-out joints {braking}"
        elif timed_out:
            level, message = DiagnosticStatus.WARN, f"holding the last command of timed-out joints {timed_out}"
        elif rej_total > self._last_rejections_total:
            level, message = DiagnosticStatus.WARN, f"{rej_total - self._last_rejections_total} commands rejected since the last report"
        else:
            level, message = DiagnosticStatus.OK, "finished" if st.finished else ("running" if st.started else "waiting for the start gate")
        self._last_rejections_total = rej_total
        values = [
            ("steps", st.step_index), ("total_steps", st.total_steps), ("state_stamp_ns", self.sim.t_ns),
            ("stepping", self.stepping), ("finished", int(st.finished)), ("started", int(st.started)),
            ("republished", self._republished), ("rejected.total", rej_total),
            ("timed_out", ",".join(timed_out)), ("braking", ",".join(braking)),
        ]
        values += [(f"rejected.{k}", v) for k, v in sorted(self.rejections.counts.items())]
        for i, j in enumerate(JOINT_NAMES):
            values += [
                (f"timeouts.{j}", counts["timeouts"][j]), (f"saturation.{j}", int(self.sim.saturation_counts[i])),
                (f"velocity_limit.{j}", int(self.sim.velocity_limit_counts[i])),
                (f"late.{j}", counts["late"][j]), (f"missing.{j}", counts["missing"][j]),
            ]
        return DiagnosticStatus(level=level, name="puma_sim", message=message, hardware_id=self.robot.name,
                                values=[KeyValue(key=k, value=str(v)) for k, v in values])

    def _publish_diagnostics(self, extra: list[DiagnosticStatus] | None = None) -> None:
        msg = DiagnosticArray()
        sec, nsec = divmod(self.sim.t_ns, 1_000_000_000)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        msg.status = [self._status()] + list(extra or [])
        self._diag_pub.publish(msg)

    def _report_events(self, events: list[TimeoutEvent]) -> None:
        if not events:
            return
        extra = []
        for ev in events:
            level = DiagnosticStatus.ERROR if ev.started else DiagnosticStatus.WARN
            # Two call sites: rclpy's logger refuses a second severity from one source line.
            if ev.started:
                self.get_logger().error(ev.detail)
            else:
                self.get_logger().warning(ev.detail)
            extra.append(DiagnosticStatus(
                level=level, name="puma_sim/command_timeout", message=ev.detail, hardware_id=self.robot.name,
                values=[KeyValue(key="joint", value=ev.joint), KeyValue(key="event", value="start" if ev.started else "end"),
                        KeyValue(key="step", value=str(ev.step))]))
        self._publish_diagnostics(extra)

    # ---------------------------------------------------------------------------------------------- stepping
    def _step_and_publish(self, now_s: float) -> None:
        self.stepper.advance(now_s)
        self._publish_state()
        if self.stepper.finished:
            self._finish(now_s)

    def _finish(self, now_s: float) -> None:
        if self._finished_at is None:
            self._finished_at = now_s
            if self._rt_timer is not None:
                self._rt_timer.cancel()
            self._publish_diagnostics()
            self.get_logger().info(f"finished {self.stepper.step_index} steps ({self.sim.t_ns * 1e-9:g} s simulated)")

    def _on_command(self, msg: JointState) -> None:
        st = self.stepper
        if self._finished_at is not None or not st.started:
            if not st.started:
                self.rejections.reject("unknown_stamp", "command before state 0 was published")
            return
        try:
            cmd = parse_effort_command(msg, known_joints=JOINT_NAMES, effort_limits_nm=self._tau_limits)
        except MessageError as exc:
            self.rejections.reject(classify_message_error(str(exc)), str(exc))
            return
        now = self._now_s()
        res = st.offer(cmd.names, cmd.effort_nm, cmd.stamp_ns, now)
        if res.kind is not None:
            self.rejections.reject(res.kind, res.detail)
            return
        self._report_events(res.events)
        if st.lockstep and st.ready():
            self._step_and_publish(now)

    def _on_watchdog(self) -> None:
        now = self._now_s()
        st = self.stepper
        if self._finished_at is not None:
            if now - self._finished_at >= FINISH_LINGER_S:
                self.done = True
            return
        if not st.started:
            self._try_start(now)
            return
        self._report_events(st.check_timeouts(now))
        if not st.lockstep:
            return
        due = st.steps_due(now)
        if due or st.ready():
            for _ in range(min(due, MAX_FREE_RUN_STEPS_PER_TICK)):
                self._step_and_publish(now)
                if st.finished:
                    return
            return
        if now - self._last_publish_s >= self.republish_period:
            self._republished += 1
            self._publish_state()

    def _try_start(self, now: float) -> None:
        for topic, count in self.gate:
            if self.count_subscribers(topic) < count:
                return
        if self._gate_open_at is None:
            self._gate_open_at = now
            if self.gate:
                self.get_logger().info(f"start gate open: {self.gate}")
        if now - self._gate_open_at < self.start_settle:
            return
        self.stepper.begin(now)
        self._publish_state()
        if self.stepping == "realtime":
            self._rt_timer = self.create_timer(self.sim.dt_s, self._on_realtime_tick, clock=self._steady)

    def _on_realtime_tick(self) -> None:
        if self._finished_at is not None:
            return
        now = self._now_s()
        self._step_and_publish(now)

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.sim.reset()
        now = self._now_s()
        if self.stepper.started:
            self.stepper.reset(now)
            self._publish_state()
        response.success = True
        response.message = f"reset to the initial state at step {self.sim.step_index} (t={self.sim.t_ns} ns)"
        self.get_logger().info(response.message)
        return response


def main(args: list[str] | None = None) -> None:
    """Console entry point ``puma_sim``."""
    sys.exit(run_node(PumaSimNode, args))
