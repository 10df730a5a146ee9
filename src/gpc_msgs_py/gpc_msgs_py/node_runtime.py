"""Shared node wiring: how every executable of the stack starts, spins and stops.

- ``rclpy.init(args=sys.argv)`` so ``--ros-args -p … --params-file …`` work as in any ROS 2 node;
- the EventsExecutor driven by ``spin_once`` (much cheaper per callback than the
  SingleThreadedExecutor, and its ``spin()`` hangs on these wheels);
- SIGINT and SIGTERM end the loop and run the node's ``close()`` (bags get closed);
- a configuration error at start-up (:class:`ConfigError`) prints one clear line and exits with
  code 2, so a node never half-starts.

Also :class:`Rejections`, the counter plus throttled log line every node uses for bad input, and
:func:`declare_parameters` / :func:`check_overrides`, which declare a node's
:class:`gpc_msgs_py.params.ParamTable` and refuse overrides it does not declare.
"""
from __future__ import annotations

import signal
import sys
import time
from typing import TYPE_CHECKING, Callable, Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.node import Node

from gpc_msgs_py.contract import EXIT_CONFIG_ERROR
from gpc_msgs_py.errors import ConfigError
from gpc_msgs_py.params import ParamSpec, ParamTable, is_implicit, unknown_message
from gpc_msgs_py.params_file import ParamFileError, key_matches, load_param_file, name_segments

if TYPE_CHECKING:
    from rclpy.executors import Executor


def descriptor(
    description: str,
    *,
    read_only: bool = False,
    float_range: tuple[float, float] | None = None,
    int_range: tuple[int, int] | None = None,
    constraints: str = "",
    dynamic_typing: bool = False,
) -> ParameterDescriptor:
    """Build a ParameterDescriptor with an optional float or integer range."""
    d = ParameterDescriptor(description=description, read_only=read_only,
                            additional_constraints=constraints, dynamic_typing=dynamic_typing)
    if float_range is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0)]
    if int_range is not None:
        d.integer_range = [IntegerRange(from_value=int(int_range[0]), to_value=int(int_range[1]), step=1)]
    return d


def spec_descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The rclpy descriptor of one :class:`ParamSpec`."""
    return descriptor(spec.description, read_only=spec.read_only, float_range=spec.float_range,
                      int_range=spec.int_range, constraints=spec.constraints, dynamic_typing=spec.dynamic_typing)


def declare_parameters(node: Node, table: ParamTable) -> None:
    """Declare every parameter of ``table`` on ``node``, with its descriptor, and check choices."""
    for spec in table.values():
        value = node.declare_parameter(spec.name, spec.default, spec_descriptor(spec)).value
        try:
            spec.check(value)
        except ValueError as exc:
            raise ConfigError(f"{node.get_fully_qualified_name()}: {exc}") from None


def _params_files(argv: Sequence[str]) -> list[str]:
    files, in_ros = [], False
    for i, a in enumerate(argv):
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def check_overrides(node: Node, argv: Sequence[str] | None = None, *, require_block: bool = True) -> None:
    """Refuse, with :class:`ConfigError`, start-up overrides the node does not declare.

    Every ``-p``/``--params-file`` value that applies to ``node`` must name a declared parameter
    (``"N22: no such parameter of /gpc/joint2; did you mean N2?"``). With ``require_block``, each
    ``--params-file`` in ``argv`` must also hold a block that applies to this node by name (its own
    name or a namespace wildcard such as ``/gpc/*``; a global ``/**`` block does not count): a file written for other node names would otherwise leave the
    node on its defaults without a word. Set the environment variable ``GPC_ALLOW_NO_PARAMS_BLOCK=1``
    to start on defaults anyway.
    """
    import os

    fqn = node.get_fully_qualified_name()
    declared = list(node.list_parameters([], 0).names)
    # rclpy keeps the overrides that rcl resolved for this node (files, wildcards, -p) but has no public getter.
    overrides = getattr(node, "_parameter_overrides", {})
    for name in overrides:
        if name not in declared and not is_implicit(name):
            raise ConfigError(unknown_message(name, declared, fqn))
    if not require_block or os.environ.get("GPC_ALLOW_NO_PARAMS_BLOCK") == "1":
        return
    for path in _params_files(list(sys.argv if argv is None else argv)):
        try:
            doc = load_param_file(path)
        except ParamFileError as exc:
            raise ConfigError(str(exc)) from None
        # A global block (/**) applies to every node, so it does not show the file was meant for this one.
        if not any(key_matches(str(key), fqn) and set(name_segments(str(key))) != {"**"} for key in doc):
            raise ConfigError(
                f"parameter file {path} has no block for node {fqn} (blocks: {', '.join(map(str, doc))}); "
                f"rename the node (-r __node:=...), add a block, or set GPC_ALLOW_NO_PARAMS_BLOCK=1 to run on defaults")


class Rejections:
    """Counts rejected inputs per reason and logs them at most once per ``period_s`` per reason."""

    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self._node = node
        self._period_s = period_s
        self._last_log: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def reject(self, kind: str, detail: str) -> None:
        """Count one rejection of ``kind`` and log ``detail`` if this kind was not logged recently."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last_log.get(kind, -1e9) >= self._period_s:
            self._last_log[kind] = now
            self._node.get_logger().warning(f"rejected {kind} (#{self.counts[kind]}): {detail}")


def call_now(fn: Callable[[], None]) -> None:
    """Run ``fn`` at once: a node's ``call_in_loop`` when no in-loop simulator queues its changes."""
    fn()


def wait_for_acks(nodes: Sequence[Node], timeout_s: float) -> list[str]:
    """Wait until every subscriber has acknowledged what ``nodes`` published; return the topics still unacknowledged.

    A reliable message that a lagging subscriber (a recorder behind on a loaded machine) has not
    received yet is lost when its publisher's process exits, so a node that ends a run calls this
    before it is destroyed. At most ``timeout_s`` in all.
    """
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    late: list[str] = []
    for node in nodes:
        for pub in node.publishers:
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                late.append(pub.topic_name)
    return late


def run_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Init rclpy, build the node with ``factory``, spin until shutdown, and clean up.

    Returns the process exit code: 0 on a clean stop, :data:`EXIT_CONFIG_ERROR` when the factory
    raises :class:`ConfigError` (or any ``ValueError``/``TypeError`` from parameter handling, or
    rclpy's ``ParameterException`` family: a ``-p``/params-file value of the wrong type or outside
    its descriptor range), and also when rcl cannot parse the command line or a params file (YAML
    syntax error).
    A node may define ``close()``; it runs once on every exit path, and may set ``node.done`` to
    ask the loop to end (e.g. the simulator after ``duration``); its ``exit_code`` attribute, if any,
    is then the return value (the simulator's ``EXIT_RUN_INVALID`` for an invalid run). A node with a ``drain_pending()``
    method keeps being spun after a stop signal while that returns True (it took new messages
    since the last call), for at most ``drain_timeout_s``, so queued messages are not lost. A node whose attribute
    ``preferred_executor`` is ``"single"`` is spun on the SingleThreadedExecutor instead: rclpy
    7.1.6's EventsExecutor cannot call two-argument (message-info) subscription callbacks.
    """
    name = getattr(factory, "__name__", "node")
    argv = list(sys.argv if args is None else args)
    try:
        rclpy.init(args=argv)
    except RuntimeError as exc:  # rclpy's RCLError: unparsable --ros-args or params file
        print(f"[{name}] configuration error: {_rcl_init_error(exc)}", file=sys.stderr, flush=True)
        return EXIT_CONFIG_ERROR
    stop = {"flag": False}

    def _on_signal(signum: int, _frame: object) -> None:
        stop["flag"] = True

    node: Node | None = None
    try:
        try:
            node = factory()
            check_overrides(node, argv)
        except (ConfigError, ValueError, TypeError, ParameterException) as exc:
            print(f"[{name}] configuration error: {_one_line(str(exc))}", file=sys.stderr, flush=True)
            return EXIT_CONFIG_ERROR
        signal.signal(signal.SIGINT, _on_signal)
        signal.signal(signal.SIGTERM, _on_signal)
        executor: Executor
        if getattr(node, "preferred_executor", "events") == "single":
            from rclpy.executors import SingleThreadedExecutor

            executor = SingleThreadedExecutor()
        else:
            from rclpy.experimental import EventsExecutor

            executor = EventsExecutor()
        executor.add_node(node)
        while not stop["flag"] and rclpy.ok() and not getattr(node, "done", False):
            executor.spin_once(timeout_sec=0.05)
        drain = getattr(node, "drain_pending", None)
        if callable(drain) and rclpy.ok():
            # Take what is already queued (a recorder behind a loaded machine) before close().
            deadline = time.monotonic() + float(getattr(node, "drain_timeout_s", 10.0))
            drain()
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.25)
                if not drain():
                    break
        return int(getattr(node, "exit_code", 0))
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _rcl_init_error(exc: Exception) -> str:
    """The useful part of rcl's init error: which file or argument, and the parser's reason and line."""
    text = _one_line(str(exc)).removeprefix("failed to initialize rcl: ")
    return text.split(", at /")[0]
