"""The ``puma_sim`` node: wires parameters, topics, timers and a service to the simulator core.

Publishes ``/joint_states`` (measured position and velocity; effort = torque applied in the step that
led to this state; ``header.stamp`` = ``k * dt`` of state k), ``/clock`` (every ``clock_every`` states,
and the last one), ``/flange_pose``
(every ``flange_pose_every`` states), ``/sim/true_joint_states`` (only with the measurement model on) and
``/diagnostics`` (1 Hz, plus one message at each timeout start and end), and once, latched, the URDF of
the arm it runs on ``/robot_description`` (std_msgs/String; the ``robot_description`` parameter's text,
or the URDF generated from ``model_file``'s DH table), so that every bag and viewer has the description.
It is the only publisher of that topic: ``robot_state_publisher`` takes it from there. Serves ``/puma_sim/reset``.
Takes ``/effort_commands`` by the contract (:func:`gpc_msgs_py.messages.make_effort_command`). A
command beyond a joint's actuator limit is saturated at the limit (as a drive's current limit does),
counted (``saturation.<joint>``) and warned about at most every ``SATURATION_WARN_PERIOD_S``; non-finite
values, unknown joints, wrong lengths and stamps that answer no state are rejected and counted.

The main ``/diagnostics`` status (name :data:`gpc_msgs_py.contract.SIM_STATUS_NAME`) carries the keys of
:class:`gpc_msgs_py.contract.SimDiag`: progress, deadline misses, late commands, overruns, the
state-to-command latency, the safety layer and the run's verdict. In ``realtime`` the step leaving
state k is taken at its wall-clock deadline ``t0 + (k + 1) dt`` (the loop catches up after an overrun).
When the run ends, the final status carries the verdict; an invalid run (the safety layer stopped the
arm, too many deadline misses, a joint without control too long: :mod:`puma_sim.run_health`) is logged
as ``run invalid: <reasons>`` and the node exits with :data:`gpc_msgs_py.contract.EXIT_RUN_INVALID`.

Stepping, timeouts and the safe policy are in :mod:`puma_sim.stepping`. In ``lockstep`` the step runs
inside the command callback that completes the set of answers, so the loop costs one callback per
command. After the last of ``round(duration / dt)`` steps the final state is published, stepping stops,
and ``done`` is set about 0.25 s later so that the last messages reach their subscribers.

Lockstep is paced by the recorder too (:mod:`puma_sim.recorder_pacing`): the node subscribes to the
recorder's ``/mcap_recorder/progress`` and holds a step, its commands in, while the state it would
publish is more than ``recorder_lag_limit`` states ahead of the last state the recorder took.

A reset (``/puma_sim/reset``) puts the arm back at ``initial_positions`` at rest; simulation time keeps
running, the pending state is re-published with the reset content and answers must come again.

In-loop (``PumaSimNode(in_loop=True)``, the composed layout, as ``ros2_control``'s controller manager
runs its controllers' ``update`` in its own loop): controllers in the same process are attached with
:meth:`PumaSimNode.attach_in_loop` and :meth:`PumaSimNode.run_loop` runs the whole experiment on the
calling thread. After each state is published, every attached controller's ``answer`` is called with
it, their commands go to the stepper as a received command would, and they are published as one
``/effort_commands`` message (all in-loop joints, stamped with the state's stamp) for the recorder and
other observers. The node then subscribes to no ``/effort_commands``. In realtime the loop sleeps until
each step's deadline. Changes that other threads make (parameters, a trajectory, a reset) are queued
with :meth:`PumaSimNode.call_in_loop` and applied between steps.

On topics, the watchdog (command timeouts, free-running, re-publishing), the realtime tick and the 1 Hz
diagnostics run on executor timers, so that commands already taken are handled before a timeout is
judged. The EventsExecutor serves timers in the queue its messages go through, so a flood of
``/effort_commands`` would starve them and stall the loop: a supervision thread does their work while
the executor runs message callbacks but has not served its timers for ``TIMER_STARVED_S``. One lock
serialises it with the executor's callbacks.
"""
from __future__ import annotations

import gc
import math
import os
import queue
import sys
import threading
import time
import traceback
from typing import Any, Callable, Protocol, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from gpc_msgs_py.contract import (
    BASE_FRAME, CLOCK_TOPIC, DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, EXIT_OK, EXIT_RUN_FAILED, EXIT_RUN_INVALID, FLANGE_POSE_TOPIC,
    JOINT_NAMES, JOINT_STATES_TOPIC, RECORDER_NODE, RECORDER_PROGRESS_TOPIC, ROBOT_DESCRIPTION_TOPIC, SIM_RESET_SERVICE,
    SIM_STATUS_NAME, TRUE_JOINT_STATES_TOPIC, SimDiag, node_fqn,
)
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.cdr import JointStateCdr, PoseStampedCdr
from gpc_msgs_py.messages import EffortCommandCdr, parse_effort_command
from gpc_msgs_py.node_runtime import (
    ConfigError, Rejections, check_overrides, declare_parameters, run_node, wait_for_acks,
)
from gpc_msgs_py.qos import CLOCK_QOS, COMMAND_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS
from puma_sim.parameters import MODEL_PARAMETERS, PARAMETERS
from puma_sim.recorder_pacing import RecorderPacer
from puma_sim.run_health import RunLimits
from puma_sim.setup_from_parameters import SimParameterError, simulator_from_parameters
from puma_sim.stepping import SimStepper, TimeoutEvent
from puma_sim.urdf import description_urdf, parse_serial_arm

WATCHDOG_PERIOD_S = 0.01
FINISH_LINGER_S = 0.25
MAX_FREE_RUN_STEPS_PER_TICK = 200
MAX_CATCH_UP_STEPS_PER_TICK = 200
SATURATION_WARN_PERIOD_S = 2.0
RESET_WAIT_S = 1.0
"""Wall time the reset service waits for the in-loop thread to take the reset."""
CLOSE_ACK_TIMEOUT_S = 5.0
"""How long the simulator waits at the end for its subscribers to take the last states (within the launcher's grace)."""
RECORDER_STALL_TIMEOUT_S = 20.0
"""Lockstep: wall time without a progress report, while a step waits for the recorder, before the loop stops
waiting for it; below the launcher's ``--stall-timeout`` (30 s), which would stop a run held longer."""
TIMER_STARVED_S = 0.5
"""Topics: timers not served this long while message callbacks run are starved (a flood ahead of them)."""
IN_LOOP_WAIT_S = 0.0005
"""In-loop lockstep: the loop's sleep while an attached controller has not answered."""


class InLoopController(Protocol):
    """What :meth:`PumaSimNode.attach_in_loop` steps: one joint's controller (``GPCNode(in_loop=True)``)."""

    @property
    def joint(self) -> str: ...

    def answer(self, stamp_ns: int, names: Sequence[str], position_rad: Sequence[float],
               velocity_rad_s: Sequence[float], effort_nm: Sequence[float]) -> float | None: ...


class StateObserver(Protocol):
    """What takes each state in the loop besides the controllers (``StatePublisherNode(in_loop=True)``)."""

    def observe_state(self, stamp_ns: int, names: Sequence[str], position_rad: Sequence[float]) -> None: ...


class PumaSimNode(Node):
    """Arm simulator node (see the module docstring); ``kwargs`` go to :class:`rclpy.node.Node`."""

    def __init__(self, *, in_loop: bool = False, **kwargs: Any) -> None:
        super().__init__("puma_sim", **kwargs)
        self.in_loop = bool(in_loop)
        self._in_loop: list[InLoopController] = []
        self._observers: list[StateObserver] = []
        self._calls: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._lock = threading.RLock()
        self._supervision_stop = threading.Event()
        self._supervision: threading.Thread | None = None
        self.done = False
        self.exit_code = EXIT_OK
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
        self._last_saturation_warn_s = -math.inf
        self._trip_reported = False
        self._pacer_gave_up_logged = False

        self._description_pub = self.create_publisher(String, ROBOT_DESCRIPTION_TOPIC, LATCHED_QOS)
        self._description_pub.publish(String(data=self.robot_description))
        self._js_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
        self._pose_pub = self.create_publisher(PoseStamped, FLANGE_POSE_TOPIC, STATE_QOS)
        self._pose_cdr = PoseStampedCdr(self.base_frame)
        self.dynamics.flange_pose_quaternion(self.sim.q_rad)  # imports pinocchio now, not in the first step
        self._true_pub = self.create_publisher(JointState, TRUE_JOINT_STATES_TOPIC, STATE_QOS) if self.measurement_on else None
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
        if self.in_loop:
            self._cmd_pub = self.create_publisher(JointState, EFFORT_COMMANDS_TOPIC, COMMAND_QOS)
            self._cmd_cdr: dict[tuple[str, ...], EffortCommandCdr] = {}
        else:
            self.create_subscription(JointState, EFFORT_COMMANDS_TOPIC, self._on_command, COMMAND_QOS)
        self._progress_sub = self.create_subscription(Time, RECORDER_PROGRESS_TOPIC, self._on_recorder_progress,
                                                      STATUS_QOS)
        self.create_service(Trigger, SIM_RESET_SERVICE, self._on_reset)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        # Serialized directly every step (building a message costs most of a publish): gpc_msgs_py.cdr.
        self._js_names = list(self.robot.joint_names)
        self._js_cdr = JointStateCdr(self._js_names)
        self._clock_msg = ClockMsg()

        self._rt_timer = None
        if not self.in_loop:
            # In-loop, run_loop does this work on the loop's thread.
            self._timers_ran_s = self._callback_s = self._diag_ran_s = self._now_s()
            self._starved_logged = False
            self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._timer_callback(self._on_watchdog),
                                               clock=self._steady)
            self._diag_timer = self.create_timer(1.0, self._timer_callback(self._publish_diagnostics), clock=self._steady)
            self._supervision = threading.Thread(target=self._supervise, name="puma_sim_supervision", daemon=True)
            self._supervision.start()
        self.get_logger().info(
            f"puma_sim ready: {self.stepping}, dt={self.sim.dt_s:g} s, {self.stepper.total_steps} steps, "
            f"{self.robot.name} from {'robot_description' if self.robot.urdf else 'model_file'}, "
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
        self.robot_description = description_urdf(self.robot)
        self.base_frame = parse_serial_arm(self.robot.urdf).root if self.robot.urdf else BASE_FRAME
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
            hold_steps=int(self._p("hold_steps")),
            limits=RunLimits(max_deadline_miss_ratio=float(self._p("max_deadline_miss_ratio")),
                             max_uncontrolled_s=float(self._p("max_uncontrolled_time"))))
        self.republish_period = float(self._p("republish_period"))
        self.start_settle = float(self._p("start_settle"))
        self.flange_pose_every = int(self._p("flange_pose_every"))
        self.clock_every = int(self._p("clock_every"))
        self.thread_priority = int(self._p("thread_priority"))
        self._tau_limits = np.asarray(self.robot.tau_max_nm, dtype=float)
        self.pacer = RecorderPacer(int(self._p("recorder_lag_limit")), self.sim.dt_ns, RECORDER_STALL_TIMEOUT_S)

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
        self.call_in_loop(lambda: self._apply_parameters(params))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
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
            elif p.name == "recorder_lag_limit":
                self.pacer.limit_states = int(p.value)

    # ---------------------------------------------------------------------------------------------- publishing
    def _now_s(self) -> float:
        return time.monotonic()

    def _publish_state(self) -> None:
        sim = self.sim
        t_ns = sim.t_ns
        sec, nsec = divmod(t_ns, 1_000_000_000)
        q_m, qd_m = sim.measured()
        q, qd, effort = q_m.tolist(), qd_m.tolist(), sim.last_tau_applied_nm.tolist()
        if sim.step_index % self.clock_every == 0 or self.stepper.finished:
            self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = sec, nsec
            self._clock_pub.publish(self._clock_msg)
        self._js_pub.publish(self._js_cdr.encode(t_ns, q, qd, effort))
        if self._true_pub is not None:
            self._true_pub.publish(self._js_cdr.encode(t_ns, sim.q_rad.tolist(), sim.qd_rad.tolist(), effort))
        every = self.flange_pose_every
        if every > 0 and sim.step_index % every == 0:
            self._publish_pose(t_ns)
        self._last_publish_s = now = self._now_s()
        self.stepper.state_published(now)
        if self._in_loop or self._observers:
            self._answer_in_loop(t_ns, self._js_names, q, qd, effort)

    def _answer_in_loop(self, stamp_ns: int, names: Sequence[str], q: Sequence[float], qd: Sequence[float],
                        effort: Sequence[float]) -> None:
        for obs in self._observers:
            obs.observe_state(stamp_ns, names, q)
        cmd_names: list[str] = []
        cmd_effort: list[float] = []
        for ctrl in self._in_loop:
            try:
                u = ctrl.answer(stamp_ns, names, q, qd, effort)
            except Exception as exc:  # one controller's fault must not stop the loop
                self.rejections.reject("controller_error", f"{ctrl.joint}: {type(exc).__name__}: {exc}")
                continue
            if u is None:
                continue
            if not math.isfinite(u):
                self.rejections.reject("non_finite", f"{ctrl.joint}: command {u!r} is not finite")
                continue
            cmd_names.append(ctrl.joint)
            cmd_effort.append(u)
        if not cmd_names:
            return
        key = tuple(cmd_names)
        enc = self._cmd_cdr.get(key)
        if enc is None:
            enc = self._cmd_cdr[key] = EffortCommandCdr(key)
        self._cmd_pub.publish(enc.encode(stamp_ns, cmd_effort))
        res = self.stepper.offer(cmd_names, cmd_effort, stamp_ns, self._now_s())
        if res.kind is not None:
            self.rejections.reject(res.kind, res.detail)
        self._report_events(res.events)

    def _publish_pose(self, t_ns: int) -> None:
        self._pose_pub.publish(self._pose_cdr.encode(t_ns, *self.dynamics.flange_pose_quaternion(self.sim.q_rad)))

    def _status(self) -> DiagnosticStatus:
        st = self.stepper
        timed_out = st.timed_out
        braking = [j for j in timed_out if st.joints[st.index[j]].brake]
        rej_total = self.rejections.total
        verdict = st.verdict()
        if st.safety.tripped:
            level, message = DiagnosticStatus.ERROR, f"safety stop: {st.safety.trip.reason}"
        elif st.finished and not verdict.valid:
            level, message = DiagnosticStatus.ERROR, f"run invalid: {verdict.text()}"
        elif braking:
            level, message = DiagnosticStatus.ERROR, f"braking timed-out joints {braking}"
        elif timed_out:
            level, message = DiagnosticStatus.WARN, f"holding the last command of timed-out joints {timed_out}"
        elif not verdict.valid:
            level, message = DiagnosticStatus.WARN, f"run invalid so far: {verdict.text()}"
        elif rej_total > self._last_rejections_total:
            level, message = DiagnosticStatus.WARN, f"{rej_total - self._last_rejections_total} commands rejected since the last report"
        else:
            level, message = DiagnosticStatus.OK, "finished" if st.finished else ("running" if st.started else "waiting for the start gate")
        self._last_rejections_total = rej_total
        values = st.diagnostics()
        values += [(SimDiag.REPUBLISHED, str(self._republished)), (SimDiag.REJECTED_TOTAL, str(rej_total))]
        values += [(f"{SimDiag.REJECTED}.{k}", str(v)) for k, v in sorted(self.rejections.counts.items())]
        return DiagnosticStatus(level=level, name=SIM_STATUS_NAME, message=message, hardware_id=self.robot.name,
                                values=[KeyValue(key=k, value=v) for k, v in values])

    def _publish_diagnostics(self, extra: list[DiagnosticStatus] | None = None) -> None:
        self._diag_ran_s = self._now_s()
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
        st = self.stepper
        st.advance(now_s)
        self._publish_state()
        if self.sim.saturated_last_step:
            self._warn_saturation(now_s)
        if st.safety.tripped and not self._trip_reported:
            self._trip_reported = True
            self.get_logger().error(f"safety stop: {st.safety.trip.reason}; braking every joint")
            self._publish_diagnostics()
        if st.finished:
            self._finish(now_s)

    def _warn_saturation(self, now_s: float) -> None:
        if now_s - self._last_saturation_warn_s < SATURATION_WARN_PERIOD_S:
            return
        self._last_saturation_warn_s = now_s
        cmd = self.sim.last_saturated_command_nm
        parts = [f"{j} {cmd[i]:.4g} N m at +-{self._tau_limits[i]:g} ({int(self.sim.saturation_counts[i])} saturated steps so far)"
                 for i, j in enumerate(JOINT_NAMES) if abs(cmd[i]) > self._tau_limits[i]]
        self.get_logger().warning("command beyond the actuator limit, saturated: " + ", ".join(parts))

    def _finish(self, now_s: float) -> None:
        if self._finished_at is None:
            self._finished_at = now_s
            if self._rt_timer is not None:
                self._rt_timer.cancel()
            st = self.stepper
            self.get_logger().info(f"finished {st.step_index} steps ({self.sim.t_ns * 1e-9:g} s simulated)")
            self.get_logger().info(
                f"stepping took {st.stepping_wall_s:.3f} s wall; deadline misses {st.deadline_misses}, late commands "
                f"{st.late_commands}, overruns {st.overruns}; latency p50/p99/max {st.latency.percentile(50):.0f}/"
                f"{st.latency.percentile(99):.0f}/{st.latency.max_us:.0f} us over {st.latency.count} states; "
                + (self.pacer.summary() if st.lockstep else "realtime: paced by the wall clock"))
            verdict = st.verdict()
            if not verdict.valid:
                self.get_logger().error(f"run invalid: {verdict.text()}")
                self.exit_code = EXIT_RUN_INVALID
            self._publish_diagnostics()

    def _timer_callback(self, work: Callable[[], None]) -> Callable[[], None]:
        """An executor timer's callback: ``work`` under the node's lock, noting that the timers are served."""
        def callback() -> None:
            with self._lock:
                self._timers_ran_s = self._now_s()
                work()

        return callback

    def _supervise(self) -> None:
        """Topics: while the executor's timers are starved (module docstring), do their work every
        ``WATCHDOG_PERIOD_S`` until the node ends.

        An exception ends the run (``EXIT_RUN_FAILED``) as it would on the executor's thread.
        """
        try:
            while not self._supervision_stop.wait(WATCHDOG_PERIOD_S):
                with self._lock:
                    now = self._now_s()
                    if now - self._timers_ran_s <= TIMER_STARVED_S or now - self._callback_s > TIMER_STARVED_S:
                        continue  # the timers are served, or the executor is not running at all (blocked)
                    if not self._starved_logged:
                        self._starved_logged = True
                        self.get_logger().warning(
                            f"at t={self.sim.t_ns * 1e-9:.3f} s: the executor has served no timer for "
                            f"{now - self._timers_ran_s:.2f} s while it takes messages (a flood?); the supervision "
                            "thread runs the watchdog meanwhile")
                    if self._rt_timer is not None:
                        self._realtime_steps()
                    self._on_watchdog()
                    if now - self._diag_ran_s >= 1.0:
                        self._publish_diagnostics()
        except Exception as exc:  # reported and turned into the exit code, never lost
            self.get_logger().fatal(f"the supervision thread failed: {type(exc).__name__}: {exc}\n"
                                    + traceback.format_exc())
            self.exit_code = EXIT_RUN_FAILED
            self.done = True

    def _stop_supervision(self) -> None:
        thread = self._supervision
        if thread is not None and thread is not threading.current_thread():
            self._supervision_stop.set()
            thread.join()

    def destroy_node(self) -> None:
        """Stop the supervision thread, then destroy the node."""
        self._stop_supervision()
        super().destroy_node()

    def _on_command(self, msg: JointState) -> None:
        self._callback_s = self._now_s()
        with self._lock:
            self._take_command(msg)

    def _take_command(self, msg: JointState) -> None:
        st = self.stepper
        if self._finished_at is not None or not st.started:
            if not st.started:
                self.rejections.reject("unknown_stamp", "command before state 0 was published")
            return
        try:
            cmd = parse_effort_command(msg, known_joints=JOINT_NAMES)
        except MessageError as exc:
            self.rejections.reject(exc.kind, str(exc))
            return
        now = self._now_s()
        res = st.offer(cmd.names, cmd.effort_nm, cmd.stamp_ns, now)
        if res.kind is not None:
            self.rejections.reject(res.kind, res.detail)
            return
        self._report_events(res.events)
        self._step_when_answered(now)

    def _step_when_answered(self, now_s: float) -> None:
        """Lockstep: step once every answer is in, unless the recorder holds the loop."""
        if self.stepper.lockstep and self.stepper.ready() and not self._held_by_recorder(now_s):
            self._step_and_publish(now_s)

    def _held_by_recorder(self, now_s: float) -> bool:
        """Lockstep: True while the next state would be more than ``recorder_lag_limit`` states ahead of the recorder."""
        if not self.stepper.lockstep:
            return False
        pacer = self.pacer
        held = pacer.hold(self.sim.t_ns + self.sim.dt_ns, now_s)
        if pacer.gave_up is not None and not self._pacer_gave_up_logged:
            self._pacer_gave_up_logged = True
            self.get_logger().error(f"at t={self.sim.t_ns * 1e-9:.3f} s: {pacer.gave_up}")
        return held

    def _on_recorder_progress(self, msg: Time) -> None:
        self._callback_s = self._now_s()
        with self._lock:
            self._take_recorder_progress(msg)

    def _take_recorder_progress(self, msg: Time) -> None:
        t_ns = msg.sec * 1_000_000_000 + msg.nanosec
        if t_ns > self.sim.t_ns:
            return  # no state of this run has that stamp yet: not a report of it
        now = self._now_s()
        self.pacer.progress(t_ns, now)
        if not self.in_loop and self.stepper.started and self._finished_at is None:
            self._step_when_answered(now)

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
            if self._held_by_recorder(now):
                return
            for _ in range(min(due, MAX_FREE_RUN_STEPS_PER_TICK)):
                self._step_and_publish(now)
                if st.finished or self._held_by_recorder(now):
                    return
            return
        if now - self._last_publish_s >= self.republish_period:
            self._republished += 1
            self._publish_state()

    def _try_start(self, now: float) -> None:
        for topic, count in self.gate:
            if self.count_subscribers(topic) < count:
                return
        pace_from_start = self._pacing_from_start()
        if pace_from_start is None:
            return
        if self._gate_open_at is None:
            self._gate_open_at = now
            if self.gate:
                self.get_logger().info(f"start gate open: {self.gate}")
        if now - self._gate_open_at < self.start_settle:
            return
        self.stepper.begin(now)
        if pace_from_start:
            self.pacer.expect_reports(now)
        self._publish_state()
        if self.stepping == "realtime" and not self.in_loop:
            self._rt_timer = self.create_timer(self.sim.dt_s, self._timer_callback(self._realtime_steps),
                                               clock=self._steady)

    def _pacing_from_start(self) -> bool | None:
        """Before state 0: whether the recorder's reports pace the run from state 0; ``None``: wait.

        A lockstep run whose recorder takes ``/joint_states`` waits (with pacing on) until the recorder
        is matched on its progress topic; its reports then reach the loop from the first states on, so
        a recorder starved right at the start paces the run too.
        """
        if not self.stepper.lockstep:
            return False
        takes_states = self._recorder_takes_states()
        matched = self._progress_sub.get_publisher_count() > 0
        if takes_states and not matched and self.pacer.limit_states != 0:
            return None
        return takes_states and matched

    def _recorder_takes_states(self) -> bool:
        """The run's recorder subscribes to ``/joint_states`` (only then does it report progress)."""
        return any(node_fqn(info.node_namespace, info.node_name) == RECORDER_NODE
                   for info in self.get_subscriptions_info_by_topic(JOINT_STATES_TOPIC))

    def _realtime_steps(self) -> None:
        if self._finished_at is not None:
            return
        now = self._now_s()
        st = self.stepper
        for _ in range(min(st.realtime_steps_due(now), MAX_CATCH_UP_STEPS_PER_TICK)):
            self._step_and_publish(now)
            if self._finished_at is not None:
                return

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        done = threading.Event()

        def reset() -> None:
            self.sim.reset()
            now = self._now_s()
            if self.stepper.started:
                self.stepper.reset(now)
                self._publish_state()
            response.message = f"reset to the initial state at step {self.sim.step_index} (t={self.sim.t_ns} ns)"
            done.set()

        self.call_in_loop(reset)
        response.success = done.wait(RESET_WAIT_S)
        if not response.success:
            response.message = f"the loop did not take the reset within {RESET_WAIT_S:g} s"
        self.get_logger().info(response.message)
        return response

    def close(self) -> None:
        """At the end of a run, wait (bounded) until the subscribers have taken the last states.

        The recorder of another process, behind on a loaded machine, would otherwise lose the run's
        tail when this process exits.
        """
        if self._finished_at is not None:
            late = wait_for_acks([self], CLOSE_ACK_TIMEOUT_S)
            if late:
                self.get_logger().warning(f"not acknowledged by every subscriber within {CLOSE_ACK_TIMEOUT_S:g} s: {late}")

    # ---------------------------------------------------------------------------------------------- in-loop
    def attach_in_loop(self, controllers: Sequence[InLoopController], observers: Sequence[StateObserver] = ()) -> None:
        """Step ``controllers`` (and hand each state to ``observers``) in this node's loop; before :meth:`run_loop`."""
        if not self.in_loop:
            raise RuntimeError("attach_in_loop needs PumaSimNode(in_loop=True)")
        if self.stepper.started:
            raise RuntimeError("attach_in_loop after the start")
        joints = [c.joint for c in controllers]
        unknown = [j for j in joints if j not in JOINT_NAMES]
        if unknown or len(set(joints)) != len(joints):
            raise ValueError(f"in-loop controllers {joints} must be distinct joints among {list(JOINT_NAMES)}")
        self._in_loop = list(controllers)
        self._observers = list(observers)

    def call_in_loop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop's thread between two steps (in-loop), or at once (topics)."""
        if self.in_loop:
            self._calls.put(fn)
        else:
            with self._lock:
                fn()

    def _drain_calls(self) -> None:
        calls = self._calls
        while not calls.empty():
            calls.get_nowait()()

    def _enter_realtime_scheduling(self) -> None:
        """Put the calling thread (the realtime loop) under SCHED_FIFO at ``thread_priority``, if allowed."""
        priority = self.thread_priority
        if priority == 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            self.get_logger().warning(f"thread_priority={priority}: could not enable SCHED_FIFO for the control loop "
                                      f"({exc}); it runs at normal priority and may miss deadlines")
            return
        self.get_logger().info(f"control loop thread under SCHED_FIFO, priority {priority}")

    def run_loop(self, should_stop: Callable[[], bool] = lambda: False) -> None:
        """In-loop: run the experiment on the calling thread until :attr:`done` or ``should_stop()``.

        Does what the timers do with topics: the start gate, stepping
        (lockstep: as soon as every in-loop joint has answered; realtime: at each step's deadline),
        command timeouts, republishing, diagnostics every second, and the linger before ``done``.
        """
        if not self.in_loop:
            raise RuntimeError("run_loop needs PumaSimNode(in_loop=True)")
        st = self.stepper
        dt = self.sim.dt_s
        if not st.lockstep:
            self._enter_realtime_scheduling()
            # Objects made so far (nodes, models, kernels) are never garbage: out of the collector's
            # reach, a full collection in the run does not walk them all (a stall of the loop).
            gc.collect()
            gc.freeze()
        next_diag_s = self._now_s() + 1.0
        while not self.done and not should_stop():
            self._drain_calls()
            now = self._now_s()
            if now >= next_diag_s:
                next_diag_s = now + 1.0
                self._publish_diagnostics()
            if self._finished_at is not None or not st.started:
                self._on_watchdog()
                if not st.started or self._finished_at is not None:
                    time.sleep(WATCHDOG_PERIOD_S)
                continue
            if not st.lockstep:
                self._realtime_steps()
                if self._finished_at is None:
                    wait = st.started_at_s + (st.step_index + 1) * dt - self._now_s()
                    if wait > 0.0:
                        time.sleep(wait)
                continue
            if st.ready() and not self._held_by_recorder(now):
                self._step_and_publish(now)
                continue
            self._on_watchdog()
            time.sleep(IN_LOOP_WAIT_S)


def main(args: list[str] | None = None) -> None:
    """Console entry point ``puma_sim``."""
    sys.exit(run_node(PumaSimNode, args))
