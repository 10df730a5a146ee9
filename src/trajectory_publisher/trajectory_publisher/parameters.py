"""The parameters of the ``trajectory_publisher`` node, defined once, without rclpy.

The node declares exactly :data:`PARAMETERS`; ``gpc_experiment`` checks a configuration's
``trajectory_publisher`` block against it; the planner takes its defaults from it
(:class:`trajectory_publisher.profiles.PlanRequest`,
:func:`trajectory_publisher.profiles.plan_request_from_parameters`); ``docs/parameters.md`` is
generated from it. This module imports no other module of the package, so that the planner can.
"""
from __future__ import annotations

from typing import Final

from gpc_msgs_py.contract import JOINT_NAMES, TABLE_II_DESIRED_RAD, TABLE_II_INITIAL_RAD, TRAJECTORY_NODE
from gpc_msgs_py.params import ParamSpec, ParamTable

PROFILES: Final[tuple[str, ...]] = ("quintic", "cubic", "trapezoid", "spline", "sinusoid", "step")
"""The reference shapes of :mod:`trajectory_publisher.profiles` (the ``profile`` parameter)."""
MAX_MOVE_TIME_S: Final = 1.0e6
"""Bound on every time parameter, s."""
DEFAULT_KNOTS_PER_PERIOD: Final = 64
"""Knots per period of the sinusoid by default."""
PAPER_INITIAL_RAD: Final = TABLE_II_INITIAL_RAD
"""Table II's initial joint angles, rad (:data:`gpc_msgs_py.contract.TABLE_II_INITIAL_RAD`)."""
PAPER_DESIRED_RAD: Final = TABLE_II_DESIRED_RAD
"""Table II's desired joint angles, rad (:data:`gpc_msgs_py.contract.TABLE_II_DESIRED_RAD`)."""
MAX_STREAM_RATE_HZ: Final = 10_000.0

PARAMETERS: Final = ParamTable(TRAJECTORY_NODE, [
    ParamSpec("joints", list(JOINT_NAMES), "joints of the trajectory, in column order", read_only=True),
    ParamSpec("robot_file", "", "robot YAML with robot.limits ('' = puma_sim config/puma560.yaml)", read_only=True),
    ParamSpec("profile", "quintic", "reference shape", choices=PROFILES),
    ParamSpec("start_positions", list(PAPER_INITIAL_RAD), "start positions, rad, one per joint (default: seed "
              "paper Table II, initial)"),
    ParamSpec("goal_positions", list(PAPER_DESIRED_RAD), "goal positions, rad, one per joint (default: seed paper "
              "Table II, desired); setting it at run time replans continuously"),
    ParamSpec("move_time", 2.0, "duration of the move, s (sinusoid: its duration)", float_range=(1e-3, MAX_MOVE_TIME_S)),
    ParamSpec("start_time", 0.0, "absolute sim time of the trajectory start, s", float_range=(0.0, MAX_MOVE_TIME_S)),
    ParamSpec("replan_time", -1.0, "if >= 0: sim time, s, at which replans start (set it before or atomically "
              "with goal_positions); < 0 = now"),
    ParamSpec("waypoints_file", "", "waypoints YAML for profile 'spline' (see config/waypoints_example.yaml)"),
    ParamSpec("trapezoid.max_velocity", [1.0], "cruise speed limit, rad/s (one value or one per joint)"),
    ParamSpec("trapezoid.max_acceleration", [2.0], "blend acceleration, rad/s^2 (one value or one per joint)"),
    ParamSpec("sinusoid.amplitude", [0.1], "amplitude, rad (one value or one per joint)"),
    ParamSpec("sinusoid.frequency", 0.5, "frequency, Hz", float_range=(1e-6, 1000.0)),
    ParamSpec("sinusoid.phase", 0.0, "phase, rad"),
    ParamSpec("sinusoid.offset", [], "centre, rad, one per joint (unset or empty = start_positions)",
              dynamic_typing=True),
    ParamSpec("sinusoid.knots_per_period", DEFAULT_KNOTS_PER_PERIOD, "knots per period (accuracy)",
              int_range=(8, 100_000)),
    ParamSpec("step.delay", 0.0, "time of the step after start_time, s", float_range=(0.0, MAX_MOVE_TIME_S)),
    ParamSpec("stream_rate", 0.0, "rate of /reference_states in Hz of sim time (0 = off)",
              float_range=(0.0, MAX_STREAM_RATE_HZ)),
])

PLAN_PARAMETERS: Final[tuple[str, ...]] = (
    "profile", "start_positions", "goal_positions", "move_time", "start_time", "waypoints_file",
    "trapezoid.max_velocity", "trapezoid.max_acceleration", "sinusoid.amplitude", "sinusoid.frequency",
    "sinusoid.phase", "sinusoid.offset", "sinusoid.knots_per_period", "step.delay",
)
"""The parameters :class:`~trajectory_publisher.profiles.PlanRequest` is built from."""
