"""``gpc_node``: one joint's GPC as a ROS 2 node (thin wiring around :class:`JointLoop`).

Launch: ``gpc_node --ros-args -r __ns:=/gpc -r __node:=joint1 --params-file paper.yaml`` (the node
``/gpc/joint1`` reads the file's ``/gpc/*`` and ``/gpc/joint1`` blocks; a file with no block for the
node is refused, exit 2, see :func:`gpc_msgs_py.node_runtime.check_overrides`).

Behaviour
---------
- Parameters: :data:`gpc_controller.parameters.PARAMETERS`. At start-up an invalid configuration,
  or ``u_min``/``u_max`` beyond the joint's actuator limit (``robot.limits.effort_max_nm`` of
  ``model_file``), is refused with one line and exit code 2. Parameter sets are validated as a whole
  (a candidate :class:`GPCConfig`, the actuator limit included) and rejected with the reason, the old
  values kept; accepted ones take effect at the next state, bumplessly.
- Until a reference trajectory for its joint has arrived on ``/reference_trajectory`` the node does
  not answer states; it reports ERROR in ``/diagnostics`` every second with the reason, and logs it
  (throttled). A newer trajectory replaces the old one; one that lacks the node's joint is rejected.
  A node started late (a respawned controller) gets the latched trajectory from its publisher's
  history; should no trajectory message arrive within :data:`RESUBSCRIBE_AFTER_S`, the node subscribes
  again (a new reader is sent the history anew) and logs it, every :data:`RESUBSCRIBE_AFTER_S`.
- Each ``/joint_states`` message is validated and given to the per-state core
  :class:`~gpc_controller.joint_loop.JointLoop` (shared with the offline engine). A new stamp is
  stepped and answered on ``/effort_commands`` stamped with the state's stamp, plus a status message
  (the tracked reference ``y_r(t + N1 dt)`` and error ``y_r(t) - y(t)``, catch-up included).
- A repeated stamp is answered with the same command; the estimator and solver do not run again.
- A stamp going backwards is a simulator restart: the core restarts from the new position with
  ``u_init`` as the input at rest and the RLS estimate reset to its prior. A one-step change of the
  position increment above ``reset_jump`` is a reset at the same clock: histories restart, the
  estimate is kept. After either, and at a (re)start or a new trajectory far from the reference, the
  joint catches up along a bounded quintic (``catchup.*``), see :mod:`gpc_controller.joint_loop`.
- A bad JointState (unknown/missing joint, no position, non-finite) is counted and logged throttled
  and not answered; the core does not step. In lockstep the simulator then holds this joint's last
  command and, if no valid state is answered, applies its command-timeout policy.
- In-loop (``GPCNode(in_loop=True)``, the composed layout, as ``ros2_control``'s controller manager
  calls its controllers' ``update``): the node subscribes to no ``/joint_states`` and publishes no
  command of its own. The simulator's loop, in the same process, calls :meth:`GPCNode.answer` with
  each state and publishes the commands of all its in-loop joints as one ``/effort_commands`` message.
  Parameters, the trajectory, status and diagnostics are as above; an accepted parameter change and
  a new trajectory are handed to :attr:`GPCNode.call_in_loop` (the loop applies them between steps).
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from gpc_controller import kernels
from gpc_controller.controller import GPCConfigError
from gpc_controller.limits import EffortLimitError, load_robot_limits
from gpc_controller.parameters import PARAMETERS, joint_loop_from_parameters
from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, JOINT_NAMES, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
    status_topic,
)
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import EffortCommandCdr, parse_joint_state
from gpc_msgs_py.node_runtime import ConfigError, Rejections, call_now, check_overrides, declare_parameters, run_node
from gpc_msgs_py.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS
from gpc_msgs_py.status import StatusAggregator
from gpc_msgs_py.trajectory import ReferenceTrajectory, TrajectoryError


RESUBSCRIBE_AFTER_S = 3.0
"""Seconds without a reference trajectory after which a node with its own process subscribes to it again."""
CLOSE_ACK_TIMEOUT_S = 1.0
"""How long :meth:`GPCNode.close` waits for the subscribers (the recorder) to take the last status."""


_kernels_loaded = False


def _load_kernels() -> None:
    """Load every compiled kernel of the controller into this process, once (:func:`kernels.warm`).

    numba loads a cached kernel at its first call; an in-loop node (the composed layout, the one that
    runs in real time at 1 kHz) loads them all at its start, which keeps that out of the run's first
    steps and deadlines. A node in its own process loads each at its first call, and so starts (and is
    respawned) sooner.
    """
    global _kernels_loaded
    if not _kernels_loaded:
        kernels.warm()
        _kernels_loaded = True


class GPCNode(Node):
    """One joint's GPC controller node (see the module docstring)."""

    def __init__(self, *, in_loop: bool = False, **kwargs: Any) -> None:
        super().__init__("gpc_node", **kwargs)
        self.in_loop = bool(in_loop)
        self.call_in_loop: Callable[[Callable[[], None]], None] = call_now
        """Where changes from the executor's thread are applied: at once, or the in-loop simulator's queue."""
        try:
            declare_parameters(self, PARAMETERS)
        except ConfigError:
            if all(self.has_parameter(name) for name in PARAMETERS):
                # Only the joint (declared last) is wrong: a node without its joint most likely got
                # a params file written for other node names; say that, rather than that the joint is unset.
                check_overrides(self, kwargs.get("cli_args"))
            raise
        self._joint = str(self.get_parameter("joint").value)
        self._fqn = self.get_fully_qualified_name()
        try:
            self._limits = load_robot_limits(str(self.get_parameter("model_file").value))
            loop = joint_loop_from_parameters(self._values({}), robot=self._limits, node=self._fqn)
        except EffortLimitError as exc:  # names the node already
            raise ConfigError(str(exc)) from None
        except (GPCConfigError, TypeError, ValueError) as exc:
            raise ConfigError(f"{self._fqn}: {exc}") from None
        # Refuse undeclared overrides and a params file without a block for this node before anything
        # appears on the graph (an in-process node carries its own command line in cli_args).
        check_overrides(self, kwargs.get("cli_args"))
        self._loop = loop
        cfg = loop.config
        if self.in_loop:
            _load_kernels()
        self.add_on_set_parameters_callback(self._on_set)

        self._rejections = Rejections(self)
        self._no_reference = "no reference trajectory received on " + REFERENCE_TRAJECTORY_TOPIC
        self._unanswered = 0
        self._last_cmd: bytes | None = None
        self._last_u: float | None = None
        self._last_solve_us = 0.0
        self._last_iterations = 0
        self._names = [self._joint]
        # Messages serialized directly, not built (building one costs more than the solve): gpc_msgs_py.cdr.
        self._cmd_cdr = EffortCommandCdr(self._names)
        self._status = self._status_aggregator(int(self.get_parameter("status_every").value))

        self._cmd_pub = None if self.in_loop else self.create_publisher(JointState, EFFORT_COMMANDS_TOPIC, COMMAND_QOS)
        self._status_pub = self.create_publisher(JointState, status_topic(self._joint), STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
        self._trajectory_sub = self._subscribe_trajectory()
        self._started_s = self._subscribed_s = time.monotonic()
        self._trajectories_received = 0
        if not self.in_loop:
            self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, STATE_QOS)
        self.create_timer(1.0, self._on_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"GPC for {self._joint}: mode={cfg.mode} N1={cfg.N1} N2={cfg.N2} Nu={cfg.Nu} "
                               f"adapt={cfg.adapt} u in [{cfg.u_min:g}, {cfg.u_max:g}] N m "
                               f"(actuator limit {self._limits[self._joint]:g} N m)")

    def _status_aggregator(self, every: int) -> StatusAggregator:
        status = StatusAggregator(every, serialized=True)
        cfg = self._loop.config
        status.prepare(len(cfg.a) + len(cfg.b))  # theta: -a1..-a_na, b0..b_nb (eq. 13)
        return status

    # -- counters (read by tests and diagnostics) ------------------------------------------------
    @property
    def joint(self) -> str:
        """The joint this node controls."""
        return self._joint

    @property
    def steps(self) -> int:
        return self._loop.steps

    @property
    def resets(self) -> int:
        return self._loop.resets

    # -- parameters ----------------------------------------------------------------------------
    def _values(self, overrides: dict[str, Any]) -> dict[str, Any]:
        """The current parameter values with ``overrides`` applied."""
        return {name: overrides[name] if name in overrides else self.get_parameter(name).value
                for name in PARAMETERS}

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        overrides: dict[str, Any] = {}
        for p in params:
            if p.name in PARAMETERS:
                if p.type_ == Parameter.Type.NOT_SET:
                    return SetParametersResult(successful=False, reason=f"{p.name} cannot be undeclared")
                overrides[p.name] = p.value
        if not overrides:
            return SetParametersResult(successful=True)
        try:
            cand = joint_loop_from_parameters(self._values(overrides), robot=self._limits, node=self._fqn)
        except (GPCConfigError, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        every = overrides.get("status_every")

        def apply() -> None:
            self._loop.catchup_limits = cand.catchup_limits
            self._loop.reconfigure(cand.config)
            if every is not None and every != self._status.every:
                self._publish_pending_status()
                self._status = self._status_aggregator(int(every))

        self.call_in_loop(apply)
        return SetParametersResult(successful=True)

    # -- topics --------------------------------------------------------------------------------
    def _on_trajectory(self, msg: JointTrajectory) -> None:
        self._trajectories_received += 1
        try:
            traj = ReferenceTrajectory.from_msg(msg)
            index = traj.joint_index(self._joint)
        except (TrajectoryError, ValueError, KeyError) as exc:
            self._rejections.reject("trajectory", str(exc))
            if not self._loop.has_reference:
                self._no_reference = f"rejected the trajectory on {REFERENCE_TRAJECTORY_TOPIC}: {exc}"
            return
        self.call_in_loop(lambda: self._loop.set_reference(traj, index))
        self.get_logger().info(f"reference trajectory received (start {traj.start_time_ns} ns, "
                               f"end {traj.end_time_ns} ns)")

    def _on_state(self, msg: JointState) -> None:
        if not self._loop.has_reference:
            self._note_unanswered()
            return
        st = msg.header.stamp
        stamp = st.sec * 1_000_000_000 + st.nanosec
        try:
            sample = parse_joint_state(msg, known_joints=JOINT_NAMES, require=("position",))
            i = sample.index(self._joint)
            y = float(sample.position_rad[i])  # type: ignore[index]
            v = None if sample.velocity_rad_s is None else float(sample.velocity_rad_s[i])
            effort = None if sample.effort_nm is None else float(sample.effort_nm[i])
        except MessageError as exc:
            # Dropped without a trace in the loop: no answer, no change of state. In lockstep the
            # simulator then holds this joint's last command (and, if the real state never comes,
            # applies its command-timeout policy).
            self._rejections.reject("joint_state", str(exc))
            return
        u = self._step(stamp, y, v, effort)
        if u is None:
            if self._last_cmd is not None:
                self._cmd_pub.publish(self._last_cmd)
            return
        cmd = self._cmd_cdr.encode(stamp, (u,))
        self._last_cmd = cmd
        self._cmd_pub.publish(cmd)

    def answer(self, stamp_ns: int, names: Sequence[str], position_rad: Sequence[float],
               velocity_rad_s: Sequence[float], effort_nm: Sequence[float]) -> float | None:
        """In-loop step: the command (N m) answering the simulator's state ``stamp_ns``, or ``None``.

        ``None`` when the node has no reference yet (counted as unanswered, as on the topic) or the
        joint is not in ``names``. A repeated stamp returns the command already computed for it.
        Called on the loop's thread, which also runs what :attr:`call_in_loop` queued.
        """
        loop = self._loop
        if not loop.has_reference:
            self._note_unanswered()
            return None
        try:
            i = names.index(self._joint)
        except ValueError:
            self._rejections.reject("joint_state", f"state lacks joint {self._joint!r}")
            return None
        u = self._step(stamp_ns, float(position_rad[i]), float(velocity_rad_s[i]), float(effort_nm[i]))
        return self._last_u if u is None else u

    def _note_unanswered(self) -> None:
        self._unanswered += 1
        self.get_logger().error(f"{self._no_reference}: joint states are not answered", throttle_duration_sec=5.0)

    def _step(self, stamp: int, y: float, v: float | None, effort: float | None) -> float | None:
        """Step the core for one state and publish its status; ``None`` for a repeated stamp."""
        loop = self._loop
        ans = loop.step(stamp, y, v, effort)
        if ans.repeat:
            return None
        if ans.reset is not None:
            self.get_logger().warning(ans.reset)
        if ans.catch_up is not None:
            c = ans.catch_up
            self.get_logger().warning(f"{c.gap_rad:+.4g} rad off the reference at t = {stamp * 1e-9:.3f} s: catching "
                                      f"up over {c.duration_ns * 1e-9:.3f} s")
        res = ans.result
        assert res is not None
        u = ans.u_nm
        self._last_u = u
        self._last_solve_us = res.solve_time_us
        self._last_iterations = res.iterations
        cfg = loop.config
        status = self._status.add(stamp, cfg.mode, res.J, res.iterations, res.converged, res.solve_time_us, u,
                                  res.du_nm, ans.reference_rad, ans.error_rad, res.trace_P, res.fallback, res.theta)
        if status is not None:
            self._status_pub.publish(status)
        return u

    def _publish_pending_status(self) -> None:
        status = self._status.flush()
        if status is not None:
            self._status_pub.publish(status)

    def close(self) -> None:
        """Publish the status of the steps not yet reported (``status_every`` > 1) and wait for it to be taken."""
        self._publish_pending_status()
        self._status_pub.wait_for_all_acked(Duration(seconds=CLOSE_ACK_TIMEOUT_S))

    def _subscribe_trajectory(self) -> Any:
        return self.create_subscription(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, self._on_trajectory, LATCHED_QOS)

    def _resubscribe_if_late(self) -> None:
        """Subscribe to the trajectory again when no message came for :data:`RESUBSCRIBE_AFTER_S` (a lost latched sample).

        Only a node in its own process: in-loop nodes start with the trajectory publisher in one
        process and one executor.
        """
        now = time.monotonic()
        if self.in_loop or self._trajectories_received or now - self._subscribed_s < RESUBSCRIBE_AFTER_S:
            return
        matched = self._trajectory_sub.get_publisher_count()
        self.get_logger().warning(f"no reference trajectory {now - self._started_s:.1f} s after start ({matched} "
                                  f"publisher(s) matched): subscribing to {REFERENCE_TRAJECTORY_TOPIC} again")
        self.destroy_subscription(self._trajectory_sub)
        self._trajectory_sub = self._subscribe_trajectory()
        self._subscribed_s = now

    def _on_diagnostics(self) -> None:
        loop = self._loop
        cfg = loop.config
        if not loop.has_reference:
            self._resubscribe_if_late()
            level, message = DiagnosticStatus.ERROR, f"{self._no_reference}; joint not controlled"
            self.get_logger().error(message, throttle_duration_sec=5.0)
        elif loop.fallbacks or self._rejections.total:
            level, message = DiagnosticStatus.WARN, "fallbacks or rejected input"
        else:
            level, message = DiagnosticStatus.OK, "ok"
        values = {
            "node": self._fqn, "mode": cfg.mode, "steps": loop.steps, "repeats": loop.repeats, "resets": loop.resets,
            "overridden": loop.overridden,
            "catch_ups": loop.catch_ups, "catching_up": "yes" if loop.catch_up is not None else "no",
            "fallbacks": loop.fallbacks, "rejected": self._rejections.total, "unanswered": self._unanswered,
            "last_solve_time_us": f"{self._last_solve_us:.1f}", "last_iterations": self._last_iterations,
            "trajectory": "yes" if loop.has_reference else "no",
        }
        status = DiagnosticStatus(level=level, name=f"gpc_node: {self._joint}", hardware_id=self._joint,
                                  message=message, values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(GPCNode, args))


if __name__ == "__main__":
    main()
