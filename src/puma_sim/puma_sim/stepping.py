"""Who decides when the simulator steps, and with which torque: lockstep, realtime, command timeouts.

No rclpy: :class:`SimStepper` takes wall times as arguments, so that the node only wires topics and
timers to it and the policy can be tested without ROS.

Lockstep
    State k is published and becomes *pending*. Each joint in ``controlled`` answers it with an effort
    command stamped with the stamp of state k. When every *active* controlled joint has answered, the
    torques are applied, the simulator steps and state k+1 becomes pending.

Realtime
    State 0 is published at wall time ``t0``; the step leaving state k is due at ``t0 + (k + 1) dt``
    (:meth:`SimStepper.realtime_steps_due`). Each joint's latest command is applied (zero-order hold).
    At each step, per controlled joint, a command that answers an older state than the one being left
    is *late* (the held command is applied again) and a joint with no command yet is *missing*; a step
    whose command set is incomplete is a *deadline miss*. A step executed more than one ``dt`` after
    its deadline is an *overrun*, and a deadline miss too (the loop itself missed the rate, whatever
    the commands did); the loop then catches up (the steps owed are taken at once), so that
    simulated time keeps tracking wall time instead of stretching.

Latency (both modes)
    For every state, the wall time from its publication (:meth:`SimStepper.state_published`) to the
    arrival of the last command, among the controlled joints active then, that answers it; kept in a
    :class:`puma_sim.run_health.LatencyHistogram` (p50, p99, max).

Safety and verdict
    Every step goes through :class:`puma_sim.safety.SafetyLayer`: once a joint is beyond a position
    limit or ``velocity_max``, the whole arm is braked. :meth:`SimStepper.verdict` judges the run
    (:func:`puma_sim.run_health.judge_run`); time a controlled joint spent timed out (held or braked)
    or, in realtime, without any command, counts as *uncontrolled* (time during a safety stop does not:
    the stop is its own reason).

Command timeout (safe policy)
    A controlled joint that has answered before but not the pending state (lockstep), or sent no command
    (realtime), within ``command_timeout_s`` of wall time is *timed out*: it is no longer waited for. For
    ``hold_steps`` steps its last command is held, then it is *braked* by :class:`puma_sim.safety.Brake`
    (a PD plus gravity compensation) at the position where the fault began. A valid command for the joint
    re-adopts it. In lockstep that is a command for any state published since the fault began (a
    restarted controller, or one that lagged while the others went on): the joint is waited for again
    from the pending state on; the command itself is applied only if it answers one of the last
    ``READOPT_WINDOW_STEPS`` states, else the joint keeps the torque last applied until it answers.

    Run-away bound: after the fault the joint moves at most ``|qd_f| T_h + a_h T_h^2 / 2`` during the hold
    (``T_h = hold_steps dt``, ``a_h`` its acceleration under the held torque), then the critically damped
    brake adds at most ``|qd_b| / (e wn)`` (< 0.02 rad per rad/s of speed ``qd_b`` at brake start) plus the
    offset caused by the other joints' coupling torques. For the paper's moves (below 0.1 rad/s) this keeps
    the joint within a few milliradians of where the fault began; ``tests/test_puma_sim_node.py`` holds a
    moving joint (0.67 rad/s at the fault) to this bound.

Joints not in ``controlled`` are held by the same brake at their initial position until a command for
them arrives; then their latest command is applied (zero-order hold).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from gpc_msgs_py.contract import SimDiag
from puma_sim.dynamics import ArmSimulator
from puma_sim.run_health import LatencyHistogram, RunLimits, Verdict, judge_run
from puma_sim.safety import BRAKE_DAMPING_RATIO, BRAKE_NATURAL_FREQUENCY_RAD_S, Brake, SafetyLayer  # noqa: F401

READOPT_WINDOW_STEPS = 10
LATENCY_RING_STATES = 1024
"""States whose publication times are kept for the latency (a later answer is not sampled)."""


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
    uncontrolled_steps: int = 0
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
    limits : RunLimits, optional
        The verdict's limits (default :class:`RunLimits()`).
    """

    def __init__(self, sim: ArmSimulator, *, joint_names: Sequence[str], controlled: Sequence[str], total_steps: int,
                 lockstep: bool = True, command_timeout_s: float = 0.5, hold_steps: int = 20,
                 limits: RunLimits | None = None) -> None:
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
        self.brake = Brake(sim)
        self.safety = SafetyLayer(sim, self.brake)
        self.limits = limits or RunLimits()
        self._q_hold = sim.q_rad
        self._targets = sim.q_rad
        self.deadline_misses = 0
        self.overruns = 0
        self.latency = LatencyHistogram()
        self._ring_stamp = [-1] * LATENCY_RING_STATES
        self._ring_pub_s = [0.0] * LATENCY_RING_STATES
        self._ring_wait = [0] * LATENCY_RING_STATES
        self.first_step_wall_s: float | None = None
        self.last_step_wall_s: float | None = None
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

    def realtime_steps_due(self, now_s: float) -> int:
        """Realtime: the steps whose deadline ``t0 + (k + 1) dt`` has passed at ``now_s`` and not yet taken.

        More than one after an overrun (the catch-up); never more than the steps left. Zero in lockstep
        and before the start.
        """
        if self.lockstep or not self.started or self.finished:
            return 0
        due = int((now_s - self.started_at_s) / self.sim.dt_s + 1e-9) - self.sim.step_index
        if self.total_steps > 0:
            due = min(due, self.total_steps - self.sim.step_index)
        return max(0, due)

    def state_published(self, now_s: float) -> None:
        """Note that the pending state went out at ``now_s`` (its first publication; repeats are ignored)."""
        stamp = self.sim.t_ns
        slot = self.sim.step_index % LATENCY_RING_STATES
        if self._ring_stamp[slot] == stamp:
            return
        wait = 0
        for i in self._ctrl_idx:
            if not self.joints[i].timed_out:
                wait |= 1 << i
        self._ring_stamp[slot], self._ring_pub_s[slot], self._ring_wait[slot] = stamp, now_s, wait

    def _answered(self, i: int, stamp_ns: int, now_s: float) -> None:
        slot = (stamp_ns // self.sim.dt_ns) % LATENCY_RING_STATES
        if self._ring_stamp[slot] != stamp_ns:
            return
        wait = self._ring_wait[slot]
        bit = 1 << i
        if wait & bit:
            wait &= ~bit
            self._ring_wait[slot] = wait
            if wait == 0:
                self.latency.add((now_s - self._ring_pub_s[slot]) * 1e6)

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
        self.safety.release()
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
                self._answered(i, stamp_ns, now_s)
            return OfferResult(None, events=events)
        # Realtime: latest command wins, whatever state it answers (counted at the step).
        if stamp_ns > self.sim.t_ns:
            return OfferResult("unknown_stamp", f"stamp {stamp_ns} ns is ahead of the simulation ({self.sim.t_ns} ns)")
        for n, tau in zip(names, effort_nm):
            js = self.joints[self.index[n]]
            if stamp_ns < js.last_stamp_ns:
                return OfferResult("stale_stamp", f"stamp {stamp_ns} ns for {n} is older than its last command ({js.last_stamp_ns} ns)")
        for n, tau in zip(names, effort_nm):
            i = self.index[n]
            js = self.joints[i]
            js.tau_nm, js.has_command, js.last_stamp_ns, js.last_wall_s = float(tau), True, stamp_ns, now_s
            js.brake = False if n not in self.controlled else js.brake
            if js.timed_out:
                events.append(self._readopt(n, js, answered=True))
            self._answered(i, stamp_ns, now_s)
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
            targets = self._targets
            for i in braking:
                js = self.joints[i]
                targets[i] = js.fault_q_rad if js.timed_out else self._q_hold[i]
            self.brake.apply(self.sim, tau, braking, targets)
        return tau

    def advance(self, now_s: float) -> np.ndarray:
        """Apply :meth:`torque` through the safety layer, step once, and make the next state pending.

        ``now_s`` is the wall time the step is executed at; in realtime it is checked against the
        step's deadline (module docstring).
        """
        if not self.lockstep:
            stamp = self.sim.t_ns
            dt = self.sim.dt_s
            overrun = now_s - (self.started_at_s + (self.sim.step_index + 1) * dt) > dt + 1e-9
            if overrun:
                self.overruns += 1
            complete = not overrun
            for i in self._ctrl_idx:
                js = self.joints[i]
                if not js.has_command:
                    js.missing += 1
                    complete = False
                elif js.last_stamp_ns != stamp:
                    complete = False
                    if not js.timed_out:
                        js.late += 1
            if not complete:
                self.deadline_misses += 1
        if not self.safety.stopping:
            for i in self._ctrl_idx:
                js = self.joints[i]
                if js.timed_out or not js.has_command:
                    js.uncontrolled_steps += 1
        applied = self.safety.step(self.sim, self.torque())
        if self.first_step_wall_s is None:
            self.first_step_wall_s = now_s
        self.last_step_wall_s = now_s
        self.begin(now_s)
        return applied

    @property
    def late_commands(self) -> int:
        """Steps, summed over the controlled joints, that applied a command answering an older state."""
        return sum(self.joints[i].late for i in self._ctrl_idx)

    @property
    def stepping_wall_s(self) -> float:
        """Wall time from the publication of state 0 to the last step (0 before the first step).

        ``steps * dt / stepping_wall_s`` is the real-time factor.
        """
        if not self.started or self.last_step_wall_s is None:
            return 0.0
        return self.last_step_wall_s - self.started_at_s

    def uncontrolled_s(self) -> dict[str, float]:
        """Per controlled joint, the simulated time it spent without control (module docstring)."""
        dt = self.sim.dt_s
        return {self.joint_names[i]: self.joints[i].uncontrolled_steps * dt for i in self._ctrl_idx}

    def verdict(self) -> Verdict:
        """The run's verdict so far (:func:`puma_sim.run_health.judge_run`)."""
        return judge_run(limits=self.limits, lockstep=self.lockstep, steps=self.sim.step_index,
                         total_steps=self.total_steps, deadline_misses=self.deadline_misses,
                         uncontrolled_s=self.uncontrolled_s(), safety_trip=self.safety.trip,
                         controlled=self.controlled)

    def counts(self) -> dict[str, dict[str, int]]:
        """Per-joint counters: timeouts, late and missing commands."""
        return {
            "timeouts": {n: js.timeouts for n, js in zip(self.joint_names, self.joints)},
            "late": {n: js.late for n, js in zip(self.joint_names, self.joints)},
            "missing": {n: js.missing for n, js in zip(self.joint_names, self.joints)},
        }

    def diagnostics(self) -> list[tuple[str, str]]:
        """The simulator core's part of the main ``/diagnostics`` status, as :class:`SimDiag` key/values."""
        sim = self.sim
        verdict = self.verdict()
        trip = self.safety.trip
        lat = self.latency
        timed_out = self.timed_out
        values: list[tuple[str, object]] = [
            (SimDiag.STEPS, sim.step_index), (SimDiag.TOTAL_STEPS, self.total_steps),
            (SimDiag.STATE_STAMP_NS, sim.t_ns), (SimDiag.STEPPING, "lockstep" if self.lockstep else "realtime"),
            (SimDiag.STARTED, int(self.started)), (SimDiag.FINISHED, int(self.finished)),
            (SimDiag.STEPPING_WALL_S, f"{self.stepping_wall_s:.6f}"),
            (SimDiag.DEADLINE_MISSES, self.deadline_misses), (SimDiag.LATE_COMMANDS, self.late_commands),
            (SimDiag.OVERRUNS, self.overruns), (SimDiag.LATENCY_SAMPLES, lat.count),
            (SimDiag.LATENCY_P50_US, f"{lat.percentile(50):.1f}"), (SimDiag.LATENCY_P99_US, f"{lat.percentile(99):.1f}"),
            (SimDiag.LATENCY_MAX_US, f"{lat.max_us if lat.count else float('nan'):.1f}"),
            (SimDiag.SAFETY_TRIPPED, int(trip is not None)), (SimDiag.SAFETY_REASON, trip.reason if trip else ""),
            (SimDiag.SAFETY_TIME_S, f"{trip.t_s:.6f}" if trip else ""),
            (SimDiag.VALID, int(verdict.valid)), (SimDiag.INVALID_REASONS, verdict.text()),
            (SimDiag.TIMED_OUT, ",".join(timed_out)),
            (SimDiag.BRAKING, ",".join(j for j in timed_out if self.joints[self.index[j]].brake)),
        ]
        dt = sim.dt_s
        for i, j in enumerate(self.joint_names):
            js = self.joints[i]
            values += [
                (SimDiag.per_joint(SimDiag.TIMEOUTS, j), js.timeouts),
                (SimDiag.per_joint(SimDiag.SATURATION, j), int(sim.saturation_counts[i])),
                (SimDiag.per_joint(SimDiag.VELOCITY_LIMIT, j), int(sim.velocity_limit_counts[i])),
                (SimDiag.per_joint(SimDiag.LATE, j), js.late), (SimDiag.per_joint(SimDiag.MISSING, j), js.missing),
                (SimDiag.per_joint(SimDiag.UNCONTROLLED_S, j), f"{js.uncontrolled_steps * dt:.6f}"),
            ]
        return [(k, str(v)) for k, v in values]
