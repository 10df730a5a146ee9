"""Reference trajectories: knots with position, velocity and acceleration, sampled by quintic Hermite.

No rclpy: only the generated ``trajectory_msgs`` classes. The trajectory publisher builds a
:class:`ReferenceTrajectory` and sends it with :meth:`ReferenceTrajectory.to_msg`; every controller
rebuilds it with :meth:`ReferenceTrajectory.from_msg` and samples ``y_r(t + j)`` over its horizon
(the reference of the GPC cost function, seed paper eq. (4)) with
:meth:`ReferenceTrajectory.sample_positions`. Both sides therefore evaluate the very same
polynomials, so publisher and controller agree to rounding.

Interpolation
-------------
Each segment ``[t_k, t_k+1]`` is the unique quintic matching position, velocity and acceleration at
both knots (quintic Hermite). It reproduces exactly any profile that is a polynomial of degree <= 5
on the segment: a quintic (minimum-jerk) move, a cubic, a piecewise-quadratic (trapezoidal velocity)
profile, a cubic spline.

Outside the knots
-----------------
- Before the first knot: hold the first knot's position, with zero velocity and acceleration (a
  controller is normally still on the previous trajectory there, or has not started).
- After the last knot: hold the last knot's position, with zero velocity and acceleration.

Time
----
Knot times are integer nanoseconds relative to ``start_time_ns`` (absolute simulation time, the
message's ``header.stamp``), exactly as ``builtin_interfaces/Duration`` carries them. The hot path
:meth:`ReferenceTrajectory.sample_positions` does its time arithmetic in integer nanoseconds, so a
1 ms grid never drifts.
"""
from __future__ import annotations

from bisect import bisect_right
from typing import Sequence, Union

import numpy as np
from builtin_interfaces.msg import Duration
from numpy.typing import ArrayLike
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from gpc_msgs_py.errors import TrajectoryError

__all__ = ["TrajectoryError", "ReferenceTrajectory", "MAX_KNOTS", "MAX_JOINTS", "GRID_BLOCK"]

NS_PER_S = 1_000_000_000
MAX_KNOTS = 1_000_000
"""Upper bound on knots in one trajectory; larger messages are refused before any work is done."""
MAX_JOINTS = 64
"""Upper bound on joints in one trajectory."""
GRID_BLOCK = 2048
"""Grid samples :meth:`ReferenceTrajectory.sample_positions` precomputes per joint, period and phase."""


def _hermite_coefficients(t_ns: np.ndarray, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Coefficients of the quintic Hermite segments in the normalised time ``s = (t - t_k) / h_k``.

    Returns an array ``(n, 6, K-1)``: ``b[j, i, k]`` multiplies ``s**i`` on segment ``k`` of joint ``j``.
    """
    h = (np.diff(t_ns) / NS_PER_S)[None, :]
    p0, p1 = p[:, :-1], p[:, 1:]
    v0, v1 = v[:, :-1] * h, v[:, 1:] * h
    a0, a1 = a[:, :-1] * h * h, a[:, 1:] * h * h
    r0 = p1 - p0 - v0 - 0.5 * a0
    r1 = v1 - v0 - a0
    r2 = a1 - a0
    return np.stack([
        p0, v0, 0.5 * a0,
        10.0 * r0 - 4.0 * r1 + 0.5 * r2,
        -15.0 * r0 + 7.0 * r1 - r2,
        6.0 * r0 - 3.0 * r1 + 0.5 * r2,
    ], axis=1)


def _duration_ns(d: Duration) -> int:
    return int(d.sec) * NS_PER_S + int(d.nanosec)


def _ns_to_duration(t_ns: int) -> Duration:
    return Duration(sec=int(t_ns // NS_PER_S), nanosec=int(t_ns % NS_PER_S))


class ReferenceTrajectory:
    """A multi-joint reference trajectory through knots, sampled by quintic Hermite segments.

    Build it with :meth:`from_knots`, :meth:`from_knots_ns` or :meth:`from_msg`; it is immutable.

    Attributes
    ----------
    joint_names : tuple of str
        Joint names, in column order of the knot arrays.
    start_time_ns : int
        Absolute simulation time of knot time 0 (``header.stamp``), ns.
    end_time_ns : int
        Absolute simulation time of the last knot, ns; the reference holds after it.
    """

    __slots__ = (
        "joint_names", "start_time_ns", "end_time_ns", "_t_ns", "_t_s", "_p", "_v", "_a", "_coef",
        "_inv_h_ns", "_inv_h_s", "_steps", "_index", "_t_list", "_coef_list", "_inv_h_list", "_grid",
        "_grid_hint",
    )

    def __init__(self, joint_names: tuple[str, ...], start_time_ns: int, t_ns: np.ndarray,
                 p: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
        # Private: inputs are validated by the from_* constructors.
        self.joint_names = joint_names
        self.start_time_ns = int(start_time_ns)
        self.end_time_ns = self.start_time_ns + int(t_ns[-1])
        self._t_ns = t_ns
        self._t_s = t_ns / NS_PER_S
        self._p, self._v, self._a = p, v, a
        for arr in (t_ns, self._t_s, p, v, a):
            arr.setflags(write=False)
        self._index = {name: i for i, name in enumerate(joint_names)}
        if t_ns.size > 1:
            self._coef = np.ascontiguousarray(_hermite_coefficients(t_ns, p, v, a))
            dh = np.diff(t_ns)
            self._inv_h_ns = 1.0 / dh
            self._inv_h_s = NS_PER_S / dh
        else:
            self._coef = np.zeros((len(joint_names), 6, 0))
            self._inv_h_ns = np.zeros(0)
            self._inv_h_s = np.zeros(0)
        self._steps: dict[tuple[int, int], np.ndarray] = {}
        self._grid: dict[tuple[int, int, int], tuple[int, np.ndarray]] = {}
        self._grid_hint: dict[tuple[int, int, int], int] = {}
        self._t_list: list[int] = t_ns.tolist()
        self._inv_h_list: list[float] = self._inv_h_ns.tolist()
        self._coef_list: list[list[list[float]]] = self._coef.transpose(0, 2, 1).tolist()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_knots(
        cls,
        joint_names: Sequence[str],
        start_time_ns: int,
        times_s: ArrayLike,
        positions: ArrayLike,
        velocities: ArrayLike,
        accelerations: ArrayLike,
    ) -> ReferenceTrajectory:
        """Build a trajectory from knots; times in seconds relative to ``start_time_ns``.

        Parameters
        ----------
        joint_names : sequence of str
            ``n`` distinct, non-empty joint names.
        start_time_ns : int
            Absolute simulation time of knot time 0, ns (>= 0).
        times_s : array_like, shape (K,)
            Knot times, s, strictly increasing and >= 0; rounded to whole nanoseconds (two times that
            round to the same nanosecond are refused).
        positions, velocities, accelerations : array_like, shape (K, n)
            Knot values, rad, rad/s, rad/s^2.

        Raises
        ------
        TrajectoryError
            Bad names, shapes, non-finite values or non-increasing times; the message names the joint,
            the knot index and the value.
        """
        t = np.asarray(times_s, dtype=float)
        if t.ndim != 1:
            raise TrajectoryError(f"times_s must be one-dimensional, got shape {t.shape}")
        if t.size == 0:
            raise TrajectoryError("a trajectory needs at least one knot (times_s is empty)")
        if t.size > MAX_KNOTS:
            raise TrajectoryError(f"{t.size} knots exceed the limit {MAX_KNOTS}")
        if not np.all(np.isfinite(t)):
            k = int(np.flatnonzero(~np.isfinite(t))[0])
            raise TrajectoryError(f"knot time [{k}]={float(t[k])!r} is not finite")
        if np.any(np.abs(t) > 9.0e9):
            k = int(np.flatnonzero(np.abs(t) > 9.0e9)[0])
            raise TrajectoryError(f"knot time [{k}]={float(t[k])!r} s is out of range")
        t_ns = np.rint(t * NS_PER_S).astype(np.int64)
        return cls.from_knots_ns(joint_names, start_time_ns, t_ns, positions, velocities, accelerations)

    @classmethod
    def from_knots_ns(
        cls,
        joint_names: Sequence[str],
        start_time_ns: int,
        times_ns: ArrayLike,
        positions: ArrayLike,
        velocities: ArrayLike,
        accelerations: ArrayLike,
    ) -> ReferenceTrajectory:
        """As :meth:`from_knots`, with knot times given as integer nanoseconds."""
        names = tuple(joint_names)
        if isinstance(joint_names, str):
            raise TrajectoryError(f"joint_names must be a sequence of names, not the string {joint_names!r}")
        n = len(names)
        if n == 0:
            raise TrajectoryError("joint_names is empty")
        if n > MAX_JOINTS:
            raise TrajectoryError(f"{n} joints exceed the limit {MAX_JOINTS}")
        for i, name in enumerate(names):
            if not isinstance(name, str) or not name:
                raise TrajectoryError(f"joint_names[{i}]={name!r} is not a non-empty string")
        if len(set(names)) != n:
            raise TrajectoryError(f"joint_names has duplicates: {list(names)}")
        if isinstance(start_time_ns, bool) or not isinstance(start_time_ns, (int, np.integer)):
            raise TrajectoryError(f"start_time_ns={start_time_ns!r} must be an integer")
        if start_time_ns < 0:
            raise TrajectoryError(f"start_time_ns={start_time_ns} must be >= 0")
        t_ns = np.asarray(times_ns)
        if t_ns.ndim != 1:
            raise TrajectoryError(f"knot times must be one-dimensional, got shape {t_ns.shape}")
        k_count = t_ns.size
        if k_count == 0:
            raise TrajectoryError("a trajectory needs at least one knot (no times)")
        if k_count > MAX_KNOTS:
            raise TrajectoryError(f"{k_count} knots exceed the limit {MAX_KNOTS}")
        if not np.issubdtype(t_ns.dtype, np.integer):
            raise TrajectoryError(f"knot times in ns must be integers, got dtype {t_ns.dtype}")
        t_ns = t_ns.astype(np.int64)
        if t_ns[0] < 0:
            raise TrajectoryError(f"knot time [0]={int(t_ns[0]) / NS_PER_S!r} s must be >= 0")
        steps = np.diff(t_ns)
        if np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0]) + 1
            raise TrajectoryError(
                f"knot times must be strictly increasing (to the ns): time [{k}]={int(t_ns[k]) / NS_PER_S!r} s "
                f"<= time [{k - 1}]={int(t_ns[k - 1]) / NS_PER_S!r} s")
        arrays = []
        for label, values in (("positions", positions), ("velocities", velocities), ("accelerations", accelerations)):
            arr = np.asarray(values, dtype=float)
            if arr.shape != (k_count, n):
                raise TrajectoryError(f"{label} has shape {arr.shape}, expected ({k_count}, {n}) (knots, joints)")
            if not np.all(np.isfinite(arr)):
                k, j = (int(x) for x in np.argwhere(~np.isfinite(arr))[0])
                raise TrajectoryError(f"{label}[{k}] of joint {names[j]!r} = {float(arr[k, j])!r} is not finite")
            arrays.append(np.ascontiguousarray(arr.T.copy()))
        return cls(names, int(start_time_ns), t_ns.copy(), *arrays)

    @classmethod
    def from_msg(cls, msg: JointTrajectory) -> ReferenceTrajectory:
        """Rebuild a trajectory from a ``trajectory_msgs/JointTrajectory``.

        ``header.stamp`` is the start time (simulation time); each point's ``time_from_start`` is its
        knot time; ``positions``, ``velocities`` and ``accelerations`` are required in every point
        (``effort`` is ignored).

        Raises
        ------
        TrajectoryError
            As :meth:`from_knots_ns`, or a point missing a field or with the wrong length.
        """
        names = list(msg.joint_names)
        n = len(names)
        if n == 0:
            raise TrajectoryError("joint_names is empty")
        if n > MAX_JOINTS:
            raise TrajectoryError(f"{n} joints exceed the limit {MAX_JOINTS}")
        points = msg.points
        k_count = len(points)
        if k_count == 0:
            raise TrajectoryError("the trajectory has no points")
        if k_count > MAX_KNOTS:
            raise TrajectoryError(f"{k_count} points exceed the limit {MAX_KNOTS}")
        stamp = msg.header.stamp
        start_ns = int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
        t_ns = np.empty(k_count, dtype=np.int64)
        fields = {"positions": np.empty((k_count, n)), "velocities": np.empty((k_count, n)),
                  "accelerations": np.empty((k_count, n))}
        for k, pt in enumerate(points):
            t_ns[k] = _duration_ns(pt.time_from_start)
            for label, out in fields.items():
                values = getattr(pt, label)
                if len(values) != n:
                    what = "is empty but required" if len(values) == 0 else f"has {len(values)} values"
                    raise TrajectoryError(f"points[{k}].{label} {what} (expected {n}, one per joint)")
                out[k] = values
        return cls.from_knots_ns(names, start_ns, t_ns, fields["positions"], fields["velocities"],
                                 fields["accelerations"])

    def to_msg(self) -> JointTrajectory:
        """Return the trajectory as a ``trajectory_msgs/JointTrajectory`` (see :meth:`from_msg`)."""
        msg = JointTrajectory()
        msg.header.stamp.sec = int(self.start_time_ns // NS_PER_S)
        msg.header.stamp.nanosec = int(self.start_time_ns % NS_PER_S)
        msg.joint_names = list(self.joint_names)
        p, v, a = self._p.T, self._v.T, self._a.T
        points = []
        for k, t in enumerate(self._t_ns.tolist()):
            pt = JointTrajectoryPoint()
            pt.positions = p[k].tolist()
            pt.velocities = v[k].tolist()
            pt.accelerations = a[k].tolist()
            pt.time_from_start = _ns_to_duration(t)
            points.append(pt)
        msg.points = points
        return msg

    # ------------------------------------------------------------------ inspection
    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def knot_times_ns(self) -> np.ndarray:
        """Knot times relative to :attr:`start_time_ns`, ns, shape (K,) (read-only)."""
        return self._t_ns

    @property
    def knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Knot positions, velocities and accelerations, each shape (K, n) (copies)."""
        return self._p.T.copy(), self._v.T.copy(), self._a.T.copy()

    def joint_index(self, name: str) -> int:
        """Column of joint ``name``; raises :class:`TrajectoryError` if the trajectory lacks it."""
        try:
            return self._index[name]
        except (KeyError, TypeError):
            raise TrajectoryError(f"joint {name!r} is not in the trajectory (joints={list(self.joint_names)})") from None

    def _column(self, joint: int | str) -> int:
        if isinstance(joint, str):
            return self.joint_index(joint)
        j = int(joint)
        if not 0 <= j < len(self.joint_names):
            raise TrajectoryError(f"joint index {joint} is out of range 0..{len(self.joint_names) - 1}")
        return j

    # ------------------------------------------------------------------ sampling
    def sample(self, t_s: Union[float, np.ndarray], joint: int | str) -> tuple:
        """Reference position, velocity and acceleration of one joint at absolute sim time ``t_s``.

        Parameters
        ----------
        t_s : float or numpy.ndarray
            Absolute simulation time(s), s.
        joint : int or str
            Column index or joint name.

        Returns
        -------
        (pos, vel, acc)
            Floats for a scalar ``t_s``, else arrays shaped like ``t_s``. Before the first knot the
            first position is held, after the last knot the last one, both with zero velocity and
            acceleration.
        """
        j = self._column(joint)
        scalar = np.ndim(t_s) == 0
        rel = np.atleast_1d(np.asarray(t_s, dtype=float)) - self.start_time_ns / NS_PER_S
        t = self._t_s
        pos = np.empty(rel.shape)
        vel = np.zeros(rel.shape)
        acc = np.zeros(rel.shape)
        before = rel < t[0]
        after = rel >= t[-1]
        pos[before] = self._p[j, 0]
        pos[after] = self._p[j, -1]
        inside = ~(before | after)
        if np.any(inside):
            r = rel[inside]
            k = np.searchsorted(t, r, side="right") - 1
            inv_h = self._inv_h_s[k]
            s = (r - t[k]) * inv_h
            b = self._coef[j][:, k]
            pos[inside] = ((((b[5] * s + b[4]) * s + b[3]) * s + b[2]) * s + b[1]) * s + b[0]
            vel[inside] = (((5.0 * b[5] * s + 4.0 * b[4]) * s + 3.0 * b[3]) * s + 2.0 * b[2]) * s + b[1]
            vel[inside] *= inv_h
            acc[inside] = ((20.0 * b[5] * s + 12.0 * b[4]) * s + 6.0 * b[3]) * s + 2.0 * b[2]
            acc[inside] *= inv_h * inv_h
        if scalar:
            return float(pos[0]), float(vel[0]), float(acc[0])
        shape = np.shape(t_s)
        return pos.reshape(shape), vel.reshape(shape), acc.reshape(shape)

    def state_at_ns(self, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration of every joint at absolute sim time ``t_ns`` (integer ns).

        Used for replanning from the current reference state; same hold rules as :meth:`sample`.
        """
        rel = int(t_ns) - self.start_time_ns
        n = len(self.joint_names)
        t = self._t_ns
        if rel < t[0]:
            return self._p[:, 0].copy(), np.zeros(n), np.zeros(n)
        if rel >= t[-1]:
            return self._p[:, -1].copy(), np.zeros(n), np.zeros(n)
        k = int(np.searchsorted(t, rel, side="right")) - 1
        s = (rel - int(t[k])) * float(self._inv_h_ns[k])
        inv_h = float(self._inv_h_s[k])
        b = self._coef[:, :, k]
        pos = ((((b[:, 5] * s + b[:, 4]) * s + b[:, 3]) * s + b[:, 2]) * s + b[:, 1]) * s + b[:, 0]
        vel = ((((5.0 * b[:, 5] * s + 4.0 * b[:, 4]) * s + 3.0 * b[:, 3]) * s + 2.0 * b[:, 2]) * s + b[:, 1]) * inv_h
        acc = (((20.0 * b[:, 5] * s + 12.0 * b[:, 4]) * s + 6.0 * b[:, 3]) * s + 2.0 * b[:, 2]) * inv_h * inv_h
        return pos, vel, acc

    def sample_positions(self, joint_index: int, t0_ns: int, dt_ns: int, count: int) -> np.ndarray:
        """Reference positions ``y_r(t0 + j*dt)`` for ``j = 1..count`` (the GPC horizon, eq. (4)).

        The hot path of every controller step. Time arithmetic is integer ns; segment coefficients are
        precomputed; a window entirely in the final hold costs one ``numpy.full``. Successive calls on
        one time grid (lockstep: ``t0`` advances by ``dt``) are served from a block of
        :data:`GRID_BLOCK` precomputed grid samples, a slice copy instead of six polynomial passes;
        the block holds the same values a direct evaluation gives.

        Parameters
        ----------
        joint_index : int
            Column of the joint (see :meth:`joint_index`).
        t0_ns : int
            Current absolute simulation time, ns.
        dt_ns : int
            Sample period, ns (> 0).
        count : int
            Number of samples (>= 1).

        Returns
        -------
        numpy.ndarray, shape (count,)
            A new array owned by the caller.
        """
        values, shared = self._sample(joint_index, t0_ns, dt_ns, count)
        return values.copy() if shared else values

    def sample_positions_shared(self, joint_index: int, t0_ns: int, dt_ns: int, count: int) -> np.ndarray:
        """:meth:`sample_positions` without its copy: the array may be a view of the trajectory's cache.

        Same values; the caller reads it and must not modify it (a per-step controller that only
        reads its reference window saves the copy).
        """
        return self._sample(joint_index, t0_ns, dt_ns, count)[0]

    def positions_grid(self, t_first_ns: int, dt_ns: int, count: int) -> np.ndarray:
        """Reference positions of every joint at ``t_first + m*dt``, ``m = 0..count-1``.

        Row ``i`` holds what :meth:`sample_positions` gives for joint ``i`` at those times (bitwise: the
        same evaluation per sample), so that several controllers on one time grid read their
        windows from one array.

        Returns
        -------
        numpy.ndarray, shape (n_joints, count)
            A new C-contiguous array owned by the caller.

        Raises
        ------
        TrajectoryError
            ``dt_ns`` is not positive or ``count`` is less than 1.
        """
        if dt_ns <= 0 or count < 1:
            raise TrajectoryError(f"dt_ns={dt_ns} must be > 0 and count={count} >= 1")
        out = np.empty((self.n_joints, count))
        if self._t_ns.size == 1:
            out[:] = self._p[:, -1:]
            return out
        rel0 = int(t_first_ns) - self.start_time_ns - int(dt_ns)
        for i in range(self.n_joints):
            out[i] = self._window(i, rel0, int(dt_ns), int(count))
        return out

    def _sample(self, joint_index: int, t0_ns: int, dt_ns: int, count: int) -> tuple[np.ndarray, bool]:
        """:meth:`sample_positions`'s values, and whether the array is a view of a grid block."""
        p = self._p[joint_index]
        rel0 = t0_ns - self.start_time_ns
        t = self._t_ns
        last = t[-1]
        if rel0 + dt_ns >= last or t.size == 1:
            return np.full(count, p[-1]), False
        # grid index m of y_r(t0 + dt): rel = phase + m * dt
        phase = rel0 % dt_ns
        m_first = (rel0 - phase) // dt_ns + 1
        key = (joint_index, dt_ns, phase)
        block = self._grid.get(key)
        if block is not None:
            i = m_first - block[0]
            values = block[1]
            if i >= 0 and i + count <= values.size:
                return values[i : i + count], True
        # A block only once the grid has been seen twice in a row (lockstep); off-grid stamps (real
        # time, jitter) would otherwise pay a whole block per call.
        if count > GRID_BLOCK // 4 or (block is None and self._grid_hint.get(key) != m_first - 1):
            if len(self._grid_hint) > 64:
                self._grid_hint.clear()
            self._grid_hint[key] = m_first
            return self._window(joint_index, rel0, dt_ns, count), False
        if len(self._grid) > 32:
            self._grid.clear()
        # writable, so that a shared window has the type of any other (numba compiles per type)
        values = self._window(joint_index, rel0, dt_ns, GRID_BLOCK)
        self._grid[key] = (m_first, values)
        return values[:count], True

    def _window(self, joint_index: int, rel0: int, dt_ns: int, count: int) -> np.ndarray:
        """``y_r`` at relative times ``rel0 + j*dt``, ``j = 1..count``, by direct evaluation (new array).

        The caller (:meth:`sample_positions`) has served a window starting in the final hold.
        """
        p = self._p[joint_index]
        t = self._t_ns
        last = t[-1]
        steps = self._steps.get((count, dt_ns))
        if steps is None:
            if len(self._steps) > 8:
                self._steps.clear()
            steps = np.arange(1, count + 1, dtype=np.int64) * dt_ns
            self._steps[(count, dt_ns)] = steps
        rel = steps + rel0
        k_first = bisect_right(self._t_list, rel0 + dt_ns) - 1
        k_last = bisect_right(self._t_list, rel0 + count * dt_ns) - 1
        n_seg = t.size - 2
        k_first = 0 if k_first < 0 else (n_seg if k_first > n_seg else k_first)
        k_last = 0 if k_last < 0 else (n_seg if k_last > n_seg else k_last)
        if k_first == k_last:
            # Whole window on one segment (always so for a point-to-point move): scalar coefficients.
            b0, b1, b2, b3, b4, b5 = self._coef_list[joint_index][k_first]
            s = (rel - self._t_list[k_first]) * self._inv_h_list[k_first]
            np.clip(s, 0.0, 1.0, out=s)
            out = s * b5
            out += b4
            out *= s
            out += b3
            out *= s
            out += b2
            out *= s
            out += b1
            out *= s
            out += b0
        else:
            k = np.searchsorted(t, rel, side="right") - 1
            np.clip(k, 0, n_seg, out=k)
            s = (rel - t[k]) * self._inv_h_ns[k]
            np.clip(s, 0.0, 1.0, out=s)
            b = self._coef[joint_index]
            out = b[5, k] * s
            out += b[4, k]
            out *= s
            out += b[3, k]
            out *= s
            out += b[2, k]
            out *= s
            out += b[1, k]
            out *= s
            out += b[0, k]
        if rel[-1] >= last:
            out[rel >= last] = p[-1]
        return out

    def __repr__(self) -> str:
        return (f"ReferenceTrajectory(joints={list(self.joint_names)}, start={self.start_time_ns / NS_PER_S:.9f} s, "
                f"end={self.end_time_ns / NS_PER_S:.9f} s, knots={self._t_ns.size})")
