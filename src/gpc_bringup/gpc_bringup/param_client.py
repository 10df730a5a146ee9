"""``gpc_param``: get, set and list a running node's parameters (stands in for ``ros2 param``).

ros2cli is not installable from the PyPI wheels, so this tool calls the standard ``rcl_interfaces``
services every rclpy/rclcpp node offers: ``/<node>/get_parameters``, ``/<node>/set_parameters`` and
``/<node>/list_parameters``. Usage::

    gpc_param set /gpc/joint2 mode rls
    gpc_param set /gpc/joint2 lambda -1e-8      # a double (YAML 1.2), a value (not an option)
    gpc_param get /gpc/joint2 mode
    gpc_param list /gpc/joint2

Values are parsed like ``ros2 param set`` does: the text is read as a YAML scalar or flow list and
becomes a bool, integer, double, string or a homogeneous array of those; anything else stays a
string. Numbers follow YAML 1.2, so ``1e-8`` and ``[1e-8]`` are doubles (YAML 1.1 would read them as
strings), and a value starting with ``-`` (``-1e-8``, ``-0.5``) is a value, not an option, without
``--``. Two conveniences over ``ros2 param``: a list mixing integers and doubles is a double array,
and an integer given for a parameter that currently holds a double (or double array) is sent as a
double, so ``gpc_param set /gpc/joint1 lambda 1`` works.

Exit codes: 0 success, 1 the node rejected the change (its reason is printed) or the parameter is not
set, 2 usage error or the node does not answer within ``--timeout``.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue

from gpc_bringup.errors import NodeNotAnswering, ParamClientError
from gpc_msgs_py.contract import EXIT_CONFIG_ERROR as EXIT_USAGE, EXIT_OK, EXIT_RUN_FAILED as EXIT_REJECTED

CALL_ATTEMPTS = 3
"""Requests sent per service call before a node counts as not answering (see ``ParamClient._call``)."""


def call_with_resend(client: Any, request: Any, wait: Callable[[Any, float], None], timeout_s: float,
                     attempts: int = CALL_ATTEMPTS) -> Any | None:
    """Call a service, sending the request again if it goes unanswered; the done future, or ``None``.

    A service can be "ready" before its response path is matched (rclcpp#625), so a first request
    may never be answered. For idempotent requests (parameter get/set) the remedy is to withdraw it
    and send it again: ``attempts`` requests, each given ``timeout_s / attempts``, where
    ``wait(future, seconds)`` spins whatever executor the caller's node is on until the future is
    done or the time is up.
    """
    for _attempt in range(attempts):
        future = client.call_async(request)
        wait(future, timeout_s / attempts)
        if future.done():
            return future
        client.remove_pending_request(future)
    return None


_TYPE_NAMES: dict[int, str] = {
    ParameterType.PARAMETER_NOT_SET: "not set",
    ParameterType.PARAMETER_BOOL: "Boolean",
    ParameterType.PARAMETER_INTEGER: "Integer",
    ParameterType.PARAMETER_DOUBLE: "Double",
    ParameterType.PARAMETER_STRING: "String",
    ParameterType.PARAMETER_BYTE_ARRAY: "Byte",
    ParameterType.PARAMETER_BOOL_ARRAY: "Boolean",
    ParameterType.PARAMETER_INTEGER_ARRAY: "Integer",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "Double",
    ParameterType.PARAMETER_STRING_ARRAY: "String",
}
_ARRAY_TYPES = frozenset({
    ParameterType.PARAMETER_BYTE_ARRAY, ParameterType.PARAMETER_BOOL_ARRAY,
    ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY,
    ParameterType.PARAMETER_STRING_ARRAY,
})


class _ValueLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats: ``1e-8``, ``-1E5`` and ``1.`` are numbers."""


_ValueLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)?
                |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def normalize_node_name(name: str) -> str:
    """Return ``name`` as a fully qualified node name (``gpc/joint2`` -> ``/gpc/joint2``).

    Raises
    ------
    ValueError
        An empty name, a trailing slash or characters outside ``[A-Za-z0-9_/]``.
    """
    text = name.strip()
    if not text or text == "/" or text.endswith("/"):
        raise ValueError(f"node name {name!r} is empty or ends with '/'")
    if not all(c.isalnum() or c in "_/" for c in text) or "//" in text:
        raise ValueError(f"node name {name!r} has characters a ROS node name cannot have")
    return text if text.startswith("/") else "/" + text


def parse_value(text: str) -> ParameterValue:
    """Parse command-line text into a ``ParameterValue`` the way ``ros2 param set`` does.

    ``true``/``false`` -> bool, ``3`` -> integer, ``0.5``/``1e-3`` -> double, ``[1, 2]`` -> integer
    array, ``[1, 2.5]``/``[1e-8]`` -> double array, ``[a, b]`` -> string array, anything else ->
    string. Exponents without a dot are doubles (YAML 1.2; plain YAML 1.1 would keep ``1e-3`` a
    string). ``.nan``/``.inf`` parse as doubles (YAML spelling); ``nan`` stays a string.
    """
    try:
        data: Any = yaml.load(text, Loader=_ValueLoader)  # _ValueLoader is a SafeLoader subclass
    except yaml.YAMLError:
        data = text
    value = ParameterValue()
    if isinstance(data, bool):
        value.type, value.bool_value = ParameterType.PARAMETER_BOOL, data
    elif isinstance(data, int):
        value.type, value.integer_value = ParameterType.PARAMETER_INTEGER, data
    elif isinstance(data, float):
        value.type, value.double_value = ParameterType.PARAMETER_DOUBLE, data
    elif isinstance(data, list) and data:
        if all(isinstance(v, bool) for v in data):
            value.type, value.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, data
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in data):
            value.type, value.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, data
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data):
            value.type = ParameterType.PARAMETER_DOUBLE_ARRAY
            value.double_array_value = [float(v) for v in data]
        elif all(isinstance(v, str) for v in data):
            value.type, value.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, data
        else:
            value.type, value.string_value = ParameterType.PARAMETER_STRING, text
    elif isinstance(data, str):
        value.type, value.string_value = ParameterType.PARAMETER_STRING, data
    else:
        # None ("", "~", "null"), dicts, empty lists: ros2 param keeps the raw text.
        value.type, value.string_value = ParameterType.PARAMETER_STRING, text
    return value


def coerce_to(value: ParameterValue, current_type: int) -> ParameterValue:
    """Promote an integer (array) to a double (array) when the parameter currently holds doubles."""
    if current_type == ParameterType.PARAMETER_DOUBLE and value.type == ParameterType.PARAMETER_INTEGER:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value.integer_value))
    if current_type == ParameterType.PARAMETER_DOUBLE_ARRAY and value.type == ParameterType.PARAMETER_INTEGER_ARRAY:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                              double_array_value=[float(v) for v in value.integer_array_value])
    return value


def to_python(value: ParameterValue) -> Any:
    """Return the Python value held by a ``ParameterValue`` (``None`` when not set)."""
    t = value.type
    if t == ParameterType.PARAMETER_NOT_SET:
        return None
    if t == ParameterType.PARAMETER_BOOL:
        return bool(value.bool_value)
    if t == ParameterType.PARAMETER_INTEGER:
        return int(value.integer_value)
    if t == ParameterType.PARAMETER_DOUBLE:
        return float(value.double_value)
    if t == ParameterType.PARAMETER_STRING:
        return str(value.string_value)
    if t == ParameterType.PARAMETER_BYTE_ARRAY:
        return [int.from_bytes(b, "little") if isinstance(b, bytes) else int(b) for b in value.byte_array_value]
    if t == ParameterType.PARAMETER_BOOL_ARRAY:
        return [bool(v) for v in value.bool_array_value]
    if t == ParameterType.PARAMETER_INTEGER_ARRAY:
        return [int(v) for v in value.integer_array_value]
    if t == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return [float(v) for v in value.double_array_value]
    if t == ParameterType.PARAMETER_STRING_ARRAY:
        return [str(v) for v in value.string_array_value]
    raise ParamClientError(f"unknown parameter type code {t}")


def _fmt_scalar(v: Any) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return str(v)


def format_value(value: ParameterValue) -> str:
    """Format a value as ``ros2 param get`` prints it, e.g. ``String value is: rls``."""
    if value.type == ParameterType.PARAMETER_NOT_SET:
        return "Parameter not set."
    name = _TYPE_NAMES.get(value.type, f"type {value.type}")
    py = to_python(value)
    if value.type in _ARRAY_TYPES:
        return f"{name} values are: [{', '.join(_fmt_scalar(v) for v in py)}]"
    return f"{name} value is: {_fmt_scalar(py)}"


@dataclass(frozen=True)
class SetOutcome:
    """Result of one parameter set: ``successful`` and the node's ``reason`` when it refused."""

    name: str
    successful: bool
    reason: str


class ParamClient:
    """Synchronous calls to one node's parameter services, from a private rclpy node.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the service clients (it is spun while waiting).
    target : str
        The node whose parameters are read or changed, e.g. ``/gpc/joint2``.
    timeout_s : float
        How long to wait for a service to appear and for each answer.
    """

    def __init__(self, node: Any, target: str, timeout_s: float = 5.0) -> None:
        from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters

        self._node = node
        self.target = normalize_node_name(target)
        self.timeout_s = float(timeout_s)
        self._get = node.create_client(GetParameters, f"{self.target}/get_parameters")
        self._set = node.create_client(SetParameters, f"{self.target}/set_parameters")
        self._list = node.create_client(ListParameters, f"{self.target}/list_parameters")
        self._executor: Any = None

    def services_ready(self) -> bool:
        """True once the target's get, set and list parameter services are all discovered (no waiting)."""
        return all(c.service_is_ready() for c in (self._get, self._set, self._list))

    def _call(self, client: Any, request: Any) -> Any:
        from rclpy.executors import SingleThreadedExecutor

        if not client.wait_for_service(timeout_sec=self.timeout_s):
            raise NodeNotAnswering(
                f"node {self.target} does not answer: service {client.srv_name} not available "
                f"within {self.timeout_s:g} s (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})"
            )
        if self._executor is None:
            self._executor = SingleThreadedExecutor(context=self._node.context)
            self._executor.add_node(self._node)
        executor = self._executor
        future = call_with_resend(client, request, lambda f, t: executor.spin_until_future_complete(f, timeout_sec=t),
                                  self.timeout_s)
        if future is None:
            raise NodeNotAnswering(f"node {self.target} did not answer {client.srv_name} within {self.timeout_s:g} s "
                                   f"({CALL_ATTEMPTS} requests)")
        result = future.result()
        if result is None:
            raise ParamClientError(f"call to {client.srv_name} failed: {future.exception()!r}")
        return result

    def get(self, names: Sequence[str]) -> list[ParameterValue]:
        """Return the values of ``names`` (type ``PARAMETER_NOT_SET`` for undeclared ones)."""
        from rcl_interfaces.srv import GetParameters

        result = self._call(self._get, GetParameters.Request(names=list(names)))
        if not result.values and names:
            # rclpy answers an empty list when any requested name is undeclared.
            if len(names) == 1:
                return [ParameterValue(type=ParameterType.PARAMETER_NOT_SET)]
            return [self.get([name])[0] for name in names]
        if len(result.values) != len(names):
            raise ParamClientError(f"{self.target} answered {len(result.values)} values for {len(names)} names")
        return list(result.values)

    def set(self, name: str, value: ParameterValue, *, coerce: bool = True) -> SetOutcome:
        """Set one parameter; with ``coerce``, integers become doubles for a double parameter."""
        from rcl_interfaces.srv import SetParameters

        if coerce and value.type in (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_INTEGER_ARRAY):
            value = coerce_to(value, self.get([name])[0].type)
        result = self._call(self._set, SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
        if len(result.results) != 1:
            raise ParamClientError(f"{self.target} answered {len(result.results)} results for 1 parameter")
        r = result.results[0]
        return SetOutcome(name=name, successful=bool(r.successful), reason=str(r.reason))

    def list(self, prefixes: Sequence[str] = ()) -> list[str]:
        """Return the sorted names of all parameters (optionally only under ``prefixes``)."""
        from rcl_interfaces.srv import ListParameters

        result = self._call(self._list, ListParameters.Request(prefixes=list(prefixes), depth=0))
        return sorted(result.result.names)


def build_parser() -> argparse.ArgumentParser:
    """The ``gpc_param`` command line."""
    parser = argparse.ArgumentParser(
        prog="gpc_param", description="Get, set or list parameters of a running ROS 2 node (like 'ros2 param').",
    )
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S",
                        help="seconds to wait for the node's parameter services and answers (default 5)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{get,set,list}")
    p_get = sub.add_parser("get", help="print parameter values")
    p_get.add_argument("node")
    p_get.add_argument("names", nargs="+", metavar="name")
    p_set = sub.add_parser("set", help="set one parameter")
    p_set.add_argument("node")
    p_set.add_argument("name")
    p_set.add_argument("value", help="YAML scalar or flow list, e.g. rls, 3, 0.5, true, '[1.0, 2.0]'")
    p_list = sub.add_parser("list", help="list parameter names")
    p_list.add_argument("node")
    p_list.add_argument("prefixes", nargs="*", metavar="prefix")
    return parser


def run(args: argparse.Namespace) -> int:
    """Execute a parsed command; returns the exit code."""
    import rclpy
    from rclpy.context import Context

    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        print(f"gpc_param: --timeout={args.timeout} must be a positive number of seconds", file=sys.stderr)
        return EXIT_USAGE
    try:
        target = normalize_node_name(args.node)
    except ValueError as exc:
        print(f"gpc_param: {exc}", file=sys.stderr)
        return EXIT_USAGE
    context = Context()
    rclpy.init(args=[], context=context)
    node = None
    try:
        node = rclpy.create_node(f"gpc_param_{os.getpid()}", context=context, start_parameter_services=False,
                                 enable_rosout=False)
        client = ParamClient(node, target, args.timeout)
        if args.command == "get":
            values = client.get(args.names)
            missing = False
            for name, value in zip(args.names, values):
                prefix = f"{name}: " if len(args.names) > 1 else ""
                print(prefix + format_value(value))
                missing |= value.type == ParameterType.PARAMETER_NOT_SET
            return EXIT_REJECTED if missing else EXIT_OK
        if args.command == "set":
            outcome = client.set(args.name, parse_value(args.value))
            if outcome.successful:
                print("Set parameter successful")
                return EXIT_OK
            print(f"Setting parameter failed: {outcome.reason or '(no reason given)'}")
            return EXIT_REJECTED
        for name in client.list(args.prefixes):
            print(f"  {name}")
        return EXIT_OK
    except NodeNotAnswering as exc:
        print(f"gpc_param: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ParamClientError as exc:
        print(f"gpc_param: {exc}", file=sys.stderr)
        return EXIT_REJECTED
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()


def value_not_option(argv: Sequence[str]) -> list[str]:
    """``argv`` with ``--`` inserted before the value of ``set`` when it starts with ``-``.

    argparse takes ``-1e-8`` (unlike ``-1``) for an option; ``ros2 param set … lambda -1e-8`` takes it
    for the value, and so does ``gpc_param``.
    """
    args = list(argv)
    if "--" in args:
        return args
    i = 0
    while i < len(args) and args[i].startswith("-"):
        i += 2 if args[i] == "--timeout" else 1
    value = i + 3
    if i < len(args) and args[i] == "set" and value < len(args) and args[value].startswith("-") \
            and args[value] not in ("-h", "--help"):
        args.insert(value, "--")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of ``gpc_param``."""
    parser = build_parser()
    args = parser.parse_args(value_not_option(sys.argv[1:] if argv is None else argv))
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
