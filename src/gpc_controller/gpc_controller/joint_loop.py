"""What a joint controller does with each measured state, without ROS: the one per-state core.

``gpc_node`` and the offline engine (``gpc_bringup.offline``) both step a :class:`JointLoop` once per
state, so the two engines are equal by construction. For each state ``(t, y, qdot)`` it

1. answers a repeated stamp with the held command (the estimator and solver do not run again);
2. detects a reset: a stamp going back (a restarted simulator: histories and RLS estimate restart,
   the input at rest is ``u_init``), or a one-step change of the position's increment larger than
   ``reset_jump`` (an arm put back at the same clock: histories restart, estimate kept), more than
   ``MAX_MISSED_STEPS`` states missed since the last one answered (its histories no longer describe
   consecutive samples, so they restart, estimate kept), or a reset the
   caller announces (:meth:`JointLoop.announce_reset`);
   otherwise, when the state's effort (the torque applied over the step that led to it) differs from
   the command that answered the previous state, the plant was driven by another torque (the
   simulator held or braked the joint, or held a late command): the controller takes the applied
   torque as its past input (:meth:`~gpc_controller.controller.JointGPC.take_applied_input`), so that
   it does not wind up while it does not drive the joint; after more than ``MAX_OVERRIDDEN_STEPS``
   such states in a row it restarts its histories at the applied torque and plans a catch-up from the
   measured state at every further one, so that whenever its commands are applied again it rejoins
   its reference as a restarted controller does;
3. builds the reference window ``y_r(t + j dt)``, ``j = 0..N2``, from the trajectory sampled at the
   controller's own ``dt``; when the joint starts (or restarts, or resets, or receives a new
   trajectory) farther than ``catchup.threshold`` from its reference, a smooth **catch-up** is blended
   into the window (:class:`CatchUp`): the joint rejoins its reference along a quintic from its
   measured position and velocity, within velocity and acceleration bounds, instead of the
   minimum-time (bang-bang) response a GPC with a small move weight gives to a step;
4. steps the :class:`~gpc_controller.controller.JointGPC` and returns the command with the status
   fields (:class:`LoopStep`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpc_controller.controller import GPCConfig, GPCStep, JointGPC
from gpc_controller.errors import CatchUpError, GPCConfigError

__all__ = ["CatchUp", "CatchUpError", "CatchUpLimits", "JointLoop", "LoopStep"]
from gpc_msgs_py.trajectory import ReferenceTrajectory

NS_PER_S = 1_000_000_000
MAX_MISSED_STEPS = 10
"""More states than this missed between two answered ones restart the histories (module docstring)."""
MAX_OVERRIDDEN_STEPS = 10
"""More states than this in a row driven by another torque than the command restart the histories (module docstring)."""
_PLAN_GRID = 257
_PLAN_GROWTH = 1.1
_PLAN_MAX_ROUNDS = 200




@dataclass(frozen=True)
class CatchUpLimits:
    """Bounds of a catch-up segment (the parameters ``catchup.*``).

    Attributes
    ----------
    velocity_rad_s, acceleration_rad_s2 : float
        Peak velocity and acceleration of the offset the segment removes (the reference's own
        motion comes on top), > 0.
    threshold_rad : float
        A (re)start closer than this to the reference joins it directly, without a segment (>= 0).
    """

    velocity_rad_s: float = 1.0
    acceleration_rad_s2: float = 2.0
    threshold_rad: float = 1e-3

    def validate(self) -> None:
        """Raise :class:`CatchUpError` naming the bound that is not finite and positive."""
        for name, v in (("catchup.velocity", self.velocity_rad_s), ("catchup.acceleration", self.acceleration_rad_s2)):
            if not (math.isfinite(v) and v > 0.0):
                raise CatchUpError(f"{name}={v!r} must be finite and > 0")
        if not (math.isfinite(self.threshold_rad) and self.threshold_rad >= 0.0):
            raise CatchUpError(f"catchup.threshold={self.threshold_rad!r} must be finite and >= 0")


def _quintic(e0: float, v0: float, a0: float, T: float) -> np.ndarray:
    """Coefficients ``c0..c5`` of ``e(s)`` with ``e, e', e''`` = ``e0, v0, a0`` at 0 and 0 at ``T``."""
    T2, T3, T4, T5 = T * T, T ** 3, T ** 4, T ** 5
    c3 = -(20.0 * e0 + 12.0 * v0 * T + 3.0 * a0 * T2) / (2.0 * T3)
    c4 = (30.0 * e0 + 16.0 * v0 * T + 3.0 * a0 * T2) / (2.0 * T4)
    c5 = -(12.0 * e0 + 6.0 * v0 * T + a0 * T2) / (2.0 * T5)
    return np.array([e0, v0, 0.5 * a0, c3, c4, c5])


class CatchUp:
    """A quintic offset ``e(t)`` added to the reference so that the joint rejoins it smoothly.

    The tracked reference is ``y_r(t) + e(t - t0)`` on ``[t0, t0 + T]`` and ``y_r(t)`` after: it starts
    at the measured position and velocity with zero acceleration, and meets the reference with
    matching position, velocity and acceleration at ``t0 + T``. ``T`` is the shortest duration (on a
    10 % grid, at least one sample) whose offset stays within the velocity and acceleration bounds.

    Parameters
    ----------
    t0_ns : int
        Start, absolute ns (the state that triggered it).
    coefficients : numpy.ndarray
        ``c0..c5`` of ``e(s) = sum c_i s^i``, ``s`` in seconds since ``t0``.
    duration_ns : int
        ``T``, ns.
    """

    def __init__(self, t0_ns: int, coefficients: np.ndarray, duration_ns: int) -> None:
        self.t0_ns = int(t0_ns)
        self.coefficients = np.asarray(coefficients, dtype=float)
        self.duration_ns = int(duration_ns)

    @property
    def end_ns(self) -> int:
        return self.t0_ns + self.duration_ns

    @property
    def gap_rad(self) -> float:
        """The offset removed, ``y - y_r`` at ``t0``."""
        return float(self.coefficients[0])

    @classmethod
    def plan(cls, t0_ns: int, offset_rad: float, velocity_offset_rad_s: float, acceleration_offset_rad_s2: float,
             limits: CatchUpLimits, dt_ns: int) -> CatchUp:
        """The shortest bounded segment removing the offset ``e0, e0', e0''`` (see the class docstring)."""
        limits.validate()
        e0, v0, a0 = float(offset_rad), float(velocity_offset_rad_s), float(acceleration_offset_rad_s2)
        vmax, amax = limits.velocity_rad_s, limits.acceleration_rad_s2
        # Rest-to-rest quintic peaks: |e'| = 1.875 |e0| / T, |e''| = 5.7735 |e0| / T^2.
        T = max(dt_ns / NS_PER_S, 1.875 * abs(e0) / vmax, math.sqrt(5.7735 * abs(e0) / amax),
                abs(v0) / amax)
        s = np.linspace(0.0, 1.0, _PLAN_GRID)
        for _ in range(_PLAN_MAX_ROUNDS):
            c = _quintic(e0, v0, a0, T)
            x = s * T
            vel = c[1] + x * (2.0 * c[2] + x * (3.0 * c[3] + x * (4.0 * c[4] + x * 5.0 * c[5])))
            acc = 2.0 * c[2] + x * (6.0 * c[3] + x * (12.0 * c[4] + x * 20.0 * c[5]))
            if np.abs(vel).max() <= vmax * (1.0 + 1e-9) + abs(v0) and np.abs(acc).max() <= amax * (1.0 + 1e-9) + abs(a0):
                break
            T *= _PLAN_GROWTH
        duration_ns = max(dt_ns, int(math.ceil(T * NS_PER_S / dt_ns)) * dt_ns)
        return cls(t0_ns, _quintic(e0, v0, a0, duration_ns / NS_PER_S), duration_ns)

    def offsets(self, t_ns: np.ndarray) -> np.ndarray:
        """``e(t - t0)`` at absolute times ``t_ns`` (0 outside ``[t0, t0 + T]``)."""
        s = (np.asarray(t_ns, dtype=np.int64) - self.t0_ns) * (1.0 / NS_PER_S)
        c = self.coefficients
        e = ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s + c[0]
        e[(s < 0.0) | (s > self.duration_ns / NS_PER_S)] = 0.0
        return e


@dataclass
class LoopStep:
    """The answer to one state.

    Attributes
    ----------
    u_nm : float
        The command.
    repeat : bool
        The stamp was the last one's: ``u_nm`` is the held command and nothing else ran.
    result : GPCStep or None
        The controller's step (``None`` for a repeat).
    reference_rad : float
        The tracked reference ``y_r(t + N1 dt)`` (with the catch-up offset, if any).
    error_rad : float
        ``y_r(t) - y(t)`` of the tracked reference.
    reset : str or None
        Why the histories restarted at this state (one line for the log), else ``None``.
    catch_up : CatchUp or None
        The catch-up segment planned at this state, else ``None``.
    catching_up : bool
        A catch-up segment shapes this step's reference window.
    """

    u_nm: float
    repeat: bool
    result: GPCStep | None
    reference_rad: float
    error_rad: float
    reset: str | None = None
    catch_up: CatchUp | None = None
    catching_up: bool = False


class JointLoop:
    """The per-state controller core shared by ``gpc_node`` and the offline engine (module docstring).

    Parameters
    ----------
    config : GPCConfig
        Validated on construction.
    dt_ns : int
        The controller's sample time, ns (the ``dt`` parameter); the reference is sampled on it.
    reset_jump_rad : float
        The reset detector's bound on a one-step change of the position increment, rad.
    catchup : CatchUpLimits
        Bounds of the catch-up segments.
    """

    def __init__(self, config: GPCConfig, *, dt_ns: int, reset_jump_rad: float,
                 catchup: CatchUpLimits | None = None) -> None:
        if dt_ns <= 0:
            raise GPCConfigError(f"dt={dt_ns * 1e-9!r} s must be > 0")
        self.gpc = JointGPC(config)
        self.dt_ns = int(dt_ns)
        self.reset_jump_rad = float(reset_jump_rad)
        self.catchup_limits = catchup or CatchUpLimits()
        self.catchup_limits.validate()
        self._traj: ReferenceTrajectory | None = None
        self._column = 0
        self._new_reference = False
        self._pending: GPCConfig | None = None
        self._announced: bool | None = None
        self._catch: CatchUp | None = None
        self.last_stamp_ns = -1
        self.last_u_nm = float(config.u_init)
        self._last_y = 0.0
        self._last_dy = 0.0
        self.steps = 0
        self.repeats = 0
        self.resets = 0
        self.overridden = 0
        """States whose effort was not the previous command (the past input corrected to the applied one)."""
        self._overridden_run = 0
        self._override_planned = False
        self.catch_ups = 0
        self.fallbacks = 0

    @property
    def config(self) -> GPCConfig:
        """The configuration in force (a pending one applies at the next state)."""
        return self.gpc.config

    @property
    def has_reference(self) -> bool:
        return self._traj is not None

    @property
    def catch_up(self) -> CatchUp | None:
        """The catch-up segment in progress, if any."""
        return self._catch

    def set_reference(self, trajectory: ReferenceTrajectory, column: int) -> None:
        """Track column ``column`` of ``trajectory`` from the next state on (replacing any other)."""
        self._traj = trajectory
        self._column = int(column)
        self._new_reference = True

    def reconfigure(self, config: GPCConfig) -> None:
        """Apply ``config`` (validated) at the next new state, bumplessly (:meth:`JointGPC.reconfigure`)."""
        config.validate()
        self._pending = config

    def announce_reset(self, *, estimator: bool) -> None:
        """Treat the next new state as a reset the caller knows of (``estimator``: a restarted plant)."""
        self._announced = bool(estimator)

    def step(self, stamp_ns: int, y_rad: float, velocity_rad_s: float | None = None,
             effort_nm: float | None = None) -> LoopStep:
        """Answer the state ``(stamp_ns, y_rad, velocity_rad_s, effort_nm)`` (see the module docstring).

        ``velocity_rad_s`` starts a catch-up segment; ``effort_nm`` (the torque applied in the step
        that led to this state, ``JointState.effort``) is taken as the input at rest when a controller
        starts off its reference (a restarted controller taking over a held or braked joint), instead
        of ``u_init``, so that its first move is relative to the torque actually applied.

        Raises
        ------
        RuntimeError
            No reference trajectory yet (check :attr:`has_reference`).
        ValueError
            ``y_rad`` is not finite.
        """
        traj = self._traj
        if traj is None:
            raise RuntimeError("no reference trajectory")
        last = self.last_stamp_ns
        if stamp_ns == last:
            self.repeats += 1
            return LoopStep(self.last_u_nm, True, None, math.nan, math.nan)
        if not math.isfinite(y_rad):
            raise ValueError(f"y_rad={y_rad} is not finite")
        gpc = self.gpc
        if self._pending is not None:
            gpc.reconfigure(self._pending)
            self._pending = None
        cfg = gpc.config
        reset: str | None = None
        if self._announced is not None:
            estimator = self._announced
            self._announced = None
            gpc.reset(y_rad, cfg.u_init if estimator else self.last_u_nm, estimator=estimator)
            reset = "announced reset" + (" (estimate reset)" if estimator else "")
        elif last >= 0 and stamp_ns < last:
            gpc.reset(y_rad, cfg.u_init, estimator=True)
            reset = f"state stamp went back ({stamp_ns} < {last} ns): simulator restart, core and estimate reset"
        elif last >= 0 and stamp_ns - last > (MAX_MISSED_STEPS + 1) * self.dt_ns:
            gpc.reset(y_rad, self.last_u_nm)
            reset = (f"{(stamp_ns - last) // self.dt_ns - 1} states missed since {last} ns (> {MAX_MISSED_STEPS}): "
                     "histories restarted")
        elif last >= 0 and abs((y_rad - self._last_y) - self._last_dy) > self.reset_jump_rad:
            # A second difference this large is an acceleration no joint can have (a simulator reset
            # or a restarted arm at the same clock): restart the histories instead of learning it.
            gpc.reset(y_rad, self.last_u_nm)
            reset = (f"position jumped {y_rad - self._last_y:+.4g} rad in one step (second difference > "
                     f"reset_jump={self.reset_jump_rad:g} rad): simulator reset, histories restarted")
        override_restart = False
        if (reset is None and last >= 0 and stamp_ns - last == self.dt_ns and effort_nm is not None
                and math.isfinite(effort_nm) and effort_nm != self.last_u_nm):
            self.overridden += 1
            self._overridden_run += 1
            if self._overridden_run > MAX_OVERRIDDEN_STEPS:
                gpc.reset(y_rad, effort_nm)
                override_restart = True
            else:
                gpc.take_applied_input(effort_nm)
            self.last_u_nm = gpc.last_u_nm
        else:
            self._overridden_run = 0
            self._override_planned = False
        if reset is not None or last < 0 or override_restart:
            self._last_dy = 0.0
        else:
            self._last_dy = y_rad - self._last_y
        if reset is not None:
            self.resets += 1
        self._last_y = y_rad
        dt_ns = self.dt_ns
        N1, N2 = cfg.N1, cfg.N2
        yr = traj.sample_positions_shared(self._column, stamp_ns - dt_ns, dt_ns, N2 + 1)  # y_r(t + j dt), j = 0..N2
        planned: CatchUp | None = None
        if reset is not None or last < 0 or self._new_reference or override_restart:
            self._new_reference = False
            planned = self._plan(traj, stamp_ns, y_rad, velocity_rad_s, float(yr[0]))
            self._catch = planned
            if override_restart and planned is not None:
                if self._override_planned:
                    planned = None  # re-planned while still overridden: reported (and counted) once per episode
                self._override_planned = True
            if planned is not None:
                self.catch_ups += 1
            if planned is not None and last < 0 and effort_nm is not None and math.isfinite(effort_nm):
                gpc.reset(y_rad, effort_nm)
        catch = self._catch
        if catch is not None:
            if stamp_ns >= catch.end_ns:
                self._catch = catch = None
            else:
                yr = yr + catch.offsets(stamp_ns + dt_ns * np.arange(N2 + 1, dtype=np.int64))
        res = gpc.step(y_rad, yr[1:])
        u = res.u_nm
        self.last_u_nm = u
        self.last_stamp_ns = stamp_ns
        self.steps += 1
        if res.fallback:
            self.fallbacks += 1
        return LoopStep(u, False, res, float(yr[N1]), float(yr[0]) - y_rad, reset, planned, catch is not None)

    def _plan(self, traj: ReferenceTrajectory, stamp_ns: int, y: float, v: float | None, r0: float) -> CatchUp | None:
        gap = y - r0
        lim = self.catchup_limits
        if abs(gap) <= lim.threshold_rad:
            return None
        _p, rv, ra = traj.state_at_ns(stamp_ns)
        v0 = v if v is not None and math.isfinite(v) else 0.0
        return CatchUp.plan(stamp_ns, gap, v0 - float(rv[self._column]), -float(ra[self._column]), lim, self.dt_ns)
