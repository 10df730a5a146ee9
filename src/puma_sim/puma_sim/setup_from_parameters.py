"""Build the simulator core from the ``puma_sim`` node's parameters, without rclpy.

The node and the offline engine (``gpc_bringup.offline``) both call :func:`simulator_from_parameters`,
so a lockstep run and an offline run of the same parameter file simulate the very same arm.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from gpc_msgs_py.contract import JOINT_NAMES
from puma_sim.dynamics import ArmDynamics, ArmSimulator
from puma_sim.measurement import MeasurementModel
from puma_sim.parameters import INTEGRATORS, MODEL_PARAMETERS, PARAMETERS, Q_INITIAL_TABLE_II  # noqa: F401 (re-export)
from puma_sim.robot import RobotModelError, check_positions, load_robot

MODEL_PARAMETER_DEFAULTS: dict[str, Any] = {name: PARAMETERS[name].default for name in MODEL_PARAMETERS}
"""The parameters that define the simulated arm, with the node's defaults."""


class SimParameterError(ValueError):
    """A simulator parameter is invalid; the message names the parameter and its value."""


def simulator_from_parameters(values: Mapping[str, Any]) -> ArmSimulator:
    """The :class:`ArmSimulator` for the node parameters ``values`` (missing keys take the defaults).

    Raises
    ------
    SimParameterError
        Unreadable robot file, joints other than :data:`JOINT_NAMES`, initial positions outside the
        joint limits, an unknown integrator or bad sensor-model settings.
    """
    def v(name: str) -> Any:
        value = values.get(name)
        return MODEL_PARAMETER_DEFAULTS[name] if value is None else value

    model_file = v("model_file")
    try:
        robot = load_robot(model_file or None, payload_mass_kg=float(v("payload_mass")))
    except (RobotModelError, OSError) as exc:
        raise SimParameterError(f"model_file={model_file!r}: {exc}") from None
    if robot.joint_names != JOINT_NAMES:
        raise SimParameterError(f"model_file joints {list(robot.joint_names)} must be {list(JOINT_NAMES)}")
    q0 = [float(q) for q in v("initial_positions")]
    try:
        check_positions(robot, q0, "initial_positions")
    except RobotModelError as exc:
        raise SimParameterError(str(exc)) from None
    integrator = v("integrator")
    if integrator not in INTEGRATORS:
        raise SimParameterError(f"integrator={integrator!r} must be one of {list(INTEGRATORS)}")
    measurement = None
    if bool(v("measurement.enabled")):
        cpr = [float(c) for c in v("measurement.counts_per_rev")]
        if len(cpr) != len(JOINT_NAMES) or not all(math.isfinite(c) and c >= 0 for c in cpr):
            raise SimParameterError(f"measurement.counts_per_rev={cpr!r} must be {len(JOINT_NAMES)} values >= 0")
        try:
            measurement = MeasurementModel(
                counts_per_rev=cpr, position_noise_std_rad=float(v("measurement.position_noise")),
                velocity_noise_std_rad_s=float(v("measurement.velocity_noise")),
                delay_steps=int(v("measurement.delay_steps")), seed=int(v("measurement.seed")))
        except ValueError as exc:
            raise SimParameterError(f"measurement: {exc}") from None
    dynamics = ArmDynamics(robot, armature=bool(v("armature")), friction=bool(v("friction")))
    try:
        return ArmSimulator(dynamics, dt_s=float(v("dt")), q0_rad=q0, integrator=integrator, measurement=measurement)
    except ValueError as exc:
        raise SimParameterError(str(exc)) from None
