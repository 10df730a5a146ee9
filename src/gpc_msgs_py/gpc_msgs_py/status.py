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

so that the mean and max solve time, the iterations, the converged share and the fallback count
of every step (Table IV's processing time) are exact whatever ``every``. :func:`decode_status` reads
both layouts; a message without the totals covers its own step only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final, Sequence

import numpy as np
from sensor_msgs.msg import JointState

from gpc_msgs_py.cdr import JointStateCdr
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
MODE_CODES: Final[dict[str, int]] = {"nr": 0, "rls": 1}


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

    @property
    def covered(self) -> StatusTotals:
        """:attr:`totals`, or the totals of this one step when the message carries none."""
        if self.totals is not None:
            return self.totals
        return StatusTotals(1, self.solve_time_us, self.solve_time_us, self.iterations, self.iterations,
                            int(not self.converged), int(self.fallback))


def encode_status(status: ControllerStatus) -> JointState:
    """Build the status message of :class:`ControllerStatus` (layout in the module docstring).

    The totals (:data:`AGGREGATE_FIELDS`) are written when ``status.totals`` is set.
    """
    if status.mode not in MODE_CODES:
        raise MessageError(f"mode {status.mode!r} is not one of {list(MODE_CODES)}")
    values = [
        MODE_CODES[status.mode], status.J, status.iterations, float(status.converged),
        status.solve_time_us, status.u, status.du, status.reference, status.error,
        status.trace_P, float(status.fallback),
    ]
    names = list(STATUS_FIELDS)
    if status.totals is not None:
        names += AGGREGATE_FIELDS
        values += status.totals.values()
    names += [f"theta.{i}" for i in range(len(status.theta))]
    return make_joint_state(names, status.stamp_ns, position=values + list(status.theta))


def decode_status(msg: JointState) -> ControllerStatus:
    """Inverse of :func:`encode_status`, for both layouts; raises :class:`MessageError` on a foreign one."""
    names: Sequence[str] = list(msg.name)
    n = len(STATUS_FIELDS)
    if tuple(names[:n]) != STATUS_FIELDS:
        raise MessageError(f"status names {list(names[:n])} do not follow the layout {list(STATUS_FIELDS)}")
    if len(msg.position) != len(names):
        raise MessageError(f"status has {len(msg.position)} values for {len(names)} names")
    v = np.asarray(msg.position, dtype=float)
    codes = {c: m for m, c in MODE_CODES.items()}
    mode_code = int(v[0])
    if mode_code not in codes:
        raise MessageError(f"status mode code {v[0]!r} is not one of {sorted(codes)}")
    totals = None
    m = n + len(AGGREGATE_FIELDS)
    if tuple(names[n:m]) == AGGREGATE_FIELDS:
        a = v[n:m]
        if not (a[0] >= 1 and a[0] == int(a[0])):
            raise MessageError(f"status steps={float(a[0])!r} must be a whole number >= 1")
        totals = StatusTotals(int(a[0]), float(a[1]), float(a[2]), int(a[3]), int(a[4]), int(a[5]), int(a[6]))
        n = m
    return ControllerStatus(
        stamp_ns=stamp_to_ns(msg.header.stamp), mode=codes[mode_code], J=float(v[1]),
        iterations=int(v[2]), converged=bool(v[3]), solve_time_us=float(v[4]), u=float(v[5]),
        du=float(v[6]), reference=float(v[7]), error=float(v[8]), trace_P=float(v[9]),
        fallback=bool(v[10]), theta=tuple(float(x) for x in v[n:]), totals=totals,
    )


class StatusEncoder:
    """Fills one reusable status message per step (the controller's hot path).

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
    """One status message per ``every`` controller steps, with the totals of the steps it covers.

    :meth:`add` takes the same arguments as :meth:`StatusEncoder.encode`, once per step, and returns
    the message to publish after every ``every``-th step (``None`` in between); :meth:`flush` returns
    the message of the steps added since (``None`` if none), for the end of a run. The per-step
    fields and the stamp are those of the last step covered; the totals follow them (module
    docstring). With ``every = 1`` the message is :meth:`StatusEncoder.encode`'s plus the totals of
    that one step. The returned message is the same object each time: publish it before the next call.

    Parameters
    ----------
    every : int
        Steps per message, >= 1.
    serialized : bool
        Return the message serialized (``bytes``, for ``Publisher.publish``;
        :class:`~gpc_msgs_py.cdr.JointStateCdr`) instead of a ``JointState``: the same message at a
        fraction of the cost of a publish.
    """

    def __init__(self, every: int = 1, serialized: bool = False) -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise MessageError(f"status every={every!r} must be an integer >= 1")
        self.every = every
        self.serialized = serialized
        self._msg = JointState()
        self._cdr: JointStateCdr | None = None
        self._n_theta = -1
        self._last: tuple[Any, ...] | None = None
        self._reset()

    def _reset(self) -> None:
        self._steps = 0
        self._st_sum = 0.0
        self._st_max = -math.inf
        self._it_sum = 0
        self._it_max = 0
        self._not_converged = 0
        self._fallbacks = 0

    def add(self, stamp_ns: int, mode: str, J: float, iterations: int, converged: bool, solve_time_us: float,
            u: float, du: float, reference: float, error: float, trace_P: float, fallback: bool,
            theta: Sequence[float]) -> JointState | bytes | None:
        """Count one step; return the message to publish when it completes ``every`` steps."""
        code = MODE_CODES.get(mode)
        if code is None:
            raise MessageError(f"mode {mode!r} is not one of {list(MODE_CODES)}")
        st = float(solve_time_us)
        it = int(iterations)
        self._steps += 1
        self._st_sum += st
        if st > self._st_max:
            self._st_max = st
        self._it_sum += it
        if it > self._it_max or self._steps == 1:
            self._it_max = it
        if not converged:
            self._not_converged += 1
        if fallback:
            self._fallbacks += 1
        self._last = (stamp_ns, code, J, it, converged, st, u, du, reference, error, trace_P, fallback, theta)
        if self._steps < self.every:
            return None
        return self._emit()

    def flush(self) -> JointState | bytes | None:
        """The message of the steps added since the last one returned, or ``None`` if there are none."""
        return self._emit() if self._steps else None

    @property
    def pending(self) -> int:
        """Steps added and not yet in a returned message."""
        return self._steps

    def _emit(self) -> JointState | bytes:
        assert self._last is not None, "_emit follows an add"
        stamp_ns, code, J, it, converged, st, u, du, reference, error, trace_P, fallback, theta = self._last
        if len(theta) != self._n_theta:
            self._n_theta = len(theta)
            names = [*STATUS_FIELDS, *AGGREGATE_FIELDS, *(f"theta.{i}" for i in range(self._n_theta))]
            self._msg.name = names
            self._cdr = JointStateCdr(names)
        values = [float(code), float(J), float(it), float(converged), st, float(u), float(du), float(reference),
                  float(error), float(trace_P), float(fallback),
                  float(self._steps), self._st_sum, self._st_max, float(self._it_sum), float(self._it_max),
                  float(self._not_converged), float(self._fallbacks), *theta]
        self._reset()
        if self.serialized:
            assert self._cdr is not None
            return self._cdr.encode(stamp_ns, values)
        msg = self._msg
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
        msg.position = values
        return msg
