"""Compiled kernels (numba) of the per-step hot paths of :mod:`gpc_controller`.

Each kernel is a line-by-line transcription of a plain reference implementation kept next to its
equations; the tests (``tests/test_kernels.py``) check them against each other on random problems:

- :func:`nr_solve`: the start point and Newton-Raphson iteration of
  :class:`~gpc_controller.minimizers.NewtonRaphson` (eqs. 20-25, the crash start
  :meth:`~gpc_controller.minimizers.NewtonRaphson.start_point` and the plain-float loop);
- :func:`rls_update`: :meth:`~gpc_controller.rls.RLSEstimator.update` (eqs. 11-19 with the dead zone,
  the trace bound and the b0 projection);
- :func:`adaptive_prediction`: G (eq. 7) and the T-filtered free response (eq. 8) of an estimate,
  :func:`~gpc_controller.predictor.step_response_fast` and
  :func:`~gpc_controller.predictor.free_response_t`;
- :func:`analytic_law`: eq. (10) by Cholesky;
- :func:`fixed_step` and :func:`adaptive_step`: one whole :meth:`~gpc_controller.controller.JointGPC.step`
  on preallocated state arrays (filtering by 1/T, estimate, prediction, minimisation, history shift);
  their ``*_packed`` forms take the per-configuration constants as one float and one int vector
  (:func:`pack_fixed`, :func:`pack_adaptive`), which is how the controller calls them;
- :data:`monotonic_ns`: the monotonic clock inside a kernel (the fused arm step of
  :mod:`gpc_controller.arm_loop` times each joint's solve with it).

Same operations in the same order as the references, so results agree bitwise except where a
reference calls LAPACK (the Cholesky of eq. 10, the LU of N-R for ``Nu > 3``): there a plain loop
replaces it and agreement is to rounding. ``NUMBA_DISABLE_JIT=1`` runs this same code as Python.

``python -m gpc_controller.kernels --warm`` compiles every kernel into numba's cache.
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from numba import config as numba_config
from numba import njit, types
from numba.extending import intrinsic

# NR_PAR layout (floats) and NR_IPAR layout (ints) of nr_solve; built by NewtonRaphson.
P_UMIN, P_UMAX, P_S, P_S2, P_EPSB, P_EPS, P_FLOOR, P_MARGIN, P_INNER = 0, 1, 2, 3, 4, 5, 6, 7, 8
P_NEAR_HI, P_NEAR_LO, P_DMAX, P_TAU, P_ARMIJO, P_LIM = 9, 10, 11, 12, 13, 14
P_LO_B, P_HI_B, P_LO_I, P_HI_I, P_LO_M, P_HI_M = 15, 16, 17, 18, 19, 20
N_PAR = 21
I_MAX_ITER, I_BACKTRACKS, I_CRASH, I_PRIMAL = 0, 1, 2, 3
N_IPAR = 4

NR_OK, NR_SINGULAR = 0, 1
"""Status of :func:`nr_solve`: done, or the Newton system was singular (a SolverError)."""

RLS_SKIPPED, RLS_UPDATED, RLS_RESET, RLS_SOFTEN = 0, 1, 2, 3
"""Outcome of :func:`rls_update`: dead zone, update, update then reset to the prior, update then P reset."""

MATVEC_FLOATS_NU = 3  # as gpc_controller.minimizers: above it Q U is one BLAS product (np.dot)


# ---------------------------------------------------------------------------------- helpers
CLOCK_MONOTONIC = 1
"""Linux's clock id of ``time.perf_counter`` and ``time.monotonic``."""


@intrinsic
def _monotonic_ns_intrinsic(typingctx):  # type: ignore[no-untyped-def]
    """``clock_gettime(CLOCK_MONOTONIC)`` in ns, called by name (a cached kernel may not hold a ctypes pointer)."""
    from llvmlite import ir
    from numba.core import cgutils

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        i64 = ir.IntType(64)
        timespec = ir.LiteralStructType([i64, i64])
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), timespec.as_pointer()])
        clock_gettime = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(clock_gettime, [ir.Constant(ir.IntType(32), CLOCK_MONOTONIC), ts])
        sec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 0))
        nsec = builder.load(cgutils.gep_inbounds(builder, ts, 0, 1))
        return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

    return types.int64(), codegen


monotonic_ns = time.perf_counter_ns if numba_config.DISABLE_JIT else _monotonic_ns_intrinsic
"""The monotonic clock in ns inside a kernel (``time.perf_counter_ns`` when the kernels run as Python)."""


@njit(cache=True)
def _pymin(x: np.ndarray, n: int) -> float:
    """Python's ``min`` of a list (a NaN entry compares False, as there)."""
    m = x[0]
    for i in range(1, n):
        if x[i] < m:
            m = x[i]
    return m


@njit(cache=True)
def _pymax(x: np.ndarray, n: int) -> float:
    m = x[0]
    for i in range(1, n):
        if x[i] > m:
            m = x[i]
    return m


@njit(cache=True)
def _pysum(x: np.ndarray, n: int) -> float:
    acc = 0.0
    for i in range(n):
        acc += x[i]
    return acc


@njit(cache=True)
def trace(P: np.ndarray) -> float:
    """``np.trace(P)`` with numpy's summation order (sequential below 8 terms, 8-way pairwise above)."""
    n = P.shape[0]
    if n < 8:
        acc = 0.0
        for i in range(n):
            acc += P[i, i]
        return acc
    r = np.empty(8)
    for j in range(8):
        r[j] = P[j, j]
    i = 8
    while i < n - n % 8:
        for j in range(8):
            r[j] += P[i + j, i + j]
        i += 8
    acc = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        acc += P[i, i]
        i += 1
    return acc


@njit(cache=True)
def _cholesky(Q: np.ndarray, F: np.ndarray, nf: int, L: np.ndarray) -> bool:
    """Lower Cholesky of ``Q[F][:, F]`` into ``L`` (minimizers.cholesky_floats); False if not PD."""
    for j in range(nf):
        for k in range(nf):
            L[j, k] = 0.0
    for j in range(nf):
        d = Q[F[j], F[j]]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        L[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, nf):
            acc = Q[F[i], F[j]]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc * inv
    return True


@njit(cache=True)
def _cholesky_solve(L: np.ndarray, nf: int, y: np.ndarray) -> None:
    """``L L' x = y`` in place (minimizers.cholesky_solve_floats)."""
    for i in range(nf):
        acc = y[i]
        for k in range(i):
            acc -= L[i, k] * y[k]
        y[i] = acc / L[i, i]
    for i in range(nf - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, nf):
            acc -= L[k, i] * y[k]
        y[i] = acc / L[i, i]


@njit(cache=True)
def _free_solve(Q: np.ndarray, n: int, L: np.ndarray, F: np.ndarray, nf: int, U: np.ndarray, c: np.ndarray) -> None:
    """``U_F = -Q_FF^-1 (c_F + Q_FA U_A)`` in place (NewtonRaphson._free_solve)."""
    for k in range(nf):
        U[F[k]] = 0.0
    x = np.empty(nf)
    for k in range(nf):
        i = F[k]
        acc = c[i]
        for j in range(n):
            acc += Q[i, j] * U[j]
        x[k] = -acc
    _cholesky_solve(L, nf, x)
    for k in range(nf):
        U[F[k]] = x[k]


@njit(cache=True)
def _gradient(Q: np.ndarray, n: int, U: np.ndarray, c: np.ndarray, g: np.ndarray) -> None:
    """``g = Q U + c`` as the crash computes it (``sum(map(mul, q_i, U), c_i)``, or BLAS above 3)."""
    if n > MATVEC_FLOATS_NU:
        QU = np.dot(Q, U)
        for i in range(n):
            g[i] = QU[i] + c[i]
    else:
        for i in range(n):
            acc = c[i]
            for j in range(n):
                acc += Q[i, j] * U[j]
            g[i] = acc


@njit(cache=True)
def _lu_solve(Q: np.ndarray, n: int, hq: np.ndarray, b: np.ndarray, x: np.ndarray) -> bool:
    """``(Q with diagonal hq) x = b`` by minimizers.ludcmp/lubksb; False on a zero pivot."""
    A = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            A[i, j] = Q[i, j]
        A[i, i] = hq[i]
    piv = np.arange(n)
    for k in range(n):
        p = k
        big = abs(A[k, k])
        for i in range(k + 1, n):
            v = abs(A[i, k])
            if v > big:
                big = v
                p = i
        if big == 0.0:
            return False
        if p != k:
            for j in range(n):
                t = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = t
            t2 = piv[k]
            piv[k] = piv[p]
            piv[p] = t2
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            m = A[i, k] * inv
            A[i, k] = m
            if m != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= m * A[k, j]
    for i in range(n):
        x[i] = b[piv[i]]
    for i in range(1, n):
        acc = x[i]
        for j in range(i):
            acc -= A[i, j] * x[j]
        x[i] = acc
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for j in range(i + 1, n):
            acc -= A[i, j] * x[j]
        x[i] = acc / A[i, i]
    return True


@njit(cache=True)
def _hsolve(Q: np.ndarray, n: int, hq: np.ndarray, b: np.ndarray, x: np.ndarray) -> bool:
    """NewtonRaphson._hsolve: Nu = 1, 2 unrolled, LU with partial pivoting above."""
    if n == 1:
        if hq[0] == 0.0:
            return False
        x[0] = b[0] / hq[0]
        return True
    if n == 2:
        q01 = Q[0, 1]
        q10 = Q[1, 0]
        a00 = hq[0]
        a11 = hq[1]
        b0 = b[0]
        b1 = b[1]
        if abs(q10) > abs(a00):
            a00, q01, q10, a11, b0, b1 = q10, a11, a00, q01, b1, b0
        if a00 == 0.0:
            return False
        m = q10 * (1.0 / a00)
        u11 = a11 - m * q01
        if u11 == 0.0:
            return False
        x1 = (b1 - m * b0) / u11
        x[0] = (b0 - q01 * x1) / a00
        x[1] = x1
        return True
    return _lu_solve(Q, n, hq, b, x)


@njit(cache=True)
def _cost(Q: np.ndarray, n: int, U: np.ndarray, c: np.ndarray, par: np.ndarray) -> float:
    """NewtonRaphson.cost_floats (``inf`` outside the open box)."""
    umin = par[P_UMIN]
    umax = par[P_UMAX]
    lo_b = par[P_LO_B]
    hi_b = par[P_HI_B]
    s = par[P_S]
    val = 0.0
    for i in range(n):
        ui = U[i]
        if not umin < ui < umax:
            return math.inf
        acc = 0.0
        for k in range(n):
            acc += Q[i, k] * U[k]
        val += ui * (0.5 * acc + c[i]) + s * (1.0 / (ui - lo_b) + 1.0 / (hi_b - ui))
    return val


@njit(cache=True)
def _project(n: int, v: np.ndarray, par: np.ndarray, out: np.ndarray) -> None:
    """NewtonRaphson._project: ``v`` clipped into ``[u_min + margin, u_max - margin]``, NaN to the centre."""
    lo = par[P_UMIN] + par[P_MARGIN]
    hi = par[P_UMAX] - par[P_MARGIN]
    mid = 0.5 * (par[P_UMIN] + par[P_UMAX])
    for i in range(n):
        x = v[i]
        out[i] = mid if x != x else lo if x < lo else hi if x > hi else x


# ------------------------------------------------------------------------- N-R start point
@njit(cache=True)
def _place(n: int, act: np.ndarray, U: np.ndarray, g: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray,
           par: np.ndarray) -> None:
    """NewtonRaphson._place: the active inputs onto the barrier's central path."""
    s = par[P_S]
    eb = par[P_EPSB]
    dmin = par[P_INNER]
    dmax = par[P_DMAX]
    for i in range(n):
        a = act[i]
        if a == 0:
            continue
        if s > 0.0:
            m = -g[i] if a > 0 else g[i]
            d = math.sqrt(s / m) - eb if m > 0.0 else dmax
            if Qd[i] > 0.0 and Qd[i] * (d + eb) > 0.1 * m and dcurv[i] < d:
                d = dcurv[i]
        else:
            d = par[P_MARGIN]
        d = dmin if d < dmin else dmax if d > dmax else d
        U[i] = par[P_UMAX] - d if a > 0 else par[P_UMIN] + d


@njit(cache=True)
def _place_all(n: int, c: np.ndarray, a: int, urs_hi: np.ndarray, urs_lo: np.ndarray, Qd: np.ndarray,
               dcurv: np.ndarray, par: np.ndarray, U: np.ndarray, pre: np.ndarray) -> bool:
    """NewtonRaphson._place_all; ``pre`` rows: cb, h, hq, rhs, delta of the first Newton iteration."""
    s = par[P_S]
    if not s > 0.0:
        return False
    s2 = par[P_S2]
    eb = par[P_EPSB]
    lo_b = par[P_LO_B]
    hi_b = par[P_HI_B]
    dmin = par[P_INNER]
    dmax = par[P_DMAX]
    if a > 0:
        ub = par[P_UMAX]
        sg = -1.0
        urs_b = urs_hi
    else:
        ub = par[P_UMIN]
        sg = 1.0
        urs_b = urs_lo
    for i in range(n):
        ci = c[i]
        t = ci + urs_b[i]
        m = sg * t
        if not 0.0 <= m < math.inf:
            return False
        if m > 0.0:
            d = math.sqrt(s / m) - eb
            if dcurv[i] < d and Qd[i] * (d + eb) > 0.1 * m:
                d = dcurv[i]
            ui = ub + sg * (dmin if d < dmin else dmax if d > dmax else d)
        else:
            ui = ub + sg * dmax
        U[i] = ui
        dl = ui - ub
        ia = 1.0 / (ui - lo_b)
        ib = 1.0 / (hi_b - ui)
        a2 = ia * ia
        b2 = ib * ib
        bg = s * (b2 - a2)
        pre[0, i] = ci + bg
        hi = s2 * (a2 * ia + b2 * ib)
        pre[1, i] = hi
        pre[2, i] = Qd[i] + hi
        pre[3, i] = hi * dl - (t + bg)
        pre[4, i] = dl
    return True


@njit(cache=True)
def _primal_active_set(Q: np.ndarray, n: int, c: np.ndarray, x0: np.ndarray, par: np.ndarray, ipar: np.ndarray,
                       act: np.ndarray, x: np.ndarray, g: np.ndarray, F: np.ndarray, L: np.ndarray) -> int:
    """NewtonRaphson._primal_active_set; returns the number of free inputs (``F[:nf]``), -1 for None,
    -2 for a failed Cholesky (a SolverError)."""
    umin = par[P_UMIN]
    umax = par[P_UMAX]
    for i in range(n):
        v = x0[i]
        x[i] = umin if v < umin else umax if v > umax else v
        act[i] = 1 if x[i] >= umax else -1 if x[i] <= umin else 0
    xs = np.empty(n)
    for _ in range(ipar[I_PRIMAL] * n):
        nf = 0
        for i in range(n):
            if act[i] == 0:
                F[nf] = i
                nf += 1
        if nf:
            if not _cholesky(Q, F, nf, L):
                return -2
            for i in range(n):
                xs[i] = x[i]
            _free_solve(Q, n, L, F, nf, xs, c)
            if not math.isfinite(_pysum(xs, n)):
                return -1
            alpha = 1.0
            block = -1
            for k in range(nf):
                i = F[k]
                d = xs[i] - x[i]
                if d > 0.0 and xs[i] > umax:
                    t = (umax - x[i]) / d
                    if t < alpha:
                        alpha = t
                        block = i
                elif d < 0.0 and xs[i] < umin:
                    t = (umin - x[i]) / d
                    if t < alpha:
                        alpha = t
                        block = i
            if block >= 0:
                for k in range(nf):
                    i = F[k]
                    x[i] += alpha * (xs[i] - x[i])
                act[block] = 1 if xs[block] > umax else -1
                x[block] = umax if act[block] > 0 else umin
                continue
            for k in range(nf):
                x[F[k]] = xs[F[k]]
        _gradient(Q, n, x, c, g)
        if not math.isfinite(_pysum(g, n)):
            return -1
        worst = 0.0
        wi = -1
        for i in range(n):
            a = act[i]
            v = g[i] if a > 0 else -g[i] if a < 0 else 0.0
            if v > worst:
                worst = v
                wi = i
        if wi < 0:
            return nf
        act[wi] = 0
    return -1


@njit(cache=True)
def _crash(Q: np.ndarray, n: int, c: np.ndarray, U_unc: np.ndarray, U_prev: np.ndarray, has_prev: bool,
           rowsum: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray, par: np.ndarray, ipar: np.ndarray,
           U: np.ndarray) -> int:
    """NewtonRaphson.crash into ``U``; returns 1 (ok), 0 (not settled) or -1 (a SolverError was raised)."""
    umin = par[P_UMIN]
    umax = par[P_UMAX]
    hi_n = par[P_NEAR_HI]
    lo_n = par[P_NEAR_LO]
    act = np.zeros(n, dtype=np.int64)
    if has_prev and (_pymax(U_prev, n) > hi_n or _pymin(U_prev, n) < lo_n):
        for i in range(n):
            w = U_prev[i]
            act[i] = 1 if w > hi_n else -1 if w < lo_n else 0
    else:
        for i in range(n):
            v = U_unc[i]
            act[i] = 1 if v > umax else -1 if v < umin else 0
    cmax = ipar[I_CRASH]
    seen = np.zeros((max(cmax, 1), n), dtype=np.int64)
    n_seen = 0
    ok = False
    F = np.empty(n, dtype=np.int64)
    nf = 0
    L = np.zeros((n, n))
    g = np.zeros(n)
    have_U = False
    have_g = False
    for _ in range(cmax):
        repeat = False
        for r in range(n_seen):
            same = True
            for i in range(n):
                if seen[r, i] != act[i]:
                    same = False
                    break
            if same:
                repeat = True
                break
        if repeat:
            break
        for i in range(n):
            seen[n_seen, i] = act[i]
        n_seen += 1
        nf = 0
        for i in range(n):
            a = act[i]
            U[i] = umax if a > 0 else umin if a < 0 else 0.0
            if a == 0:
                F[nf] = i
                nf += 1
        have_U = True
        if nf:
            if not _cholesky(Q, F, nf, L):
                return -1
            _free_solve(Q, n, L, F, nf, U, c)
            if not math.isfinite(_pysum(U, n)):
                break
        all_same = True
        for i in range(1, n):
            if act[i] != act[0]:
                all_same = False
        if nf == 0 and all_same:
            ub = U[0]
            for i in range(n):
                g[i] = c[i] + ub * rowsum[i]
        else:
            _gradient(Q, n, U, c, g)
        have_g = True
        changed = False
        for i in range(n):
            a = act[i]
            if a == 0:
                if U[i] > umax:
                    act[i] = 1
                    changed = True
                elif U[i] < umin:
                    act[i] = -1
                    changed = True
            elif (g[i] > 0.0) if a > 0 else (g[i] < 0.0):
                act[i] = 0
                changed = True
        if not changed:
            ok = True
            break
    if not have_U or not math.isfinite(_pysum(U, n) + (_pysum(g, n) if have_g else 0.0)):
        _project(n, U_unc, par, U)
        return 0
    if not ok:
        if has_prev and math.isfinite(_pysum(U_prev, n)):
            x0 = U_prev.copy()
        else:
            x0 = U.copy()
        nf = _primal_active_set(Q, n, c, x0, par, ipar, act, U, g, F, L)
        if nf == -2:
            return -1
        if nf < 0:
            tmp = U.copy()
            _project(n, tmp, par, U)
            return 0
    _place(n, act, U, g, Qd, dcurv, par)
    if nf:
        _free_solve(Q, n, L, F, nf, U, c)
        lo = umin + par[P_MARGIN]
        hi = umax - par[P_MARGIN]
        for k in range(nf):
            i = F[k]
            v = U[i]
            U[i] = lo if v < lo else hi if v > hi else v
    return 1


@njit(cache=True)
def start_point(Q: np.ndarray, c: np.ndarray, U_unc: np.ndarray, U_prev: np.ndarray, has_prev: bool,
                rowsum: np.ndarray, urs_hi: np.ndarray, urs_lo: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray,
                par: np.ndarray, ipar: np.ndarray, U: np.ndarray, pre: np.ndarray) -> bool:
    """NewtonRaphson.start_point into ``U``; True when ``pre`` holds the first Newton iteration's terms."""
    n = c.shape[0]
    lo = par[P_LO_M]
    hi = par[P_HI_M]
    inside = True
    for i in range(n):
        if not lo < U_unc[i] < hi:
            inside = False
            break
    if inside:
        for i in range(n):
            U[i] = U_unc[i]
        return False
    a = 0
    if has_prev:
        a = 1 if _pymin(U_prev, n) > par[P_NEAR_HI] else -1 if _pymax(U_prev, n) < par[P_NEAR_LO] else 0
    if a == 0:
        a = 1 if _pymin(U_unc, n) > par[P_UMAX] else -1 if _pymax(U_unc, n) < par[P_UMIN] else 0
    if a != 0:
        if _place_all(n, c, a, urs_hi, urs_lo, Qd, dcurv, par, U, pre):
            return True
    st = _crash(Q, n, c, U_unc, U_prev, has_prev, rowsum, Qd, dcurv, par, ipar, U)
    if st == -1:
        _project(n, U_unc, par, U)
    if st == 1:
        return False
    Uq = np.empty(n)
    finite = True
    for i in range(n):
        v = U_prev[i]
        Uq[i] = lo if v < lo else hi if v > hi else v
        if Uq[i] != Uq[i]:
            finite = False
    if finite and _cost(Q, n, Uq, c, par) < _cost(Q, n, U, c, par):
        for i in range(n):
            U[i] = Uq[i]
    return False


# ------------------------------------------------------------------------- N-R iteration
@njit(cache=True)
def _hold_inside(Q: np.ndarray, n: int, Un: np.ndarray, c: np.ndarray, par: np.ndarray) -> float:
    lo = par[P_LO_I]
    hi = par[P_HI_I]
    for i in range(n):
        v = Un[i]
        Un[i] = lo if v < lo else hi if v > hi else v
    return _cost(Q, n, Un, c, par)


@njit(cache=True)
def newton(Q: np.ndarray, c: np.ndarray, U: np.ndarray, use_pre: bool, pre: np.ndarray, Qd: np.ndarray,
           par: np.ndarray, ipar: np.ndarray) -> tuple[int, bool, float, int]:
    """NewtonRaphson._solve_small from ``U`` (in place): damped Newton on eqs. (20)-(25).

    Returns ``iterations, converged, cost, status`` (:data:`NR_OK` or :data:`NR_SINGULAR`).
    """
    n = c.shape[0]
    s = par[P_S]
    s2 = par[P_S2]
    umin = par[P_UMIN]
    umax = par[P_UMAX]
    lo_b = par[P_LO_B]
    hi_b = par[P_HI_B]
    lo_i = par[P_LO_I]
    hi_i = par[P_HI_I]
    eps = par[P_EPS]
    tau = par[P_TAU]
    lim = par[P_LIM]
    armijo = par[P_ARMIJO]
    max_iter = ipar[I_MAX_ITER]
    max_bt = ipar[I_BACKTRACKS]
    cb = np.empty(n)
    h = np.empty(n)
    hq = np.empty(n)
    g = np.empty(n)
    QU = np.empty(n)
    p = np.empty(n)
    Un = np.empty(n)
    have_rhs = use_pre
    if use_pre:
        for i in range(n):
            cb[i] = pre[0, i]
            h[i] = pre[1, i]
            hq[i] = pre[2, i]
    else:
        for i in range(n):
            v = U[i]
            U[i] = lo_i if v < lo_i else hi_i if v > hi_i else v
        chk = _pysum(U, n)
        if chk != chk:
            for i in range(n):
                U[i] = 0.5 * (umin + umax)
    phi = math.nan
    have_phi = False
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        have_QU = False
        if have_rhs:
            y = np.empty(n)
            if not _hsolve(Q, n, hq, pre[3], y):
                return it, False, math.nan, NR_SINGULAR
            for i in range(n):
                p[i] = pre[4, i] - y[i]
            have_rhs = False
        else:
            if n > MATVEC_FLOATS_NU:
                QU[:] = np.dot(Q, U)
            else:
                for i in range(n):
                    acc = 0.0
                    for k in range(n):
                        acc += Q[i, k] * U[k]
                    QU[i] = acc
            have_QU = True
            for i in range(n):
                ui = U[i]
                a = 1.0 / (ui - lo_b)
                b = 1.0 / (hi_b - ui)
                a2 = a * a
                b2 = b * b
                bg = s * (b2 - a2)
                ci = c[i]
                cb[i] = ci + bg
                g[i] = QU[i] + ci + bg
                hi = s2 * (a2 * a + b2 * b)
                h[i] = hi
                hq[i] = Qd[i] + hi
            if not _hsolve(Q, n, hq, g, p):
                return it, False, math.nan, NR_SINGULAR
        small = True
        r = 0.0
        quad = 0.0
        bar = 0.0
        pole = False
        for i in range(n):
            d = p[i]
            ui = U[i]
            if d > 0.0:
                if d > lim and d > eps * (ui if ui > 0.0 else -ui):
                    small = False
                if d > tau * (ui - umin):
                    x = d / (ui - umin)
                    if x > r:
                        r = x
            elif d < 0.0:
                if -d > lim and -d > eps * (ui if ui > 0.0 else -ui):
                    small = False
                if -d > tau * (umax - ui):
                    x = -d / (umax - ui)
                    if x > r:
                        r = x
            un = ui - d
            Un[i] = un
            if not pole:
                quad += un * (0.5 * (h[i] * d - cb[i]) + c[i])
                da = un - lo_b
                db = hi_b - un
                if da == 0.0 or db == 0.0:
                    pole = True
                else:
                    bar += 1.0 / da + 1.0 / db
        if pole:  # the full step lands on a pole: outside the box (NewtonRaphson._step_test)
            small = True
            r = 0.0
            floor = par[P_FLOOR]
            for i in range(n):
                d = p[i]
                ui = U[i]
                au = abs(ui)
                if abs(d) > eps * (au if not floor > au else floor):
                    small = False
                if d > 0.0:
                    x = d / (ui - umin)
                    if x > r:
                        r = x
                elif d < 0.0:
                    x = -d / (umax - ui)
                    if x > r:
                        r = x
            phin = math.nan
        else:
            phin = quad + s * bar
        if phin == phin and (_pymin(Un, n) < lo_i or _pymax(Un, n) > hi_i):
            phin = _hold_inside(Q, n, Un, c, par)
        if r > tau or not small:
            if not have_QU:
                QU[:] = np.dot(Q, U)
                for i in range(n):
                    g[i] = QU[i] + cb[i]
            alpha = tau / r if r > tau else 1.0
            if not small and not have_phi:
                phi = 0.0
                for i in range(n):
                    ui = U[i]
                    phi += ui * (0.5 * QU[i] + c[i]) + s * (1.0 / (ui - lo_b) + 1.0 / (hi_b - ui))
            slope = 0.0
            if not small:
                for i in range(n):
                    slope -= g[i] * p[i]
                slope *= armijo
            for k in range(max_bt):
                if k or alpha != 1.0 or phin != phin:
                    phin = 0.0
                    for i in range(n):
                        d = p[i]
                        un = U[i] - alpha * d
                        Un[i] = un
                        phin += un * (0.5 * (QU[i] + alpha * (h[i] * d - g[i])) + c[i]) + s * (
                            1.0 / (un - lo_b) + 1.0 / (hi_b - un))
                    if _pymin(Un, n) < lo_i or _pymax(Un, n) > hi_i:
                        phin = _hold_inside(Q, n, Un, c, par)
                if small or phin <= phi + alpha * slope:
                    break
                alpha *= 0.5
        for i in range(n):
            U[i] = Un[i]
        phi = phin
        have_phi = True
        if small:
            converged = phi - phi == 0.0
            break
    return it, converged, phi, NR_OK


@njit(cache=True)
def nr_solve(Q: np.ndarray, c: np.ndarray, U_unc: np.ndarray, U_prev: np.ndarray, rowsum: np.ndarray,
             urs_hi: np.ndarray, urs_lo: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray, par: np.ndarray,
             ipar: np.ndarray, U: np.ndarray) -> tuple[int, bool, float, int]:
    """Start point (:func:`start_point`) then :func:`newton`, the solution in ``U``."""
    pre = np.empty((5, c.shape[0]))
    use_pre = start_point(Q, c, U_unc, U_prev, True, rowsum, urs_hi, urs_lo, Qd, dcurv, par, ipar, U, pre)
    return newton(Q, c, U, use_pre, pre, Qd, par, ipar)


# ------------------------------------------------------------------------------------ RLS
@njit(cache=True)
def rls_update(theta: np.ndarray, P: np.ndarray, phi: np.ndarray, y: float, mu: float, dead_zone: float,
               trace_max: float, na: int, b0_min_ratio: float, b0_sign: float, b0_min: float) -> int:
    """RLSEstimator.update, eqs. (16)-(19), in place on ``theta`` and ``P``.

    Returns :data:`RLS_SKIPPED` (dead zone), :data:`RLS_UPDATED`, or :data:`RLS_RESET` /
    :data:`RLS_SOFTEN` when the caller must reset the estimate / the covariance.
    """
    e = y - np.dot(theta, phi)
    if not abs(e) > dead_zone:
        return RLS_SKIPPED
    Pphi = np.dot(P, phi)
    den = mu + np.dot(phi, Pphi)
    inv_den = 1.0 / den
    k = e * inv_den
    n = theta.shape[0]
    for i in range(n):
        theta[i] += k * Pphi[i]
    for i in range(n):
        for j in range(n):
            P[i, j] -= Pphi[i] * Pphi[j] * inv_den
    tr = trace(P) / mu
    if tr > trace_max:
        sc = trace_max / (tr * mu)
        for i in range(n):
            for j in range(n):
                P[i, j] *= sc
    else:
        for i in range(n):
            for j in range(n):
                P[i, j] /= mu
    if b0_min_ratio > 0.0:
        b0 = theta[na] * b0_sign
        if b0 < b0_min:
            theta[na] = b0_sign * b0_min
    finite = True
    for i in range(n):
        if not math.isfinite(theta[i]):
            finite = False
    if not (finite and math.isfinite(tr)):
        return RLS_RESET
    dmin = P[0, 0]
    for i in range(1, n):
        if P[i, i] < dmin:
            dmin = P[i, i]
    if not den > 0.0 or dmin <= 0.0:
        return RLS_SOFTEN
    return RLS_UPDATED


@njit(cache=True)
def rls_reset(theta: np.ndarray, P: np.ndarray, theta0: np.ndarray, p0: np.ndarray, prior: bool) -> None:
    """RLSEstimator.reset (``prior``) or .soften in place: ``P = diag(p0)`` (P(0)), theta to the prior if asked."""
    n = theta.shape[0]
    if prior:
        for i in range(n):
            theta[i] = theta0[i]
    for i in range(n):
        for j in range(n):
            P[i, j] = p0[i] if i == j else 0.0


# ----------------------------------------------------------------------------- prediction
@njit(cache=True)
def adaptive_prediction(theta: np.ndarray, na: int, d: int, tp: np.ndarray, yf: np.ndarray, duf: np.ndarray,
                        N1: int, N2: int, G: np.ndarray, f: np.ndarray) -> None:
    """G (rows N1..N2, eq. 7) and the T-filtered free response f (eq. 8) of ``theta`` into ``G``, ``f``.

    JointGPC._adaptive_prediction: Delta A and ``q^-d B`` from theta, then
    predictor.step_response_fast and predictor.free_response_t.
    """
    nth = theta.shape[0]
    nb1 = nth - na
    na1 = na + 1
    at = np.empty(na1 + 1)
    # a_poly = [1, -theta_a]; at = [a0, a_i - a_{i-1}, -a_na]
    at[0] = 1.0
    prev = 1.0
    for i in range(1, na + 1):
        ai = -theta[i - 1]
        at[i] = ai - prev
        prev = ai
    at[na1] = -prev
    nbd1 = d + nb1
    bd = np.zeros(nbd1)
    for k in range(nb1):
        bd[d + k] = theta[na + k]
    # step response g_1 .. g_N2
    ybuf = np.zeros(na1 + N2)
    for j in range(1, N2 + 1):
        acc = bd[j - 1] if j - 1 < nbd1 else 0.0
        base = na1 + j - 1
        for i in range(1, na1 + 1):
            acc -= at[i] * ybuf[base - i]
        ybuf[base] = acc
    Nu = G.shape[1]
    nrow = N2 - N1 + 1
    for k in range(Nu):
        for r in range(nrow):
            j = N1 + r - k  # G[r, k] = g_j, j >= 1
            G[r, k] = ybuf[na1 + j - 1] if j >= 1 else 0.0
    # free response with T (zero coefficients skipped, as free_response_t)
    nt = tp.shape[0] - 1
    ny = yf.shape[0]
    nd = duf.shape[0]
    ys = np.zeros(ny + N2)
    dus = np.zeros(nd + N2)
    for m in range(ny):
        ys[m] = yf[ny - 1 - m]
    for m in range(nd):
        dus[m] = duf[nd - 1 - m]
    for j in range(N2):
        p = nd + j
        d_new = 0.0
        for i in range(1, nt + 1):
            if tp[i] != 0.0:
                d_new += -tp[i] * dus[p - i]
        dus[p] = d_new
        q = ny + j
        acc = 0.0
        for i in range(1, na1 + 1):
            if at[i] != 0.0:
                acc += -at[i] * ys[q - i]
        for k in range(nbd1):
            if bd[k] != 0.0:
                acc += bd[k] * dus[p - k]
        ys[q] = acc
        for i in range(1, nt + 1):
            if tp[i] != 0.0:
                acc += tp[i] * ys[q - i]
        if j >= N1 - 1:
            f[j - N1 + 1] = acc


@njit(cache=True)
def analytic_law(G: np.ndarray, f: np.ndarray, w: np.ndarray, lam: np.ndarray, u0: float) -> tuple[float, float]:
    """Eq. (10): ``du = (G'G + Lambda)^-1 G'(w - f)`` by Cholesky; returns ``u0 + du(t)`` and J of eq. (4).

    (JointGPC._analytic_adaptive; NaN, NaN when ``G'G + Lambda`` is not positive definite.)
    """
    nw = G.shape[0]
    nu = G.shape[1]
    H = np.empty((nu, nu))
    for i in range(nu):
        for j in range(nu):
            acc = 0.0
            for r in range(nw):
                acc += G[r, i] * G[r, j]
            H[i, j] = acc
        H[i, i] += lam[i]
    e = np.empty(nw)
    for r in range(nw):
        e[r] = w[r] - f[r]
    b = np.empty(nu)
    for i in range(nu):
        acc = 0.0
        for r in range(nw):
            acc += G[r, i] * e[r]
        b[i] = acc
    F = np.arange(nu)
    L = np.empty((nu, nu))
    if not _cholesky(H, F, nu, L):
        return math.nan, math.nan
    _cholesky_solve(L, nu, b)
    J = 0.0
    for r in range(nw):
        acc = 0.0
        for i in range(nu):
            acc += G[r, i] * b[i]
        res = acc - e[r]
        J += res * res
    reg = 0.0
    for i in range(nu):
        reg += b[i] * (lam[i] * b[i])
    return u0 + b[0], J + reg


# ------------------------------------------------------------------------ the whole step
@njit(cache=True)
def filter_and_estimate(y: float, tc: np.ndarray, yf: np.ndarray, dyf: np.ndarray, duf: np.ndarray, d: int,
                        adaptive: bool, theta: np.ndarray, P: np.ndarray, theta0: np.ndarray,
                        rp: np.ndarray, out: np.ndarray) -> int:
    """First half of JointGPC.step: ``y_f = y / T``, the RLS update on the filtered increments
    (eq. 14), the shift of the y_f and dy_f histories. ``rp = [mu, dead_zone, trace_max, b0_min_ratio,
    b0_sign, b0_min, delta, diag(P(0))]``. Returns the RLS outcome (the reset is done here); ``out[6] = trace(P)``."""
    nt = tc.shape[0]
    yf_now = y
    for i in range(nt):
        yf_now -= tc[i] * yf[i]
    dy = yf_now - yf[0]
    na = dyf.shape[0]
    status = RLS_SKIPPED
    if adaptive:
        nth = theta.shape[0]
        phi = np.empty(nth)
        for i in range(na):
            phi[i] = dyf[i]
        for i in range(nth - na):
            phi[na + i] = duf[d + i]
        status = rls_update(theta, P, phi, dy, rp[0], rp[1], rp[2], na, rp[3], rp[4], rp[5])
        if status == RLS_RESET:
            rls_reset(theta, P, theta0, rp[7:], True)
        elif status == RLS_SOFTEN:
            rls_reset(theta, P, theta0, rp[7:], False)
        out[6] = trace(P)
    for i in range(yf.shape[0] - 1, 0, -1):
        yf[i] = yf[i - 1]
    yf[0] = yf_now
    if na:
        for i in range(na - 1, 0, -1):
            dyf[i] = dyf[i - 1]
        dyf[0] = dy
    return status


@njit(cache=True)
def finish(u: float, J: float, u0: float, fallback: bool, umin: float, umax: float, tc: np.ndarray,
            duf: np.ndarray, out: np.ndarray) -> None:
    """Last part of JointGPC.step: non-finite guard, saturation, the du_f history; out = [u, du, J, fallback]."""
    if not math.isfinite(u):
        fallback = True
        u = u0
    if not math.isfinite(J):
        J = math.inf
    if umin > u:
        u = umin
    if umax < u:
        u = umax
    du = u - u0
    duf_now = du
    for i in range(tc.shape[0]):
        duf_now -= tc[i] * duf[i]
    for i in range(duf.shape[0] - 1, 0, -1):
        duf[i] = duf[i - 1]
    duf[0] = duf_now
    out[0] = u
    out[1] = du
    out[2] = J
    out[3] = 1.0 if fallback else 0.0


@njit(cache=True)
def fixed_solve(yf: np.ndarray, duf: np.ndarray, yr: np.ndarray, N1: int, N2: int, u0: float, rls_mode: bool,
                Mz: np.ndarray, z: np.ndarray, H11: float, Q: np.ndarray, rowsum: np.ndarray, urs_hi: np.ndarray,
                urs_lo: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray, par: np.ndarray, ipar: np.ndarray,
                U: np.ndarray, tc: np.ndarray, out: np.ndarray) -> None:
    """JointGPC._fast then :func:`finish`: a step with precomputed matrices (z = [y_f, du_f, w, u_last]).

    out = [u, du, J, fallback, iterations, converged].
    """
    n_yf = yf.shape[0]
    nh = n_yf + duf.shape[0]
    nz = z.shape[0]
    for i in range(n_yf):
        z[i] = yf[i]
    for i in range(duf.shape[0]):
        z[n_yf + i] = duf[i]
    for i in range(nz - 1 - nh):
        z[nh + i] = yr[N1 - 1 + i]
    z[nz - 1] = u0
    o = np.dot(Mz, z)
    nu = U.shape[0]
    c = o[:nu]
    U_unc = o[nu: 2 * nu]
    r = o[2 * nu + 1:]
    k0 = u0 * u0 * H11 - 2.0 * u0 * o[2 * nu] + np.dot(r, r)
    iterations = 0
    converged = True
    fallback = False
    if rls_mode:
        phi = 0.0
        for i in range(nu):
            phi += c[i] * U_unc[i]
        u = U_unc[0]
        J = 0.5 * phi + k0
    else:
        Up = np.empty(nu)
        for i in range(nu - 1):
            Up[i] = U[i + 1]
        Up[nu - 1] = U[nu - 1]
        Un = np.empty(nu)
        it, conv, phi, st = nr_solve(Q, c, U_unc, Up, rowsum, urs_hi, urs_lo, Qd, dcurv, par, ipar, Un)
        if st == NR_OK:
            u = Un[0]
            J = phi + k0
            iterations = it
            converged = conv
        else:
            u = math.nan
            J = math.nan
            converged = False
        if math.isfinite(u) and math.isfinite(J):
            for i in range(nu):
                U[i] = Un[i]
        else:
            u = U_unc[0]
            converged = False
            fallback = True
    finish(u, J, u0, fallback, par[P_UMIN], par[P_UMAX], tc, duf, out)
    out[4] = iterations
    out[5] = 1.0 if converged else 0.0


@njit(cache=True)
def append_terminal(G: np.ndarray, f: np.ndarray, yr: np.ndarray, N1: int, N2: int, rt: np.ndarray) -> np.ndarray:
    """terminal.append_terminal: the rows of ``G`` and ``f`` after N2-N1+1 become ``R G[cols]`` and
    ``R (f - w)[cols]``, ``cols`` the rows of ``j = N2 .. N2-na``; ``rt`` is ``R`` by rows (empty: no
    terminal rows). Returns the reference ``w`` of every row (zero for the terminal ones)."""
    nw = N2 - N1 + 1
    m = G.shape[0] - nw
    w = np.zeros(nw + m)
    for r in range(nw):
        w[r] = yr[N1 - 1 + r]
    nu = G.shape[1]
    for i in range(m):
        acc_f = 0.0
        for k in range(m):
            c = rt[i * m + k]
            row = nw - 1 - k
            acc_f += c * (f[row] - w[row])
        f[nw + i] = acc_f
        for col in range(nu):
            acc = 0.0
            for k in range(m):
                acc += rt[i * m + k] * G[nw - 1 - k, col]
            G[nw + i, col] = acc
    return w


@njit(cache=True)
def adaptive_solve(theta: np.ndarray, na: int, d: int, tp: np.ndarray, yf: np.ndarray, duf: np.ndarray,
                   yr: np.ndarray, N1: int, N2: int, lam: np.ndarray, u0: float, umin: float, umax: float,
                   G: np.ndarray, f: np.ndarray, out: np.ndarray, rt: np.ndarray) -> None:
    """The RLS-mode step with the current estimate: :func:`adaptive_prediction`, :func:`append_terminal`,
    :func:`analytic_law`, :func:`finish`. out = [u, du, J, fallback, 0, 1]."""
    adaptive_prediction(theta, na, d, tp, yf, duf, N1, N2, G, f)
    w = append_terminal(G, f, yr, N1, N2, rt)
    u, J = analytic_law(G, f, w, lam, u0)
    finish(u, J, u0, False, umin, umax, tp[1:], duf, out)
    out[4] = 0.0
    out[5] = 1.0


@njit(cache=True)
def fixed_step(y: float, yr: np.ndarray, u0: float, tc: np.ndarray, yf: np.ndarray, dyf: np.ndarray,
               duf: np.ndarray, d: int, theta: np.ndarray, P: np.ndarray, theta0: np.ndarray, rp: np.ndarray,
               N1: int, N2: int, rls_mode: bool, Mz: np.ndarray, z: np.ndarray, H11: float, Q: np.ndarray,
               rowsum: np.ndarray, urs_hi: np.ndarray, urs_lo: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray,
               par: np.ndarray, ipar: np.ndarray, U: np.ndarray, out: np.ndarray) -> None:
    """A whole step with a fixed model (no estimator): :func:`filter_and_estimate` then :func:`fixed_solve`."""
    filter_and_estimate(y, tc, yf, dyf, duf, d, False, theta, P, theta0, rp, out)
    fixed_solve(yf, duf, yr, N1, N2, u0, rls_mode, Mz, z, H11, Q, rowsum, urs_hi, urs_lo, Qd, dcurv, par, ipar, U,
                tc, out)


@njit(cache=True)
def adaptive_step(y: float, yr: np.ndarray, u0: float, tc: np.ndarray, yf: np.ndarray, dyf: np.ndarray,
                  duf: np.ndarray, d: int, theta: np.ndarray, P: np.ndarray, theta0: np.ndarray, rp: np.ndarray,
                  na: int, tp: np.ndarray, N1: int, N2: int, lam: np.ndarray, umin: float, umax: float,
                  G: np.ndarray, f: np.ndarray, out: np.ndarray, rt: np.ndarray) -> int:
    """The RLS-mode step: :func:`filter_and_estimate`, then, if theta was updated, :func:`adaptive_solve`.

    Returns the RLS outcome; after :data:`RLS_SKIPPED` nothing was solved (the caller picks the model:
    the precomputed matrices of a still estimate, or :func:`adaptive_solve`).
    """
    status = filter_and_estimate(y, tc, yf, dyf, duf, d, True, theta, P, theta0, rp, out)
    if status != RLS_SKIPPED:
        adaptive_solve(theta, na, d, tp, yf, duf, yr, N1, N2, lam, u0, umin, umax, G, f, out, rt)
    return status


# ------------------------------------------------------------------ packed arguments
# The per-configuration constants of a step travel as one float vector and one int vector, so that a
# step is one call with a dozen arguments (numba's dispatch costs per argument). The matrices and z
# stay arrays of their own: BLAS (np.dot) may round differently on differently aligned memory.
FI_D, FI_N1, FI_N2, FI_RLS, FI_NT = 0, 1, 2, 3, 4
N_FI = 5
AI_D, AI_NA, AI_N1, AI_N2, AI_NT = 0, 1, 2, 3, 4
N_AI = 5


def pack_fixed(tc: np.ndarray, d: int, N1: int, N2: int, rls_mode: bool, H11: float, rowsum: np.ndarray,
               urs_hi: np.ndarray, urs_lo: np.ndarray, Qd: np.ndarray, dcurv: np.ndarray,
               par: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The constants of :func:`fixed_step` as :func:`fixed_step_packed` takes them: ``fs, iv``.

    ``fs = [H11, tc, rowsum, urs_hi, urs_lo, Qd, dcurv, par]``, ``iv = [d, N1, N2, rls_mode, nt]``.
    """
    fs = np.concatenate((np.array([float(H11)]), tc, rowsum, urs_hi, urs_lo, Qd, dcurv, par))
    iv = np.array([d, N1, N2, 1 if rls_mode else 0, tc.shape[0]], dtype=np.int64)
    return fs, iv


@njit(cache=True)
def _unpack_fixed(fs: np.ndarray, iv: np.ndarray, nu: int) -> tuple:
    """Views of :func:`pack_fixed`'s ``fs``: ``tc, rowsum, urs_hi, urs_lo, Qd, dcurv, par``."""
    o = 1 + iv[FI_NT]
    return (fs[1: o], fs[o: o + nu], fs[o + nu: o + 2 * nu], fs[o + 2 * nu: o + 3 * nu], fs[o + 3 * nu: o + 4 * nu],
            fs[o + 4 * nu: o + 5 * nu], fs[o + 5 * nu: o + 5 * nu + N_PAR])


@njit(cache=True)
def fixed_step_packed(y: float, yr: np.ndarray, u0: float, yf: np.ndarray, dyf: np.ndarray, duf: np.ndarray,
                      U: np.ndarray, out: np.ndarray, Mz: np.ndarray, z: np.ndarray, Q: np.ndarray, fs: np.ndarray,
                      ipar: np.ndarray, iv: np.ndarray) -> None:
    """:func:`fixed_step` with its constants packed by :func:`pack_fixed` (``ipar`` as :func:`nr_solve`)."""
    tc, rowsum, urs_hi, urs_lo, Qd, dcurv, par = _unpack_fixed(fs, iv, U.shape[0])
    # theta, P, theta0 and rp are not read without the estimator
    filter_and_estimate(y, tc, yf, dyf, duf, iv[FI_D], False, tc, Q, tc, tc, out)
    fixed_solve(yf, duf, yr, iv[FI_N1], iv[FI_N2], u0, iv[FI_RLS] != 0, Mz, z, fs[0], Q, rowsum, urs_hi, urs_lo, Qd,
                dcurv, par, ipar, U, tc, out)


@njit(cache=True)
def fixed_solve_packed(yf: np.ndarray, duf: np.ndarray, yr: np.ndarray, u0: float, U: np.ndarray, out: np.ndarray,
                       Mz: np.ndarray, z: np.ndarray, Q: np.ndarray, fs: np.ndarray, ipar: np.ndarray,
                       iv: np.ndarray) -> None:
    """:func:`fixed_solve` with its constants packed by :func:`pack_fixed`."""
    tc, rowsum, urs_hi, urs_lo, Qd, dcurv, par = _unpack_fixed(fs, iv, U.shape[0])
    fixed_solve(yf, duf, yr, iv[FI_N1], iv[FI_N2], u0, iv[FI_RLS] != 0, Mz, z, fs[0], Q, rowsum, urs_hi, urs_lo, Qd,
                dcurv, par, ipar, U, tc, out)


def pack_adaptive(tp: np.ndarray, lam: np.ndarray, umin: float, umax: float, d: int, na: int, N1: int,
                  N2: int, rt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The constants of :func:`adaptive_step` as :func:`adaptive_step_packed` takes them: ``fs, iv``.

    ``fs = [umin, umax, tp, lam, rt]`` (``tc = tp[1:]``; ``rt``: the terminal factor by rows, or
    empty), ``iv = [d, na, N1, N2, nt]``.
    """
    fs = np.concatenate((np.array([float(umin), float(umax)]), tp, lam, rt))
    iv = np.array([d, na, N1, N2, tp.shape[0] - 1], dtype=np.int64)
    return fs, iv


@njit(cache=True)
def adaptive_step_packed(y: float, yr: np.ndarray, u0: float, yf: np.ndarray, dyf: np.ndarray, duf: np.ndarray,
                         theta: np.ndarray, P: np.ndarray, theta0: np.ndarray, rp: np.ndarray, G: np.ndarray,
                         f: np.ndarray, out: np.ndarray, fs: np.ndarray, iv: np.ndarray) -> int:
    """:func:`adaptive_step` with its constants packed by :func:`pack_adaptive`."""
    nt = iv[AI_NT]
    tp = fs[2: 3 + nt]
    lam = fs[3 + nt: 3 + nt + G.shape[1]]
    return adaptive_step(y, yr, u0, tp[1:], yf, dyf, duf, iv[AI_D], theta, P, theta0, rp, iv[AI_NA], tp, iv[AI_N1],
                         iv[AI_N2], lam, fs[0], fs[1], G, f, out, fs[3 + nt + G.shape[1]:])


_LOADED = False


def ensure_loaded() -> None:
    """Load every kernel once per process (from numba's cache; compiled if it is missing).

    :class:`~gpc_controller.controller.JointGPC` calls it when it is built, so that a run's first
    step does not wait for numba to load them: a controller node would otherwise answer its first
    state late, which holds up a lockstep start and misses real-time deadlines meanwhile.
    """
    global _LOADED
    if not _LOADED:
        _LOADED = True
        warm()


def warm() -> None:
    """Compile every kernel (numba caches them on disk), or load it from the cache, by running small N-R
    and RLS loops: the RLS one also through a dead zone, so that its quiet model's path runs too."""
    from gpc_controller.controller import QUIET_STEPS, GPCConfig, JointGPC

    for cfg in (GPCConfig(mode="nr", Nu=3, N2=20, t=(-1.8, 0.81), u_min=-1.0, u_max=1.0),
                GPCConfig(mode="rls", Nu=3, N2=20, t=(-1.8, 0.81), u_min=-1.0, u_max=1.0),
                GPCConfig(mode="rls", Nu=3, N2=20, u_min=-1.0, u_max=1.0, rls_dead_zone=1.0),
                GPCConfig(mode="nr", adapt=True, Nu=4, N2=20)):
        ctl = JointGPC(cfg)
        yr = np.full(cfg.N2, 0.5)
        for _ in range(QUIET_STEPS + 10):
            ctl.step(0.0, yr)


if __name__ == "__main__":  # pragma: no cover - the setup script's cache warm-up
    if "--warm" in sys.argv[1:]:
        from gpc_controller import arm_loop

        warm()
        arm_loop.warm()
