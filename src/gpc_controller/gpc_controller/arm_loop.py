"""The joint controllers of one arm stepped together on each state: per joint, or fused in one kernel.

:class:`ArmLoop` answers an arm state ``(t, y, qdot, effort)`` (one value per joint) with one command
per joint, as its :class:`~gpc_controller.joint_loop.JointLoop` objects would one after the other
(the reference path, ``fused=False``). Its fused path steps, in one compiled call
(:func:`fused_steps`), every joint whose state needs none of the per-state logic of
:meth:`JointLoop.step <gpc_controller.joint_loop.JointLoop.step>`: a compiled controller in the N-R
mode with its fixed model or in the RLS mode, on the arm's time grid, no repeated stamp, no reset, no
missed state, no catch-up in progress, no pending reconfiguration, the last command applied and, in
the RLS mode, no quiet model to precompute. For such a state ``JointLoop.step`` reduces to the history
update, the reference window ``y_r(t + j dt)``, ``j = 0..N2``, and the compiled calls of
:meth:`JointGPC.step <gpc_controller.controller.JointGPC.step>` on the controller's own arrays; the
kernel makes exactly those calls, so the results are bitwise those of the reference path
(``tests/test_arm_loop.py``). Any other state of a joint goes through ``JointLoop.step``.

While a joint is fused its per-state scalars (last stamp, position, increment and command, step
counts) live in this object's arrays; :attr:`ArmLoop.loops` writes them back before it returns the
joint loops, and a joint that leaves the fused path is written back before ``JointLoop.step`` runs.
"""
from __future__ import annotations

import ctypes
import math
from typing import Any, Sequence

import numpy as np
from numba import carray, farray, njit, types
from numba import config as numba_config
from numba.extending import intrinsic

from gpc_controller import kernels
from gpc_controller.controller import QUIET_STEPS
from gpc_controller.errors import GPCError
from gpc_controller.joint_loop import JointLoop
from gpc_msgs_py.trajectory import ReferenceTrajectory

__all__ = ["ArmLoop", "MODE_FIXED", "MODE_RLS", "STATUS_COLUMNS", "fused_steps"]

STATUS_COLUMNS = ("J", "iterations", "converged", "solve_time_us", "u", "du", "fallback", "reference", "error")
"""The columns of :meth:`ArmLoop.step`'s status rows (one row per joint)."""

WINDOW_BLOCK = 4096
"""Grid samples of the reference held per joint (:meth:`ReferenceTrajectory.positions_grid`)."""

# per-joint scalars of a fused joint: floats (last y, last increment, last command, reset jump) and
# ints (last stamp, dt, steps, fallbacks, reference column, N1, N2, mode, and the RLS mode's quiet
# count, quiet-model flag, update and skip counts)
_F_Y, _F_DY, _F_U, _F_JUMP = 0, 1, 2, 3
_N_F = 4
_I_STAMP, _I_DT, _I_STEPS, _I_FALLBACKS, _I_COL, _I_N1, _I_N2 = 0, 1, 2, 3, 4, 5, 6
_I_MODE, _I_QUIET, _I_CACHE, _I_UPDATES, _I_SKIPPED = 7, 8, 9, 10, 11
_N_I = 12
MODE_FIXED, MODE_RLS = 0, 1
"""A fused joint's step: a fixed model (the N-R mode), or the RLS mode (estimate, analytic law)."""

# The controller arrays the kernels take, by column of the address table: the state (yf, dyf, duf, U,
# out), a fixed model's constants (Mz, z, Q, fs, ipar, iv: the controller's own model, or the RLS mode's
# quiet model) and the RLS mode's estimator and prediction arrays (theta, P, theta0, rp, G, f, and the
# adaptive fs, iv). The kernel views each joint's own memory (a numba dispatch unboxes each argument:
# six joints' arrays as arguments would cost more than the steps), so every product runs on the memory,
# and the alignment, that the per-joint call gives BLAS.
_A_YF, _A_DYF, _A_DUF, _A_U, _A_OUT, _A_MZ, _A_Z, _A_Q, _A_FS, _A_IPAR, _A_IV = range(11)
_A_THETA, _A_P, _A_THETA0, _A_RP, _A_G, _A_F, _A_AFS, _A_AIV = range(11, 19)
_N_ARRAYS = 19
_F_ORDER = (_A_Q,)
_INT_ARRAYS = (_A_IPAR, _A_IV, _A_AIV)


@intrinsic
def _f64_pointer(typingctx, address):  # type: ignore[no-untyped-def]
    """The address (an int) as a ``double *``."""
    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return types.CPointer(types.float64)(types.int64), codegen


@intrinsic
def _i64_pointer(typingctx, address):  # type: ignore[no-untyped-def]
    """The address (an int) as an ``int64_t *``."""
    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int64)))

    return types.CPointer(types.int64)(types.int64), codegen


if numba_config.DISABLE_JIT:
    def _f64_pointer(address: int) -> Any:  # type: ignore[misc]
        return ctypes.cast(int(address), ctypes.POINTER(ctypes.c_double))

    def _i64_pointer(address: int) -> Any:  # type: ignore[misc]
        return ctypes.cast(int(address), ctypes.POINTER(ctypes.c_int64))


@njit(cache=True)
def _vec(addr: np.ndarray, dims: np.ndarray, k: int) -> np.ndarray:
    return carray(_f64_pointer(addr[k]), (dims[k, 0],))


@njit(cache=True)
def _ivec(addr: np.ndarray, dims: np.ndarray, k: int) -> np.ndarray:
    return carray(_i64_pointer(addr[k]), (dims[k, 0],))


@njit(cache=True)
def _mat(addr: np.ndarray, dims: np.ndarray, k: int) -> np.ndarray:
    return carray(_f64_pointer(addr[k]), (dims[k, 0], dims[k, 1]))


@njit(cache=True)
def _fixed_solve(addr: np.ndarray, dims: np.ndarray, yr: np.ndarray, u0: float) -> None:
    """:func:`~gpc_controller.kernels.fixed_solve_packed` on the joint's model arrays."""
    kernels.fixed_solve_packed(_vec(addr, dims, _A_YF), _vec(addr, dims, _A_DUF), yr, u0, _vec(addr, dims, _A_U),
                               _vec(addr, dims, _A_OUT), _mat(addr, dims, _A_MZ), _vec(addr, dims, _A_Z),
                               farray(_f64_pointer(addr[_A_Q]), (dims[_A_Q, 0], dims[_A_Q, 1])),
                               _vec(addr, dims, _A_FS), _ivec(addr, dims, _A_IPAR), _ivec(addr, dims, _A_IV))


@njit(cache=True)
def fused_steps(stamp_ns: int, y: np.ndarray, effort: np.ndarray, active: np.ndarray, fst: np.ndarray,
                ist: np.ndarray, window: np.ndarray, w0: int, addr: np.ndarray, dims: np.ndarray,
                u_out: np.ndarray, status: np.ndarray, taken: np.ndarray) -> int:
    """Step every active joint whose state is steady (module docstring); return how many were taken.

    For joint ``i`` with ``active[i]``: the state is taken when its stamp is the last one plus ``dt``,
    ``y[i]`` is finite, the second difference of ``y`` is within the reset jump and ``effort[i]`` is
    not a finite torque other than the last command (:meth:`JointLoop.step`'s branches), and, in the
    RLS mode, a skipped update would not have to precompute a quiet model
    (:meth:`JointGPC._quiet_model <gpc_controller.controller.JointGPC._quiet_model>`). Then the
    increment and position are stored, the window ``window[col, w0 + j]``, ``j = 0..N2``, is
    ``y_r(t + j dt)``, and the controller's arrays (``addr[i, k]``, shape ``dims[i, k]``) take the
    step :meth:`JointGPC.step <gpc_controller.controller.JointGPC.step>` takes:
    :func:`~gpc_controller.kernels.fixed_step_packed` with a fixed model;
    :func:`~gpc_controller.kernels.adaptive_step_packed` in the RLS mode, after a skipped update
    completed by the quiet model's :func:`~gpc_controller.kernels.fixed_solve_packed` or by
    :func:`~gpc_controller.kernels.adaptive_solve`. ``u_out[i]``, ``status[i]``
    (:data:`STATUS_COLUMNS`; the solve time is the kernel's own) and ``taken[i]`` are set. Nothing of
    a joint not taken is changed.
    """
    n_taken = 0
    for i in range(y.shape[0]):
        taken[i] = False
        if not active[i]:
            continue
        si = ist[i]
        yi = y[i]
        if stamp_ns - si[_I_STAMP] != si[_I_DT] or not math.isfinite(yi):
            continue
        rls = si[_I_MODE] == MODE_RLS
        if rls and si[_I_CACHE] == 0 and si[_I_QUIET] + 1 >= QUIET_STEPS:
            continue
        last_y = fst[i, _F_Y]
        u0 = fst[i, _F_U]
        if abs((yi - last_y) - fst[i, _F_DY]) > fst[i, _F_JUMP]:
            continue
        e = effort[i]
        if math.isfinite(e) and e != u0:
            continue
        t0 = kernels.monotonic_ns()
        a = addr[i]
        d = dims[i]
        o = _vec(a, d, _A_OUT)
        N1 = si[_I_N1]
        N2 = si[_I_N2]
        yr = window[si[_I_COL], w0: w0 + N2 + 1]
        if not rls:
            kernels.fixed_step_packed(yi, yr[1:], u0, _vec(a, d, _A_YF), _vec(a, d, _A_DYF), _vec(a, d, _A_DUF),
                                      _vec(a, d, _A_U), o, _mat(a, d, _A_MZ), _vec(a, d, _A_Z),
                                      farray(_f64_pointer(a[_A_Q]), (d[_A_Q, 0], d[_A_Q, 1])), _vec(a, d, _A_FS),
                                      _ivec(a, d, _A_IPAR), _ivec(a, d, _A_IV))
        else:
            theta = _vec(a, d, _A_THETA)
            G = _mat(a, d, _A_G)
            f = _vec(a, d, _A_F)
            afs = _vec(a, d, _A_AFS)
            aiv = _ivec(a, d, _A_AIV)
            outcome = kernels.adaptive_step_packed(yi, yr[1:], u0, _vec(a, d, _A_YF), _vec(a, d, _A_DYF),
                                                   _vec(a, d, _A_DUF), theta, _mat(a, d, _A_P),
                                                   _vec(a, d, _A_THETA0), _vec(a, d, _A_RP), G, f, o, afs, aiv)
            if outcome != kernels.RLS_SKIPPED:
                si[_I_UPDATES] += 1
                si[_I_QUIET] = 0
                si[_I_CACHE] = 0
            else:
                si[_I_SKIPPED] += 1
                si[_I_QUIET] += 1
                if si[_I_CACHE] != 0:
                    _fixed_solve(a, d, yr[1:], u0)
                else:
                    nt = aiv[kernels.AI_NT]
                    tp = afs[2: 3 + nt]
                    kernels.adaptive_solve(theta, aiv[kernels.AI_NA], aiv[kernels.AI_D], tp, _vec(a, d, _A_YF),
                                           _vec(a, d, _A_DUF), yr[1:], N1, N2, afs[3 + nt: 3 + nt + G.shape[1]],
                                           u0, afs[0], afs[1], G, f, o, afs[3 + nt + G.shape[1]:])
        t1 = kernels.monotonic_ns()
        u = o[0]
        fst[i, _F_DY] = yi - last_y
        fst[i, _F_Y] = yi
        fst[i, _F_U] = u
        si[_I_STAMP] = stamp_ns
        si[_I_STEPS] += 1
        fallback = o[3] != 0.0
        if fallback:
            si[_I_FALLBACKS] += 1
        row = status[i]
        row[0] = o[2]
        row[1] = float(int(o[4]))
        row[2] = 1.0 if o[5] != 0.0 else 0.0
        row[3] = (t1 - t0) * 1e-3
        row[4] = u
        row[5] = o[1]
        row[6] = 1.0 if fallback else 0.0
        row[7] = yr[N1]
        row[8] = yr[0] - yi
        u_out[i] = u
        taken[i] = True
        n_taken += 1
    return n_taken


def _per_state_work(loop: JointLoop) -> bool:
    """The loop's next state needs :meth:`JointLoop.step`: a reconfiguration, an announced reset or a
    new trajectory is pending, or a catch-up is in progress."""
    return (loop._pending is not None or loop._announced is not None or loop._new_reference
            or loop._catch is not None)


class ArmLoop:
    """Step the :class:`JointLoop` of each joint on one arm state (see the module docstring).

    Parameters
    ----------
    loops : sequence of JointLoop
        One per joint, in the order of the state's values.
    fused : bool
        Take the fused compiled path where a joint's state allows it (default); ``False`` steps every
        joint with :meth:`JointLoop.step` (the reference the fused path is tested against).
    """

    def __init__(self, loops: Sequence[JointLoop], *, fused: bool = True) -> None:
        self._loops = list(loops)
        n = len(self._loops)
        self.fused = bool(fused)
        self._active = np.zeros(n, dtype=np.bool_)
        self._fst = np.zeros((n, _N_F))
        self._ist = np.zeros((n, _N_I), dtype=np.int64)
        self._u = np.zeros(n)
        self._taken = np.zeros(n, dtype=np.bool_)
        """Per joint: the fused kernel answered this state."""
        self._addr = np.zeros((n, _N_ARRAYS), dtype=np.int64)
        self._dims = np.zeros((n, _N_ARRAYS, 2), dtype=np.int64)
        self._held: list[tuple[np.ndarray, ...] | None] = [None] * n
        """The arrays whose addresses the table holds (kept alive while their joint is fused)."""
        self._fused_joints: set[int] = set()
        """The joints whose per-state scalars live in this object's arrays (``_active``)."""
        self._window: np.ndarray = np.zeros((n, 0))
        self._window_t0_ns = 0
        self._window_dt_ns = 0
        self._window_len = 0
        self._window_need = 0
        """Samples of the window of the longest horizon among the fused joints, ``N2 + 1``."""
        self._traj: ReferenceTrajectory | None = None
        self.fused_steps = 0
        """Joint states answered by the fused kernel."""
        if self.fused:
            _load_kernel()

    @property
    def loops(self) -> list[JointLoop]:
        """The joint loops, with the state of the fused joints written back."""
        for i in list(self._fused_joints):
            self._leave(i)
        return list(self._loops)

    def announce_reset(self, *, estimator: bool) -> None:
        """:meth:`JointLoop.announce_reset` for every joint."""
        for loop in self.loops:
            loop.announce_reset(estimator=estimator)

    def step(self, stamp_ns: int, y_rad: np.ndarray, velocity_rad_s: np.ndarray, effort_nm: np.ndarray,
             status: np.ndarray) -> np.ndarray:
        """Answer the arm state; return the commands (a new array) and fill ``status`` (joints x 9).

        ``y_rad``, ``velocity_rad_s`` and ``effort_nm`` hold one value per joint (float64).
        ``status[i]`` holds :data:`STATUS_COLUMNS` for joint ``i``; NaN in every column for a repeated
        stamp (the held command is returned).

        Raises
        ------
        GPCError
            An array of another shape than one value per joint (``status``: joints x 9); and what
            :meth:`JointLoop.step` raises.
        """
        u = self._u
        n_taken = 0
        shape = (len(self._loops),)
        if y_rad.shape != shape or velocity_rad_s.shape != shape or effort_nm.shape != shape \
                or status.shape != (shape[0], len(STATUS_COLUMNS)):
            raise GPCError(f"arm state of shapes y {y_rad.shape}, velocity {velocity_rad_s.shape}, effort "
                           f"{effort_nm.shape}, status {status.shape}: must be ({shape[0]},) each and status "
                           f"({shape[0]}, {len(STATUS_COLUMNS)}) for {shape[0]} joints")
        if self._fused_joints:
            self._check_fused()
            if self._fused_joints and self._window_covers(stamp_ns):
                n_taken = fused_steps(stamp_ns, y_rad, effort_nm, self._active, self._fst, self._ist, self._window,
                                      (stamp_ns - self._window_t0_ns) // self._window_dt_ns, self._addr, self._dims,
                                      u, status, self._taken)
        self.fused_steps += n_taken
        if n_taken < len(self._loops):
            self._step_per_joint(stamp_ns, y_rad, velocity_rad_s, effort_nm, status, n_taken > 0)
        return u.copy()

    def _step_per_joint(self, stamp_ns: int, y_rad: np.ndarray, velocity_rad_s: np.ndarray, effort_nm: np.ndarray,
                        status: np.ndarray, some_taken: bool) -> None:
        """:meth:`JointLoop.step` for every joint the kernel did not take (``some_taken``: it took some)."""
        u = self._u
        taken = self._taken.tolist() if some_taken else None
        ys, vs, es = y_rad.tolist(), velocity_rad_s.tolist(), effort_nm.tolist()
        for i, loop in enumerate(self._loops):
            if taken is not None and taken[i]:
                continue
            if i in self._fused_joints:
                self._leave(i)
            answer = loop.step(stamp_ns, ys[i], vs[i], es[i])
            u[i] = answer.u_nm
            res = answer.result
            if res is None:
                status[i] = math.nan
            else:
                status[i] = (res.J, res.iterations, res.converged, res.solve_time_us, res.u_nm, res.du_nm,
                             res.fallback, answer.reference_rad, answer.error_rad)
            if self.fused:
                self._enter(i)

    # -- the hand-over between JointLoop and the fused arrays ----------------------------------
    def _check_fused(self) -> None:
        """Hand back to :meth:`JointLoop.step` every fused joint whose loop has per-state work pending."""
        for i in list(self._fused_joints):
            loop = self._loops[i]
            if _per_state_work(loop) or loop._traj is not self._traj:
                self._leave(i)

    def _window_covers(self, stamp_ns: int) -> bool:
        """The reference block holds ``y_r(stamp + j dt)``, ``j = 0..N2``, for every fused joint."""
        dt = self._window_dt_ns
        rel = stamp_ns - self._window_t0_ns
        if rel % dt:
            return False
        if 0 <= rel and rel // dt + self._window_need <= self._window_len:
            return True
        assert self._traj is not None
        self._window_len = max(WINDOW_BLOCK, self._window_need)
        self._window = self._traj.positions_grid(stamp_ns, dt, self._window_len)
        self._window_t0_ns = stamp_ns
        return True

    def _fusable(self, loop: JointLoop) -> bool:
        gpc = loop.gpc
        traj = loop._traj
        if (traj is None or _per_state_work(loop) or loop.last_stamp_ns < 0 or not gpc.compiled or not gpc._started
                or (gpc._adaptive and not gpc._rls_mode)):
            return False
        if self._traj is None:
            self._traj = traj
            self._window_dt_ns = loop.dt_ns
        return traj is self._traj and loop.dt_ns == self._window_dt_ns

    def _enter(self, i: int) -> None:
        loop = self._loops[i]
        if not self._fusable(loop):
            return
        gpc = loop.gpc
        rls = gpc._adaptive
        model = gpc._cache if rls else gpc._fixed
        arrays: list[np.ndarray | None] = [gpc._yf, gpc._dyf, gpc._duf, gpc._U, gpc._out]
        arrays += list(model.packed) if model is not None else [None] * 6
        if rls:
            est = gpc.estimator
            arrays += [est.theta, est.P, est.theta0, est.kernel_settings, gpc._G, gpc._f, *gpc._apacked]
        else:
            arrays += [None] * 8
        for k, a in enumerate(arrays):
            if a is None:
                continue
            dtype = np.int64 if k in _INT_ARRAYS else np.float64
            if (a.dtype != dtype or a.ndim > 2 or not a.flags.aligned
                    or not (a.flags.f_contiguous if k in _F_ORDER else a.flags.c_contiguous)):
                return  # not the layout the kernels are called with: this joint steps per joint
        self._addr[i] = 0
        self._dims[i] = 0
        for k, a in enumerate(arrays):
            if a is not None:
                self._addr[i, k] = a.ctypes.data
                self._dims[i, k, :a.ndim] = a.shape
        self._held[i] = tuple(a for a in arrays if a is not None)
        self._fst[i] = (loop._last_y, loop._last_dy, loop.last_u_nm, loop.reset_jump_rad)
        counts = (gpc._quiet, 1 if gpc._cache is not None else 0, gpc.estimator.updates, gpc.estimator.skipped) \
            if rls else (0, 0, 0, 0)
        self._ist[i] = (loop.last_stamp_ns, loop.dt_ns, loop.steps, loop.fallbacks, loop._column, gpc._N1, gpc._N2,
                        MODE_RLS if rls else MODE_FIXED, *counts)
        self._active[i] = True
        self._fused_joints.add(i)
        self._window_need = max(self._window_need, gpc._N2 + 1)

    def _leave(self, i: int) -> None:
        loop = self._loops[i]
        gpc = loop.gpc
        f, s = self._fst[i], self._ist[i]
        if int(s[_I_STEPS]) != loop.steps:
            loop._overridden_run = 0
            loop._override_planned = False
        loop._last_y, loop._last_dy = float(f[_F_Y]), float(f[_F_DY])
        loop.last_u_nm = gpc.last_u_nm = float(f[_F_U])
        gpc._y_last = float(f[_F_Y])
        loop.last_stamp_ns = int(s[_I_STAMP])
        loop.steps, loop.fallbacks = int(s[_I_STEPS]), int(s[_I_FALLBACKS])
        if s[_I_MODE] == MODE_RLS:
            gpc._quiet = int(s[_I_QUIET])
            if s[_I_CACHE] == 0:
                gpc._cache = None
            gpc.estimator.updates, gpc.estimator.skipped = int(s[_I_UPDATES]), int(s[_I_SKIPPED])
        self._active[i] = False
        self._held[i] = None
        self._fused_joints.discard(i)


_LOADED = False


def _load_kernel() -> None:
    """Load :func:`fused_steps` (from numba's cache) once per process, so that the first state does not wait."""
    global _LOADED
    if not _LOADED:
        _LOADED = True
        nothing = np.zeros(0)
        fused_steps(0, nothing, nothing, np.zeros(0, dtype=np.bool_), np.zeros((0, _N_F)),
                    np.zeros((0, _N_I), dtype=np.int64), np.zeros((0, 0)), 0, np.zeros((0, _N_ARRAYS), dtype=np.int64),
                    np.zeros((0, _N_ARRAYS, 2), dtype=np.int64), nothing, np.zeros((0, len(STATUS_COLUMNS))),
                    np.zeros(0, dtype=np.bool_))


def warm() -> None:
    """Compile :func:`fused_steps` into numba's cache: an N-R and an RLS joint, 40 states on a ramp."""
    from gpc_controller.controller import GPCConfig

    dt_ns = 1_000_000
    traj = ReferenceTrajectory.from_knots(["a", "b"], 0, [0.0, 1.0], [[0.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]],
                                          [[0.0, 0.0], [0.0, 0.0]])
    loops = []
    for col, mode in enumerate(("nr", "rls")):
        loop = JointLoop(GPCConfig(mode=mode, Nu=3, N2=20, u_min=-1.0, u_max=1.0), dt_ns=dt_ns, reset_jump_rad=1.0)
        loop.set_reference(traj, col)
        loops.append(loop)
    arm = ArmLoop(loops)
    status = np.zeros((2, len(STATUS_COLUMNS)))
    y = np.zeros(2)
    effort = np.full(2, np.nan)
    for k in range(40):
        arm.step(k * dt_ns, y, y, effort, status)
