"""The parameters of ``gpc_node``, stated once, and their mapping to :class:`GPCConfig` (no rclpy).

:data:`PARAMETERS` is the node's whole parameter table (``/gpc/*``): the node declares exactly it
(:func:`gpc_msgs_py.node_runtime.declare_parameters`), the launcher checks configuration keys against
it, and ``docs/parameters.md`` is generated from it. The defaults of the GPC parameters are the
defaults of :class:`GPCConfig` (one definition), converted to ROS types; :data:`CONFIG_FIELDS` maps
those parameters to the :class:`GPCConfig` fields. :func:`config_from_parameters` builds the
configuration from parameter values; the offline engine (``gpc_bringup.offline``) calls it on the
values it resolves from the same parameter file, so lockstep and offline runs build identical
configurations.
"""
from __future__ import annotations

from dataclasses import fields, replace
from typing import Any, Mapping

from gpc_controller.controller import MAX_HORIZON, MODES, GPCConfig, GPCConfigError
from gpc_controller.terminal import TERMINALS
from gpc_controller.joint_loop import CatchUpLimits, JointLoop
from gpc_controller.limits import RobotLimits, check_effort_limits
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.params import ParamSpec, ParamTable

# GPC parameter name -> GPCConfig field.
CONFIG_FIELDS: dict[str, str] = {
    "mode": "mode", "N1": "N1", "N2": "N2", "Nu": "Nu", "lambda": "lam", "lambda_relative": "lam_relative",
    "terminal": "terminal",
    "model.a": "a", "model.b": "b", "model.delay": "delay", "model.t": "t", "adapt": "adapt",
    "u_min": "u_min", "u_max": "u_max", "u_init": "u_init",
    "rls.forgetting": "rls_forgetting", "rls.delta": "rls_delta", "rls.trace_max": "rls_trace_max",
    "rls.dead_zone": "rls_dead_zone", "rls.b0_min_ratio": "rls_b0_min_ratio", "rls.scaled_prior": "rls_scaled_prior",
    "nr.s": "nr_s", "nr.eps": "nr_eps", "nr.floor": "nr_floor", "nr.max_iter": "nr_max_iter",
    "nr.barrier_eps": "nr_barrier_eps",
}
assert sorted(CONFIG_FIELDS.values()) == sorted(f.name for f in fields(GPCConfig))
FLOAT_ARRAYS = frozenset({"lambda", "model.a", "model.b", "model.t"})
_FLOATS = frozenset({"u_min", "u_max", "u_init", "rls_forgetting", "rls_delta", "rls_trace_max", "rls_dead_zone",
                     "rls_b0_min_ratio", "nr_s", "nr_eps", "nr_floor", "nr_barrier_eps"})
_INTS = frozenset({"N1", "N2", "Nu", "delay", "nr_max_iter"})
_FIELD_TO_PARAM = {fld: name for name, fld in CONFIG_FIELDS.items()}
_BIG = 1e300  # "no upper bound" in a ROS floating-point range (the descriptor needs a finite one)
_INT_BIG = 2**31 - 1
_CATCHUP = CatchUpLimits()


def _ros_default(name: str) -> Any:
    """The ROS-typed default of GPC parameter ``name``, from :class:`GPCConfig`'s default.

    Arrays become lists of float; ``model.t`` is ``[0.0]`` for ``T = 1`` (an empty ROS list has no
    element type); ``lambda`` is a scalar or a list (it is dynamically typed).
    """
    value = getattr(GPCConfig(), CONFIG_FIELDS[name])
    if name == "lambda":
        return [float(x) for x in value] if isinstance(value, (tuple, list)) else float(value)
    if name == "model.t":
        return [float(x) for x in value] or [0.0]
    if name in FLOAT_ARRAYS:
        return [float(x) for x in value]
    return value


def _gpc(name: str, description: str, **kw: Any) -> ParamSpec:
    return ParamSpec(name, _ros_default(name), description, **kw)


PARAMETERS = ParamTable("/gpc/*", [
    ParamSpec("dt", 0.001, "controller sample time, s (must equal the simulator's)", read_only=True,
              float_range=(1e-6, 1.0)),
    ParamSpec("reset_jump", 2e-3, "a one-step change of the measured position's increment larger than this (rad) "
              "is a simulator reset: the histories restart from the new state (2e-3 rad at 1 ms is 2000 rad/s^2)",
              read_only=True, float_range=(1e-6, 10.0)),
    ParamSpec("model_file", "", "robot YAML whose actuator limits (robot.limits.effort_max_nm) bound u_min/u_max "
              "('' = share/puma_sim/config/puma560.yaml, the simulator's default)", read_only=True),
    ParamSpec("catchup.velocity", _CATCHUP.velocity_rad_s, "catch-up: peak velocity, rad/s, of the offset a joint that (re)starts off its "
              "reference removes on its way back to it (the reference's own motion comes on top)",
              float_range=(1e-6, 1e3)),
    ParamSpec("catchup.acceleration", _CATCHUP.acceleration_rad_s2, "catch-up: peak acceleration of that offset, rad/s^2",
              float_range=(1e-6, 1e4)),
    ParamSpec("catchup.threshold", _CATCHUP.threshold_rad, "catch-up: a (re)start closer than this to the reference (rad) joins it "
              "directly", float_range=(0.0, 10.0)),
    ParamSpec("status_every", 10, "publish /gpc/<joint>/status once per this many steps; each message carries "
              "every step it covers (one row per step) and their totals, so nothing of a step is lost; its first "
              "fields are the last step's", int_range=(1, 100)),
    _gpc("mode", "nr (Newton-Raphson, eqs. 20-25) or rls (RLS + analytic law, eqs. 10-19)", choices=tuple(MODES)),
    _gpc("N1", "minimum costing horizon of eq. (4), samples", int_range=(1, MAX_HORIZON)),
    _gpc("N2", f"maximum costing horizon of eq. (4), samples, in [N1, {MAX_HORIZON}]"),
    _gpc("Nu", "control horizon of eq. (4), samples, in [1, N2]"),
    _gpc("lambda", "move weights lambda(j) of eq. (4), each > 0: one number, or an array of 1 or Nu numbers; "
         "absolute (rad^2/(N m)^2), or relative to B(1)^2 with lambda_relative",
         dynamic_typing=True),
    _gpc("lambda_relative", "lambda is relative to the squared gain B(1)^2 = (b0 + ... + b_nb)^2 of the configured "
         "model (true: one value means the same loop on every joint, whatever its inertia) or absolute (false, "
         "the paper's)"),
    _gpc("terminal", "lq: eq. (4) plus the LQ cost-to-go beyond N2 (nominally stable for every lambda and N2; "
         "needs N2 >= Nu + nb + delay and N2 - na >= N1); none: eq. (4) as printed", choices=tuple(TERMINALS)),
    _gpc("model.a", "a1..a_na of A (eq. 2); fixed N-R model and RLS prior"),
    _gpc("model.b", "b0..b_nb of B (eq. 2), rad/(N m); fixed N-R model and RLS prior"),
    _gpc("model.delay", "extra dead time d, samples", int_range=(0, MAX_HORIZON)),
    _gpc("model.t", "t1..t_nt of the observer polynomial T = 1 + t1 q^-1 + ... (Clarke et al. 1987 Part II); "
                    "must be stable; [0.0] (or all zeros) means T = 1, the paper's predictor"),
    _gpc("adapt", "N-R mode: use the RLS estimate (true) or the fixed model (false)"),
    _gpc("u_min", "lower torque limit, N m (>= -the joint's actuator limit)"),
    _gpc("u_max", "upper torque limit, N m (<= the joint's actuator limit)"),
    _gpc("u_init", "torque assumed applied before the first step (gravity at q0), N m"),
    _gpc("rls.forgetting", "forgetting factor mu of eqs. (16)-(17), in (0, 1]"),
    _gpc("rls.delta", "P(0) = I/delta, > 0"),
    _gpc("rls.trace_max", "safeguard: bound on trace(P); 0 = n_theta/delta", float_range=(0.0, _BIG)),
    _gpc("rls.dead_zone", "safeguard: skip the update when |e(t)| <= this, rad", float_range=(0.0, _BIG)),
    _gpc("rls.b0_min_ratio", "safeguard: keep b0 with the prior's sign, |b0| >= ratio*|b0 prior|; "
         "ratio in [0, 1)"),
    _gpc("rls.scaled_prior", "P(0) = diag(1 for the a's, b0_prior^2 for the b's)/delta, the same relative "
         "uncertainty on every coefficient (true), or the paper's I/delta (false)"),
    _gpc("nr.s", "barrier weight s of eqs. (24)-(25), > 0"),
    _gpc("nr.eps", "relative stop rule |dU| <= eps*max(|U|, floor), > 0"),
    _gpc("nr.floor", "floor of the stop rule, N m, > 0"),
    _gpc("nr.max_iter", "Newton-Raphson iteration cap", int_range=(1, _INT_BIG)),
    _gpc("nr.barrier_eps", "epsilon inside the barrier denominators, N m, > 0"),
    # Last: declare_parameters checks each value as it declares it, and a node refused for its joint
    # has then declared everything else (so the override check can still run, see gpc_node).
    ParamSpec("joint", "", "controlled joint name (one node per joint)", read_only=True, choices=tuple(JOINT_NAMES)),
])
"""Every parameter ``gpc_node`` declares. A range is given where the bound is fixed and closed (rclpy
enforces it through the descriptor); open bounds (``> 0``, ``< 1``) and bounds that depend on other
parameters (``N1 <= N2``, ``Nu <= N2``, ``lambda``'s length, ``u_min < u_max``) are checked by
:func:`config_from_parameters` (:meth:`GPCConfig.validate`)."""
assert set(CONFIG_FIELDS) <= set(PARAMETERS)
LOOP_PARAMETERS = ("dt", "reset_jump", "catchup.velocity", "catchup.acceleration", "catchup.threshold")
"""The parameters of the per-state core (:class:`~gpc_controller.joint_loop.JointLoop`) that are not GPCConfig fields."""
NODE_PARAMETERS = ("joint", "model_file", "status_every")
"""The parameters only the node uses: its joint, the actuator limits' file, the status rate."""


def parameter_default(name: str) -> Any:
    """The declared (ROS-typed) default of parameter ``name`` (see :data:`PARAMETERS`)."""
    return PARAMETERS[name].default


def _float_tuple(name: str, value: Any) -> tuple[float, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise GPCConfigError(f"{name}={value!r} must be a list of numbers")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise GPCConfigError(f"{name}={list(value)!r} must be a list of numbers")
        out.append(float(x))
    return tuple(out)


def config_from_parameters(values: Mapping[str, Any], *, base: GPCConfig | None = None) -> GPCConfig:
    """Build and validate the :class:`GPCConfig` for ROS parameter ``values``.

    Parameters
    ----------
    values : Mapping[str, Any]
        Parameter name (keys of :data:`CONFIG_FIELDS`) to value; other keys (``joint``, ``dt``,
        ``use_sim_time``) are ignored. Missing parameters keep the value in ``base``.
        ``lambda`` may be one number, or a sequence of 1 or ``Nu`` numbers.
    base : GPCConfig, optional
        Defaults for missing parameters; ``GPCConfig()`` (the node's declared defaults) if omitted.

    Raises
    ------
    GPCConfigError
        Naming the parameter and its value (wrong type), or the inconsistent setting.
    """
    kwargs: dict[str, Any] = {}
    for name, fld in CONFIG_FIELDS.items():
        if name not in values:
            continue
        v = values[name]
        if name == "lambda":
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                v = float(v)
            else:
                lam = _float_tuple(name, v)
                v = lam[0] if len(lam) == 1 else lam
        elif name == "model.t":
            t = _float_tuple(name, v)
            v = () if all(x == 0.0 for x in t) else t
        elif name in FLOAT_ARRAYS:
            v = _float_tuple(name, v)
        elif fld in _FLOATS:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise GPCConfigError(f"{name}={v!r} must be a number")
            v = float(v)
        elif fld in _INTS:
            if isinstance(v, bool) or not isinstance(v, int):
                raise GPCConfigError(f"{name}={v!r} must be an integer")
        elif fld in ("adapt", "lam_relative", "rls_scaled_prior"):
            if not isinstance(v, bool):
                raise GPCConfigError(f"{name}={v!r} must be a bool")
        elif fld in ("mode", "terminal"):
            if not isinstance(v, str):
                raise GPCConfigError(f"{name}={v!r} must be a string")
        kwargs[fld] = v
    cfg = replace(base if base is not None else GPCConfig(), **kwargs)
    try:
        cfg.validate()
    except GPCConfigError as exc:
        raise GPCConfigError(_with_parameter_names(str(exc))) from None
    return cfg


def _with_parameter_names(message: str) -> str:
    """Prefix the message with the parameter names of the fields it mentions (``lam`` -> ``lambda``)."""
    named = [p for f, p in _FIELD_TO_PARAM.items() if message.startswith(f + "=") or f" {f}=" in message]
    if not named or named == [message.split("=", 1)[0]]:
        return message
    return f"{', '.join(named)}: {message}"


def joint_loop_from_parameters(values: Mapping[str, Any], *, mode: str | None = None,
                               robot: RobotLimits | None = None, node: str | None = None) -> JointLoop:
    """The :class:`~gpc_controller.joint_loop.JointLoop` a ``gpc_node`` with these parameter values runs.

    Parameters
    ----------
    values : Mapping[str, Any]
        Parameter values (names of :data:`PARAMETERS`); missing ones take the declared defaults.
    mode : str, optional
        Replaces the ``mode`` parameter.
    robot : RobotDescription or Mapping[str, float], optional
        When given, ``u_min``/``u_max`` are checked against the actuator limit of ``values["joint"]``
        (:func:`~gpc_controller.limits.check_effort_limits`), as ``gpc_node`` checks them.
    node : str, optional
        How messages name the controller (default ``/gpc/<joint>``).

    Raises
    ------
    GPCConfigError
        Naming the parameter and value (as :func:`config_from_parameters`);
        :class:`~gpc_controller.limits.EffortLimitError` for limits beyond the actuator's.
    """
    v = {**PARAMETERS.defaults(), **dict(values)}
    if mode is not None:
        v["mode"] = mode
    for name in LOOP_PARAMETERS:
        spec = PARAMETERS[name]
        x = v[name]
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise GPCConfigError(f"{name}={x!r} must be a number")
        try:
            spec.check(float(x))
        except ValueError as exc:
            raise GPCConfigError(str(exc)) from None
    cfg = config_from_parameters(v)
    if robot is not None:
        check_effort_limits(cfg.u_min, cfg.u_max, str(v["joint"]), robot, node=node)
    limits = CatchUpLimits(float(v["catchup.velocity"]), float(v["catchup.acceleration"]), float(v["catchup.threshold"]))
    return JointLoop(cfg, dt_ns=int(round(float(v["dt"]) * 1e9)), reset_jump_rad=float(v["reset_jump"]), catchup=limits)
