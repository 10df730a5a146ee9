"""The launcher's view of a run: the simulator's ``/diagnostics``, the progress line, the verdict.

:class:`ProgressMonitor` is the launcher's one rclpy node (its own context, on the run's domain). It
subscribes to ``/diagnostics`` only (about 1 Hz, never a per-step callback) and keeps the
simulator's latest main status (:data:`gpc_msgs_py.contract.SIM_STATUS_NAME`, keys
:class:`gpc_msgs_py.contract.SimDiag`). The same node serves the launcher's graph queries (start
gate, :mod:`gpc_bringup.graph_guard`).

The progress line shows simulated time, real-time factor and ETA, and, while they are non-zero, the
simulator's deadline misses, late commands, per-joint saturation counts and timed-out joints. On a
terminal it is redrawn in place at each report; otherwise one line is printed every
:data:`PLAIN_PRINT_PERIOD_S` seconds, and at once when stepping starts or a new kind of fault
counter becomes non-zero.

Everything but :class:`ProgressMonitor` is ROS-free.
"""
from __future__ import annotations

import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, TextIO

from gpc_msgs_py.contract import DIAGNOSTICS_TOPIC, JOINT_NAMES, SIM_STATUS_NAME, SimDiag

PLAIN_PRINT_PERIOD_S = 5.0
"""When stderr is not a terminal, a progress line is printed at most this often (and at the first report)."""


@dataclass
class SimProgress:
    """The simulator's latest report, as the launcher saw it.

    Attributes
    ----------
    sim_time_s : float
        Simulated time of the latest state (``state_stamp_ns``), s.
    steps : int
        Steps taken so far.
    wall : float
        ``time.monotonic()`` when the latest report arrived (0: none yet).
    first_step_wall : float or None
        ``time.monotonic()`` of the first report showing the simulator started.
    first_step_sim_s : float
        Simulated time in that report, s (the mean RTF is taken from there).
    reports : int
        Main statuses received.
    values : dict of str to str
        The latest main status's key/values (:class:`~gpc_msgs_py.contract.SimDiag`).
    """

    sim_time_s: float = 0.0
    steps: int = 0
    wall: float = 0.0
    first_step_wall: float | None = None
    first_step_sim_s: float = 0.0
    reports: int = 0
    values: dict[str, str] = field(default_factory=dict)


def parse_sim_diagnostics(msg: Any, status_name: str = SIM_STATUS_NAME) -> dict[str, str] | None:
    """Key/values of the simulator's main status (name ``puma_sim``) in a DiagnosticArray, else ``None``."""
    for status in msg.status:
        if status.name == status_name:
            return {kv.key: kv.value for kv in status.values}
    return None


def diag_number(values: Mapping[str, str], key: str) -> float | None:
    """``float(values[key])``, or ``None`` when the key is absent or not a number."""
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return None


def contract_key(name: str) -> str | None:
    """The :class:`SimDiag` key called ``name`` (e.g. ``"STEPPING_WALL_S"``), ``None`` if the contract has none."""
    value = getattr(SimDiag, name, None)
    return value if isinstance(value, str) else None


def counters_text(values: Mapping[str, str]) -> str:
    """The non-zero fault counters of a simulator status, e.g. ``misses 12  late 3  sat joint3:40``."""
    parts = []
    for key, label in ((SimDiag.DEADLINE_MISSES, "misses"), (SimDiag.LATE_COMMANDS, "late"),
                       (SimDiag.OVERRUNS, "overruns")):
        n = diag_number(values, key)
        if n:
            parts.append(f"{label} {n:g}")
    sat = [(j, diag_number(values, SimDiag.per_joint(SimDiag.SATURATION, j))) for j in JOINT_NAMES]
    sat_text = " ".join(f"{j}:{n:g}" for j, n in sat if n)
    if sat_text:
        parts.append(f"sat {sat_text}")
    if values.get(SimDiag.TIMED_OUT):
        parts.append(f"TIMED OUT {values[SimDiag.TIMED_OUT]}")
    if values.get(SimDiag.SAFETY_TRIPPED) == "1":
        parts.append("SAFETY STOP")
    return "  ".join(parts)


def _fmt(rtf: float) -> str:
    return f"{rtf:5.2f}" if math.isfinite(rtf) else "    -"


def progress_line(p: SimProgress, duration_s: float | None, rtf_now: float) -> str:
    """The progress text of ``p``: sim time, steps, RTF (latest and mean), ETA, non-zero counters."""
    if p.first_step_wall is None:
        return "waiting for the start gate (state 0 not published yet)"
    elapsed = p.wall - p.first_step_wall
    rtf = (p.sim_time_s - p.first_step_sim_s) / elapsed if elapsed > 0 else rtf_now
    eta = ""
    if duration_s and rtf > 0 and math.isfinite(rtf):
        eta = f"  ETA {max(duration_s - p.sim_time_s, 0.0) / rtf:5.1f} s"
    total = f"/{duration_s:g}" if duration_s else ""
    line = (f"sim t = {p.sim_time_s:7.3f}{total} s  steps {p.steps:6d}  RTF {_fmt(rtf_now)} "
            f"(mean {_fmt(rtf)}){eta}")
    counters = counters_text(p.values)
    return f"{line}  {counters}" if counters else line


def uncontrolled_s(values: Mapping[str, str]) -> dict[str, float]:
    """Per joint, the seconds the simulator reports it has been without control (``uncontrolled_s.<joint>``)."""
    out = {}
    for j in JOINT_NAMES:
        v = diag_number(values, SimDiag.per_joint(SimDiag.UNCONTROLLED_S, j))
        if v is not None:
            out[j] = v
    return out


def invalid_reason(values: Mapping[str, str]) -> str | None:
    """The simulator's verdict: ``None`` for a valid run (or no verdict), else the one-line reason.

    The reason is the simulator's ``invalid_reasons``; without it, one is built from the deadline-miss
    and safety keys.
    """
    if values.get(SimDiag.VALID, "1") != "0":
        return None
    reasons = values.get(SimDiag.INVALID_REASONS, "").strip()
    if reasons:
        return reasons
    parts = []
    misses, steps = diag_number(values, SimDiag.DEADLINE_MISSES), diag_number(values, SimDiag.STEPS)
    if misses:
        parts.append(f"controllers missed {misses:g} of {steps:g} deadlines" if steps else
                     f"controllers missed {misses:g} deadlines")
    if values.get(SimDiag.SAFETY_TRIPPED) == "1":
        t = diag_number(values, SimDiag.SAFETY_TIME_S)
        at = f" at t = {t:.2f} s" if t is not None else ""
        parts.append(f"the arm was stopped{at}: {values.get(SimDiag.SAFETY_REASON, 'safety layer')}")
    return "; ".join(parts) or "the simulator marked the run invalid"


_INVALID_LOG = re.compile(r"\[(?:ERROR|WARN|WARNING|INFO|FATAL)\] \[[\d.]+\] \[(?:[\w.]*\.)?puma_sim\]: run invalid: (.*)")


def invalid_reason_from_log(log_path: Path) -> str | None:
    """The reason of the simulator's last ``run invalid: <reasons>`` log line, if any (fallback)."""
    try:
        text = log_path.read_text(errors="replace")
    except OSError:
        return None
    found = _INVALID_LOG.findall(text)
    return found[-1].strip() if found else None


_LOG_LINE = re.compile(r"\[(?:INFO|WARN|WARNING)\] \[(\d+\.\d+)\] \[(?:[\w.]*\.)?puma_sim\]: (.*)")
_FINISHED = re.compile(r"finished (\d+) steps \(([-+\d.eE]+) s simulated\)")


def sim_log_timing(log_path: Path, start_settle_s: float) -> tuple[float, float] | None:
    """(simulated s, wall s of stepping) from the simulator's own log lines (fallback of :func:`diag_timing`).

    ROS log stamps are wall-clock time even under ``use_sim_time``. Stepping starts ``start_settle``
    after "start gate open" and ends at "finished N steps (T s simulated)".
    """
    try:
        text = log_path.read_text(errors="replace")
    except FileNotFoundError:
        return None
    opened = finished = None
    sim_s = 0.0
    for match in _LOG_LINE.finditer(text):
        stamp, message = float(match.group(1)), match.group(2)
        if message.startswith("start gate open") and opened is None:
            opened = stamp
        elif (m := _FINISHED.match(message)) is not None:
            finished, sim_s = stamp, float(m.group(2))
    if opened is None or finished is None or finished <= opened + start_settle_s:
        return None
    return sim_s, finished - opened - start_settle_s


def diag_timing(values: Mapping[str, str]) -> tuple[float, float] | None:
    """(simulated s, wall s of stepping) from the simulator's final status, if it reports its stepping time."""
    key = contract_key("STEPPING_WALL_S")
    if key is None:
        return None
    wall = diag_number(values, key)
    stamp = diag_number(values, SimDiag.STATE_STAMP_NS)
    if wall is None or stamp is None or wall <= 0:
        return None
    return stamp * 1e-9, wall


class ProgressMonitor:
    """The launcher's rclpy node: ``/diagnostics`` in, the progress line out, graph queries.

    Parameters
    ----------
    domain_id : int
        The run's ROS domain.
    duration_s : float or None
        Simulated seconds of the run, for the ETA.
    stream : file, optional
        Where the progress goes (default ``sys.stderr``); redrawn in place when it is a terminal.
    """

    def __init__(self, domain_id: int, duration_s: float | None, stream: TextIO | None = None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        from gpc_msgs_py.qos import STATUS_QOS

        self.context = Context()
        rclpy.init(args=[], context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        # pid in the name: a second launcher on the same domain is told apart from this one.
        self.node = rclpy.create_node(f"gpc_experiment_{os.getpid()}", context=self.context,
                                      start_parameter_services=False, enable_rosout=False)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.stream = stream or sys.stderr
        self._tty = self.stream.isatty()
        self.duration_s = duration_s
        self.progress = SimProgress()
        self._last_print = -math.inf
        self._last_kind: tuple[Any, ...] = ()
        self._drawn = False
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, STATUS_QOS)

    @property
    def name(self) -> str:
        """Fully qualified name of the monitor node."""
        return self.node.get_fully_qualified_name()

    def reset(self, duration_s: float | None) -> None:
        """Forget the previous run's reports."""
        self.duration_s = duration_s
        self.progress = SimProgress()
        self._last_print = -math.inf
        self._last_kind = ()

    def _on_diag(self, msg: Any) -> None:
        values = parse_sim_diagnostics(msg)
        if values is None:
            return
        now = time.monotonic()
        p = self.progress
        stamp_ns = diag_number(values, SimDiag.STATE_STAMP_NS)
        steps = diag_number(values, SimDiag.STEPS)
        prev_t, prev_wall = p.sim_time_s, p.wall
        p.values = values
        p.reports += 1
        if stamp_ns is not None:
            p.sim_time_s = stamp_ns * 1e-9
        if steps is not None:
            p.steps = int(steps)
        if p.first_step_wall is None and (values.get(SimDiag.STARTED) == "1" or p.steps > 0):
            p.first_step_wall, p.first_step_sim_s = now, p.sim_time_s
        p.wall = now
        rtf = (p.sim_time_s - prev_t) / (now - prev_wall) if prev_wall and now > prev_wall else float("nan")
        # A plain line at once when stepping starts or a kind of fault appears, else once a period.
        kind = (p.first_step_wall is not None,
                tuple(part.split(" ")[0] for part in counters_text(values).split("  ") if part))
        self._show(progress_line(p, self.duration_s, rtf), now, force=kind != self._last_kind)
        self._last_kind = kind

    def _show(self, line: str, now: float, force: bool = False) -> None:
        if self._tty:
            print("\r\x1b[2K  " + line, end="", file=self.stream, flush=True)
            self._drawn = True
        elif force or now - self._last_print >= PLAIN_PRINT_PERIOD_S:
            print("  " + line, file=self.stream, flush=True)
            self._last_print = now

    def end_line(self) -> None:
        """End the in-place progress line (terminal only), so the next message starts on its own line."""
        if self._tty and self._drawn:
            print(file=self.stream, flush=True)
            self._drawn = False

    def spin(self, timeout_s: float) -> None:
        """Handle what has arrived, waiting at most ``timeout_s``."""
        self.executor.spin_once(timeout_sec=timeout_s)

    def drain(self, timeout_s: float = 0.3) -> None:
        """Take the messages already on their way (the simulator's final status) for up to ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.spin(0.05)

    def close(self) -> None:
        """Destroy the node and shut its context down (again: nothing)."""
        if not self.context.ok():
            return
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.context.try_shutdown()
