"""Rigid-body dynamics of the arm (Pinocchio) and a fixed-step simulator of it.

No rclpy. The equation of motion is the seed paper's manipulator model (its Eq. (20)-(21), the
Lagrange-Euler form) extended by the drive train that the paper does not state:

    (M(q) + diag(G^2 Jm)) qdd + C(q, qd) qd + g(q) = tau - tau_f(qd)

with ``tau_f`` the joint-side friction of :meth:`ArmDynamics.friction_torque` (optional).
"""
from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from puma_sim import kernels
from puma_sim.parameters import INTEGRATORS
from puma_sim.robot import FLANGE_FRAME_NAME, RobotDescription, build_pinocchio_model, check_positions

if TYPE_CHECKING:
    from puma_sim.measurement import MeasurementModel



class ArmDynamics:
    """Mass matrix, gravity, friction, forward/inverse dynamics and kinematics of one arm.

    Parameters
    ----------
    robot : RobotDescription
        The arm (see :func:`puma_sim.robot.load_robot`): built from its DH table
        (:func:`~puma_sim.robot.build_pinocchio_model`), or from its URDF when ``robot.urdf`` is set
        (:func:`puma_sim.urdf.build_model_for_robot`).
    armature : bool
        Add the drive-train armature ``G^2 Jm`` to the mass-matrix diagonal.
    friction : bool
        Apply viscous plus smoothed Coulomb friction (:meth:`friction_torque`).
    coulomb_smoothing_rad_s : float
        Velocity scale ``eps`` of the Coulomb smoothing (> 0).
    lazy_model : bool
        Build the Pinocchio model (and import Pinocchio) on first use of :attr:`model` instead of now;
        a URDF arm's is always built now (that checks the URDF).
    """

    def __init__(self, robot: RobotDescription, *, armature: bool = True, friction: bool = False,
                 coulomb_smoothing_rad_s: float = 1e-2, lazy_model: bool = False) -> None:
        if not (math.isfinite(coulomb_smoothing_rad_s) and coulomb_smoothing_rad_s > 0.0):
            raise ValueError(f"coulomb_smoothing_rad_s={coulomb_smoothing_rad_s!r} must be > 0")
        self.robot = robot
        self.nq = robot.nq
        self.armature = bool(armature)
        self.friction = bool(friction)
        self.coulomb_smoothing_rad_s = float(coulomb_smoothing_rad_s)
        if robot.urdf or not lazy_model:
            _ = self.model
        self._viscous = np.asarray(robot.viscous_nm_s_rad, dtype=float)
        self._c_pos = np.asarray(robot.coulomb_pos_nm, dtype=float)
        self._c_neg = np.asarray(robot.coulomb_neg_nm, dtype=float)
        self._inv_eps = 1.0 / self.coulomb_smoothing_rad_s

    @functools.cached_property
    def model(self) -> Any:
        """The Pinocchio model (built now or, with ``lazy_model``, on first use: the compiled simulator of
        a DH-table arm does not need it)."""
        if self.robot.urdf:
            from puma_sim.urdf import build_model_for_robot

            return build_model_for_robot(self.robot, self.robot.urdf, armature=self.armature)
        return build_pinocchio_model(self.robot, armature=self.armature)

    @functools.cached_property
    def data(self) -> Any:
        """The Pinocchio data of :attr:`model`."""
        return self.model.createData()

    @functools.cached_property
    def flange_frame_id(self) -> int:
        """Index of the flange frame in :attr:`model`."""
        return int(self.model.getFrameId(FLANGE_FRAME_NAME))

    def mass_matrix(self, q_rad: Sequence[float]) -> np.ndarray:
        """Joint-space inertia ``M(q)`` (armature included if enabled), symmetric."""
        import pinocchio as pin

        m = pin.crba(self.model, self.data, np.asarray(q_rad, dtype=float))
        return np.triu(m) + np.triu(m, 1).T

    def gravity_torque(self, q_rad: Sequence[float]) -> np.ndarray:
        """Generalised gravity ``g(q) = dV/dq``: the torque that holds the arm still at ``q``."""
        import pinocchio as pin

        return pin.computeGeneralizedGravity(self.model, self.data, np.asarray(q_rad, dtype=float)).copy()

    def friction_torque(self, qd_rad_s: Sequence[float]) -> np.ndarray:
        """Joint-side friction torque that opposes motion (zeros if friction is off).

        ``tau_f = B qd + Tc+ max(s, 0) - Tc- min(s, 0)`` with ``s = tanh(qd / eps)``, ``B = G^2 B_m``,
        ``Tc+ = |G| Tc+ > 0`` and ``Tc- = |G| Tc- < 0``. This is RTB's Coulomb model (``Tc+`` for
        ``qd > 0``, ``Tc-`` for ``qd < 0``) made continuous: ``tau_f(0) = 0``, finite everywhere, and
        ``sign(tau_f) = sign(qd)``. Within ``|qd| < eps`` it acts as a stiff viscous term, a
        standard stand-in for stiction (no true stick phase).
        """
        qd = np.asarray(qd_rad_s, dtype=float)
        if not self.friction:
            return np.zeros(self.nq)
        s = np.tanh(qd * self._inv_eps)
        return self._viscous * qd + self._c_pos * np.maximum(s, 0.0) - self._c_neg * np.minimum(s, 0.0)

    def forward_dynamics(self, q_rad: Sequence[float], qd_rad_s: Sequence[float], tau_nm: Sequence[float]) -> np.ndarray:
        """Joint accelerations ``qdd`` for applied torque ``tau`` (ABA, friction subtracted)."""
        import pinocchio as pin

        q = np.asarray(q_rad, dtype=float)
        qd = np.asarray(qd_rad_s, dtype=float)
        tau = np.asarray(tau_nm, dtype=float)
        if self.friction:
            tau = tau - self.friction_torque(qd)
        return pin.aba(self.model, self.data, q, qd, tau).copy()

    def inverse_dynamics(self, q_rad: Sequence[float], qd_rad_s: Sequence[float], qdd_rad_s2: Sequence[float]) -> np.ndarray:
        """Torque that produces ``qdd`` at ``(q, qd)`` (RNEA, plus friction if enabled)."""
        import pinocchio as pin

        qd = np.asarray(qd_rad_s, dtype=float)
        tau = pin.rnea(self.model, self.data, np.asarray(q_rad, dtype=float), qd, np.asarray(qdd_rad_s2, dtype=float)).copy()
        if self.friction:
            tau += self.friction_torque(qd)
        return tau

    def flange_pose(self, q_rad: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Rotation (3x3) and position (m) of the flange (DH frame n, or the URDF's tip) in the base frame."""
        import pinocchio as pin

        pin.forwardKinematics(self.model, self.data, np.asarray(q_rad, dtype=float))
        pose = pin.updateFramePlacement(self.model, self.data, self.flange_frame_id)
        return pose.rotation.copy(), pose.translation.copy()

    def flange_pose_quaternion(self, q_rad: Sequence[float]) -> tuple[list[float], list[float]]:
        """Position (m) and orientation as a unit quaternion ``(x, y, z, w)`` of the flange in the base frame."""
        import pinocchio as pin

        rot, pos = self.flange_pose(q_rad)
        return pos.tolist(), pin.Quaternion(rot).coeffs().tolist()

    def flange_position(self, q_rad: Sequence[float]) -> np.ndarray:
        """Position (m) of the flange in the base frame."""
        return self.flange_pose(q_rad)[1]

    def potential_energy(self, q_rad: Sequence[float]) -> float:
        """Gravitational potential energy (J), zero at base height."""
        import pinocchio as pin

        return float(pin.computePotentialEnergy(self.model, self.data, np.asarray(q_rad, dtype=float)))

    def kinetic_energy(self, q_rad: Sequence[float], qd_rad_s: Sequence[float]) -> float:
        """Kinetic energy ``0.5 qd' M(q) qd`` (J), armature included if enabled."""
        qd = np.asarray(qd_rad_s, dtype=float)
        return float(0.5 * qd @ self.mass_matrix(q_rad) @ qd)


class ArmSimulator:
    """Fixed-step simulator of :class:`ArmDynamics` with torque saturation and an optional sensor model.

    Time is integer: ``t_ns = step_index * dt_ns``. ``semi_implicit_euler`` does
    ``qd += dt * qdd(q, qd, tau); q += dt * qd`` (symplectic, one ABA per step); ``rk4`` is the classic
    fourth-order Runge-Kutta with ``tau`` held over the step (four ABA calls).

    Two implementations of :meth:`step` sit behind this interface: the reference (Pinocchio's ``aba``
    and numpy, :meth:`_step_reference`) and the compiled one (:func:`puma_sim.kernels.sim_step`, the
    same equations in one numba call); they agree to rounding (``tests/test_sim_kernels.py``).

    Parameters
    ----------
    compiled : bool or None
        ``True``: the compiled step (raises :class:`puma_sim.kernels.UnsupportedModelError` for a
        model with other than 1-DOF revolute joints); ``False``: the reference; ``None`` (default):
        compiled when the model allows it.

    Attributes
    ----------
    compiled : bool
        Whether :meth:`step` runs the compiled kernel.
    saturation_counts : numpy.ndarray of int
        Per joint, the number of steps whose command exceeded ``tau_max`` and was saturated at it.
    saturated_last_step : bool
        Whether the last step saturated any joint's command (then ``last_saturated_command_nm``
        holds that command, as given).
    velocity_limit_counts : numpy.ndarray of int
        Per joint, the number of steps that ended above ``qd_max``. The plant itself does not clamp;
        :class:`puma_sim.safety.SafetyLayer` stops the arm at the first such step.
    beyond_limits : bool
        Whether the current state is beyond a position limit or ``qd_max`` (set by each step).
    last_tau_applied_nm : numpy.ndarray
        The (saturated) torque applied in the last step.
    """

    def __init__(self, dynamics: ArmDynamics, *, dt_s: float = 1e-3, q0_rad: Sequence[float],
                 qd0_rad: Sequence[float] | None = None, integrator: str = "semi_implicit_euler",
                 measurement: MeasurementModel | None = None, compiled: bool | None = None) -> None:
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 1.0):
            raise ValueError(f"dt_s={dt_s!r} must be in (0, 1] s")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator={integrator!r} must be one of {list(INTEGRATORS)}")
        self.dynamics = dynamics
        robot = dynamics.robot
        self.nq = robot.nq
        self.dt_ns = int(round(dt_s * 1e9))
        if self.dt_ns <= 0:
            raise ValueError(f"dt_s={dt_s!r} is below 1 ns")
        self.dt_s = self.dt_ns * 1e-9
        self.integrator = integrator
        self.measurement = measurement
        self._q0 = check_positions(robot, q0_rad, "q0_rad").copy()
        self._qd0 = np.zeros(self.nq) if qd0_rad is None else np.array(qd0_rad, dtype=float)
        if self._qd0.shape != (self.nq,) or not np.all(np.isfinite(self._qd0)):
            raise ValueError(f"qd0_rad={list(self._qd0)} must be {self.nq} finite values")
        self._tau_max = np.asarray(robot.tau_max_nm, dtype=float).copy()
        self._tau_min = -self._tau_max
        self._qd_max = np.asarray(robot.qd_max_rad_s, dtype=float).copy()
        self._q_min = np.asarray(robot.q_min_rad, dtype=float).copy()
        self._q_max = np.asarray(robot.q_max_rad, dtype=float).copy()
        self.beyond_limits = False
        self._friction = dynamics.friction
        self._tau = np.zeros(self.nq)
        self._tmp = np.zeros(self.nq)
        self._flags = np.zeros(self.nq, dtype=bool)
        self._euler = integrator == "semi_implicit_euler"
        self.step_index = 0
        self.saturated_last_step = False
        self.last_saturated_command_nm = np.zeros(self.nq)
        self._packed: np.ndarray | None = None
        if compiled is not False:
            try:
                chain = (kernels.chain_from_dh(robot, armature=dynamics.armature) if not robot.urdf
                         else kernels.chain_from_pinocchio(dynamics.model))
                self._packed = kernels.pack_chain(
                    chain, tau_max=self._tau_max, qd_max=self._qd_max, q_min=self._q_min, q_max=self._q_max,
                    viscous=dynamics._viscous, coulomb_pos=dynamics._c_pos, coulomb_neg=dynamics._c_neg,
                    inv_eps=dynamics._inv_eps, friction=self._friction, dt_s=self.dt_s, rk4=not self._euler)
            except kernels.UnsupportedModelError:
                if compiled:
                    raise
        self.compiled = self._packed is not None
        if self._packed is not None:
            self._q, self._qd = self._packed[kernels.R_Q], self._packed[kernels.R_QD]
            self.step = self._step_compiled  # type: ignore[method-assign]
            # Load (or compile) the kernels now, on a scratch copy, not at the first step of a run.
            kernels.sim_step(self._packed.copy(), np.zeros(self.nq), np.empty(self.nq))
            kernels.rnea(self._packed, self._q0, self._qd0, self._qd0, np.empty(self.nq))
        else:
            self._q, self._qd = np.zeros(self.nq), np.zeros(self.nq)
            self._saturation_counts = np.zeros(self.nq, dtype=np.int64)
            self._velocity_limit_counts = np.zeros(self.nq, dtype=np.int64)
        self.reset()

    @property
    def saturation_counts(self) -> np.ndarray:
        """Per joint, the steps whose command was saturated at ``tau_max`` (a copy)."""
        if self._packed is not None:
            return self._packed[kernels.R_SATURATIONS].astype(np.int64)
        return self._saturation_counts.copy()

    @property
    def velocity_limit_counts(self) -> np.ndarray:
        """Per joint, the steps that ended above ``qd_max`` (a copy)."""
        if self._packed is not None:
            return self._packed[kernels.R_VELOCITY_LIMITS].astype(np.int64)
        return self._velocity_limit_counts.copy()

    @property
    def t_ns(self) -> int:
        """Simulation time of the current state, ``step_index * dt_ns``."""
        return self.step_index * self.dt_ns

    @property
    def q_rad(self) -> np.ndarray:
        """True joint positions (copy)."""
        return self._q.copy()

    @property
    def qd_rad(self) -> np.ndarray:
        """True joint velocities (copy)."""
        return self._qd.copy()

    def reset(self, q0_rad: Sequence[float] | None = None) -> None:
        """Return to the initial state (or ``q0_rad``, at rest); ``step_index`` keeps counting."""
        if q0_rad is not None:
            self._q0 = check_positions(self.dynamics.robot, q0_rad, "q0_rad").copy()
            self._qd0 = np.zeros(self.nq)
        self._q[:] = self._q0
        self._qd[:] = self._qd0
        self.last_tau_applied_nm = np.zeros(self.nq)
        self.beyond_limits = False
        self._meas_step = -1
        self._meas: tuple[np.ndarray, np.ndarray] | None = None
        if self.measurement is not None:
            self.measurement.reset()

    def mass_matrix(self, q_rad: Sequence[float]) -> np.ndarray:
        """``M(q)`` of the simulated arm, armature included if enabled (:meth:`ArmDynamics.mass_matrix`,
        or the compiled RNEA's columns ``M e_j = ID(q, 0, e_j) - g(q)``), symmetric."""
        if self._packed is None:
            return self.dynamics.mass_matrix(q_rad)
        q = np.ascontiguousarray(q_rad, dtype=float)
        zero = np.zeros(self.nq)
        g, col = np.empty(self.nq), np.empty(self.nq)
        kernels.rnea(self._packed, q, zero, zero, g)
        m = np.empty((self.nq, self.nq))
        for j in range(self.nq):
            e = np.zeros(self.nq)
            e[j] = 1.0
            kernels.rnea(self._packed, q, zero, e, col)
            m[:, j] = col - g
        return np.triu(m) + np.triu(m, 1).T

    def gravity_torque(self, q_rad: Sequence[float]) -> np.ndarray:
        """``g(q)`` of the simulated arm (:meth:`ArmDynamics.gravity_torque`, or the compiled RNEA)."""
        if self._packed is None:
            return self.dynamics.gravity_torque(q_rad)
        q = np.ascontiguousarray(q_rad, dtype=float)
        zero, g = np.zeros(self.nq), np.empty(self.nq)
        kernels.rnea(self._packed, q, zero, zero, g)
        return g

    def _qdd(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        import pinocchio as pin

        if self._friction:
            tau = tau - self.dynamics.friction_torque(qd)
        return pin.aba(self.dynamics.model, self.dynamics.data, q, qd, tau)

    def step(self, tau_cmd_nm: Sequence[float] | np.ndarray) -> np.ndarray:
        """Saturate ``tau_cmd_nm`` at +-tau_max, integrate one ``dt`` and return the applied torque.

        The saturation is the drive's current limit: a command beyond it is applied at the limit and
        counted (``saturation_counts``), never refused. The node and the offline engine both step
        through here, so they saturate alike. Runs :meth:`_step_reference`, or the compiled kernel
        when :attr:`compiled` is set (same arguments, results and errors).

        Raises
        ------
        ValueError
            A NaN command (the state is left unchanged), or not one value per joint. An infinite one
            saturates.
        """
        return self._step_reference(tau_cmd_nm)

    def _step_compiled(self, tau_cmd_nm: Sequence[float] | np.ndarray) -> np.ndarray:
        cmd = tau_cmd_nm
        if (type(cmd) is not np.ndarray or cmd.dtype != np.float64 or cmd.shape != self._q.shape
                or not cmd.flags.c_contiguous):
            cmd = np.ascontiguousarray(cmd, dtype=float)
            if cmd.shape != self._q.shape:
                raise ValueError(f"tau_cmd_nm has shape {cmd.shape}, expected ({self.nq},)")
        applied = np.empty(self.nq)
        code = kernels.sim_step(self._packed, cmd, applied)
        if code & kernels.STEP_NAN:
            raise ValueError(f"tau_cmd_nm={cmd.tolist()} contains NaN")
        saturated = (code & kernels.STEP_SATURATED) != 0
        if saturated:
            self.last_saturated_command_nm = np.array(cmd, dtype=float)
        self.saturated_last_step = saturated
        self.beyond_limits = (code & kernels.STEP_BEYOND_LIMITS) != 0
        self.step_index += 1
        self.last_tau_applied_nm = applied
        return applied

    def _step_reference(self, tau_cmd_nm: Sequence[float] | np.ndarray) -> np.ndarray:
        """:meth:`step` with Pinocchio's ABA and numpy (the reference the compiled kernel is tested against)."""
        cmd = tau_cmd_nm if type(tau_cmd_nm) is np.ndarray else np.asarray(tau_cmd_nm, dtype=float)
        tau, flags, tmp = self._tau, self._flags, self._tmp
        np.minimum(cmd, self._tau_max, out=tau)
        np.maximum(tau, self._tau_min, out=tau)
        np.not_equal(tau, cmd, out=flags)
        saturated = bool(flags.any())
        if saturated:
            if np.isnan(tau).any():
                raise ValueError(f"tau_cmd_nm={cmd.tolist()} contains NaN")
            self._saturation_counts += flags
            self.last_saturated_command_nm = np.array(cmd, dtype=float)
        self.saturated_last_step = saturated
        dt = self.dt_s
        q, qd = self._q, self._qd
        if self._euler:
            np.multiply(self._qdd(q, qd, tau), dt, out=tmp)
            np.add(qd, tmp, out=qd)
            np.multiply(qd, dt, out=tmp)
            np.add(q, tmp, out=q)
        else:
            k1v = self._qdd(q, qd, tau).copy()
            q2, qd2 = q + (0.5 * dt) * qd, qd + (0.5 * dt) * k1v
            k2v = self._qdd(q2, qd2, tau).copy()
            q3, qd3 = q + (0.5 * dt) * qd2, qd + (0.5 * dt) * k2v
            k3v = self._qdd(q3, qd3, tau).copy()
            q4, qd4 = q + dt * qd3, qd + dt * k3v
            k4v = self._qdd(q4, qd4, tau)
            q += (dt / 6.0) * (qd + 2.0 * qd2 + 2.0 * qd3 + qd4)
            qd += (dt / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        np.abs(qd, out=tmp)
        np.greater(tmp, self._qd_max, out=flags)
        if flags.any():
            self._velocity_limit_counts += flags
            self.beyond_limits = True
        else:
            self.beyond_limits = bool(np.any(q < self._q_min) or np.any(q > self._q_max))
        self.step_index += 1
        applied = tau.copy()
        self.last_tau_applied_nm = applied
        return applied

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """``(q, qd)`` of the current state through the measurement model (true state when ``None``).

        The model is evaluated once per state: repeated calls within one step return the same values.
        """
        if self.measurement is None:
            return self._q.copy(), self._qd.copy()
        if self._meas_step != self.step_index or self._meas is None:
            self._meas = self.measurement.measure(self._q, self._qd)
            self._meas_step = self.step_index
        return self._meas[0].copy(), self._meas[1].copy()
