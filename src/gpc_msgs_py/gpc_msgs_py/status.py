"""Layout of the controller status message on ``/gpc/<joint>/status``.

It is a standard ``sensor_msgs/JointState`` so that no interface needs compiling and every tool
plots it: ``name`` holds the field names below, ``position`` their values, and ``header.stamp`` the
stamp of the state the step answered. In PlotJuggler the series appear as
``/gpc/joint2/status/J/position``; in Foxglove as ``.position[<index>]``.

Fields, in this order, then ``theta.0`` … ``theta.<n-1>`` (the estimate θ̂ of eq. 13: -a1..-a_na,
b0..b_nb):

``mode``         0 = N-R, 1 = RLS
``J``            cost of eq. (4) (plus barrier in N-R mode) at the applied solution
``iterations``   Newton–Raphson iterations (0 in RLS mode)
``converged``    1 if the minimiser met its stop rule
``solve_time_us`` wall time of the controller step, µs
``u``            applied effort, N m
``du``           applied increment Δu, N m
``reference``    y_r(t + N1), rad
``error``        y_r(t) - y(t), rad
``trace_P``      trace of the RLS covariance P
``fallback``     1 if the N-R result was not finite and the clipped analytic law was used

A controller may publish one status message per ``every`` steps (:class:`StatusAggregator`). Such a
message carries, after the fields above (those of the LAST step it covers, whose stamp it bears) and
before θ̂, the totals of the steps it covers (:data:`AGGREGATE_FIELDS`):

``steps``             number of controller steps the message covers (>= 1)
``solve_time_us_sum`` sum of their ``solve_time_us``
``solve_time_us_max`` max of their ``solve_time_us``
``iterations_sum``    sum of their ``iterations``
``iterations_max``    max of their ``iterations``
``not_converged``     how many did not meet the minimiser's stop rule
``fallbacks``         how many used the fallback law

and, when it covers two steps or more, after θ̂, every step it covers, oldest first: step ``k``
(0-based) as ``step.<k>.<field>`` for the fields of :data:`ROW_FIELDS` and then
``step.<k>.theta.<i>`` for its θ̂. ``stamp_offset_ns`` is the message's stamp minus that step's
stamp (>= 0). So nothing of a step is lost whatever ``every``: the first fields, the totals and
θ̂ are the last step's (what a live plot of ``.position[<index>]`` shows, one point per message),
and the rows hold each step's. :func:`decode_status` reads every layout, a message without the
totals covering its own step only, one with totals but no rows (from before the rows) its totals only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any, Final, Sequence

import numpy as np
from sensor_msgs.msg import JointState

from gpc_msgs_py.cdr import JointStateCdr, JointStateView
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import make_joint_state, stamp_to_ns

STATUS_FIELDS: Final[tuple[str, ...]] = (
    "mode", "J", "iterations", "converged", "solve_time_us", "u", "du",
    "reference", "error", "trace_P", "fallback",
)
AGGREGATE_FIELDS: Final[tuple[str, ...]] = (
    "steps", "solve_time_us_sum", "solve_time_us_max", "iterations_sum", "iterations_max",
    "not_converged", "fallbacks",
)
"""Totals of the steps an aggregated status message covers; they follow :data:`STATUS_FIELDS`."""
ROW_FIELDS: Final[tuple[str, ...]] = ("stamp_offset_ns", *STATUS_FIELDS)
"""Fields of each step row of a message covering several steps (``step.<k>.<field>``), before its θ̂."""
ROW_PREFIX: Final[str] = "step."
MODE_CODES: Final[dict[str, int]] = {"nr": 0, "rls": 1}
_MODES_BY_CODE: Final[dict[int, str]] = {c: m for m, c in MODE_CODES.items()}


@dataclass(frozen=True)
class StatusTotals:
    """Totals over the controller steps one status message covers (:data:`AGGREGATE_FIELDS`)."""

    steps: int
    solve_time_us_sum: float
    solve_time_us_max: float
    iterations_sum: int
    iterations_max: int
    not_converged: int
    fallbacks: int

    def values(self) -> list[float]:
        """The totals in :data:`AGGREGATE_FIELDS` order, as message values."""
        return [float(self.steps), float(self.solve_time_us_sum), float(self.solve_time_us_max),
                float(self.iterations_sum), float(self.iterations_max), float(self.not_converged),
                float(self.fallbacks)]


@dataclass(frozen=True)
class ControllerStatus:
    """One controller step, as carried by the status message."""

    stamp_ns: int
    mode: str
    J: float
    iterations: int
    converged: bool
    solve_time_us: float
    u: float
    du: float
    reference: float
    error: float
    trace_P: float
    fallback: bool
    theta: tuple[float, ...]
    totals: StatusTotals | None = None
    """Totals of the steps the message covers; ``None``: it covers this step only (the per-step layout)."""
    rows: tuple[ControllerStatus, ...] = ()
    """Every step the message covers, oldest first (each with ``totals`` ``None``), when it covers two
    or more and carries them; else empty."""

    @property
    def covered(self) -> StatusTotals:
        """:attr:`totals`, or the totals of this one step when the message carries none."""
        if self.totals is not None:
            return self.totals
        return StatusTotals(1, self.solve_time_us, self.solve_time_us, self.iterations, self.iterations,
                            int(not self.converged), int(self.fallback))

    @property
    def each_step(self) -> tuple[ControllerStatus, ...]:
        """The steps of the message one by one: :attr:`rows`, or this status alone (whose
        :attr:`covered` then gives the totals of the steps it stands for)."""
        return self.rows or (self,)

    def values(self) -> list[float]:
        """The :data:`STATUS_FIELDS` of this step, as message values."""
        if self.mode not in MODE_CODES:
            raise MessageError(f"mode {self.mode!r} is not one of {list(MODE_CODES)}")
        return [float(MODE_CODES[self.mode]), float(self.J), float(self.iterations), float(self.converged),
                float(self.solve_time_us), float(self.u), float(self.du), float(self.reference), float(self.error),
                float(self.trace_P), float(self.fallback)]


def _names_of(totals: bool, n_theta: int, row_thetas: Sequence[int] = ()) -> list[str]:
    """``name`` of a message: the last step's fields, the totals if any, its θ̂ of ``n_theta``, and one
    row per entry of ``row_thetas`` (that row's θ̂ length)."""
    names = [*STATUS_FIELDS, *(AGGREGATE_FIELDS if totals else ()), *(f"theta.{i}" for i in range(n_theta))]
    for k, n_row_theta in enumerate(row_thetas):
        names += [f"{ROW_PREFIX}{k}.{f}" for f in ROW_FIELDS]
        names += [f"{ROW_PREFIX}{k}.theta.{i}" for i in range(n_row_theta)]
    return names


def encode_status(status: ControllerStatus) -> JointState:
    """Build the status message of :class:`ControllerStatus` (layout in the module docstring).

    The totals (:data:`AGGREGATE_FIELDS`) are written when ``status.totals`` is set, the rows when
    ``status.rows`` is not empty (they need the totals).
    """
    if status.rows and status.totals is None:
        raise MessageError(f"a status with {len(status.rows)} step rows needs their totals")
    values = status.values()
    if status.totals is not None:
        values += status.totals.values()
    values += [float(x) for x in status.theta]
    for row in status.rows:
        values += [float(status.stamp_ns - row.stamp_ns), *row.values(), *(float(x) for x in row.theta)]
    names = _names_of(status.totals is not None, len(status.theta), [len(row.theta) for row in status.rows])
    return make_joint_state(names, status.stamp_ns, position=values)


@dataclass(frozen=True)
class _Layout:
    """Where the parts of a status message are, from its ``name`` (:func:`_layout_of`)."""

    totals: slice | None
    theta: slice
    rows: tuple[tuple[int, slice], ...]
    """Each step row's start (its ``stamp_offset_ns``) and the slice of its θ̂."""


@lru_cache(maxsize=64)
def _layout_of(names: tuple[str, ...]) -> _Layout:
    """The layout of a status message with these names (a stream's names repeat: cached)."""
    n = len(STATUS_FIELDS)
    if names[:n] != STATUS_FIELDS:
        raise MessageError(f"status names {list(names[:n])} do not follow the layout {list(STATUS_FIELDS)}")
    totals = None
    m = n + len(AGGREGATE_FIELDS)
    if names[n:m] == AGGREGATE_FIELDS:
        totals = slice(n, m)
        n = m
    end = n
    while end < len(names) and names[end].startswith("theta."):
        end += 1
    rows: list[tuple[int, slice]] = []
    i, width = end, len(ROW_FIELDS)
    while i < len(names):
        prefix = f"{ROW_PREFIX}{len(rows)}."
        if [nm[len(prefix):] if nm.startswith(prefix) else None for nm in names[i:i + width]] != list(ROW_FIELDS):
            raise MessageError(f"status name {names[i]!r} at {i} is not the start of step row {len(rows)}")
        j = i + width
        while j < len(names) and names[j].startswith(prefix + "theta."):
            j += 1
        rows.append((i, slice(i + width, j)))
        i = j
    if rows and totals is None:
        raise MessageError(f"status has {len(rows)} step rows and no totals")
    return _Layout(totals, slice(n, end), tuple(rows))


def _step(stamp_ns: int, values: np.ndarray, first: int, theta: slice, what: str) -> ControllerStatus:
    """The step whose :data:`STATUS_FIELDS` start at ``values[first]`` (``what`` names it in errors)."""
    v = values[first:first + len(STATUS_FIELDS)].tolist()
    mode = _MODES_BY_CODE.get(int(v[0])) if math.isfinite(v[0]) else None
    if mode is None:
        raise MessageError(f"{what} mode code {v[0]!r} is not one of {sorted(_MODES_BY_CODE)}")
    return ControllerStatus(
        stamp_ns=stamp_ns, mode=mode, J=v[1], iterations=int(v[2]), converged=bool(v[3]), solve_time_us=v[4], u=v[5],
        du=v[6], reference=v[7], error=v[8], trace_P=v[9], fallback=bool(v[10]), theta=tuple(values[theta].tolist()),
    )


def decode_status(msg: JointState | JointStateView) -> ControllerStatus:
    """Inverse of :func:`encode_status`, for every layout; raises :class:`MessageError` on a foreign one.

    ``msg`` may also be a :class:`~gpc_msgs_py.cdr.JointStateView` (a bag read without rclpy).
    """
    names = tuple(msg.name)
    layout = _layout_of(names)
    if len(msg.position) != len(names):
        raise MessageError(f"status has {len(msg.position)} values for {len(names)} names")
    v = np.asarray(msg.position, dtype=float)
    stamp_ns = stamp_to_ns(msg.header.stamp)
    totals = None
    if layout.totals is not None:
        a = v[layout.totals].tolist()
        if not (a[0] >= 1 and a[0] == int(a[0])):
            raise MessageError(f"status steps={float(a[0])!r} must be a whole number >= 1")
        totals = StatusTotals(int(a[0]), a[1], a[2], int(a[3]), int(a[4]), int(a[5]), int(a[6]))
    head = _step(stamp_ns, v, 0, layout.theta, "status")
    if not layout.rows:
        return replace(head, totals=totals)
    assert totals is not None, "_layout_of refuses rows without totals"
    if totals.steps != len(layout.rows):
        raise MessageError(f"status has {len(layout.rows)} step rows for steps={totals.steps}")
    rows = []
    for k, (start, theta) in enumerate(layout.rows):
        offset = float(v[start])
        if not (offset >= 0 and offset == int(offset)):
            raise MessageError(f"status {names[start]}={offset!r} must be a whole number of ns >= 0")
        rows.append(_step(stamp_ns - int(offset), v, start + 1, theta, f"status row {k}"))
    return replace(head, totals=totals, rows=tuple(rows))


class StatusEncoder:
    """Fills one reusable status message per step, in the per-step layout without totals.

    Equivalent to :func:`encode_status` but without building a new message and name list every
    step; the names are rebuilt only when the length of θ̂ changes. The returned message is the
    same object each call: publish it before the next :meth:`encode`.
    """

    def __init__(self) -> None:
        self._msg = JointState()
        self._n_theta = -1

    def encode(self, stamp_ns: int, mode: str, J: float, iterations: int, converged: bool, solve_time_us: float,
               u: float, du: float, reference: float, error: float, trace_P: float, fallback: bool,
               theta: Sequence[float]) -> JointState:
        msg = self._msg
        if len(theta) != self._n_theta:
            self._n_theta = len(theta)
            msg.name = list(STATUS_FIELDS) + [f"theta.{i}" for i in range(self._n_theta)]
        code = MODE_CODES.get(mode)
        if code is None:
            raise MessageError(f"mode {mode!r} is not one of {list(MODE_CODES)}")
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        msg.position = [float(code), float(J), float(iterations), float(converged), float(solve_time_us), float(u),
                        float(du), float(reference), float(error), float(trace_P), float(fallback), *theta]
        return msg


class StatusAggregator:
    """One status message per ``every`` controller steps, carrying every step it covers.

    :meth:`add` takes the same arguments as :meth:`StatusEncoder.encode`, once per step, and returns
    the message to publish after every ``every``-th step (``None`` in between); :meth:`flush` returns
    the message of the steps added since (``None`` if none), for the end of a run. The message's
    first fields, θ̂ and stamp are those of the last step covered, followed by the totals and, for
    two steps or more, one row per step (module docstring): nothing of a step is lost. With
    ``every = 1`` the message is :meth:`StatusEncoder.encode`'s plus the totals of that one step.

    Parameters
    ----------
    every : int
        Steps per message, >= 1.
    serialized : bool
        Return the message serialized (``bytes``, for ``Publisher.publish``;
        :class:`~gpc_msgs_py.cdr.JointStateCdr`) instead of a ``JointState``: the same message at a
        fraction of the cost of a publish. Otherwise the returned message is the same object each
        time: publish it before the next call.
    """

    def __init__(self, every: int = 1, serialized: bool = False) -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise MessageError(f"status every={every!r} must be an integer >= 1")
        self.every = every
        self.serialized = serialized
        self._msg = JointState()
        self._names: dict[tuple[int, ...], tuple[list[str], JointStateCdr | None]] = {}
        self._rows: list[tuple[Any, ...]] = []  # add()'s arguments, the mode as its code, θ̂ copied

    def add(self, stamp_ns: int, mode: str, J: float, iterations: int, converged: bool, solve_time_us: float,
            u: float, du: float, reference: float, error: float, trace_P: float, fallback: bool,
            theta: Sequence[float]) -> JointState | bytes | None:
        """Keep one step; return the message to publish when it completes ``every`` steps."""
        code = MODE_CODES.get(mode)
        if code is None:
            raise MessageError(f"mode {mode!r} is not one of {list(MODE_CODES)}")
        rows = self._rows
        rows.append((stamp_ns, code, J, iterations, converged, solve_time_us, u, du, reference, error, trace_P,
                     fallback, theta.tolist() if isinstance(theta, np.ndarray) else tuple(theta)))  # a copy
        if len(rows) < self.every:
            return None
        return self._emit()

    def prepare(self, n_theta: int) -> None:
        """Build the names (and serializer) of a whole message whose steps all have a θ̂ of ``n_theta``
        now, not at the first :meth:`add` that completes one (in the run)."""
        key = (n_theta,) if self.every == 1 else (n_theta,) * (self.every + 1)
        if key not in self._names:
            self._cache(key)

    def flush(self) -> JointState | bytes | None:
        """The message of the steps added since the last one returned, or ``None`` if there are none."""
        return self._emit() if self._rows else None

    @property
    def pending(self) -> int:
        """Steps added and not yet in a returned message."""
        return len(self._rows)

    def _emit(self) -> JointState | bytes:
        rows, self._rows = self._rows, []
        last = rows[-1]
        stamp_ns, theta = int(last[0]), last[12]
        times = [r[5] for r in rows]
        iterations = [r[3] for r in rows]
        values = [*last[1:12], len(rows), sum(times), max(times), sum(iterations), max(iterations),
                  sum(not r[4] for r in rows), sum(bool(r[11]) for r in rows), *theta]
        key: tuple[int, ...] = (len(theta),)
        if len(rows) > 1:
            key += tuple(len(r[12]) for r in rows)
            for r in rows:
                values.append(stamp_ns - r[0])
                values.extend(r[1:12])
                values.extend(r[12])
        names, cdr = self._names.get(key) or self._cache(key)
        if cdr is not None:
            return cdr.encode(stamp_ns, values)  # struct packs every number as a double
        msg = self._msg
        if list(msg.name) != names:
            msg.name = names
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.position = [float(v) for v in values]
        return msg

    def _cache(self, key: tuple[int, ...]) -> tuple[list[str], JointStateCdr | None]:
        """The names (and serializer) of a message whose θ̂ lengths are ``key`` (last step, then each row)."""
        names = _names_of(True, key[0], key[1:])
        entry = self._names[key] = (names, JointStateCdr(names) if self.serialized else None)
        return entry
