"""The drive's safety layer and brake: a joint beyond its limits stops the whole arm.

No rclpy. Used by the node (through :class:`puma_sim.stepping.SimStepper`) and by the offline engine,
so the two stop the arm at the same step with the same torques.

Brake (:class:`Brake`)
    A joint-space PD holding a target position, plus gravity compensation,

        tau_j = g_j(q) + Kp_j (q_target_j - q_j) - Kd_j qd_j,   clipped at +-tau_max_j,

    with ``Kp_j = wn^2 m_j`` and ``Kd_j = 2 zeta wn m_j`` (``wn = 20 rad/s``, ``zeta = 1``) where
    ``m_j = 1 / (M^-1)_jj`` at the initial pose is the smallest effective inertia of joint j (all other
    joints free), so the discrete loop stays well damped at any dt <= 10 ms. Critically damped: from
    speed ``qd_b`` the joint moves at most ``|qd_b| / (e wn)`` (< 0.02 rad per rad/s) past the target
    before it settles on it, as long as the brake torque stays below ``tau_max``.

Safety stop (:class:`SafetyLayer`)
    After every step the true state is checked against ``robot.limits`` of the robot file (the one
    definition): a position outside ``[position_min_rad, position_max_rad]`` or a speed above
    ``velocity_max_rad_s`` trips the layer. From the next step on every joint is braked (a category-1
    stop of IEC 60204-1: a controlled stop, then held) to the position it had when the layer tripped,
    clipped into its position limits, and the commands are no longer applied. The trip is kept for the
    rest of the run (the run is invalid); :meth:`SafetyLayer.release` (a simulator reset) only ends
    the stop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from puma_sim.dynamics import ArmSimulator

BRAKE_NATURAL_FREQUENCY_RAD_S = 20.0
BRAKE_DAMPING_RATIO = 1.0


class Brake:
    """The PD + gravity brake of one simulator (module docstring), gains from its initial pose."""

    def __init__(self, sim: ArmSimulator) -> None:
        dyn = sim.dynamics
        m_eff = 1.0 / np.diag(np.linalg.inv(sim.mass_matrix(sim.q_rad)))
        wn, zeta = BRAKE_NATURAL_FREQUENCY_RAD_S, BRAKE_DAMPING_RATIO
        self.kp_nm_rad = wn * wn * m_eff
        self.kd_nm_s_rad = 2.0 * zeta * wn * m_eff
        self.tau_max_nm = np.asarray(dyn.robot.tau_max_nm, dtype=float).copy()

    def apply(self, sim: ArmSimulator, tau_nm: np.ndarray, joints: Sequence[int], targets_rad: np.ndarray) -> None:
        """Write the brake torque of ``joints`` (indices) holding ``targets_rad[j]`` into ``tau_nm``."""
        q, qd = sim.q_rad, sim.qd_rad
        g = sim.gravity_torque(q)
        for i in joints:
            t = g[i] + self.kp_nm_rad[i] * (targets_rad[i] - q[i]) - self.kd_nm_s_rad[i] * qd[i]
            tau_nm[i] = min(max(t, -self.tau_max_nm[i]), self.tau_max_nm[i])


@dataclass(frozen=True)
class SafetyTrip:
    """Why and when the safety layer stopped the arm."""

    t_s: float
    step: int
    joints: tuple[str, ...]
    detail: str

    @property
    def reason(self) -> str:
        """``"the arm was stopped at t = 1.27 s: joint3 velocity 4.1 rad/s > 2.0"``."""
        return f"the arm was stopped at t = {self.t_s:.3f} s: {self.detail}"


class SafetyLayer:
    """Checks the state after each step against the robot's limits and stops the arm once beyond them.

    Parameters
    ----------
    sim : ArmSimulator
        The simulator it guards (its robot's limits, its state).
    brake : Brake, optional
        The brake to stop with (default: a new :class:`Brake` of ``sim``).
    """

    def __init__(self, sim: ArmSimulator, brake: Brake | None = None) -> None:
        robot = sim.dynamics.robot
        self.joint_names = tuple(robot.joint_names)
        self.q_min_rad = np.asarray(robot.q_min_rad, dtype=float).copy()
        self.q_max_rad = np.asarray(robot.q_max_rad, dtype=float).copy()
        self.qd_max_rad_s = np.asarray(robot.qd_max_rad_s, dtype=float).copy()
        self.brake = brake if brake is not None else Brake(sim)
        self.trip: SafetyTrip | None = None
        self.stopping = False
        self._target = np.zeros(len(self.joint_names))
        self._all = list(range(len(self.joint_names)))
        self._tau = np.zeros(len(self.joint_names))

    @property
    def tripped(self) -> bool:
        """Whether the layer has tripped in this run (it stays so)."""
        return self.trip is not None

    def step(self, sim: ArmSimulator, tau_cmd_nm: np.ndarray) -> np.ndarray:
        """Step ``sim`` once with ``tau_cmd_nm``, or with the brake while stopping; then check the state.

        Returns the applied torque (:meth:`ArmSimulator.step`). Until the layer trips this is exactly
        ``sim.step(tau_cmd_nm)``.
        """
        if self.stopping:
            self.brake.apply(sim, self._tau, self._all, self._target)
            tau_cmd_nm = self._tau
        applied = sim.step(tau_cmd_nm)
        if self.trip is None and sim.beyond_limits:
            self.check(sim)
        return applied

    def check(self, sim: ArmSimulator) -> SafetyTrip | None:
        """Trip (and start stopping) if the current state is beyond a limit; returns the new trip."""
        q, qd = sim.q_rad, sim.qd_rad
        low, high = q < self.q_min_rad, q > self.q_max_rad
        fast = np.abs(qd) > self.qd_max_rad_s
        bad = low | high | fast
        if not bad.any():
            return None
        parts = []
        for i in np.flatnonzero(bad):
            name = self.joint_names[i]
            if fast[i]:
                sign = "> " if qd[i] > 0 else "< -"
                parts.append(f"{name} velocity {qd[i]:.4g} rad/s {sign}{self.qd_max_rad_s[i]:g}")
            if low[i]:
                parts.append(f"{name} position {q[i]:.5g} rad < {self.q_min_rad[i]:.5g}")
            if high[i]:
                parts.append(f"{name} position {q[i]:.5g} rad > {self.q_max_rad[i]:.5g}")
        self.trip = SafetyTrip(t_s=sim.t_ns * 1e-9, step=sim.step_index,
                               joints=tuple(self.joint_names[i] for i in np.flatnonzero(bad)), detail=", ".join(parts))
        self._target = np.clip(q, self.q_min_rad, self.q_max_rad)
        self.stopping = True
        return self.trip

    def release(self) -> None:
        """End the stop (after a simulator reset); the trip itself is kept."""
        self.stopping = False
