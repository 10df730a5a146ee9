"""Joint reference profiles, and the planner that turns them into a :class:`ReferenceTrajectory`.

No rclpy. A profile is one joint's motion, relative to its own start ``t = 0``: exact position,
velocity and acceleration at any time, holding the initial position (zero velocity and acceleration)
before 0 and the final position after the move. Every profile lists its breakpoints (integer ns)
and where it is discontinuous; :func:`profiles_to_trajectory` places knots there and evaluates the
profiles at them, so the quintic Hermite sampler of :mod:`gpc_msgs_py.trajectory` reproduces each
piecewise-polynomial profile (degree <= 5) exactly. The publisher sends, and a controller samples,
the same reference ``y_r`` of the GPC cost (seed paper eq. (4)).

Discontinuities (an acceleration jump of a cubic or trapezoid, the step's position jump) become a
knot pair 1 ns apart, left and right of the jump: the reference is exact except within that 1 ns.

Profiles (``profile`` parameter of the node):

``quintic``
    Minimum-jerk point to point; from ``(p0, v0, a0)`` to ``(p1, 0, 0)`` in general (replanning).
``cubic``
    Cubic with zero end velocities (acceleration jumps at both ends).
``trapezoid``
    Trapezoidal velocity in a given time, with acceleration ``max_acceleration`` and a cruise speed
    that must not exceed ``max_velocity``; infeasible requests are refused with the needed values.
``spline``
    Clamped cubic spline (C2, zero end velocities) through waypoints from a YAML file
    (:func:`load_waypoints`).
``sinusoid``
    ``offset + amplitude * sin(2 pi f t + phase)`` for ``move_time``, then hold. Knots every
    ``1 / (f * knots_per_period)``: the quintic Hermite position error is at most
    ``amplitude * (2 pi / knots_per_period)**6 / 46080`` (2e-11 amplitude at the default 64).
``step``
    Position jump from ``p0`` to ``p1`` at ``delay`` after the start.
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import yaml
from numpy.typing import ArrayLike

from gpc_msgs_py.trajectory import NS_PER_S, ReferenceTrajectory
from trajectory_publisher.errors import InfeasibleProfileError, ProfileError, ProfileFileError
from trajectory_publisher.parameters import (
    DEFAULT_KNOTS_PER_PERIOD, MAX_MOVE_TIME_S, PAPER_DESIRED_RAD, PAPER_INITIAL_RAD, PARAMETERS, PROFILES,
)

if TYPE_CHECKING:
    from trajectory_msgs.msg import JointTrajectory

MAX_PROFILE_KNOTS = 200_000
_LIMIT_SAMPLES = 2001
_TOL = 1e-9


def _ns(t_s: float, what: str) -> int:
    if not math.isfinite(t_s):
        raise ProfileError(f"{what}={t_s!r} is not finite")
    if abs(t_s) > MAX_MOVE_TIME_S:
        raise ProfileError(f"{what}={t_s!r} s is out of range (|t| <= {MAX_MOVE_TIME_S:g})")
    return int(round(t_s * NS_PER_S))


def _finite(value: float, what: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ProfileError(f"{what}={v!r} is not finite")
    return v


class Profile(ABC):
    """One joint's motion relative to its start, with exact derivatives.

    Attributes
    ----------
    name : str
        Joint name (used in error messages).
    breakpoints_ns : tuple of int
        Times where the polynomial pieces meet (including 0 and the end), ns.
    jumps_ns : tuple of int
        Breakpoints where position, velocity or acceleration is discontinuous (excluding 0).
    duration_ns : int
        End of the motion; the profile holds its final position after it.
    """

    name: str
    breakpoints_ns: tuple[int, ...]
    jumps_ns: tuple[int, ...]
    duration_ns: int

    @property
    def duration_s(self) -> float:
        """End of the motion, s."""
        return self.duration_ns / NS_PER_S

    def evaluate(self, t_s: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at ``t_s`` (s since the profile start), as arrays.

        Right-continuous at jumps; holds ``(p(0), 0, 0)`` before 0 and ``(p_end, 0, 0)`` from the end on.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        end = self.duration_ns / NS_PER_S
        p0, p_end = self._hold_positions()
        pos = np.where(t < 0.0, p0, p_end).astype(float)
        vel = np.zeros_like(pos)
        acc = np.zeros_like(pos)
        inside = (t >= 0.0) & (t < end)
        if np.any(inside):
            pos[inside], vel[inside], acc[inside] = self._evaluate_inside(t[inside])
        return pos, vel, acc

    @abstractmethod
    def _hold_positions(self) -> tuple[float, float]:
        """Held positions before the start and after the end."""

    @abstractmethod
    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closed form on ``0 <= t < duration``."""


class QuinticProfile(Profile):
    """Quintic from ``(p0, v0, a0)`` to ``(p1, 0, 0)`` in ``duration_s``; minimum jerk when v0 = a0 = 0.

    With ``s = t/T``: ``p = p0 + (p1-p0)(10 s^3 - 15 s^4 + 6 s^5)`` for a rest-to-rest move.
    """

    def __init__(self, name: str, p0: float, p1: float, duration_s: float, v0: float = 0.0, a0: float = 0.0) -> None:
        self.name = name
        self.p0 = _finite(p0, f"start position of {name}")
        self.p1 = _finite(p1, f"goal position of {name}")
        self.v0 = _finite(v0, f"start velocity of {name}")
        self.a0 = _finite(a0, f"start acceleration of {name}")
        self.duration_ns = _ns(duration_s, f"move_time of {name}")
        if self.duration_ns <= 0:
            raise ProfileError(f"move_time of {name}={duration_s!r} s must be > 0")
        T = self.duration_ns / NS_PER_S
        self._T = T
        d = self.p1 - self.p0
        c3 = (20.0 * d - 12.0 * self.v0 * T - 3.0 * self.a0 * T * T) / (2.0 * T ** 3)
        c4 = (-30.0 * d + 16.0 * self.v0 * T + 3.0 * self.a0 * T * T) / (2.0 * T ** 4)
        c5 = (12.0 * d - 6.0 * self.v0 * T - self.a0 * T * T) / (2.0 * T ** 5)
        self._c = (self.p0, self.v0, 0.5 * self.a0, c3, c4, c5)
        self.breakpoints_ns = (0, self.duration_ns)
        self.jumps_ns = ()

    def _hold_positions(self) -> tuple[float, float]:
        return self.p0, self.p1

    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c0, c1, c2, c3, c4, c5 = self._c
        pos = ((((c5 * t + c4) * t + c3) * t + c2) * t + c1) * t + c0
        vel = (((5 * c5 * t + 4 * c4) * t + 3 * c3) * t + 2 * c2) * t + c1
        acc = ((20 * c5 * t + 12 * c4) * t + 6 * c3) * t + 2 * c2
        return pos, vel, acc


class CubicProfile(Profile):
    """Rest-to-rest cubic ``p0 + (p1-p0)(3 s^2 - 2 s^3)``, ``s = t/T``; acceleration jumps at both ends."""

    def __init__(self, name: str, p0: float, p1: float, duration_s: float) -> None:
        self.name = name
        self.p0 = _finite(p0, f"start position of {name}")
        self.p1 = _finite(p1, f"goal position of {name}")
        self.duration_ns = _ns(duration_s, f"move_time of {name}")
        if self.duration_ns <= 0:
            raise ProfileError(f"move_time of {name}={duration_s!r} s must be > 0")
        self._T = self.duration_ns / NS_PER_S
        self.breakpoints_ns = (0, self.duration_ns)
        self.jumps_ns = (self.duration_ns,) if self.p1 != self.p0 else ()

    def _hold_positions(self) -> tuple[float, float]:
        return self.p0, self.p1

    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, T = self.p1 - self.p0, self._T
        pos = self.p0 + d * (3.0 * (t / T) ** 2 - 2.0 * (t / T) ** 3)
        vel = d * (6.0 * t / T ** 2 - 6.0 * t ** 2 / T ** 3)
        acc = d * (6.0 / T ** 2 - 12.0 * t / T ** 3)
        return pos, vel, acc


class TrapezoidProfile(Profile):
    """Trapezoidal velocity: accelerate, cruise, decelerate, reaching ``p1`` at ``duration_s``.

    The blend time ``t_b`` solves ``a t_b (T - t_b) = |p1 - p0|`` with ``a = max_acceleration`` and is
    rounded to whole ns, after which the acceleration is re-derived (it changes by ~1e-9 relative).

    Raises
    ------
    ProfileError
        ``max_acceleration * T^2 < 4 |p1 - p0|`` (not reachable in time), or a cruise speed above
        ``max_velocity``; the message gives the needed value.
    """

    def __init__(self, name: str, p0: float, p1: float, duration_s: float, max_velocity: float,
                 max_acceleration: float) -> None:
        self.name = name
        self.p0 = _finite(p0, f"start position of {name}")
        self.p1 = _finite(p1, f"goal position of {name}")
        v_max = _finite(max_velocity, f"trapezoid.max_velocity of {name}")
        a_max = _finite(max_acceleration, f"trapezoid.max_acceleration of {name}")
        if v_max <= 0.0:
            raise ProfileError(f"trapezoid.max_velocity of {name}={v_max!r} rad/s must be > 0")
        if a_max <= 0.0:
            raise ProfileError(f"trapezoid.max_acceleration of {name}={a_max!r} rad/s^2 must be > 0")
        self.duration_ns = _ns(duration_s, f"move_time of {name}")
        if self.duration_ns <= 0:
            raise ProfileError(f"move_time of {name}={duration_s!r} s must be > 0")
        T = self.duration_ns / NS_PER_S
        self._T = T
        dist = abs(self.p1 - self.p0)
        self._sign = 1.0 if self.p1 >= self.p0 else -1.0
        if dist == 0.0:
            self._tb, self._acc, self._vc = 0.0, 0.0, 0.0
            self.breakpoints_ns, self.jumps_ns = (0, self.duration_ns), ()
            return
        a_needed = 4.0 * dist / T ** 2
        if a_max < a_needed * (1.0 - _TOL):
            raise InfeasibleProfileError(
                f"trapezoid for {name}: moving {dist:.6g} rad in {T:.6g} s needs max_acceleration >= "
                f"{a_needed:.6g} rad/s^2, got {a_max:.6g}")
        disc = max(T * T / 4.0 - dist / a_max, 0.0)
        tb_ns = int(round((T / 2.0 - math.sqrt(disc)) * NS_PER_S))
        tb_ns = min(max(tb_ns, 1), self.duration_ns // 2)
        tb = tb_ns / NS_PER_S
        vc = dist / (T - tb)
        if vc > v_max * (1.0 + _TOL):
            raise InfeasibleProfileError(
                f"trapezoid for {name}: moving {dist:.6g} rad in {T:.6g} s with acceleration {a_max:.6g} rad/s^2 "
                f"needs a cruise velocity {vc:.6g} rad/s > max_velocity {v_max:.6g}")
        self._tb, self._vc, self._acc = tb, vc, vc / tb
        self._tb_ns, self._td_ns = tb_ns, self.duration_ns - tb_ns
        self._td = self._td_ns / NS_PER_S
        self.breakpoints_ns = tuple(sorted({0, tb_ns, self._td_ns, self.duration_ns}))
        self.jumps_ns = tuple(sorted({tb_ns, self._td_ns, self.duration_ns}))

    @property
    def cruise_velocity(self) -> float:
        """Cruise speed (magnitude), rad/s."""
        return self._vc

    @property
    def acceleration(self) -> float:
        """Blend acceleration (magnitude), rad/s^2."""
        return self._acc

    def _hold_positions(self) -> tuple[float, float]:
        return self.p0, self.p1

    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sg, a, tb, vc, T = self._sign, self._acc, self._tb, self._vc, self._T
        if a == 0.0:
            return np.full(t.shape, self.p0), np.zeros(t.shape), np.zeros(t.shape)
        td = self._td
        rise, fall = t < tb, t >= td
        cruise = ~(rise | fall)
        pos = np.empty(t.shape)
        vel = np.empty(t.shape)
        acc = np.zeros(t.shape)
        tr = t[rise]
        pos[rise] = self.p0 + sg * 0.5 * a * tr ** 2
        vel[rise] = sg * a * tr
        acc[rise] = sg * a
        tc = t[cruise]
        pos[cruise] = self.p0 + sg * (0.5 * a * tb ** 2 + vc * (tc - tb))
        vel[cruise] = sg * vc
        rem = T - t[fall]
        pos[fall] = self.p1 - sg * 0.5 * a * rem ** 2
        vel[fall] = sg * a * rem
        acc[fall] = -sg * a
        return pos, vel, acc


class SplineProfile(Profile):
    """Clamped cubic spline (C2, zero velocity at the first and last waypoint) through waypoints.

    The acceleration jumps to zero at the end (and from zero at the start), as for any cubic spline.
    """

    def __init__(self, name: str, times_s: ArrayLike, positions: ArrayLike) -> None:
        from scipy.interpolate import CubicSpline

        self.name = name
        t = np.asarray(times_s, dtype=float)
        p = np.asarray(positions, dtype=float)
        if t.ndim != 1 or p.shape != t.shape:
            raise ProfileError(f"spline for {name}: times shape {t.shape} and positions shape {p.shape} differ")
        if t.size < 2:
            raise ProfileError(f"spline for {name} needs at least 2 waypoints, got {t.size}")
        t_ns = np.array([_ns(float(x), f"waypoint time [{k}]") for k, x in enumerate(t)], dtype=np.int64)
        if t_ns[0] != 0:
            raise ProfileError(f"spline for {name}: the first waypoint time must be 0, got {float(t[0])!r} s")
        bad = np.flatnonzero(np.diff(t_ns) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise ProfileError(f"waypoint times must be strictly increasing: time [{k}]={float(t[k])!r} s "
                              f"<= time [{k - 1}]={float(t[k - 1])!r} s")
        for k, x in enumerate(p):
            _finite(x, f"waypoint [{k}] position of {name}")
        self._spline = CubicSpline(t_ns / NS_PER_S, p, bc_type="clamped")
        self._p = p
        self.duration_ns = int(t_ns[-1])
        self.breakpoints_ns = tuple(int(x) for x in t_ns)
        self.jumps_ns = (self.duration_ns,)

    def _hold_positions(self) -> tuple[float, float]:
        return float(self._p[0]), float(self._p[-1])

    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._spline(t), self._spline(t, 1), self._spline(t, 2)


class SinusoidProfile(Profile):
    """``offset + amplitude sin(2 pi f t + phase)`` on ``[0, duration)``, then hold ``p(duration)``.

    Velocity jumps at 0 and at the end unless ``amplitude * cos(phase)`` (resp. at the end) is zero.
    """

    def __init__(self, name: str, offset: float, amplitude: float, frequency_hz: float, duration_s: float,
                 phase_rad: float = 0.0, knots_per_period: int = DEFAULT_KNOTS_PER_PERIOD) -> None:
        self.name = name
        self.offset = _finite(offset, f"sinusoid.offset of {name}")
        self.amplitude = _finite(amplitude, f"sinusoid.amplitude of {name}")
        self.frequency_hz = _finite(frequency_hz, f"sinusoid.frequency of {name}")
        self.phase_rad = _finite(phase_rad, f"sinusoid.phase of {name}")
        if self.frequency_hz <= 0.0:
            raise ProfileError(f"sinusoid.frequency of {name}={frequency_hz!r} Hz must be > 0")
        if int(knots_per_period) < 8:
            raise ProfileError(f"sinusoid.knots_per_period={knots_per_period!r} must be >= 8")
        self.duration_ns = _ns(duration_s, f"move_time of {name}")
        if self.duration_ns <= 0:
            raise ProfileError(f"move_time of {name}={duration_s!r} s must be > 0")
        h_ns = max(int(round(NS_PER_S / (self.frequency_hz * int(knots_per_period)))), 1)
        count = -(-self.duration_ns // h_ns)
        if count > MAX_PROFILE_KNOTS:
            raise InfeasibleProfileError(
                f"sinusoid for {name}: {count} knots (move_time {self.duration_s:g} s at {self.frequency_hz:g} Hz, "
                f"{knots_per_period} per period) exceed the limit {MAX_PROFILE_KNOTS}")
        self.breakpoints_ns = tuple(range(0, self.duration_ns, h_ns)) + (self.duration_ns,)
        self.jumps_ns = (self.duration_ns,)
        self._w = 2.0 * math.pi * self.frequency_hz

    def position_error_bound(self, knots_per_period: int = DEFAULT_KNOTS_PER_PERIOD) -> float:
        """Bound on the quintic Hermite position error, ``A (w h)^6 / 46080``, rad."""
        return abs(self.amplitude) * (2.0 * math.pi / knots_per_period) ** 6 / 46080.0

    def _hold_positions(self) -> tuple[float, float]:
        end = self.duration_ns / NS_PER_S
        return (self.offset + self.amplitude * math.sin(self.phase_rad),
                self.offset + self.amplitude * math.sin(self._w * end + self.phase_rad))

    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = self._w * t + self.phase_rad
        s, c = np.sin(arg), np.cos(arg)
        return (self.offset + self.amplitude * s, self.amplitude * self._w * c,
                -self.amplitude * self._w ** 2 * s)


class StepProfile(Profile):
    """Position step from ``p0`` to ``p1`` at ``delay_s`` after the start (zero velocity and acceleration).

    With ``delay_s = 0`` the trajectory is the single knot ``p1``, which the sampler also holds before
    the start (a controller then sees the step at once, whatever its time).
    """

    def __init__(self, name: str, p0: float, p1: float, delay_s: float = 0.0) -> None:
        self.name = name
        self.p0 = _finite(p0, f"start position of {name}")
        self.p1 = _finite(p1, f"goal position of {name}")
        self.duration_ns = _ns(delay_s, f"step.delay of {name}")
        if self.duration_ns < 0:
            raise ProfileError(f"step.delay of {name}={delay_s!r} s must be >= 0")
        self.breakpoints_ns = (0, self.duration_ns) if self.duration_ns > 0 else (0,)
        self.jumps_ns = (self.duration_ns,) if self.duration_ns > 0 and self.p0 != self.p1 else ()

    def _hold_positions(self) -> tuple[float, float]:
        return (self.p0 if self.duration_ns > 0 else self.p1), self.p1

    def _evaluate_inside(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.full(t.shape, self.p0), np.zeros(t.shape), np.zeros(t.shape)


def profiles_to_trajectory(profiles: Sequence[Profile], start_time_ns: int) -> ReferenceTrajectory:
    """Knots for all joints' profiles on one time grid, as a :class:`ReferenceTrajectory`.

    The grid is the union of every profile's breakpoints plus, for each jump, the nanosecond before it.
    Each profile is evaluated at every grid time; extra knots inside a polynomial piece keep the
    interpolation exact.
    """
    if not profiles:
        raise ProfileError("no profiles (no joints)")
    grid: set[int] = set()
    for prof in profiles:
        grid.update(prof.breakpoints_ns)
        grid.update(j - 1 for j in prof.jumps_ns if j > 0)
    t_ns = np.array(sorted(grid), dtype=np.int64)
    t_s = t_ns / NS_PER_S
    cols = [prof.evaluate(t_s) for prof in profiles]
    pos = np.stack([c[0] for c in cols], axis=1)
    vel = np.stack([c[1] for c in cols], axis=1)
    acc = np.stack([c[2] for c in cols], axis=1)
    return ReferenceTrajectory.from_knots_ns([p.name for p in profiles], start_time_ns, t_ns, pos, vel, acc)


def profiles_to_msg(profiles: Sequence[Profile], start_time_ns: int) -> JointTrajectory:
    """``profiles_to_trajectory(...).to_msg()``: the ``JointTrajectory`` the publisher sends."""
    return profiles_to_trajectory(profiles, start_time_ns).to_msg()


# ---------------------------------------------------------------------------- limits and files
@dataclass(frozen=True)
class JointLimits:
    """Position and velocity limits per joint, from the robot YAML (``robot.limits``)."""

    joint_names: tuple[str, ...]
    position_min_rad: np.ndarray
    position_max_rad: np.ndarray
    velocity_max_rad_s: np.ndarray

    def index(self, joint: str) -> int:
        """Index of ``joint``; raises :class:`ProfileError` if the robot has no such joint."""
        try:
            return self.joint_names.index(joint)
        except ValueError:
            raise ProfileError(f"joint {joint!r} is not a joint of the robot (joints={list(self.joint_names)})") from None


def load_joint_limits(path: str | Path | None = None) -> JointLimits:
    """Read ``robot.joints`` and ``robot.limits`` from the robot YAML ('' or None: the installed default).

    Uses :func:`puma_sim.robot.load_robot` (which validates the whole file) when it is importable.

    Raises
    ------
    ProfileError
        The file is missing or invalid; the message names the key.
    """
    try:
        from puma_sim.robot import load_robot
    except ImportError:  # pragma: no cover - puma_sim is part of the workspace, not a declared dependency
        return _read_joint_limits(path)
    try:
        robot = load_robot(path if path else None)
    except ValueError as exc:
        raise ProfileFileError(str(exc)) from None
    return JointLimits(tuple(robot.joint_names), np.asarray(robot.q_min_rad, float),
                       np.asarray(robot.q_max_rad, float), np.asarray(robot.qd_max_rad_s, float))


def _read_joint_limits(path: str | Path | None) -> JointLimits:
    """``robot.joints`` and ``robot.limits`` read from the robot YAML directly, for want of ``puma_sim``."""
    from gpc_msgs_py.executables import share_file

    p = Path(path) if path else share_file("puma_sim", "config/puma560.yaml")
    try:
        data = yaml.safe_load(p.read_text())
        robot_data = data["robot"]
        joints = tuple(str(j) for j in robot_data["joints"])
        lim = robot_data["limits"]
        arrays = [np.asarray(lim[k], dtype=float) for k in ("position_min_rad", "position_max_rad", "velocity_max_rad_s")]
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise ProfileFileError(f"robot file {str(p)!r}: cannot read robot.joints / robot.limits: {exc!r}") from None
    for key, arr in zip(("position_min_rad", "position_max_rad", "velocity_max_rad_s"), arrays):
        if arr.shape != (len(joints),) or not np.all(np.isfinite(arr)):
            raise ProfileFileError(f"robot file {str(p)!r}: robot.limits.{key} must be {len(joints)} finite values")
    return JointLimits(joints, *arrays)


def load_waypoints(path: str | Path, joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a waypoints YAML file; return ``times_s`` (K,) and ``positions_rad`` (K, n) in ``joint_names`` order.

    File format (see ``config/waypoints_example.yaml``)::

        joints: [joint1, joint2, ...]   # optional; column order of `positions` (default: the node's joints)
        waypoints:                      # at least 2; times in s after start_time, first 0, increasing
          - {time: 0.0, positions: [...]}
          - {time: 2.0, positions: [...]}

    Raises
    ------
    ProfileError
        Unreadable file, missing keys, wrong lengths, non-finite values; names the waypoint index.
    """
    p = Path(path)
    try:
        data: Any = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ProfileFileError(f"waypoints_file {str(p)!r} cannot be read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ProfileFileError(f"waypoints_file {str(p)!r} is not valid YAML: {exc}") from None
    if not isinstance(data, dict) or "waypoints" not in data:
        raise ProfileFileError(f"waypoints_file {str(p)!r} has no top-level 'waypoints' list")
    names = list(joint_names)
    file_joints = data.get("joints", names)
    if not isinstance(file_joints, list) or not all(isinstance(j, str) for j in file_joints):
        raise ProfileFileError(f"waypoints_file {str(p)!r}: 'joints' must be a list of names, got {file_joints!r}")
    missing = [j for j in names if j not in file_joints]
    if missing:
        raise ProfileFileError(f"waypoints_file {str(p)!r}: joints {missing} are not in its 'joints' {file_joints}")
    cols = [file_joints.index(j) for j in names]
    wps = data["waypoints"]
    if not isinstance(wps, list) or len(wps) < 2:
        raise ProfileFileError(f"waypoints_file {str(p)!r}: 'waypoints' must be a list of at least 2 entries")
    times, rows = [], []
    for k, wp in enumerate(wps):
        if not isinstance(wp, dict) or "time" not in wp or "positions" not in wp:
            raise ProfileFileError(f"waypoints_file {str(p)!r}: waypoint [{k}] needs 'time' and 'positions', got {wp!r}")
        pos = wp["positions"]
        if not isinstance(pos, list) or len(pos) != len(file_joints):
            raise ProfileFileError(
                f"waypoints_file {str(p)!r}: waypoint [{k}] positions has {len(pos) if isinstance(pos, list) else pos!r} "
                f"values, expected {len(file_joints)}")
        try:
            times.append(float(wp["time"]))
            rows.append([float(pos[c]) for c in cols])
        except (TypeError, ValueError):
            raise ProfileFileError(f"waypoints_file {str(p)!r}: waypoint [{k}] has a non-numeric value: {wp!r}") from None
    return np.asarray(times), np.asarray(rows)


# ---------------------------------------------------------------------------- planner
@dataclass(frozen=True)
class PlanRequest:
    """Everything the planner needs: one field per parameter of :data:`~trajectory_publisher.parameters.PLAN_PARAMETERS`.

    A field left out takes its parameter's default; per-joint sequences may also be given as one
    value for every joint (``max_velocity`` etc.).
    """

    profile: str = PARAMETERS["profile"].default
    start_positions: Sequence[float] = tuple(PARAMETERS["start_positions"].default)
    goal_positions: Sequence[float] = tuple(PARAMETERS["goal_positions"].default)
    move_time_s: float = PARAMETERS["move_time"].default
    start_time_s: float = PARAMETERS["start_time"].default
    waypoints_file: str = PARAMETERS["waypoints_file"].default
    max_velocity: Sequence[float] | float = tuple(PARAMETERS["trapezoid.max_velocity"].default)
    max_acceleration: Sequence[float] | float = tuple(PARAMETERS["trapezoid.max_acceleration"].default)
    sinusoid_amplitude: Sequence[float] | float = tuple(PARAMETERS["sinusoid.amplitude"].default)
    sinusoid_frequency_hz: float = PARAMETERS["sinusoid.frequency"].default
    sinusoid_phase_rad: float = PARAMETERS["sinusoid.phase"].default
    sinusoid_offset: Sequence[float] = tuple(PARAMETERS["sinusoid.offset"].default)
    sinusoid_knots_per_period: int = PARAMETERS["sinusoid.knots_per_period"].default
    step_delay_s: float = PARAMETERS["step.delay"].default


def plan_request_from_parameters(values: Mapping[str, Any]) -> PlanRequest:
    """The :class:`PlanRequest` for the node parameters ``values``; missing (``None``) ones take their defaults.

    The defaults are those of :data:`trajectory_publisher.parameters.PARAMETERS`. The node and the
    offline engine both call this, so they plan the same trajectory from one file.
    """
    def v(name: str) -> Any:
        value = values.get(name)
        return PARAMETERS[name].default if value is None else value

    offset = v("sinusoid.offset")
    try:
        return PlanRequest(
            profile=str(v("profile")),
            start_positions=list(v("start_positions")),
            goal_positions=list(v("goal_positions")),
            move_time_s=float(v("move_time")),
            start_time_s=float(v("start_time")),
            waypoints_file=str(v("waypoints_file")),
            max_velocity=list(v("trapezoid.max_velocity")),
            max_acceleration=list(v("trapezoid.max_acceleration")),
            sinusoid_amplitude=list(v("sinusoid.amplitude")),
            sinusoid_frequency_hz=float(v("sinusoid.frequency")),
            sinusoid_phase_rad=float(v("sinusoid.phase")),
            sinusoid_offset=list(offset),
            sinusoid_knots_per_period=int(v("sinusoid.knots_per_period")),
            step_delay_s=float(v("step.delay")),
        )
    except (TypeError, ValueError) as exc:
        raise ProfileError(f"trajectory parameters: {exc}") from None


class TrajectoryPlanner:
    """Builds a validated :class:`ReferenceTrajectory` for all joints, and replans continuously.

    Parameters
    ----------
    joint_names : sequence of str
        The joints to plan, in trajectory column order.
    limits : JointLimits, optional
        Robot limits; every planned profile must stay within the position limits and below the
        velocity limit of its joint (checked on a dense grid plus every knot).
    """

    def __init__(self, joint_names: Sequence[str], limits: JointLimits | None = None) -> None:
        names = tuple(joint_names)
        if not names:
            raise ProfileError("joints is empty")
        if len(set(names)) != len(names):
            raise ProfileError(f"joints has duplicates: {list(names)}")
        self.joint_names = names
        self.limits = limits
        self._limit_idx = [limits.index(j) for j in names] if limits is not None else None

    def _vector(self, values: Sequence[float] | float, what: str) -> np.ndarray:
        arr = np.atleast_1d(np.asarray(values, dtype=float))
        n = len(self.joint_names)
        if arr.size == 1 and n > 1:
            arr = np.full(n, float(arr[0]))
        if arr.shape != (n,):
            raise ProfileError(f"{what} has {arr.size} values but joints has {n} ({list(self.joint_names)})")
        for j, x in enumerate(arr):
            if not math.isfinite(x):
                raise ProfileError(f"{what} for {self.joint_names[j]}={float(x)!r} is not finite")
        return arr

    def build_profiles(self, req: PlanRequest) -> list[Profile]:
        """One profile per joint for ``req``; raises :class:`ProfileError` naming the joint and value."""
        kind = req.profile
        if kind not in PROFILES:
            raise ProfileError(f"profile={kind!r} is not one of {list(PROFILES)}")
        names = self.joint_names
        if kind == "spline":
            if not req.waypoints_file:
                raise ProfileError("profile='spline' needs waypoints_file")
            times, pos = load_waypoints(req.waypoints_file, names)
            return [SplineProfile(j, times, pos[:, i]) for i, j in enumerate(names)]
        p0 = self._vector(req.start_positions, "start_positions")
        if kind == "sinusoid":
            amp = self._vector(req.sinusoid_amplitude, "sinusoid.amplitude")
            off = p0 if len(req.sinusoid_offset) == 0 else self._vector(req.sinusoid_offset, "sinusoid.offset")
            return [SinusoidProfile(j, off[i], amp[i], req.sinusoid_frequency_hz, req.move_time_s,
                                    req.sinusoid_phase_rad, req.sinusoid_knots_per_period) for i, j in enumerate(names)]
        p1 = self._vector(req.goal_positions, "goal_positions")
        if kind == "quintic":
            return [QuinticProfile(j, p0[i], p1[i], req.move_time_s) for i, j in enumerate(names)]
        if kind == "cubic":
            return [CubicProfile(j, p0[i], p1[i], req.move_time_s) for i, j in enumerate(names)]
        if kind == "trapezoid":
            vm = self._vector(req.max_velocity, "trapezoid.max_velocity")
            am = self._vector(req.max_acceleration, "trapezoid.max_acceleration")
            return [TrapezoidProfile(j, p0[i], p1[i], req.move_time_s, vm[i], am[i]) for i, j in enumerate(names)]
        return [StepProfile(j, p0[i], p1[i], req.step_delay_s) for i, j in enumerate(names)]

    def check_limits(self, profiles: Sequence[Profile]) -> None:
        """Refuse profiles leaving the position limits or exceeding the velocity limit of their joint."""
        if self.limits is None or self._limit_idx is None:
            return
        lim = self.limits
        for prof, li in zip(profiles, self._limit_idx):
            grid = np.union1d(np.linspace(0.0, prof.duration_s, _LIMIT_SAMPLES),
                              np.asarray(prof.breakpoints_ns) / NS_PER_S)
            pos, vel, _ = prof.evaluate(grid)
            lo, hi, vmax = lim.position_min_rad[li], lim.position_max_rad[li], lim.velocity_max_rad_s[li]
            k = int(np.argmin(pos))
            if pos[k] < lo - _TOL:
                raise InfeasibleProfileError(f"{prof.name} reaches {pos[k]:.6g} rad at t={grid[k]:.6g} s, below its limit {lo:.6g} rad")
            k = int(np.argmax(pos))
            if pos[k] > hi + _TOL:
                raise InfeasibleProfileError(f"{prof.name} reaches {pos[k]:.6g} rad at t={grid[k]:.6g} s, above its limit {hi:.6g} rad")
            k = int(np.argmax(np.abs(vel)))
            if abs(vel[k]) > vmax * (1.0 + _TOL):
                raise InfeasibleProfileError(
                    f"{prof.name} needs |velocity| {abs(vel[k]):.6g} rad/s at t={grid[k]:.6g} s, above its limit {vmax:.6g} rad/s")

    def plan(self, req: PlanRequest) -> ReferenceTrajectory:
        """Validated trajectory for ``req``, starting at ``req.start_time_s`` (absolute sim time)."""
        start_ns = _ns(req.start_time_s, "start_time")
        if start_ns < 0:
            raise ProfileError(f"start_time={req.start_time_s!r} s must be >= 0")
        profiles = self.build_profiles(req)
        self.check_limits(profiles)
        return profiles_to_trajectory(profiles, start_ns)

    def replan(self, current: ReferenceTrajectory, t_ns: int, goal_positions: Sequence[float],
               move_time_s: float) -> ReferenceTrajectory:
        """A quintic from the reference state ``(p, v, a)`` of ``current`` at ``t_ns`` to ``(goal, 0, 0)``.

        The new trajectory starts at ``t_ns`` (absolute sim time), so position, velocity and
        acceleration are continuous there; controllers switch to it at its start time.
        """
        if tuple(current.joint_names) != self.joint_names:
            raise ProfileError(f"current trajectory joints {list(current.joint_names)} differ from {list(self.joint_names)}")
        if int(t_ns) < 0:
            raise ProfileError(f"replan time {t_ns} ns must be >= 0")
        goal = self._vector(goal_positions, "goal_positions")
        p, v, a = current.state_at_ns(int(t_ns))
        profiles = [QuinticProfile(j, p[i], goal[i], move_time_s, v[i], a[i]) for i, j in enumerate(self.joint_names)]
        self.check_limits(profiles)
        return profiles_to_trajectory(profiles, int(t_ns))


__all__ = [
    "PROFILES", "ProfileError", "Profile", "QuinticProfile", "CubicProfile", "TrapezoidProfile", "SplineProfile",
    "SinusoidProfile", "StepProfile", "profiles_to_trajectory", "profiles_to_msg", "JointLimits",
    "load_joint_limits", "load_waypoints", "PlanRequest", "TrajectoryPlanner",
    "PAPER_INITIAL_RAD", "PAPER_DESIRED_RAD", "plan_request_from_parameters",
]
