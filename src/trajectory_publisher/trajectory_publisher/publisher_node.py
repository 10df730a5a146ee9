"""``trajectory_publisher`` node: publishes the joint reference trajectory, latched, and replans on request.

Thin wiring around :class:`trajectory_publisher.profiles.TrajectoryPlanner`:

- publishes ``trajectory_msgs/JointTrajectory`` on ``/reference_trajectory`` with ``LATCHED_QOS``
  (reliable, transient local): a late or restarted controller still receives the latest one.
  ``header.stamp`` is the start time in simulation time (parameter ``start_time``, absolute, so it
  does not depend on when the node started);
- setting ``goal_positions`` and/or ``move_time`` at run time replans: a quintic from the current
  reference state ``(p, v, a)`` at the current sim time (or at ``replan_time`` when that is >= 0) to
  the new goal, so the reference stays continuous. Controllers switch to the new
  trajectory at its start time. Changing any other planning parameter publishes a fresh plan;
- optional stream (``stream_rate`` > 0 Hz of sim time): ``sensor_msgs/JointState`` on
  ``/reference_states`` with the sampled reference: ``position`` (rad), ``velocity`` (rad/s) and
  ``effort`` holding the reference ACCELERATION (rad/s^2). For plots and bags only; controllers
  sample the trajectory themselves.

The node runs on simulation time: ``main()`` defaults ``use_sim_time`` to true (a ``-p`` or params
file can still set it). Parameters: :data:`trajectory_publisher.parameters.PARAMETERS`.
"""
from __future__ import annotations

import math
import sys
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from gpc_msgs_py.contract import REFERENCE_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC
from gpc_msgs_py.messages import make_joint_state
from gpc_msgs_py.node_runtime import ConfigError, check_overrides, declare_parameters, run_node
from gpc_msgs_py.qos import LATCHED_QOS, STATE_QOS
from gpc_msgs_py.trajectory import NS_PER_S, ReferenceTrajectory, TrajectoryError
from trajectory_publisher.parameters import PARAMETERS, PLAN_PARAMETERS
from trajectory_publisher.profiles import (
    MAX_MOVE_TIME_S, PlanRequest, TrajectoryPlanner, load_joint_limits, plan_request_from_parameters,
)

_REPLAN_KEYS = frozenset({"goal_positions", "move_time", "replan_time"})
_PLAN_KEYS = frozenset(PLAN_PARAMETERS)


class TrajectoryPublisherNode(Node):
    """Publishes the latched reference trajectory and replans continuously on new goals."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("trajectory_publisher", **kwargs)
        declare_parameters(self, PARAMETERS)
        check_overrides(self)

        joints = [str(j) for j in self.get_parameter("joints").value]
        robot_file = str(self.get_parameter("robot_file").value)
        try:
            self._planner = TrajectoryPlanner(joints, load_joint_limits(robot_file))
            trajectory = self._planner.plan(self._request({}))
        except (TrajectoryError, FileNotFoundError) as exc:
            raise ConfigError(f"trajectory_publisher: {exc}") from None
        self._joints = tuple(joints)
        self._previous: ReferenceTrajectory | None = None
        self._current = trajectory
        self._pending: ReferenceTrajectory | None = None
        self.published = 0

        self._pub = self.create_publisher(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, LATCHED_QOS)
        self._state_pub = self.create_publisher(JointState, REFERENCE_STATES_TOPIC, STATE_QOS)
        self._stream_timer: Timer | None = None
        self._set_stream_rate(float(self.get_parameter("stream_rate").value))
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)
        self._publish(trajectory)

    # ------------------------------------------------------------------ parameters
    def _value(self, overrides: dict[str, Any], name: str) -> Any:
        if name in overrides:
            return overrides[name]
        try:
            return self.get_parameter(name).value
        except ParameterUninitializedException:
            return None

    def _request(self, overrides: dict[str, Any]) -> PlanRequest:
        return plan_request_from_parameters({name: self._value(overrides, name) for name in PLAN_PARAMETERS})

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        overrides = {p.name: p.value for p in params}
        keys = set(overrides)
        try:
            if keys & _PLAN_KEYS and keys <= _REPLAN_KEYS | {"stream_rate"}:
                t_ns = self._replan_time_ns(overrides)
                active = self._active(t_ns)
                self._pending = self._planner.replan(active, t_ns, list(self._value(overrides, "goal_positions")),
                                                     float(self._value(overrides, "move_time")))
            elif keys & _PLAN_KEYS:
                self._pending = self._planner.plan(self._request(overrides))
        except (TrajectoryError, TypeError) as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Parameter]) -> None:
        names = {p.name for p in params}
        if "stream_rate" in names:
            self._set_stream_rate(float(self.get_parameter("stream_rate").value))
        if self._pending is not None:
            trajectory, self._pending = self._pending, None
            self._previous, self._current = self._current, trajectory
            self._publish(trajectory)

    def _replan_time_ns(self, overrides: dict[str, Any]) -> int:
        given = self._value(overrides, "replan_time")
        if float(given) >= 0.0:
            if not math.isfinite(float(given)) or float(given) > MAX_MOVE_TIME_S:
                raise TrajectoryError(f"replan_time={given!r} s is out of range")
            return int(round(float(given) * NS_PER_S))
        return max(int(self.get_clock().now().nanoseconds), 0)

    # ------------------------------------------------------------------ trajectories
    def _active(self, t_ns: int) -> ReferenceTrajectory:
        """The trajectory a controller follows at ``t_ns``: the newest one that has started."""
        if self._previous is not None and t_ns < self._current.start_time_ns:
            return self._previous
        return self._current

    @property
    def trajectory(self) -> ReferenceTrajectory:
        """The latest published trajectory."""
        return self._current

    def _publish(self, trajectory: ReferenceTrajectory) -> None:
        self._pub.publish(trajectory.to_msg())
        self.published += 1
        self.get_logger().info(
            f"published reference #{self.published}: {trajectory.n_joints} joints, "
            f"{trajectory.knot_times_ns.size} knots, sim time {trajectory.start_time_ns / NS_PER_S:.6f}"
            f"..{trajectory.end_time_ns / NS_PER_S:.6f} s")

    def _set_stream_rate(self, rate_hz: float) -> None:
        if self._stream_timer is not None:
            self.destroy_timer(self._stream_timer)
            self._stream_timer = None
        if rate_hz > 0.0:
            self._stream_timer = self.create_timer(1.0 / rate_hz, self._stream)

    def _stream(self) -> None:
        t_ns = int(self.get_clock().now().nanoseconds)
        p, v, a = self._active(t_ns).state_at_ns(t_ns)
        self._state_pub.publish(make_joint_state(self._joints, max(t_ns, 0), position=p, velocity=v, effort=a))


def _with_sim_time_default(argv: list[str]) -> list[str]:
    """Insert ``-p use_sim_time:=true`` as the first ROS argument, so later ``-p`` and files override it."""
    default = ["-p", "use_sim_time:=true"]
    if "--ros-args" in argv:
        i = argv.index("--ros-args") + 1
        return argv[:i] + default + argv[i:]
    return argv + ["--ros-args", *default]


def main() -> None:
    """Console entry point ``trajectory_publisher``."""
    sys.exit(run_node(TrajectoryPublisherNode, _with_sim_time_default(list(sys.argv))))


if __name__ == "__main__":
    main()


__all__ = ["TrajectoryPublisherNode", "main"]
