"""Build the simulator core from the ``puma_sim`` node's parameters, without rclpy.

The node and the offline engine (``gpc_bringup.offline``) both call :func:`simulator_from_parameters`,
so a lockstep run and an offline run of the same parameter file simulate the very same arm.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Mapping

from gpc_msgs_py.contract import JOINT_NAMES
from puma_sim.dynamics import ArmDynamics, ArmSimulator
from puma_sim.measurement import MeasurementModel
from puma_sim.parameters import INTEGRATORS, MODEL_PARAMETERS, PARAMETERS
from puma_sim.robot import RobotDescription, RobotModelError, check_positions, load_robot
from puma_sim.errors import SimParameterError

MODEL_PARAMETER_DEFAULTS: dict[str, Any] = {name: PARAMETERS[name].default for name in MODEL_PARAMETERS}
"""The parameters that define the simulated arm, with the node's defaults."""


def _shown(source: str) -> str:
    """``robot_description`` as an error message shows it: a path, or the start of URDF text."""
    if not source.lstrip().startswith("<"):
        return repr(source)
    text = " ".join(source.split())
    return repr(text if len(text) <= 60 else text[:57] + "...")


def robot_from_parameters(values: Mapping[str, Any]) -> RobotDescription:
    """The arm of the node parameters ``values``: ``robot_description`` (URDF) if set, else ``model_file``.

    With a URDF, ``model_file`` (if set) gives only its gravity, payload centre of mass and drive train
    (:func:`puma_sim.urdf.robot_from_urdf`); ``payload_mass`` applies to either.

    Raises
    ------
    SimParameterError
        Unreadable or invalid file or text, or joints other than :data:`JOINT_NAMES`; the message
        names the parameter and its value.
    """
    from puma_sim.urdf import read_urdf, robot_from_urdf

    def v(name: str) -> Any:
        value = values.get(name)
        return MODEL_PARAMETER_DEFAULTS[name] if value is None else value

    source, model_file, payload = str(v("robot_description")), str(v("model_file")), float(v("payload_mass"))
    companion = None
    if not source.strip() or model_file:
        try:
            companion = load_robot(model_file or None, payload_mass_kg=payload)
        except (RobotModelError, OSError) as exc:
            raise SimParameterError(f"model_file={model_file!r}: {exc}") from None
    if not source.strip():
        robot, what = companion, f"model_file={model_file!r}"
    else:
        what = f"robot_description={_shown(source)}"
        try:
            robot = robot_from_urdf(
                read_urdf(source), payload_mass_kg=payload,
                gravity_m_s2=None if companion is None else companion.gravity_m_s2,
                payload_com_m=(0.0, 0.0, 0.0) if companion is None else companion.payload_com_m)
        except RobotModelError as exc:
            raise SimParameterError(f"{what}: {exc}") from None
        if companion is not None:
            if companion.joint_names != robot.joint_names:
                raise SimParameterError(f"model_file={model_file!r} has joints {list(companion.joint_names)}, "
                                        f"not the {what}'s {list(robot.joint_names)}; its drive section cannot apply")
            robot = replace(robot, armature_kgm2=companion.armature_kgm2, viscous_nm_s_rad=companion.viscous_nm_s_rad,
                            coulomb_pos_nm=companion.coulomb_pos_nm, coulomb_neg_nm=companion.coulomb_neg_nm)
    if robot.joint_names != JOINT_NAMES:
        raise SimParameterError(
            f"{what} has {robot.nq} revolute joints {list(robot.joint_names)}; this stack's controllers, "
            f"controlled_joints and topics use the {len(JOINT_NAMES)} joints {list(JOINT_NAMES)}")
    return robot


def simulator_from_parameters(values: Mapping[str, Any], *, compiled: bool | None = None) -> ArmSimulator:
    """The :class:`ArmSimulator` for the node parameters ``values`` (missing keys take the defaults).

    ``compiled`` selects the step's implementation (:class:`ArmSimulator`): the default, the compiled
    kernel whenever the arm allows it, is what the node and the offline engine both run.

    Raises
    ------
    SimParameterError
        Unreadable or invalid robot description or file (:func:`robot_from_parameters`), initial
        positions outside the joint limits, an unknown integrator, a negative ``armature_scale`` or bad
        sensor-model settings.
    """
    def v(name: str) -> Any:
        value = values.get(name)
        return MODEL_PARAMETER_DEFAULTS[name] if value is None else value

    robot = robot_from_parameters(values)
    scale = float(v("armature_scale"))
    if not (math.isfinite(scale) and scale >= 0.0):
        raise SimParameterError(f"armature_scale={scale} must be finite and >= 0")
    if scale != 1.0:
        robot = replace(robot, armature_kgm2=robot.armature_kgm2 * scale)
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
    dynamics = ArmDynamics(robot, armature=bool(v("armature")), friction=bool(v("friction")), lazy_model=compiled is not False)
    try:
        return ArmSimulator(dynamics, dt_s=float(v("dt")), q0_rad=q0, integrator=integrator, measurement=measurement,
                            compiled=compiled)
    except ValueError as exc:
        raise SimParameterError(str(exc)) from None
