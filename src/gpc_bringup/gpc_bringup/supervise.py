"""Supervising one live run of ``gpc_experiment``: deaths, respawns, intruders, stalls, the verdict.

While the simulator steps, :func:`supervise` spins the launcher's monitor node and, every pass:

- a dead controller or trajectory publisher is **respawned** (as ``launch``'s ``respawn=True``):
  the same command line, parameters and log file (appended), after ``--respawn-delay`` seconds, at
  most ``--respawn-max`` times per node; a line is printed each time. A node that exits with the
  configuration-error code, or dies once more than allowed, fails the run (exit 1). The simulator
  or the recorder dying fails the run (exit 1). Respawning the trajectory publisher re-publishes
  the latched trajectory that a respawned controller needs.
- the graph is checked for **intruders** (:mod:`gpc_bringup.graph_guard`) every
  :data:`GUARD_PERIOD_S`; one seen in two checks in a row stops the run (exit 3) naming it. Nodes
  given with ``--allow-node`` (a visualiser, a second recorder) may use the stack's topics.
- a joint reported **without control** (``uncontrolled_s.<joint>``) for longer than
  ``--max-uncontrolled`` stops the run (exit 3).
- no simulator progress for ``--stall-timeout`` s (or no first step within ``--start-timeout``)
  fails the run (exit 1).

When the simulator exits, its code decides: 0 is a finished run unless its final ``/diagnostics``
says ``valid = 0``; :data:`~gpc_msgs_py.contract.EXIT_RUN_INVALID` (3) is an invalid run whose
reason is the final status's ``invalid_reasons`` (else the simulator's ``run invalid:`` log line);
any other code fails the run (exit 1).
"""
from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from gpc_bringup.graph_guard import GHOST_TOLERANCE_S, find_intrusions, intrusion_message
from gpc_bringup.monitor import ProgressMonitor, invalid_reason, invalid_reason_from_log, uncontrolled_s
from gpc_bringup.supervisor import ManagedProcess, describe_exit
from gpc_msgs_py.contract import EXIT_CONFIG_ERROR, EXIT_RUN_INVALID, SimDiag

from gpc_bringup.topology import RESPAWNED_NODES, STACK_NODES
"""Nodes the launcher respawns when they die; any other node dying fails the run."""
OWN_NODES: tuple[str, ...] = STACK_NODES
GUARD_PERIOD_S = 1.0
"""Seconds between two graph checks for intruders."""
DISCOVERY_S = 2.0
"""Before a run's nodes start, the graph is watched this long for nodes already using the domain (the
launcher's monitor has just joined it: on a loaded 2-core machine discovering the participants already
there took more than 1 s)."""
DEFAULT_RESPAWN_MAX = 3
DEFAULT_RESPAWN_DELAY_S = 1.0
SUMMARY_KEYS: tuple[str, ...] = (
    SimDiag.STEPS, SimDiag.DEADLINE_MISSES, SimDiag.LATE_COMMANDS, SimDiag.OVERRUNS, SimDiag.LATENCY_P50_US,
    SimDiag.LATENCY_P99_US, SimDiag.LATENCY_MAX_US, SimDiag.SAFETY_TRIPPED, SimDiag.VALID, SimDiag.INVALID_REASONS,
)
"""Keys of the simulator's final status kept in the run's timing record."""


class RunFailed(RuntimeError):
    """A run stopped before the simulator finished; the message names the node and why (exit 1)."""


class RunInvalid(RuntimeError):
    """The run broke its contract (exit 3): the simulator's verdict, a joint without control, an intruder."""


class Interrupted(RuntimeError):
    """The user pressed Ctrl-C (or the launcher got SIGTERM)."""


class StopFlag:
    """Set by SIGINT/SIGTERM; the launcher polls it (the children run in their own sessions)."""

    def __init__(self) -> None:
        self.set = False
        self.signum = 0

    @contextlib.contextmanager
    def installed(self) -> Iterator["StopFlag"]:
        """Install the handlers for the duration of the block."""
        def _handler(signum: int, _frame: object) -> None:
            self.set, self.signum = True, signum

        old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for s, h in old.items():
                signal.signal(s, h)


@dataclass
class RunContext:
    """What every run of one launcher invocation shares."""

    config: dict[str, Any]
    out: Path
    env: dict[str, str]
    domain_id: int
    monitor: ProgressMonitor
    stop: StopFlag
    duration_s: float | None
    realtime: bool
    composed: bool
    start_timeout_s: float
    stall_timeout_s: float
    grace_s: float
    respawn_max: int = DEFAULT_RESPAWN_MAX
    respawn_delay_s: float = DEFAULT_RESPAWN_DELAY_S
    max_uncontrolled_s: float = math.inf
    """The simulator's ``max_uncontrolled_time`` for this run (``--max-uncontrolled`` sets it)."""
    allowed_nodes: tuple[str, ...] = ()
    """Nodes outside the run that may use its topics (``--allow-node``)."""
    foxglove: bool = False
    """Start the live Foxglove bridge beside the run (``--foxglove``)."""
    ghosts: dict[str, float] = field(default_factory=dict)
    """Node name -> ``time.monotonic()`` until which one duplicate of it is taken for a ghost."""


@dataclass
class RunResult:
    """Timing and outcome of one run."""

    mode: str
    layout: str
    run_dir: str
    bag_dir: str
    sim_time_s: float
    wall_s: float
    stepping_wall_s: float
    rtf: float
    rtf_source: str
    gate: list[str]
    respawns: dict[str, int] = field(default_factory=dict)
    sim_status: dict[str, str] = field(default_factory=dict)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The supervision options of ``gpc_experiment``."""
    parser.add_argument("--respawn-max", type=int, default=DEFAULT_RESPAWN_MAX, metavar="N",
                        help="times a dead controller or trajectory publisher is respawned, per node "
                             f"(default {DEFAULT_RESPAWN_MAX}; 0: a death fails the run)")
    parser.add_argument("--respawn-delay", type=float, default=DEFAULT_RESPAWN_DELAY_S, metavar="S",
                        help=f"seconds between a node's death and its respawn (default {DEFAULT_RESPAWN_DELAY_S:g})")
    parser.add_argument("--max-uncontrolled", type=float, default=None, metavar="S",
                        help="simulated seconds a joint may be without control before the run is stopped as "
                             "invalid, exit 3 (sets the simulator's max_uncontrolled_time; default: the config's)")
    parser.add_argument("--allow-node", action="append", default=[], metavar="NODE",
                        help="a node outside the run that may publish or subscribe to the stack's topics "
                             "(fully qualified, e.g. /foxglove_bridge; repeatable); any other is an intruder, exit 3")


def check_arguments(args: argparse.Namespace) -> list[str]:
    """Problems with the supervision options, one line each (empty: fine)."""
    problems = []
    for name in args.allow_node:
        if not name.startswith("/") or name.rstrip("/") in OWN_NODES:
            problems.append(f"--allow-node={name} must be a fully qualified node name outside the run "
                            f"(like /foxglove_bridge), not one of {list(OWN_NODES)}")
    if args.respawn_max < 0:
        problems.append(f"--respawn-max={args.respawn_max} must be >= 0")
    for name in ("respawn_delay", "max_uncontrolled"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            problems.append(f"--{name.replace('_', '-')}={v} must be a number of seconds >= 0")
    return problems


def failure_text(p: ManagedProcess, what: str) -> str:
    """``node /gpc/joint3 <what> (killed by SIGKILL); log …`` and the log's last lines."""
    tail = p.tail(20)
    return (f"node {p.fqn or p.name} {what} ({describe_exit(p.poll())}); log {p.log_path}"
            + (":\n    " + tail.replace("\n", "\n    ") if tail else " (empty)"))


class GraphWatch:
    """Periodic intruder checks on the monitor's graph; a conflict must show in two checks in a row.

    Parameters
    ----------
    ctx : RunContext
        The run's context (monitor node, domain, ghosts).
    own : sequence of str
        The run's node names.
    period_s : float
        Seconds between checks in :meth:`poll`.
    """

    def __init__(self, ctx: RunContext, own: Sequence[str] = OWN_NODES, period_s: float = GUARD_PERIOD_S) -> None:
        self.ctx = ctx
        self.own = tuple(own)
        self.period_s = period_s
        self._next = 0.0
        self._suspects: set[tuple[str, str, str]] = set()

    def check(self) -> None:
        """Check now; raise :class:`RunInvalid` if a conflict seen at the previous check is still there."""
        now = time.monotonic()
        for name, until in list(self.ctx.ghosts.items()):
            if now > until:
                del self.ctx.ghosts[name]
        tolerated = {name: 1 for name in self.ctx.ghosts}
        found = find_intrusions(self.ctx.monitor.node, self.own, tolerated=tolerated,
                                ignore=(self.ctx.monitor.name, *self.ctx.allowed_nodes))
        confirmed = [f for f in found if (f.node, f.topic, f.kind) in self._suspects]
        self._suspects = {(f.node, f.topic, f.kind) for f in found}
        if confirmed:
            raise RunInvalid(intrusion_message(self.ctx.domain_id, confirmed))

    def poll(self) -> None:
        """:meth:`check` if a period has passed since the last one."""
        now = time.monotonic()
        if now >= self._next:
            self._next = now + self.period_s
            self.check()

    def before_start(self, vanish_s: float = 5.0) -> None:
        """Watch the graph for :data:`DISCOVERY_S` before any node of the run starts.

        Nothing of the run runs yet, so a node holding one of its names, or a foreign endpoint on its
        topics, is an intruder, unless it goes away within ``vanish_s`` more (an earlier run's node
        still leaving). A name of one of this launcher's own stopped nodes (an earlier mode's, see
        :func:`note_death`) may stay discovered until its DDS lease runs out: the start waits for it
        to leave, until its ghost tolerance ends, so that the run starts on a graph without it.
        """
        started = time.monotonic()
        while True:
            self.ctx.monitor.spin(0.05)
            if self.ctx.stop.set:
                raise Interrupted("interrupted while checking the ROS graph")
            found = find_intrusions(self.ctx.monitor.node, self.own, ignore=(self.ctx.monitor.name, *self.ctx.allowed_nodes),
                                    own_running=0)
            now = time.monotonic()
            elapsed = now - started
            if not found and elapsed > DISCOVERY_S:
                for name in self.own:  # gone from the graph: no longer tolerated as a ghost
                    self.ctx.ghosts.pop(name, None)
                return
            # A ghost whose tolerance has ended is an intruder like any other.
            intruders = [f for f in found if not (f.kind == "name" and now < self.ctx.ghosts.get(f.node, 0.0))]
            if intruders and elapsed > DISCOVERY_S + vanish_s:
                raise RunInvalid(intrusion_message(self.ctx.domain_id, intruders))


def note_death(ctx: RunContext, p: ManagedProcess) -> None:
    """Remember that ``p``'s node may linger on the graph as a ghost for :data:`GHOST_TOLERANCE_S`.

    Called for every node the launcher stopped or saw die: a SIGKILLed participant stays discovered
    until its lease runs out, and a clean exit's goodbye can be lost on a loaded machine.
    """
    until = time.monotonic() + GHOST_TOLERANCE_S
    for name in (p.fqn, *p.hosts):
        if name.startswith("/"):
            ctx.ghosts[name] = until


def supervise(ctx: RunContext, mode: str, sim: ManagedProcess, others: Sequence[ManagedProcess],
              watch: GraphWatch, env: dict[str, str],
              on_respawn: Callable[[ManagedProcess], None] | None = None) -> dict[str, str]:
    """Watch a stepping run until the simulator exits; return the simulator's final status.

    ``on_respawn`` is called with each process just respawned, before the ``respawned`` line is
    printed (the launcher rewrites its pid list).

    Raises :class:`RunFailed`, :class:`RunInvalid` or :class:`Interrupted` (the caller stops the
    nodes); see the module docstring for what leads to which.
    """
    monitor = ctx.monitor
    last_change = time.monotonic()
    last_seen = (-1, -1.0)
    pending: dict[str, tuple[float, ManagedProcess]] = {}
    while True:
        monitor.spin(0.1)
        if ctx.stop.set:
            raise Interrupted(f"[{mode}] interrupted ({signal.Signals(ctx.stop.signum).name})")
        code = sim.poll()
        if code is not None:
            monitor.drain()
            values = dict(monitor.progress.values)
            if code == EXIT_RUN_INVALID or (code == 0 and invalid_reason(values) is not None):
                reason = invalid_reason(values) or invalid_reason_from_log(sim.log_path) or \
                    f"the simulator exited with code {code} (see {sim.log_path})"
                raise RunInvalid(f"[{mode}] run invalid: {reason}")
            if code == 0:
                return values
            raise RunFailed(f"[{mode}] " + failure_text(sim, "failed"))
        now = time.monotonic()
        for p in others:
            if p.fqn in pending or p.poll() is None:
                continue
            _on_death(ctx, mode, p, pending, now)
        for fqn, (when, p) in list(pending.items()):
            if now >= when:
                del pending[fqn]
                p.respawn(env, f"respawned by gpc_experiment ({p.respawns + 1} of {ctx.respawn_max})")
                if on_respawn is not None:  # before the line: whoever reads it finds the new pid listed
                    on_respawn(p)
                ctx.monitor.end_line()
                print(f"[{mode}] respawned {fqn} (pid {p.pid}, {p.respawns} of {ctx.respawn_max})",
                      file=sys.stderr, flush=True)
        watch.poll()
        prog = monitor.progress
        for joint, seconds in uncontrolled_s(prog.values).items():
            if seconds > ctx.max_uncontrolled_s:
                raise RunInvalid(f"[{mode}] run invalid: {joint} has been without control for {seconds:.2f} s "
                                 f"(limit max_uncontrolled_time {ctx.max_uncontrolled_s:g} s) at sim t = "
                                 f"{prog.sim_time_s:.3f} s")
        seen = (prog.steps, prog.sim_time_s)
        if seen != last_seen:
            last_seen, last_change = seen, now
        elif prog.first_step_wall is not None and now - last_change > ctx.stall_timeout_s:
            raise RunFailed(f"[{mode}] the simulation stalled: no progress for {ctx.stall_timeout_s:g} s at "
                            f"sim t = {prog.sim_time_s:.3f} s (step {prog.steps}); logs in {sim.log_path.parent}")
        elif prog.first_step_wall is None and now - last_change > ctx.start_timeout_s:
            raise RunFailed(f"[{mode}] the simulator did not start stepping within {ctx.start_timeout_s:g} s "
                            f"(start gate not met?); log {sim.log_path}")


def _on_death(ctx: RunContext, mode: str, p: ManagedProcess, pending: dict[str, tuple[float, ManagedProcess]],
              now: float) -> None:
    code = p.poll()
    note_death(ctx, p)
    if p.fqn not in RESPAWNED_NODES or ctx.respawn_max == 0:
        raise RunFailed(f"[{mode}] " + failure_text(p, "died before the simulator finished"))
    if code == EXIT_CONFIG_ERROR:
        raise RunFailed(f"[{mode}] " + failure_text(p, "refused its configuration; not respawned"))
    if p.respawns >= ctx.respawn_max:
        raise RunFailed(f"[{mode}] " + failure_text(
            p, f"died again after {p.respawns} respawns (limit --respawn-max {ctx.respawn_max})"))
    ctx.monitor.end_line()
    print(f"[{mode}] node {p.fqn} died ({describe_exit(code)}) at sim t = {ctx.monitor.progress.sim_time_s:.3f} s; "
          f"respawning it in {ctx.respawn_delay_s:g} s ({p.respawns + 1} of {ctx.respawn_max}); log {p.log_path}",
          file=sys.stderr, flush=True)
    pending[p.fqn] = (now + ctx.respawn_delay_s, p)


def summary(values: dict[str, str]) -> dict[str, str]:
    """The :data:`SUMMARY_KEYS` present in a simulator status."""
    return {k: values[k] for k in SUMMARY_KEYS if k in values}
