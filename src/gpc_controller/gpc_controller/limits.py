"""A controller's torque limits against the robot's actuator limits (no rclpy).

The actuator limit of a joint has one definition: ``robot.limits.effort_max_nm`` of the robot
description (``puma_sim/config/puma560.yaml``, read by :func:`puma_sim.robot.load_robot`). A
controller whose ``u_min``/``u_max`` lie beyond it would command torques the drive cannot give (the
simulator saturates them), so ``gpc_node`` refuses such a configuration at start-up and rejects such
a parameter set, and the launcher checks a whole configuration with :func:`check_effort_limits`
before anything starts.
"""
from __future__ import annotations

from typing import Mapping, Protocol, Sequence, Union

from gpc_controller.errors import EffortLimitError
from gpc_msgs_py.contract import CONTROLLER_NAMESPACE

__all__ = ["EffortLimitError", "RobotLimits", "actuator_limits", "check_effort_limits", "load_robot_limits"]


class _Robot(Protocol):
    joint_names: Sequence[str]
    tau_max_nm: Sequence[float]


RobotLimits = Union[_Robot, Mapping[str, float]]


def load_robot_limits(model_file: str = "") -> dict[str, float]:
    """Joint name to actuator limit, N m, from the robot YAML (``''``: puma_sim's installed default).

    Raises
    ------
    EffortLimitError
        The file cannot be read or is invalid (the message names the key).
    """
    from puma_sim.robot import load_robot

    try:
        robot = load_robot(model_file or None)
    except ValueError as exc:
        raise EffortLimitError(f"model_file={model_file!r}: {exc}") from None
    return actuator_limits(robot)


def actuator_limits(robot: RobotLimits) -> dict[str, float]:
    """Joint name to actuator limit, N m, of a robot description (or such a mapping itself)."""
    if isinstance(robot, Mapping):
        return {str(k): float(v) for k, v in robot.items()}
    return {str(j): float(t) for j, t in zip(robot.joint_names, robot.tau_max_nm)}


def check_effort_limits(u_min: float, u_max: float, joint: str, robot: RobotLimits, *, node: str | None = None) -> None:
    """Raise :class:`EffortLimitError` unless ``-limit <= u_min`` and ``u_max <= limit`` for ``joint``.

    Parameters
    ----------
    u_min, u_max : float
        The controller's torque limits, N m.
    joint : str
        The controlled joint.
    robot : RobotDescription or Mapping[str, float]
        The robot (``joint_names``, ``tau_max_nm``, e.g. :func:`puma_sim.robot.load_robot`), or joint name
        to actuator limit.
    node : str, optional
        How the message names the controller (default ``/gpc/<joint>``).

    Raises
    ------
    EffortLimitError
        ``"u_max=500 of /gpc/joint3 exceeds joint3's actuator limit 89.4 N m"``; also for a joint the
        robot does not have.
    """
    limits = actuator_limits(robot)
    who = node or f"{CONTROLLER_NAMESPACE}/{joint}"
    if joint not in limits:
        raise EffortLimitError(f"{who}: joint {joint!r} is not a joint of the robot (joints: {list(limits)})")
    lim = limits[joint]
    if u_max > lim:
        raise EffortLimitError(f"u_max={u_max:g} of {who} exceeds {joint}'s actuator limit {lim:g} N m")
    if u_min < -lim:
        raise EffortLimitError(f"u_min={u_min:g} of {who} exceeds {joint}'s actuator limit -{lim:g} N m")
