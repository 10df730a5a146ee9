"""``gpc_node``: one joint's GPC as a ROS 2 node (thin wiring around :class:`JointGPC`).

Launch: ``gpc_node --ros-args -r __node:=gpc_joint1 -p joint:=joint1 --params-file paper.yaml``.

Behaviour
---------
- Until a reference trajectory has arrived on ``/reference_trajectory`` the node does not answer
  states (logged once). A newer trajectory replaces the old one; it is sampled locally with the shared
  :class:`gpc_msgs_py.trajectory.ReferenceTrajectory` (holds before its start time).
- Each new ``/joint_states`` message (stamp greater than the last) is validated, stepped through the
  core, and answered on ``/effort_commands`` stamped with the state's stamp, plus a status message.
- A repeated stamp is answered with the same command; the estimator and solver do not run again.
- A stamp going backwards is a simulator restart: the core is reset from the new position with
  ``u_init`` as the input at rest (the estimate is kept), then the state is answered normally.
- A bad JointState (unknown/missing joint, no position, non-finite) is counted and logged throttled;
  it is answered with the held last command stamped with the bad message's stamp (if that stamp is
  new), so that a lockstep simulator is never stalled by one bad sample. The core does not step.
- Parameter sets are validated as a whole (a candidate :class:`GPCConfig`); accepted ones take effect
  at the next step, bumplessly (:meth:`JointGPC.reconfigure`).
"""
from __future__ import annotations

import math
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from gpc_controller.controller import GPCConfig, GPCConfigError, JointGPC
from gpc_controller.parameters import CONFIG_FIELDS, PARAMETERS, config_from_parameters
from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, JOINT_NAMES, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
    status_topic,
)
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import make_effort_command, parse_joint_state
from gpc_msgs_py.node_runtime import ConfigError, Rejections, check_overrides, declare_parameters, run_node
from gpc_msgs_py.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS
from gpc_msgs_py.status import StatusEncoder
from gpc_msgs_py.trajectory import ReferenceTrajectory, TrajectoryError

class GPCNode(Node):
    """One joint's GPC controller node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("gpc_node", **kwargs)
        declare_parameters(self, PARAMETERS)
        self._reset_jump = float(self.get_parameter("reset_jump").value)
        self._last_y = 0.0
        self._last_dy = 0.0
        self._joint = str(self.get_parameter("joint").value)
        dt = float(self.get_parameter("dt").value)
        self._dt_ns = int(round(dt * 1e9))
        try:
            cfg = self._config_from({})
        except (GPCConfigError, TypeError, ValueError) as exc:
            raise ConfigError(f"gpc_node {self._joint}: {exc}") from None
        # Refuse undeclared overrides and a params file without a block for this node before anything
        # appears on the graph (an in-process node carries its own command line in cli_args).
        check_overrides(self, kwargs.get("cli_args"))
        self._core = JointGPC(cfg)
        self._pending: GPCConfig | None = None
        self.add_on_set_parameters_callback(self._on_set)

        self._rejections = Rejections(self)
        self._traj: ReferenceTrajectory | None = None
        self._traj_index = 0
        self._warned_no_traj = False
        self._last_stamp = -1
        self._last_cmd: JointState | None = None
        self._last_u = cfg.u_init
        self.steps = 0
        self.repeats = 0
        self.resets = 0
        self.fallbacks = 0
        self._last_solve_us = 0.0
        self._last_iterations = 0
        self._names = [self._joint]
        # Reused every step (building messages costs more than the solve); see StatusEncoder.
        self._cmd_msg = make_effort_command(self._names, [cfg.u_init], 0)
        self._status = StatusEncoder()

        self._cmd_pub = self.create_publisher(JointState, EFFORT_COMMANDS_TOPIC, COMMAND_QOS)
        self._status_pub = self.create_publisher(JointState, status_topic(self._joint), STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
        self.create_subscription(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, self._on_trajectory, LATCHED_QOS)
        self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, STATE_QOS)
        self.create_timer(1.0, self._on_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"GPC for {self._joint}: mode={cfg.mode} N1={cfg.N1} N2={cfg.N2} Nu={cfg.Nu} "
                               f"adapt={cfg.adapt} u in [{cfg.u_min:g}, {cfg.u_max:g}] N m")

    # -- parameters ----------------------------------------------------------------------------
    def _config_from(self, overrides: dict[str, Any]) -> GPCConfig:
        """The validated configuration of the current parameters with ``overrides`` applied."""
        values = {name: overrides[name] if name in overrides else self.get_parameter(name).value
                  for name in CONFIG_FIELDS}
        return config_from_parameters(values)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        overrides: dict[str, Any] = {}
        for p in params:
            if p.name in CONFIG_FIELDS:
                if p.type_ == Parameter.Type.NOT_SET:
                    return SetParametersResult(successful=False, reason=f"{p.name} cannot be undeclared")
                overrides[p.name] = p.value
        if not overrides:
            return SetParametersResult(successful=True)
        try:
            cand = self._config_from(overrides)
        except (GPCConfigError, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = cand
        return SetParametersResult(successful=True)

    # -- topics --------------------------------------------------------------------------------
    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            traj = ReferenceTrajectory.from_msg(msg)
            index = traj.joint_index(self._joint)
        except (TrajectoryError, ValueError, KeyError) as exc:
            self._rejections.reject("trajectory", str(exc))
            return
        self._traj = traj
        self._traj_index = index
        self.get_logger().info(f"reference trajectory received (start {traj.start_time_ns} ns, "
                               f"end {traj.end_time_ns} ns)")

    def _on_state(self, msg: JointState) -> None:
        traj = self._traj
        if traj is None:
            if not self._warned_no_traj:
                self._warned_no_traj = True
                self.get_logger().warning("no reference trajectory yet: joint states are not answered")
            return
        st = msg.header.stamp
        stamp = st.sec * 1_000_000_000 + st.nanosec
        last = self._last_stamp
        if stamp == last and self._last_cmd is not None:
            self.repeats += 1
            self._cmd_pub.publish(self._last_cmd)
            return
        try:
            sample = parse_joint_state(msg, known_joints=JOINT_NAMES, require=("position",))
            y = float(sample.position_rad[sample.index(self._joint)])  # type: ignore[index]
        except MessageError as exc:
            # Dropped without a trace in the loop: no answer, no change of state. In lockstep the
            # simulator then holds this joint's last command (and, if the real state never comes,
            # applies its command-timeout policy).
            self._rejections.reject("joint_state", str(exc))
            return
        core = self._core
        if self._pending is not None:
            core.reconfigure(self._pending)
            self._pending = None
        cfg = core.config
        if stamp < last:
            self.resets += 1
            self._last_dy = 0.0
            core.reset(y, cfg.u_init, estimator=True)
            self.get_logger().warning(f"state stamp went back ({stamp} < {last} ns): simulator restart, core reset")
        elif last >= 0 and abs((y - self._last_y) - self._last_dy) > self._reset_jump:
            # A second difference this large is an acceleration no joint can have (a simulator reset
            # or a restarted arm at the same clock): restart the histories instead of learning it.
            self.resets += 1
            core.reset(y, self._last_u)
            self.get_logger().warning(f"position jumped {y - self._last_y:+.4g} rad in one step (second difference "
                                      f"> reset_jump={self._reset_jump:g} rad): simulator reset, histories restarted")
            self._last_dy = 0.0
        else:
            self._last_dy = y - self._last_y if last >= 0 else 0.0
        self._last_y = y
        dt_ns = self._dt_ns
        yr = traj.sample_positions(self._traj_index, stamp - dt_ns, dt_ns, cfg.N2 + 1)
        res = core.step(y, yr[1:])
        u = res.u_nm
        self._last_u = u
        self._last_stamp = stamp
        cmd = self._cmd_msg
        cmd.header.stamp.sec, cmd.header.stamp.nanosec = st.sec, st.nanosec
        cmd.effort = [u]
        self._last_cmd = cmd
        self._cmd_pub.publish(cmd)
        self.steps += 1
        if res.fallback:
            self.fallbacks += 1
        self._last_solve_us = res.solve_time_us
        self._last_iterations = res.iterations
        self._status_pub.publish(self._status.encode(
            stamp, cfg.mode, res.J, res.iterations, res.converged, res.solve_time_us, u, res.du_nm,
            float(yr[cfg.N1]), float(yr[0]) - y, res.trace_P, res.fallback, res.theta.tolist()))

    def _on_diagnostics(self) -> None:
        cfg = self._core.config
        level = DiagnosticStatus.OK if self.fallbacks == 0 and self._rejections.total == 0 else DiagnosticStatus.WARN
        values = {
            "mode": cfg.mode, "steps": self.steps, "repeats": self.repeats, "resets": self.resets,
            "fallbacks": self.fallbacks, "rejected": self._rejections.total,
            "last_solve_time_us": f"{self._last_solve_us:.1f}", "last_iterations": self._last_iterations,
            "trajectory": "yes" if self._traj is not None else "no",
        }
        status = DiagnosticStatus(level=level, name=f"gpc_node: {self._joint}", hardware_id=self._joint,
                                  message="ok" if level == DiagnosticStatus.OK else "fallbacks or rejected input",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(GPCNode, args))


if __name__ == "__main__":
    main()
