"""Who decides when the simulator steps, and with which torque: lockstep, realtime, command timeouts.

No rclpy: :class:`SimStepper` takes wall times as arguments, so that the node only wires topics and
timers to it and the policy can be tested without ROS.

Lockstep
    State k is published and becomes *pending*. Each joint in ``controlled`` answers it with an effort
    command stamped with the stamp of state k. When every *active* controlled joint has answered, the
    torques are applied, the simulator steps and state k+1 becomes pending.

Realtime
    The node steps on a wall-clock timer; each joint's latest command is held (zero-order hold). A command
    that answers an older state than the one being left counts as *late*; a joint with no command yet
    counts as *missing*.

Command timeout (safe policy)
    A controlled joint that has answered before but not the pending state (lockstep), or sent no command
    (realtime), within ``command_timeout_s`` of wall time is *timed out*: it is no longer waited for. For
    ``hold_steps`` steps its last command is held, then it is *braked*: a joint-space PD holding the
    position where the fault began, plus gravity compensation,

        tau_j = g_j(q) + Kp_j (q_fault_j - q_j) - Kd_j qd_j,   clipped at +-tau_max_j,

    with ``Kp_j = wn^2 m_j`` and ``Kd_j = 2 zeta wn m_j`` (``wn = 20 rad/s``, ``zeta = 1``) where
    ``m_j = 1 / (M^-1)_jj`` at the initial pose is the smallest effective inertia of joint j (all other
    joints free), so the discrete loop stays well damped at any dt <= 10 ms. A valid command for the joint
    re-adopts it. In lockstep that is a command for any state published since the fault began (a
    restarted controller, or one that lagged while the others went on): the joint is waited for again
    from the pending state on; the command itself is applied only if it answers one of the last
    ``READOPT_WINDOW_STEPS`` states, else the joint keeps the torque last applied until it answers.

    Run-away bound: after the fault the joint moves at most ``|qd_f| T_h + a_h T_h^2 / 2`` during the hold
    (``T_h = hold_steps dt``, ``a_h`` its acceleration under the held torque), then the critically damped
    brake adds at most ``|qd_b| / (e wn)`` (< 0.02 rad per rad/s of speed ``qd_b`` at brake start) plus the
    offset caused by the other joints' coupling torques. For the paper's moves (below 0.1 rad/s) this keeps
    the joint within a few milliradians of where the fault began; ``tests/test_puma_sim_node.py`` checks
    < 0.05 rad.

Joints not in ``controlled`` are held by the same brake at their initial position until a command for
them arrives; then their latest command is applied (zero-order hold).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from puma_sim.dynamics import ArmSimulator

READOPT_WINDOW_STEPS = 10
BRAKE_NATURAL_FREQUENCY_RAD_S = 20.0
BRAKE_DAMPING_RATIO = 1.0


@dataclass
class TimeoutEvent:
    """A timeout starting (``started=True``) or ending for one joint, at simulator step ``step``."""

    joint: str
    started: bool
    step: int
    detail: str


@dataclass
class _JointState:
    tau_nm: float = 0.0
    has_command: bool = False
    last_stamp_ns: int = -1
    last_wall_s: float = -math.inf
    answered: bool = False
    timed_out: bool = False
    fault_step: int = 0
    fault_stamp_ns: int = 0
    fault_q_rad: float = 0.0
    timeouts: int = 0
    late: int = 0
    missing: int = 0
    brake: bool = False


@dataclass
class OfferResult:
    """Outcome of :meth:`SimStepper.offer`: ``kind`` is ``None`` when accepted, else the reject kind."""

    kind: str | None
    detail: str = ""
    events: list[TimeoutEvent] = field(default_factory=list)


class SimStepper:
    """Lockstep/realtime bookkeeping and the timeout policy around one :class:`ArmSimulator`.

    Parameters
    ----------
    sim : ArmSimulator
        The simulator; its ``step_index`` is the index of the current (pending) state.
    joint_names : sequence of str
        All joints, in simulator order.
    controlled : sequence of str
        Joints whose commands are waited for (lockstep) or watched (realtime).
    total_steps : int
        Steps to run (0 = unlimited); :attr:`finished` becomes true after that many.
    lockstep : bool
        Lockstep (True) or realtime (False) rules.
    command_timeout_s, hold_steps : float, int
        Timeout policy, see the module docstring.
    """

    def __init__(self, sim: ArmSimulator, *, joint_names: Sequence[str], controlled: Sequence[str], total_steps: int,
                 lockstep: bool = True, command_timeout_s: float = 0.5, hold_steps: int = 20) -> None:
        self.sim = sim
        self.joint_names = tuple(joint_names)
        self.index = {n: i for i, n in enumerate(self.joint_names)}
        unknown = [j for j in controlled if j not in self.index]
        if unknown:
            raise ValueError(f"controlled joints {unknown} are not among {list(self.joint_names)}")
        self.controlled = tuple(j for j in self.joint_names if j in set(controlled))
        self._ctrl_idx = [self.index[j] for j in self.controlled]
        self.total_steps = int(total_steps)
        self.lockstep = bool(lockstep)
        self.command_timeout_s = float(command_timeout_s)
        self.hold_steps = int(hold_steps)
        self.joints = [_JointState() for _ in self.joint_names]
        self._tau = np.zeros(len(self.joint_names))
        dyn = sim.dynamics
        m_eff = 1.0 / np.diag(np.linalg.inv(dyn.mass_matrix(sim.q_rad)))
        wn, zeta = BRAKE_NATURAL_FREQUENCY_RAD_S, BRAKE_DAMPING_RATIO
        self.kp = wn * wn * m_eff
        self.kd = 2.0 * zeta * wn * m_eff
        self._tau_max = np.asarray(dyn.robot.tau_max_nm, dtype=float)
        self._q_hold = sim.q_rad
        self._waiting = 0
        self._free_run_origin: tuple[float, int] | None = None
        self.pending_since_s = 0.0
        self.started_at_s = 0.0
        self.started = False

    # ----------------------------------------------------------------------------------------------
    @property
    def step_index(self) -> int:
        return self.sim.step_index

    @property
    def pending_stamp_ns(self) -> int:
        return self.sim.t_ns

    @property
    def finished(self) -> bool:
        return self.total_steps > 0 and self.sim.step_index >= self.total_steps

    @property
    def active(self) -> list[str]:
        """Controlled joints that are waited for (not timed out)."""
        return [j for j in self.controlled if not self.joints[self.index[j]].timed_out]

    @property
    def timed_out(self) -> list[str]:
        return [j for j in self.controlled if self.joints[self.index[j]].timed_out]

    def ready(self) -> bool:
        """True when every active controlled joint has answered the pending state (lockstep)."""
        return self._waiting == 0

    def steps_due(self, now_s: float) -> int:
        """Lockstep: how many steps to take at wall time ``now_s`` without waiting for a command.

        One when every active joint has answered the pending state but nobody else will complete the
        set (a joint just timed out after the others had answered): the usual lockstep step. Only when
        no controlled joint is active at all (every one timed out) does the simulation run at wall-clock
        pace: the steps wall time owes since that began. Zero otherwise, and always in realtime, where
        the node's timer steps.
        """
        if not self.lockstep or not self.started or self.finished or not self.ready():
            self._free_run_origin = None
            return 0
        if self.active:
            self._free_run_origin = None
            return 1
        if self._free_run_origin is None:
            self._free_run_origin = (now_s, self.sim.step_index)
        t0_s, k0 = self._free_run_origin
        return max(0, k0 + int((now_s - t0_s) / self.sim.dt_s + 1e-9) - self.sim.step_index)

    def begin(self, now_s: float) -> None:
        """Mark the current state as published (pending) at wall time ``now_s``."""
        if not self.started:
            self.started, self.started_at_s = True, now_s
        self.pending_since_s = now_s
        waiting = 0
        for i in self._ctrl_idx:
            js = self.joints[i]
            js.answered = False
            if not js.timed_out:
                waiting += 1
        self._waiting = waiting

    def reset(self, now_s: float) -> None:
        """After a simulator reset: forget answers and timeouts, hold positions are the new initial state."""
        for js in self.joints:
            js.timed_out = js.brake = False
            js.has_command = False
            js.tau_nm = 0.0
        self._q_hold = self.sim.q_rad
        self.begin(now_s)

    # ----------------------------------------------------------------------------------------------
    def offer(self, names: Sequence[str], effort_nm: Sequence[float], stamp_ns: int, now_s: float) -> OfferResult:
        """Take one validated effort command; returns the reject kind, if any, and timeout events."""
        events: list[TimeoutEvent] = []
        if self.lockstep:
            pending = self.sim.t_ns
            if stamp_ns != pending:
                dt_ns = self.sim.dt_ns
                behind = (pending - stamp_ns) // dt_ns if stamp_ns % dt_ns == 0 else -1
                if behind > 0:
                    recent = behind <= READOPT_WINDOW_STEPS
                    for n, tau in zip(names, effort_nm):
                        i = self.index[n]
                        js = self.joints[i]
                        if not js.timed_out or stamp_ns < js.fault_stamp_ns:
                            continue
                        # A command for an older state is proof of life, not a torque to apply: the
                        # joint is waited for again from the pending state on, and until it answers
                        # that, the torque it holds is the one last applied (its hold or brake).
                        js.tau_nm = float(tau) if recent else float(self._tau[i])
                        js.has_command, js.last_wall_s = True, now_s
                        events.append(self._readopt(n, js, answered=False))
                    if events:
                        return OfferResult(None, events=events)
                if stamp_ns < pending and stamp_ns >= 0:
                    return OfferResult("stale_stamp", f"stamp {stamp_ns} ns answers an old state; pending is {pending} ns")
                return OfferResult("unknown_stamp", f"stamp {stamp_ns} ns answers no published state; pending is {pending} ns")
            for n, tau in zip(names, effort_nm):
                i = self.index[n]
                js = self.joints[i]
                js.tau_nm, js.has_command, js.last_stamp_ns, js.last_wall_s = float(tau), True, stamp_ns, now_s
                js.brake = False if n not in self.controlled else js.brake
                if js.timed_out:
                    events.append(self._readopt(n, js, answered=True))
                elif n in self.controlled and not js.answered:
                    js.answered = True
                    self._waiting -= 1
            return OfferResult(None, events=events)
        # Realtime: latest command wins, whatever state it answers (counted at the step).
        if stamp_ns > self.sim.t_ns:
            return OfferResult("unknown_stamp", f"stamp {stamp_ns} ns is ahead of the simulation ({self.sim.t_ns} ns)")
        for n, tau in zip(names, effort_nm):
            js = self.joints[self.index[n]]
            if stamp_ns < js.last_stamp_ns:
                return OfferResult("stale_stamp", f"stamp {stamp_ns} ns for {n} is older than its last command ({js.last_stamp_ns} ns)")
        for n, tau in zip(names, effort_nm):
            js = self.joints[self.index[n]]
            js.tau_nm, js.has_command, js.last_stamp_ns, js.last_wall_s = float(tau), True, stamp_ns, now_s
            js.brake = False if n not in self.controlled else js.brake
            if js.timed_out:
                events.append(self._readopt(n, js, answered=True))
        return OfferResult(None, events=events)

    def _readopt(self, name: str, js: _JointState, *, answered: bool) -> TimeoutEvent:
        js.timed_out = False
        js.brake = False
        if self.lockstep:
            js.answered = answered
            if not answered:
                self._waiting += 1
        return TimeoutEvent(name, False, self.sim.step_index, f"{name}: commands again after the fault at step {js.fault_step}; re-adopted")

    def check_timeouts(self, now_s: float) -> list[TimeoutEvent]:
        """Start the timeout policy for controlled joints silent for ``command_timeout_s``; returns events."""
        if not self.started or self.finished:
            return []
        events = []
        for i in self._ctrl_idx:
            js = self.joints[i]
            if js.timed_out:
                continue
            if self.lockstep:
                # A joint that never answered is still starting: lockstep waits for its first command
                # (time stands still meanwhile), so a slow start never changes the result. The
                # launcher's start timeout covers a controller that never comes up.
                silent = (js.has_command and not js.answered
                          and now_s - self.pending_since_s > self.command_timeout_s)
            else:
                last = js.last_wall_s if js.has_command else self.started_at_s
                silent = now_s - last > self.command_timeout_s
            if silent:
                name = self.joint_names[i]
                js.timed_out = True
                js.timeouts += 1
                js.fault_step = self.sim.step_index
                js.fault_stamp_ns = self.sim.t_ns
                js.fault_q_rad = float(self.sim.q_rad[i])
                js.brake = self.hold_steps == 0 or not js.has_command
                if self.lockstep and not js.answered:
                    self._waiting -= 1
                events.append(TimeoutEvent(
                    name, True, js.fault_step,
                    f"{name}: no command for {self.command_timeout_s:g} s at step {js.fault_step}; holding the last "
                    f"command for {self.hold_steps} steps, then braking at q={js.fault_q_rad:.4f} rad"))
        return events

    # ----------------------------------------------------------------------------------------------
    def torque(self) -> np.ndarray:
        """The torque to apply for the step leaving the current state (commands, holds and brakes)."""
        tau = self._tau
        k = self.sim.step_index
        braking: list[int] = []
        for i, js in enumerate(self.joints):
            if js.timed_out:
                if not js.brake and k - js.fault_step >= self.hold_steps:
                    js.brake = True
                if js.brake:
                    braking.append(i)
                    continue
            elif not js.has_command:
                braking.append(i)
                continue
            tau[i] = js.tau_nm
        if braking:
            q, qd = self.sim.q_rad, self.sim.qd_rad
            g = self.sim.dynamics.gravity_torque(q)
            for i in braking:
                js = self.joints[i]
                target = js.fault_q_rad if js.timed_out else self._q_hold[i]
                t = g[i] + self.kp[i] * (target - q[i]) - self.kd[i] * qd[i]
                tau[i] = min(max(t, -self._tau_max[i]), self._tau_max[i])
        return tau

    def advance(self, now_s: float) -> np.ndarray:
        """Apply :meth:`torque`, step the simulator once, and make the next state pending."""
        if not self.lockstep:
            stamp = self.sim.t_ns
            for i in self._ctrl_idx:
                js = self.joints[i]
                if not js.has_command:
                    js.missing += 1
                elif js.last_stamp_ns != stamp:
                    js.late += 1
        applied = self.sim.step(self.torque())
        self.begin(now_s)
        return applied

    def counts(self) -> dict[str, dict[str, int]]:
        """Per-joint counters: timeouts, late and missing commands."""
        return {
            "timeouts": {n: js.timeouts for n, js in zip(self.joint_names, self.joints)},
            "late": {n: js.late for n, js in zip(self.joint_names, self.joints)},
            "missing": {n: js.missing for n, js in zip(self.joint_names, self.joints)},
        }
