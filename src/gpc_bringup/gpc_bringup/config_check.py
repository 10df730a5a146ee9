"""Checks of a whole experiment configuration against the stack's parameter tables, before anything starts.

One registry (:func:`tables_for`) maps a node name, or a parameter-file block key such as ``/gpc/*``
or ``/**``, to the :class:`gpc_msgs_py.params.ParamTable` of every node of the stack it applies to:
``puma_sim.parameters``, ``gpc_controller.parameters``, ``trajectory_publisher.parameters`` and
``gpc_bringup.recorder_parameters``. From it:

- :func:`check_stack_config`: every key a block sets must be declared by every node the block
  applies to (rclpy's implicit ``use_sim_time``, ``qos_overrides.*`` excepted), else
  ``"N22: no such parameter of /gpc/*; did you mean N2?"``; a block must apply to some node of the
  stack; a value must be of its parameter's type and within its declared range and choices; the
  controllers' ``dt`` must equal the simulator's; ``u_min``/``u_max`` must lie within the joint's
  actuator limit (:func:`gpc_controller.limits.check_effort_limits`); each controller's nominal
  loop must be stable (:mod:`gpc_controller.margins`), and a margin below its threshold is returned as
  a warning;
- :func:`check_duration`: ``--duration`` is at least one step and within the simulator's range;
- :func:`check_sweep`: a sweep file's keys name declared parameters.

Every failure is an :class:`gpc_bringup.errors.ExperimentConfigError` with a one-line message.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import yaml

from gpc_bringup.errors import ExperimentConfigError
from gpc_bringup.topology import STACK_NODES, parameter_tables as _tables
from gpc_msgs_py.contract import CONTROLLER_NAMESPACE, SIM_NODE, TRAJECTORY_NODE
from gpc_msgs_py.params import ParamSpec, ParamTable, UnknownParameterError, check_known, closest
from gpc_msgs_py.params_file import ParamFileError, key_matches, name_segments, node_parameters

CONTROLLERS: tuple[str, ...] = tuple(n for n in STACK_NODES if n.startswith(CONTROLLER_NAMESPACE + "/"))


def node_table(fqn: str) -> ParamTable:
    """The parameter table of stack node ``fqn`` (``/puma_sim``, ``/gpc/joint3``, …)."""
    try:
        return _tables()["/" + "/".join(name_segments(fqn))]
    except KeyError:
        raise ExperimentConfigError(f"{fqn} is not a node of the stack ({', '.join(STACK_NODES)})") from None


def tables_for(key: str) -> dict[str, ParamTable]:
    """Node name to table for every node of the stack that ``key`` (a node name or block key) applies to."""
    return {fqn: table for fqn, table in _tables().items() if key_matches(key, fqn)}


def _where(key: str, group: list[str], all_fqns: list[str]) -> str:
    """How a message names the nodes ``group`` of block ``key``, which applies to ``all_fqns``."""
    if group == all_fqns:
        return str(key) if any(seg in ("*", "**") for seg in name_segments(key)) else group[0]
    return f"{group[0]} (block {key})"


_TYPE_NAMES: dict[type, str] = {bool: "bool", int: "integer", float: "double", str: "string"}


def _type_error(spec: ParamSpec, value: Any) -> str | None:
    """Why rclpy would refuse ``value`` for a parameter declared like ``spec`` (static typing), else ``None``.

    rclpy does not convert: an integer for a double parameter (``dt: 1``) is refused, as is a list
    mixing types or an empty list (which has no type).
    """
    if spec.dynamic_typing:
        return None
    default = spec.default
    if isinstance(default, list):
        elem = type(default[0]) if default else float
        if not isinstance(value, list) or not value or not all(type(v) is elem for v in value):
            return f"must be a non-empty list of {_TYPE_NAMES.get(elem, elem.__name__)}s"
        return None
    if type(value) is not type(default):
        hint = " (write 1.0, not 1)" if type(default) is float and type(value) is int else ""
        return f"must be a {_TYPE_NAMES.get(type(default), type(default).__name__)}{hint}"
    return None


def _block_params(key: str, block: Any, fqn: str) -> dict[str, Any]:
    try:
        return node_parameters({key: block}, fqn)
    except ParamFileError as exc:
        raise ExperimentConfigError(str(exc)) from None


def check_stack_config(doc: Mapping[str, Any]) -> list[str]:
    """Refuse a configuration the stack's nodes would refuse, or that would run inconsistently.

    Parameters
    ----------
    doc : mapping
        The layered parameter file (``node: {ros__parameters: {...}}``).

    Returns
    -------
    list of str
        Warnings, one line each: a controller's nominal loop has a margin below its threshold
        (:func:`gpc_controller.margins.margin_warnings`). Not fatal.

    Raises
    ------
    ExperimentConfigError
        The first problem, in one line naming the block or node, the key, the value and the limit.
    """
    for key, block in doc.items():
        targets = tables_for(str(key))
        if not targets:
            near = closest(str(key).lstrip("/"), [n.lstrip("/") for n in STACK_NODES])
            hint = f"; did you mean /{near}?" if near else ""
            raise ExperimentConfigError(
                f"block {key!r} applies to no node of the stack ({', '.join(STACK_NODES)}){hint}")
        fqns = list(targets)
        params = _block_params(str(key), block, fqns[0])
        by_table: dict[int, list[str]] = {}
        for fqn in fqns:
            by_table.setdefault(id(targets[fqn]), []).append(fqn)
        for group in by_table.values():
            table = targets[group[0]]
            where = _where(str(key), group, fqns)
            try:
                check_known(params, table, where)
            except UnknownParameterError as exc:
                raise ExperimentConfigError(str(exc)) from None
            for name, value in params.items():
                spec = table.get(name)
                if spec is None:
                    continue
                why = _type_error(spec, value)
                if why is not None:
                    raise ExperimentConfigError(f"{where}: {name}={value!r} {why}")
                try:
                    spec.check(value)
                except ValueError as exc:
                    raise ExperimentConfigError(f"{where}: {exc}") from None
    _check_dt(doc)
    _check_effort_limits(doc)
    _check_cores(doc)
    return _check_margins(doc)


def _value(doc: Mapping[str, Any], fqn: str, name: str) -> Any:
    params = node_parameters(dict(doc), fqn)
    return params[name] if name in params else node_table(fqn)[name].default


def sim_dt(doc: Mapping[str, Any]) -> float:
    """The simulator's step ``dt`` in the configuration (its declared default if unset), s."""
    return float(_value(doc, SIM_NODE, "dt"))


def _check_dt(doc: Mapping[str, Any]) -> None:
    dt = sim_dt(doc)
    for fqn in CONTROLLERS:
        value = float(_value(doc, fqn, "dt"))
        if not math.isclose(value, dt, rel_tol=1e-12, abs_tol=0.0):
            raise ExperimentConfigError(
                f"dt={value:g} of {fqn} must equal dt={dt:g} of {SIM_NODE}: a controller samples at the "
                f"simulator's step")


def _check_effort_limits(doc: Mapping[str, Any]) -> None:
    from gpc_controller.limits import EffortLimitError, check_effort_limits, load_robot_limits

    for fqn in CONTROLLERS:
        joint = str(_value(doc, fqn, "joint") or name_segments(fqn)[-1])
        try:
            limits = load_robot_limits(str(_value(doc, fqn, "model_file")))
            check_effort_limits(float(_value(doc, fqn, "u_min")), float(_value(doc, fqn, "u_max")), joint, limits,
                                node=fqn)
        except EffortLimitError as exc:
            raise ExperimentConfigError(str(exc)) from None


def _check_cores(doc: Mapping[str, Any]) -> None:
    """Build what the nodes build from their parameters (controller configurations, the reference),
    so that a setting they would refuse at start-up (``N2 < N1``, ``u_init`` beyond the limits, a
    trajectory outside the joint limits) is refused here, before any process starts."""
    from gpc_controller.controller import GPCConfigError
    from gpc_controller.parameters import config_from_parameters
    from gpc_msgs_py.trajectory import TrajectoryError
    from trajectory_publisher.profiles import TrajectoryPlanner, load_joint_limits, plan_request_from_parameters

    for fqn in CONTROLLERS:
        try:
            config_from_parameters(node_parameters(dict(doc), fqn))
        except GPCConfigError as exc:
            raise ExperimentConfigError(f"{fqn}: {exc}") from None
    params = node_parameters(dict(doc), TRAJECTORY_NODE)
    try:
        joints = [str(j) for j in _value(doc, TRAJECTORY_NODE, "joints")]
        TrajectoryPlanner(joints, load_joint_limits(str(_value(doc, TRAJECTORY_NODE, "robot_file")))).plan(
            plan_request_from_parameters(params))
    except (TrajectoryError, OSError, ValueError) as exc:
        raise ExperimentConfigError(f"{TRAJECTORY_NODE}: {' '.join(str(exc).split())}") from None


def _check_margins(doc: Mapping[str, Any]) -> list[str]:
    """Refuse a controller whose nominal loop (the GPC on its own model) is unstable; warn of small margins."""
    from gpc_bringup.nominal_models import joint_margins
    from gpc_controller.errors import GPCConfigError
    from gpc_controller.margins import check_nominal_stability, margin_warnings

    warnings: list[str] = []
    for m in joint_margins({fqn: node_parameters(dict(doc), fqn) for fqn in CONTROLLERS}):
        try:
            check_nominal_stability(m)
        except GPCConfigError as exc:
            raise ExperimentConfigError(str(exc)) from None
        warnings += margin_warnings(m)
    return warnings


def check_duration(duration_s: float | None, doc: Mapping[str, Any]) -> None:
    """Refuse a ``--duration`` shorter than one simulator step or beyond the simulator's range.

    Raises
    ------
    ExperimentConfigError
        ``"--duration=0.0004 s is less than one step (dt=0.001 s of /puma_sim)"`` or
        ``"--duration=1e+09 s is beyond the simulator's limit of 1e+06 s"``.
    """
    if duration_s is None:
        return
    dt = sim_dt(doc)
    if not duration_s >= dt:
        raise ExperimentConfigError(f"--duration={duration_s:g} s is less than one step (dt={dt:g} s of {SIM_NODE})")
    spec = node_table(SIM_NODE)["duration"]
    if spec.float_range is not None and duration_s > spec.float_range[1]:
        raise ExperimentConfigError(
            f"--duration={duration_s:g} s is beyond the simulator's limit of {spec.float_range[1]:g} s")


def check_sweep(text: str, where: str) -> None:
    """Refuse a sweep file (YAML ``grid``) whose ``<node>:<parameter>`` keys name no declared parameter."""
    try:
        spec = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ExperimentConfigError(f"sweep file {where} is not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("grid"), dict):
        raise ExperimentConfigError(f"sweep file {where} needs a 'grid' mapping")
    for key in spec["grid"]:
        if key == "mode":
            continue
        node, sep, param = str(key).rpartition(":")
        if not sep or not node:
            raise ExperimentConfigError(f"sweep file {where}: grid key {key!r} must be 'mode' or '<node>:<parameter>'")
        targets = tables_for(node)
        if not targets:
            raise ExperimentConfigError(f"sweep file {where}: {node!r} in {key!r} is no node of the stack")
        for fqn, table in targets.items():
            try:
                check_known([param], table, node if len(targets) > 1 else fqn)
            except UnknownParameterError as exc:
                raise ExperimentConfigError(f"sweep file {where}: {exc}") from None
