"""The ROS graph checks of the start gate, and the whole stack composed in one process.

Start gate. The simulator publishes state 0 only once each topic of its ``wait_for_subscribers``
list ("topic:count") has at least that many subscriptions. The launcher computes the list from the
graph: it starts every node but the simulator, waits until every controller subscribes to
``/joint_states`` and the recorder subscribes to every topic it must record that already exists,
then counts the subscriptions of the simulator's topics. Nothing is lost before state 0, and the
run is deterministic.

Composed mode (``python -m gpc_bringup.composed PARAMS``, started by ``gpc_experiment --composed``):
every node of the control stack is built in this one process (``cli_args`` carrying the run's
parameter file and node name, ``use_global_arguments=False``): the simulator, the six controllers,
robot_state_publisher and the trajectory publisher. As ``ros2_control`` runs its controllers in the
control loop's process, the controllers and robot_state_publisher are *in-loop*: the simulator's loop
(:meth:`puma_sim.sim_node.PumaSimNode.run_loop`, on its own thread) hands them each state directly and
publishes their commands as one ``/effort_commands`` message per state; no state or command goes
through the middleware inside the loop, and these nodes run on the wall clock (``use_sim_time`` false: the
states carry the simulated stamps; only the stamps of their own diagnostics are wall time). The main
thread spins every node on one ``EventsExecutor``
(parameters, services, the trajectory, ``/clock``) until the simulator's ``done`` is set; then each
node's ``close()`` runs. The recorder runs in its own process, as ``ros2 bag record`` does, on the
other core (the launcher starts it first; ``--no-recorder`` starts without waiting for one).
"""
from __future__ import annotations

import argparse
import gc
import importlib
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Sequence

from gpc_bringup.params_file import load_param_file
from gpc_msgs_py.node_runtime import wait_for_acks
from gpc_msgs_py.contract import (
    CLOCK_TOPIC,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    DIAGNOSTICS_TOPIC,
    EFFORT_COMMANDS_TOPIC,
    FLANGE_POSE_TOPIC,
    JOINT_NAMES,
    JOINT_STATES_TOPIC,
    REFERENCE_STATES_TOPIC,
    REFERENCE_TRAJECTORY_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    TF_TOPIC,
    TRUE_JOINT_STATES_TOPIC,
    node_fqn,
    status_topic,
)
from gpc_msgs_py.contract import (  # noqa: F401  (re-exported for the launcher)
    CONTROLLER_NAMESPACE, RECORDER_NODE, SIM_NODE, STATE_PUBLISHER_NODE, TRAJECTORY_NODE, controller_node,
)

CONTROLLER_NODES: tuple[str, ...] = tuple(controller_node(j) for j in JOINT_NAMES)
"""Fully qualified node names; the controllers are ``/gpc/joint1`` … ``/gpc/joint6``."""
SIM_TOPICS: tuple[str, ...] = (JOINT_STATES_TOPIC, CLOCK_TOPIC, FLANGE_POSE_TOPIC, TRUE_JOINT_STATES_TOPIC,
                               ROBOT_DESCRIPTION_TOPIC, DIAGNOSTICS_TOPIC)
"""Topics the simulator publishes (contract topic table)."""
STACK_TOPICS: tuple[str, ...] = (JOINT_STATES_TOPIC, EFFORT_COMMANDS_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
                                 REFERENCE_STATES_TOPIC, TF_TOPIC, *(status_topic(j) for j in JOINT_NAMES))
"""Topics published by the nodes started before the simulator, or subscribed by them."""

from gpc_bringup.topology import NODE_CLASSES  # noqa: E402


SWITCH_INTERVAL_S = 0.0002
"""sys.setswitchinterval of the composed process: the longest the control loop waits for the GIL."""


ACK_TIMEOUT_S = 8.0
"""How long the composed process waits, after the run, for its subscribers (the recorder) to acknowledge
every message still in its publishers' reliable histories (within the launcher's 10 s grace)."""


class StackStartError(RuntimeError):
    """The stack did not reach the state in which the simulator may start."""


def split_fqn(fqn: str) -> tuple[str, str]:
    """``/gpc/joint1`` -> (``/gpc``, ``joint1``); ``/puma_sim`` -> (``/``, ``puma_sim``)."""
    ns, _, name = fqn.rpartition("/")
    return (ns or "/"), name


def label_of(fqn: str) -> str:
    """A file-name-safe label of a node, e.g. ``gpc_joint1`` for ``/gpc/joint1``."""
    return fqn.strip("/").replace("/", "_")


def _subscriber_nodes(node: Any, topic: str) -> list[str]:
    return [node_fqn(info.node_namespace, info.node_name) for info in node.get_subscriptions_info_by_topic(topic)]


@dataclass(frozen=True)
class ReadyState:
    """What the graph shows before the simulator starts: missing links, if any."""

    missing: tuple[str, ...]

    @property
    def ready(self) -> bool:
        return not self.missing


def check_ready(node: Any, controllers: Sequence[str], recorder: str | None,
                recorded_topics: Sequence[str] | None) -> ReadyState:
    """List what still keeps the simulator from starting.

    Parameters
    ----------
    node : rclpy.node.Node
        Any node on the run's domain (used for graph queries only).
    controllers : sequence of str
        Controller node names that must subscribe to ``/joint_states``.
    recorder : str or None
        Recorder node name (``None``: no recorder in this run).
    recorded_topics : sequence of str or None
        Topics the recorder is configured for; ``None`` or empty means every topic.
    """
    missing: list[str] = []
    state_subs = _subscriber_nodes(node, JOINT_STATES_TOPIC)
    missing += [f"{c} on {JOINT_STATES_TOPIC}" for c in controllers if c not in state_subs]
    if recorder is not None:
        # The recorder subscribes to a topic once it has a publisher; topics only the simulator will
        # publish are covered by the simulator's start gate (compute_gate) instead.
        existing = {name for name, _types in node.get_topic_names_and_types()}
        wanted = STACK_TOPICS if not recorded_topics else tuple(recorded_topics)
        for topic in wanted:
            if topic in existing and node.count_publishers(topic) > 0 and recorder not in _subscriber_nodes(node, topic):
                missing.append(f"{recorder} on {topic}")
    return ReadyState(tuple(missing))


def sim_topics(doc: dict[str, Any]) -> tuple[str, ...]:
    """The topics the simulator of this parameter document will publish (its start gate covers them)."""
    from gpc_bringup.params_file import node_parameters

    measurement = bool(node_parameters(doc, SIM_NODE).get("measurement.enabled", False))
    return tuple(t for t in SIM_TOPICS if measurement or t != TRUE_JOINT_STATES_TOPIC)


def compute_gate(node: Any, recorder: str | None, recorded_topics: Sequence[str] | None,
                 sim_topics: Sequence[str] = SIM_TOPICS, counted: Collection[str] | None = None) -> list[str]:
    """The simulator's ``wait_for_subscribers`` list, from the subscriptions the graph shows now.

    Each simulator topic that has subscribers gets "topic:<count now>". Topics nobody subscribes to
    yet, but that the recorder must record, need the recorder's one subscription ("topic:1"); it
    can only subscribe once the simulator has created the publisher. With ``counted``, only those
    nodes' subscriptions count: a node outside the run that leaves before the start must not hold
    the gate shut.
    """
    recorded_all = not recorded_topics
    gate: list[str] = []
    for topic in sim_topics:
        subs = _subscriber_nodes(node, topic)
        if counted is not None:
            subs = [s for s in subs if s in counted]
        need = len(subs)
        if recorder is not None and recorder not in subs and (recorded_all or topic in (recorded_topics or ())):
            need += 1
        if need > 0:
            gate.append(f"{topic}:{need}")
    return gate


def wait_for(predicate: Callable[[], Any], timeout_s: float, spin: Callable[[], None], what: Callable[[], str],
             alive: Callable[[], str | None] = lambda: None) -> None:
    """Spin until ``predicate()``; raise :class:`StackStartError` on timeout or when ``alive()`` names a dead node."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        dead = alive()
        if dead:
            raise StackStartError(dead)
        if time.monotonic() > deadline:
            raise StackStartError(f"not ready after {timeout_s:g} s: still waiting for {what()}")
        spin()


def _load_class(spec: str) -> type:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def node_cli_args(params_file: Path, fqn: str) -> list[str]:
    """``--ros-args`` of one node of the stack: the run's parameter file, its namespace and name."""
    ns, name = split_fqn(fqn)
    args = ["--ros-args", "--params-file", str(params_file)]
    if ns != "/":
        args += ["-r", f"__ns:={ns}"]
    return args + ["-r", f"__node:={name}"]


def run_composed(params_file: Path, *, gate_from_graph: bool = True, start_timeout_s: float = 60.0,
                 recorded_topics: Sequence[str] | None = None, recorder: str | None = RECORDER_NODE) -> int:
    """Build the control stack in this process, run the simulator's loop, spin the rest, close them.

    ``recorder`` names the recorder node (in another process) whose subscriptions the start gate
    waits for; ``None``: none.

    Returns the simulator node's ``exit_code`` when it finished (0, or
    :data:`~gpc_msgs_py.contract.EXIT_RUN_INVALID` for a run it marked invalid), 1 on a start
    failure, 130 on SIGINT/SIGTERM.
    """
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter

    rclpy.init(args=[])
    stop = {"flag": False}

    def _on_signal(signum: int, _frame: object) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    nodes: list[Any] = []
    executor = EventsExecutor()
    code = 0
    try:
        def build(name: str, overrides: list[Parameter] | None = None, *, in_loop: bool = False) -> Any:
            cls = _load_class(NODE_CLASSES[name])
            kwargs: dict[str, Any] = {"cli_args": node_cli_args(params_file, name), "use_global_arguments": False}
            overrides = list(overrides or [])
            if in_loop:
                # The loop hands these nodes the simulator's stamps; a /clock subscription each would cost
                # the executor a reception per node per /clock and the loop the GIL meanwhile.
                overrides.append(Parameter("use_sim_time", Parameter.Type.BOOL, False))
                kwargs["in_loop"] = True
            if overrides:
                kwargs["parameter_overrides"] = overrides
            n = cls(**kwargs)
            nodes.append(n)
            executor.add_node(n)
            return n

        graph = build(TRAJECTORY_NODE)
        state_publisher = build(STATE_PUBLISHER_NODE, in_loop=True)
        controllers = [build(name, in_loop=True) for name in CONTROLLER_NODES]
        overrides = None
        if gate_from_graph:
            wait_for(lambda: check_ready(graph, (), recorder, recorded_topics).ready,
                     start_timeout_s, lambda: executor.spin_once(timeout_sec=0.05),
                     lambda: ", ".join(check_ready(graph, (), recorder, recorded_topics).missing))
            # In-loop, the simulator is the publisher of /effort_commands too.
            gate = compute_gate(graph, recorder, recorded_topics,
                                (*sim_topics(load_param_file(params_file)), EFFORT_COMMANDS_TOPIC))
            print(f"[composed] start gate: {gate}", flush=True)
            overrides = [Parameter("wait_for_subscribers", Parameter.Type.STRING_ARRAY, gate)]
        sim = build(SIM_NODE, overrides, in_loop=True)
        sim.attach_in_loop(controllers, observers=[state_publisher])
        for n in (*controllers, state_publisher):
            n.call_in_loop = sim.call_in_loop
        loop_error: list[BaseException] = []

        def loop() -> None:
            try:
                sim.run_loop(lambda: stop["flag"])
            except BaseException as exc:  # reported by the main thread
                loop_error.append(exc)
                stop["flag"] = True

        # A thread waiting for the GIL gets it after at most this long (default 5 ms: five steps at 1 kHz).
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        # What start-up built lives for the whole run: out of the collector's sight, a full collection
        # during the run scans only what the run allocates (milliseconds otherwise, a missed step at 1 kHz).
        gc.freeze()
        loop_thread = threading.Thread(target=loop, name="control_loop", daemon=True)
        t0 = time.monotonic()
        loop_thread.start()
        while not stop["flag"] and rclpy.ok() and not sim.done:
            executor.spin_once(timeout_sec=0.05)
        interrupted = stop["flag"] and not loop_error
        stop["flag"] = True
        loop_thread.join(timeout=5.0)
        if loop_error:
            exc = loop_error[0]
            print(f"[composed] the control loop failed: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            code = EXIT_RUN_FAILED
        elif interrupted or not sim.done:
            code = EXIT_INTERRUPTED
        else:
            # The simulator's own verdict (EXIT_RUN_INVALID for a run it marked invalid) is the process's.
            code = int(sim.exit_code or EXIT_OK)
        print(f"[composed] spun {time.monotonic() - t0:.2f} s wall, sim done={sim.done}", flush=True)
        unacked = wait_for_acks(nodes, ACK_TIMEOUT_S)
        if unacked:
            print(f"[composed] not acknowledged within {ACK_TIMEOUT_S:g} s by every subscriber: {unacked}",
                  file=sys.stderr, flush=True)
    except StackStartError as exc:
        print(f"[composed] {exc}", file=sys.stderr, flush=True)
        code = EXIT_RUN_FAILED
    finally:
        for n in reversed(nodes):
            close = getattr(n, "close", None)
            if callable(close):
                try:
                    close()
                except Exception as exc:  # close every node even if one fails
                    print(f"[composed] close() of {n.get_fully_qualified_name()} failed: {exc!r}", file=sys.stderr, flush=True)
        for n in nodes:
            executor.remove_node(n)
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gpc_bringup.composed PARAMS_FILE``: run the composed stack from a run's parameter file."""
    parser = argparse.ArgumentParser(prog="gpc_composed", description="Run the whole stack in one process.")
    parser.add_argument("params_file", type=Path)
    parser.add_argument("--no-gate", action="store_true", help="use the file's wait_for_subscribers as it is")
    parser.add_argument("--start-timeout", type=float, default=60.0)
    parser.add_argument("--topics", nargs="*", default=None, help="topics the recorder records (default all)")
    parser.add_argument("--no-recorder", action="store_true", help="do not wait for the recorder's subscriptions")
    args = parser.parse_args(argv)
    if not args.params_file.is_file():
        print(f"[composed] parameter file {args.params_file} does not exist", file=sys.stderr)
        return 2
    return run_composed(args.params_file, gate_from_graph=not args.no_gate, start_timeout_s=args.start_timeout,
                        recorded_topics=args.topics, recorder=None if args.no_recorder else RECORDER_NODE)


if __name__ == "__main__":
    sys.exit(main())
