"""Compiled (numba) arm dynamics and simulator step, the fast path of :class:`puma_sim.dynamics.ArmSimulator`.

No rclpy, no Pinocchio at step time. The arm's chain (joint placements, axes, inertias, armature,
gravity) comes from its DH table (:func:`chain_from_dh`, no Pinocchio) or from a Pinocchio model
(:func:`chain_from_pinocchio`, e.g. a URDF arm); :func:`pack_chain` puts it, the limits and the
integrator's settings into one array, which also holds the state and the counts. The kernels evaluate

    (M(q) + diag(G^2 Jm)) qdd + C(q, qd) qd + g(q) = tau - tau_f(qd)

(the seed paper's Eq. (20)-(21) with the drive train, :mod:`puma_sim.dynamics`) by Featherstone's
articulated-body algorithm (:func:`aba`; Featherstone, *Rigid Body Dynamics Algorithms*, 2008,
Table 7.1), the algorithm ``pinocchio.aba`` implements, and its left-hand side by recursive
Newton-Euler (:func:`rnea`, Table 5.1: the brake's gravity and mass matrix); Pinocchio stays the reference (``tests/test_sim_kernels.py``
holds the two within 1e-12). Spatial vectors are ``[angular; linear]`` in the joint frame.

:func:`sim_step` is one whole :meth:`ArmSimulator.step`: saturation at +-tau_max with its counts, the
integrator (semi-implicit Euler or RK4, friction optional) and the limit check, in one call.
``NUMBA_DISABLE_JIT=1`` runs the same functions as plain Python.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from puma_sim.errors import UnsupportedModelError

# Row layout of the packed simulator (one column per joint; scalars sit in column 0).
R_ROT = 0          # 9: rotation of the joint placement in its parent's frame (row-major)
R_POS = 9          # 3: translation of the joint placement
R_AXIS = 12        # 3: unit rotation axis in the joint frame
R_PARENT = 15      # parent joint index (-1 = base)
R_INERTIA = 16     # 36: 6x6 spatial inertia in the joint frame (row-major)
R_ARMATURE = 52
R_VISCOUS = 53
R_COULOMB_POS = 54
R_COULOMB_NEG = 55
R_TAU_MAX = 56
R_QD_MAX = 57
R_Q_MIN = 58
R_Q_MAX = 59
R_Q = 60           # state: joint positions
R_QD = 61          # state: joint velocities
R_SATURATIONS = 62     # counts of saturated commands
R_VELOCITY_LIMITS = 63  # counts of steps that ended above qd_max
R_DT = 64          # column 0: step (s)
R_INV_EPS = 65     # column 0: 1 / Coulomb smoothing velocity
R_FRICTION = 66    # column 0: 1.0 = friction on
R_RK4 = 67         # column 0: 1.0 = RK4, else semi-implicit Euler
R_A0 = 68          # column 0, 6 rows: base acceleration [0; -gravity]
N_ROWS = 74

STEP_SATURATED = 1
STEP_BEYOND_LIMITS = 2
STEP_NAN = 4

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def spatial_inertia(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> np.ndarray:
    """6x6 spatial inertia ``[[Ic - m cx cx, m cx], [-m cx, m 1]]`` about the frame origin (Featherstone Eq. 2.63)."""
    cx = _skew(np.asarray(com, dtype=float))
    out = np.zeros((6, 6))
    out[:3, :3] = np.asarray(inertia_com, dtype=float) - mass * cx @ cx
    out[:3, 3:] = mass * cx
    out[3:, :3] = -mass * cx
    out[3:, 3:] = mass * np.eye(3)
    return out


@dataclass(frozen=True)
class Chain:
    """A tree of revolute joints in tree order (parents first), as the kernels take it.

    Attributes
    ----------
    rotation, position : numpy.ndarray
        ``(nq, 3, 3)`` and ``(nq, 3)``: each joint's placement in its parent joint's frame.
    axis : numpy.ndarray
        ``(nq, 3)`` unit rotation axes, in the joint frames.
    parent : numpy.ndarray
        ``(nq,)`` parent joint index, -1 for the base.
    inertia : numpy.ndarray
        ``(nq, 6, 6)`` spatial inertia of the body each joint moves, in its frame.
    armature : numpy.ndarray
        ``(nq,)`` drive-train inertia ``G^2 Jm`` added on the joint axis.
    gravity : numpy.ndarray
        ``(3,)`` gravity acceleration in the base frame.
    """

    rotation: np.ndarray
    position: np.ndarray
    axis: np.ndarray
    parent: np.ndarray
    inertia: np.ndarray
    armature: np.ndarray
    gravity: np.ndarray


def chain_from_pinocchio(model: Any) -> Chain:
    """The :class:`Chain` of a Pinocchio model (joint placements, axes, inertias, armature, gravity).

    Raises
    ------
    UnsupportedModelError
        A joint that is not a 1-DOF revolute joint, or joints not in tree order.
    """
    nq = int(model.nq)
    if nq != int(model.nv) or int(model.njoints) != nq + 1:
        raise UnsupportedModelError(f"model {model.name!r} has nq={model.nq}, nv={model.nv}, {model.njoints - 1} joints; "
                                    "the compiled kernels take 1-DOF revolute joints only")
    rotation, position, axis = np.zeros((nq, 3, 3)), np.zeros((nq, 3)), np.zeros((nq, 3))
    parent, inertia = np.zeros(nq, dtype=int), np.zeros((nq, 6, 6))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = joint.shortname()
        if kind in _AXES:
            axis[j - 1] = _AXES[kind]
        elif kind == "JointModelRevoluteUnaligned":
            axis[j - 1] = np.asarray(joint.extract().axis, dtype=float)
        else:
            raise UnsupportedModelError(f"joint {model.names[j]!r} is a {kind}; the compiled kernels take revolute joints only")
        if joint.idx_q != j - 1 or joint.idx_v != j - 1 or not 0 <= model.parents[j] < j:
            raise UnsupportedModelError(f"joint {model.names[j]!r} is not in tree order")
        placement = model.jointPlacements[j]
        rotation[j - 1] = placement.rotation
        position[j - 1] = placement.translation
        parent[j - 1] = model.parents[j] - 1
        body = model.inertias[j]
        inertia[j - 1] = spatial_inertia(body.mass, body.lever, body.inertia)
    return Chain(rotation, position, axis, parent, inertia, np.array(model.armature, dtype=float),
                 np.array(model.gravity.linear, dtype=float))


def chain_from_dh(robot: Any, *, armature: bool = True) -> Chain:
    """The :class:`Chain` of a standard-DH arm, as :func:`puma_sim.robot.build_pinocchio_model` builds it.

    Joint i turns about z of frame i-1, placed at ``X_(i-1) = dh_transform(row_(i-1), 0)`` in joint
    i-1's frame; link i's inertia (frame i, the payload's point mass added to the last link) is moved
    into joint i's frame through ``X_i``: ``c' = R c + p``, ``I' = R I R'``. No Pinocchio.
    """
    from puma_sim.robot import dh_transform

    nq = robot.nq
    rotation, position = np.zeros((nq, 3, 3)), np.zeros((nq, 3))
    rotation[0] = np.eye(3)
    inertia = np.zeros((nq, 6, 6))
    for i, (row, link) in enumerate(zip(robot.dh, robot.links)):
        x = dh_transform(row, 0.0)
        r, p = x[:3, :3], x[:3, 3]
        if i + 1 < nq:
            rotation[i + 1], position[i + 1] = r, p
        mass, com, inertia_com = link.mass_kg, np.asarray(link.com_m, dtype=float), np.asarray(link.inertia_kgm2, dtype=float)
        if i == nq - 1 and robot.payload_mass_kg > 0.0:
            # parallel-axis sum of the link and the payload's point mass, about their joint COM
            m_p, c_p = robot.payload_mass_kg, np.asarray(robot.payload_com_m, dtype=float)
            total = mass + m_p
            d = com - c_p
            inertia_com = inertia_com - (mass * m_p / total) * (_skew(d) @ _skew(d))
            com = (mass / total) * com + (m_p / total) * c_p
            mass = total
        inertia[i] = spatial_inertia(mass, r @ com + p, r @ inertia_com @ r.T)
    arm = np.asarray(robot.armature_kgm2 if armature else np.zeros(nq), dtype=float).copy()
    return Chain(rotation, position, np.tile([0.0, 0.0, 1.0], (nq, 1)), np.arange(nq) - 1, inertia, arm,
                 np.array([0.0, 0.0, -robot.gravity_m_s2]))


def pack_chain(chain: Chain, *, tau_max: np.ndarray, qd_max: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
               viscous: np.ndarray, coulomb_pos: np.ndarray, coulomb_neg: np.ndarray, inv_eps: float,
               friction: bool, dt_s: float, rk4: bool) -> np.ndarray:
    """The constants of ``chain``, the limits and the integrator's settings, and a zero state, as one
    ``(N_ROWS, nq)`` array (the layout ``R_*`` above)."""
    nq = chain.axis.shape[0]
    packed = np.zeros((N_ROWS, nq))
    packed[R_ROT:R_ROT + 9] = chain.rotation.reshape(nq, 9).T
    packed[R_POS:R_POS + 3] = chain.position.T
    packed[R_AXIS:R_AXIS + 3] = chain.axis.T
    packed[R_PARENT] = chain.parent
    packed[R_INERTIA:R_INERTIA + 36] = chain.inertia.reshape(nq, 36).T
    packed[R_ARMATURE] = chain.armature
    packed[R_VISCOUS] = viscous
    packed[R_COULOMB_POS] = coulomb_pos
    packed[R_COULOMB_NEG] = coulomb_neg
    packed[R_TAU_MAX] = tau_max
    packed[R_QD_MAX] = qd_max
    packed[R_Q_MIN] = q_min
    packed[R_Q_MAX] = q_max
    packed[R_DT, 0] = dt_s
    packed[R_INV_EPS, 0] = inv_eps
    packed[R_FRICTION, 0] = 1.0 if friction else 0.0
    packed[R_RK4, 0] = 1.0 if rk4 else 0.0
    packed[R_A0 + 3:R_A0 + 6, 0] = -chain.gravity
    return packed


def pack_model(model: Any, **settings: Any) -> np.ndarray:
    """:func:`pack_chain` of :func:`chain_from_pinocchio` ``(model)``; ``settings`` are its keywords."""
    return pack_chain(chain_from_pinocchio(model), **settings)


@njit(cache=True)
def _joint_transform(packed: np.ndarray, j: int, q: float, x: np.ndarray) -> None:
    """``x`` = 6x6 motion transform parent -> joint ``j`` at angle ``q``: ``[[E, 0], [-E px, E]]``.

    The joint frame sits at ``p`` with orientation ``R = R_placement Rot(axis, q)`` (Rodrigues) in its
    parent's frame; ``E = R'`` (Featherstone Eq. 2.24).
    """
    ax, ay, az = packed[R_AXIS, j], packed[R_AXIS + 1, j], packed[R_AXIS + 2, j]
    c, s = math.cos(q), math.sin(q)
    t = 1.0 - c
    r00, r01, r02 = t * ax * ax + c, t * ax * ay - s * az, t * ax * az + s * ay
    r10, r11, r12 = t * ax * ay + s * az, t * ay * ay + c, t * ay * az - s * ax
    r20, r21, r22 = t * ax * az - s * ay, t * ay * az + s * ax, t * az * az + c
    for k in range(3):
        p0, p1, p2 = packed[R_ROT + 3 * k, j], packed[R_ROT + 3 * k + 1, j], packed[R_ROT + 3 * k + 2, j]
        # E[r, k] = R[k, r] = sum_m P[k, m] Rq[m, r]
        e0 = p0 * r00 + p1 * r10 + p2 * r20
        e1 = p0 * r01 + p1 * r11 + p2 * r21
        e2 = p0 * r02 + p1 * r12 + p2 * r22
        x[0, k], x[1, k], x[2, k] = e0, e1, e2
        x[3, 3 + k], x[4, 3 + k], x[5, 3 + k] = e0, e1, e2
        x[0, 3 + k], x[1, 3 + k], x[2, 3 + k] = 0.0, 0.0, 0.0
    px, py, pz = packed[R_POS, j], packed[R_POS + 1, j], packed[R_POS + 2, j]
    for r in range(3):
        e0, e1, e2 = x[r, 0], x[r, 1], x[r, 2]
        # row r of -E px
        x[3 + r, 0] = e2 * py - e1 * pz
        x[3 + r, 1] = e0 * pz - e2 * px
        x[3 + r, 2] = e1 * px - e0 * py


@njit(cache=True)
def _cross_motion(v: np.ndarray, m: np.ndarray, out: np.ndarray) -> None:
    """``out = v x m = crm(v) m`` for motion vectors (Featherstone Eq. 2.31)."""
    out[0] = v[1] * m[2] - v[2] * m[1]
    out[1] = v[2] * m[0] - v[0] * m[2]
    out[2] = v[0] * m[1] - v[1] * m[0]
    out[3] = (v[1] * m[5] - v[2] * m[4]) + (v[4] * m[2] - v[5] * m[1])
    out[4] = (v[2] * m[3] - v[0] * m[5]) + (v[5] * m[0] - v[3] * m[2])
    out[5] = (v[0] * m[4] - v[1] * m[3]) + (v[3] * m[1] - v[4] * m[0])


@njit(cache=True)
def _cross_force(v: np.ndarray, f: np.ndarray, out: np.ndarray) -> None:
    """``out = v x* f = crf(v) f`` for a force ``f`` (Featherstone Eq. 2.32)."""
    out[0] = (v[1] * f[2] - v[2] * f[1]) + (v[4] * f[5] - v[5] * f[4])
    out[1] = (v[2] * f[0] - v[0] * f[2]) + (v[5] * f[3] - v[3] * f[5])
    out[2] = (v[0] * f[1] - v[1] * f[0]) + (v[3] * f[4] - v[4] * f[3])
    out[3] = v[1] * f[5] - v[2] * f[4]
    out[4] = v[2] * f[3] - v[0] * f[5]
    out[5] = v[0] * f[4] - v[1] * f[3]


@njit(cache=True)
def aba(packed: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, qdd: np.ndarray) -> None:
    """Articulated-body algorithm, ``qdd = FD(q, qd, tau)`` (Featherstone 2008, Table 7.1), written into ``qdd``.

    The revolute joint ``j`` has motion subspace ``S = [axis; 0]``; its armature adds to
    ``D = S' IA S`` (the ``diag(G^2 Jm)`` of :mod:`puma_sim.dynamics`). Gravity enters as the base
    acceleration ``a_0 = -g``. Friction is not applied here (:func:`forward_dynamics`).
    """
    n = q.shape[0]
    xs = np.empty((n, 6, 6))
    vel = np.empty((n, 6))
    cor = np.empty((n, 6))
    pa = np.empty((n, 6))
    ia = np.empty((n, 6, 6))
    uvec = np.empty((n, 6))
    d_inv = np.empty(n)
    u_s = np.empty(n)
    sw = np.zeros(6)
    h = np.empty(6)
    # Pass 1, base to tip: v = X v_parent + S qd, c = v x S qd, IA = I, pA = v x* I v.
    for j in range(n):
        x = xs[j]
        _joint_transform(packed, j, q[j], x)
        par = int(packed[R_PARENT, j])
        v = vel[j]
        for r in range(6):
            acc = 0.0
            if par >= 0:
                for k in range(6):
                    acc += x[r, k] * vel[par, k]
            v[r] = acc
        for r in range(3):
            sw[r] = packed[R_AXIS + r, j] * qd[j]
            v[r] += sw[r]
        _cross_motion(v, sw, cor[j])
        for r in range(6):
            acc = 0.0
            for k in range(6):
                inertia_rk = packed[R_INERTIA + 6 * r + k, j]
                ia[j, r, k] = inertia_rk
                acc += inertia_rk * v[k]
            h[r] = acc
        _cross_force(v, h, pa[j])
    # Pass 2, tip to base: U = IA S, D = S' U + armature, u = tau - S' pA;
    # the parent gets X' (IA - U U'/D) X and X' (pA + Ia c + U u/D).
    ia_a = np.empty((6, 6))
    t66 = np.empty((6, 6))
    pa_a = np.empty(6)
    for j in range(n - 1, -1, -1):
        s0, s1, s2 = packed[R_AXIS, j], packed[R_AXIS + 1, j], packed[R_AXIS + 2, j]
        uu = uvec[j]
        for r in range(6):
            uu[r] = ia[j, r, 0] * s0 + ia[j, r, 1] * s1 + ia[j, r, 2] * s2
        dj = s0 * uu[0] + s1 * uu[1] + s2 * uu[2] + packed[R_ARMATURE, j]
        uj = tau[j] - (s0 * pa[j, 0] + s1 * pa[j, 1] + s2 * pa[j, 2])
        d_inv[j] = 1.0 / dj
        u_s[j] = uj
        par = int(packed[R_PARENT, j])
        if par < 0:
            continue
        for r in range(6):
            for k in range(6):
                ia_a[r, k] = ia[j, r, k] - uu[r] * uu[k] / dj
        for r in range(6):
            acc = pa[j, r] + uu[r] * uj / dj
            for k in range(6):
                acc += ia_a[r, k] * cor[j, k]
            pa_a[r] = acc
        x = xs[j]
        for r in range(6):
            acc = 0.0
            for k in range(6):
                acc += x[k, r] * pa_a[k]
            pa[par, r] += acc
        for r in range(6):
            for k in range(6):
                acc = 0.0
                for m in range(6):
                    acc += ia_a[r, m] * x[m, k]
                t66[r, k] = acc
        for r in range(6):
            for k in range(6):
                acc = 0.0
                for m in range(6):
                    acc += x[m, r] * t66[m, k]
                ia[par, r, k] += acc
    # Pass 3, base to tip: a' = X a_parent + c, qdd = (u - U' a') / D, a = a' + S qdd.
    a0 = np.empty(6)
    for r in range(6):
        a0[r] = packed[R_A0 + r, 0]
    accel = pa  # pA is no longer needed
    for j in range(n):
        x = xs[j]
        par = int(packed[R_PARENT, j])
        a_par = accel[par] if par >= 0 else a0
        for r in range(6):
            acc = cor[j, r]
            for k in range(6):
                acc += x[r, k] * a_par[k]
            h[r] = acc
        dot = 0.0
        for r in range(6):
            dot += uvec[j, r] * h[r]
        qdd_j = (u_s[j] - dot) * d_inv[j]
        qdd[j] = qdd_j
        for r in range(3):
            h[r] += packed[R_AXIS + r, j] * qdd_j
        for r in range(6):
            accel[j, r] = h[r]


@njit(cache=True)
def forward_dynamics(packed: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, qdd: np.ndarray) -> None:
    """``qdd`` for ``tau`` minus the friction of :meth:`puma_sim.dynamics.ArmDynamics.friction_torque` (if on)."""
    if packed[R_FRICTION, 0] != 0.0:
        n = q.shape[0]
        net = np.empty(n)
        inv_eps = packed[R_INV_EPS, 0]
        for j in range(n):
            s = math.tanh(qd[j] * inv_eps)
            tau_f = (packed[R_VISCOUS, j] * qd[j] + packed[R_COULOMB_POS, j] * max(s, 0.0)
                     - packed[R_COULOMB_NEG, j] * min(s, 0.0))
            net[j] = tau[j] - tau_f
        aba(packed, q, qd, net, qdd)
    else:
        aba(packed, q, qd, tau, qdd)


@njit(cache=True)
def sim_step(packed: np.ndarray, cmd: np.ndarray, applied: np.ndarray) -> int:
    """One step of :meth:`puma_sim.dynamics.ArmSimulator.step` on the state held in ``packed``.

    Saturates ``cmd`` at +-tau_max into ``applied`` (counting the saturated joints), integrates one
    ``dt`` (semi-implicit Euler ``qd += dt qdd; q += dt qd``, or RK4 with ``tau`` held) and counts the
    joints that end above ``qd_max``. Returns the bits ``STEP_SATURATED``, ``STEP_BEYOND_LIMITS``
    (above ``qd_max`` or outside the position limits), or ``STEP_NAN`` alone: a NaN command, with the
    state and the counts left unchanged.
    """
    n = cmd.shape[0]
    code = 0
    for j in range(n):
        c = cmd[j]
        if c != c:
            return STEP_NAN
        t = min(c, packed[R_TAU_MAX, j])
        t = max(t, -packed[R_TAU_MAX, j])
        applied[j] = t
        if t != c:
            code |= STEP_SATURATED
    if code & STEP_SATURATED:
        for j in range(n):
            if applied[j] != cmd[j]:
                packed[R_SATURATIONS, j] += 1.0
    dt = packed[R_DT, 0]
    q = packed[R_Q]
    qd = packed[R_QD]
    k1 = np.empty(n)
    if packed[R_RK4, 0] == 0.0:
        forward_dynamics(packed, q, qd, applied, k1)
        for j in range(n):
            qd[j] = qd[j] + k1[j] * dt
            q[j] = q[j] + qd[j] * dt
    else:
        half = 0.5 * dt
        q2, qd2, q3, qd3, q4, qd4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        k2, k3, k4 = np.empty(n), np.empty(n), np.empty(n)
        forward_dynamics(packed, q, qd, applied, k1)
        for j in range(n):
            q2[j] = q[j] + half * qd[j]
            qd2[j] = qd[j] + half * k1[j]
        forward_dynamics(packed, q2, qd2, applied, k2)
        for j in range(n):
            q3[j] = q[j] + half * qd2[j]
            qd3[j] = qd[j] + half * k2[j]
        forward_dynamics(packed, q3, qd3, applied, k3)
        for j in range(n):
            q4[j] = q[j] + dt * qd3[j]
            qd4[j] = qd[j] + dt * k3[j]
        forward_dynamics(packed, q4, qd4, applied, k4)
        sixth = dt / 6.0
        for j in range(n):
            q[j] += sixth * (qd[j] + 2.0 * qd2[j] + 2.0 * qd3[j] + qd4[j])
            qd[j] += sixth * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    fast = False
    for j in range(n):
        if abs(qd[j]) > packed[R_QD_MAX, j]:
            packed[R_VELOCITY_LIMITS, j] += 1.0
            fast = True
    if fast:
        code |= STEP_BEYOND_LIMITS
    else:
        for j in range(n):
            if q[j] < packed[R_Q_MIN, j] or q[j] > packed[R_Q_MAX, j]:
                code |= STEP_BEYOND_LIMITS
                break
    return code


@njit(cache=True)
def rnea(packed: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray) -> None:
    """Recursive Newton-Euler inverse dynamics, ``tau = ID(q, qd, qdd)`` (Featherstone 2008, Table 5.1).

    The left-hand side of the equation of motion of the module docstring without friction:
    ``(M(q) + diag(G^2 Jm)) qdd + C(q, qd) qd + g(q)``, written into ``tau``; ``g(q)`` at ``qd = qdd = 0``.
    """
    n = q.shape[0]
    xs = np.empty((n, 6, 6))
    vel = np.empty((n, 6))
    acc = np.empty((n, 6))
    force = np.empty((n, 6))
    sw = np.zeros(6)
    h = np.empty(6)
    bias = np.empty(6)
    a0 = np.empty(6)
    for r in range(6):
        a0[r] = packed[R_A0 + r, 0]
    # Pass 1, base to tip: v = X v_parent + S qd, a = X a_parent + S qdd + v x S qd, f = I a + v x* I v.
    for j in range(n):
        x = xs[j]
        _joint_transform(packed, j, q[j], x)
        par = int(packed[R_PARENT, j])
        v, a = vel[j], acc[j]
        for r in range(6):
            acc_v = 0.0
            acc_a = 0.0
            for k in range(6):
                if par >= 0:
                    acc_v += x[r, k] * vel[par, k]
                    acc_a += x[r, k] * acc[par, k]
                else:
                    acc_a += x[r, k] * a0[k]
            v[r] = acc_v
            a[r] = acc_a
        for r in range(3):
            sw[r] = packed[R_AXIS + r, j] * qd[j]
            v[r] += sw[r]
            a[r] += packed[R_AXIS + r, j] * qdd[j]
        _cross_motion(v, sw, h)
        for r in range(6):
            a[r] += h[r]
        f = force[j]
        for r in range(6):
            acc_f = 0.0
            acc_h = 0.0
            for k in range(6):
                inertia_rk = packed[R_INERTIA + 6 * r + k, j]
                acc_f += inertia_rk * a[k]
                acc_h += inertia_rk * v[k]
            f[r] = acc_f
            h[r] = acc_h
        _cross_force(v, h, bias)
        for r in range(6):
            f[r] += bias[r]
    # Pass 2, tip to base: tau = S' f + armature qdd; f_parent += X' f.
    for j in range(n - 1, -1, -1):
        f = force[j]
        tau[j] = (packed[R_AXIS, j] * f[0] + packed[R_AXIS + 1, j] * f[1] + packed[R_AXIS + 2, j] * f[2]
                  + packed[R_ARMATURE, j] * qdd[j])
        par = int(packed[R_PARENT, j])
        if par >= 0:
            x = xs[j]
            for r in range(6):
                acc_f = 0.0
                for k in range(6):
                    acc_f += x[k, r] * f[k]
                force[par, r] += acc_f
