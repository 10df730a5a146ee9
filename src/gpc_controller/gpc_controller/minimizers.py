"""Minimisers of the GPC cost: the analytic law (eq. 10) and Newton-Raphson with barriers (eqs. 20-25).

Both work on the same quadratic written in the absolute future inputs
``U = [u(t), ..., u(t+Nu-1)]`` (the paper's ``u(n+1) .. u(n+Nu)``), with ``du_tilde = D U - e1 u_last``
(D the differencing matrix, ``u_last`` the input applied at the previous step):

``J(U) = ||G du_tilde + f - w||^2 + du_tilde' Lambda du_tilde = 1/2 U' Q U + c' U + k0``  (eqs. 4, 9),
``Q = 2 D' (G'G + Lambda) D``, ``c = 2 D' (G' (f - w) - (G'G + Lambda) e1 u_last)``.

The N-R cost adds the barrier of eqs. (24)-(25) per future input,
``s/(u - u_min + eps_b) + s/(u_max - u + eps_b)``; its derivative is
``-s/(u - u_min + eps_b)^2 + s/(u_max - u + eps_b)^2`` (eq. 24 prints the first sign wrong) and its second
derivative ``2s/(u - u_min + eps_b)^3 + 2s/(u_max - u + eps_b)^3`` (eq. 25).
"""
from __future__ import annotations

import math
from typing import NamedTuple
from operator import add as _add, mul as _mul, sub as _sub

import numpy as np
from scipy.linalg import lapack

from gpc_controller import kernels
from gpc_controller.errors import SolverError

_getrf = lapack.dgetrf
_getrs = lapack.dgetrs
_potrf = lapack.dpotrf
_potrs = lapack.dpotrs
_gesv = lapack.dgesv
_sqrt = math.sqrt
_inf = math.inf


__all__ = ["CholeskyFactor", "NRResult", "NewtonRaphson", "SolverError", "analytic_increments", "barrier",
           "barrier_grad", "barrier_hess_diag", "cholesky_floats", "cholesky_solve_floats", "difference_matrix",
           "lubksb", "ludcmp", "quadratic_in_u"]


class NRResult(NamedTuple):
    """Result of :meth:`NewtonRaphson.solve` / :meth:`NewtonRaphson.minimize`."""

    U: np.ndarray
    """The minimiser ``[u(t), ..., u(t+Nu-1)]``, strictly inside the box."""
    iterations: int
    converged: bool
    """The stop rule held (at a finite cost) before ``max_iter``."""
    cost: float
    """``1/2 U'QU + c'U + barrier`` at ``U`` (without the constant ``k0`` of the quadratic)."""


class _LoopConstants(NamedTuple):
    """What the plain-float Newton loop (:meth:`NewtonRaphson._solve_small`) reads every iteration."""

    Q: list[list[float]]
    Qa: np.ndarray
    n: int
    s: float
    s2: float
    umin: float
    umax: float
    lo_b: float
    """``u_min - eps_b``, the barrier's lower pole."""
    hi_b: float
    lo_i: float
    """``u_min + inner``, the lowest iterate."""
    hi_i: float
    eps: float
    floor: float
    tau: float
    Qd: list[float]
    mode: int
    """The Hessian solve of :meth:`NewtonRaphson._hsolve`."""
    numpy_mv: bool
    """``Q U`` as one numpy product (``Nu > MATVEC_FLOATS_NU``)."""
    lim: float
    """``eps * floor``, the cheap first half of the stop test."""


class _FirstIteration(NamedTuple):
    """The first Newton iteration's terms at a crash point (:meth:`NewtonRaphson._place_all`)."""

    U: list[float]
    U_copy: list[float]
    c: list[float]
    c_copy: list[float]
    cb: list[float]
    h: list[float]
    hq: list[float]
    rhs: list[float]
    delta: list[float]
    ub: float


def difference_matrix(nu: int) -> np.ndarray:
    """D with ``(D U)_j = u_j - u_{j-1}`` (the first row is completed by ``- e1 u_last``)."""
    return np.eye(nu) - np.eye(nu, k=-1)


def quadratic_in_u(G: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Precompute the U-form of eq. (9): returns ``H = G'G + Lambda``, ``Q``, ``R1 = 2 D'G'``, ``v0 = 2 D'H e1``.

    Then ``c = R1 (f - w) - v0 u_last``.
    """
    nu = G.shape[1]
    D = difference_matrix(nu)
    H = G.T @ G + np.diag(lam)
    Q = 2.0 * D.T @ H @ D
    R1 = 2.0 * D.T @ G.T
    v0 = 2.0 * D.T @ H[:, 0]
    return H, Q, R1, v0


def barrier(U: np.ndarray, u_min: float, u_max: float, s: float, eps_b: float) -> float:
    """Sum of the barrier terms of eqs. (24)-(25) over the future inputs."""
    return float(s * np.sum(1.0 / (U - u_min + eps_b) + 1.0 / (u_max - U + eps_b)))


def barrier_grad(U: np.ndarray, u_min: float, u_max: float, s: float, eps_b: float) -> np.ndarray:
    """Elementwise derivative of :func:`barrier` (eq. 24, sign erratum corrected)."""
    return -s / (U - u_min + eps_b) ** 2 + s / (u_max - U + eps_b) ** 2


def barrier_hess_diag(U: np.ndarray, u_min: float, u_max: float, s: float, eps_b: float) -> np.ndarray:
    """Diagonal of the barrier Hessian (eq. 25)."""
    return 2.0 * s / (U - u_min + eps_b) ** 3 + 2.0 * s / (u_max - U + eps_b) ** 3


class CholeskyFactor:
    """LAPACK Cholesky of a symmetric positive definite matrix (no explicit inverse)."""

    def __init__(self, A: np.ndarray) -> None:
        c, info = _potrf(np.array(A, dtype=float, order="F"), lower=0)
        if info != 0:
            raise SolverError(f"matrix is not positive definite (potrf info={info})")
        self.c = c

    def solve(self, b: np.ndarray) -> np.ndarray:
        x, info = _potrs(self.c, b, lower=0)
        if info != 0:
            raise SolverError(f"potrs info={info}")
        return x


def analytic_increments(G: np.ndarray, lam: np.ndarray, f: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Eq. (10): ``du_tilde = (G'G + Lambda)^-1 G' (w - f)`` via Cholesky; returns it and J of eq. (9)."""
    H = G.T @ G
    H.flat[:: H.shape[0] + 1] += lam
    c, info = _potrf(H, lower=0, overwrite_a=1)
    if info != 0:
        raise SolverError(f"G'G + Lambda is not positive definite (potrf info={info})")
    e = w - f
    du, info = _potrs(c, G.T @ e, lower=0)
    r = G @ du - e
    return du, float(r @ r + du @ (lam * du))


SMALL_NU = 10
"""Up to this control horizon the N-R loop runs on plain floats (numpy call overhead dominates there)."""
LU_FLOATS_NU = 3
"""Up to this size the Hessian LU is on floats (unrolled for 1-2, else :func:`ludcmp`/:func:`lubksb`), above it LAPACK dgesv."""
MATVEC_FLOATS_NU = 3
"""Up to this size ``Q U`` is a plain-float loop, above it one numpy product."""


def ludcmp(A: list[list[float]]) -> list[int]:
    """In-place LU with partial pivoting (Numerical Recipes' ludcmp, the paper's routine); returns pivots.

    Used for ``Nu <= SMALL_NU`` where a LAPACK call costs more than the arithmetic.
    """
    n = len(A)
    piv = list(range(n))
    for k in range(n):
        p = k
        big = abs(A[k][k])
        for i in range(k + 1, n):
            v = abs(A[i][k])
            if v > big:
                big, p = v, i
        if big == 0.0:
            raise SolverError(f"Hessian is singular (zero pivot in column {k})")
        if p != k:
            A[k], A[p] = A[p], A[k]
            piv[k], piv[p] = piv[p], piv[k]
        rk = A[k]
        inv = 1.0 / rk[k]
        for i in range(k + 1, n):
            ri = A[i]
            m = ri[k] * inv
            ri[k] = m
            if m != 0.0:
                for j in range(k + 1, n):
                    ri[j] -= m * rk[j]
    return piv


def lubksb(LU: list[list[float]], piv: list[int], b: list[float]) -> list[float]:
    """Solve ``A x = b`` with the factors of :func:`ludcmp` (Numerical Recipes' lubksb)."""
    n = len(LU)
    x = [b[piv[i]] for i in range(n)]
    for i in range(1, n):
        ri = LU[i]
        acc = x[i]
        for j in range(i):
            acc -= ri[j] * x[j]
        x[i] = acc
    for i in range(n - 1, -1, -1):
        ri = LU[i]
        acc = x[i]
        for j in range(i + 1, n):
            acc -= ri[j] * x[j]
        x[i] = acc / ri[i]
    return x


def cholesky_floats(A: list[list[float]]) -> list[list[float]]:
    """Lower Cholesky factor ``L`` (``A = L L'``) on plain floats, for the small reduced solves of the crash."""
    n = len(A)
    L = [[0.0] * n for _ in range(n)]
    for j in range(n):
        Lj = L[j]
        d = A[j][j]
        for k in range(j):
            d -= Lj[k] * Lj[k]
        if not d > 0.0:
            raise SolverError(f"reduced Hessian is not positive definite (pivot {d!r} in column {j})")
        d = math.sqrt(d)
        Lj[j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            Li = L[i]
            acc = A[i][j]
            for k in range(j):
                acc -= Li[k] * Lj[k]
            Li[j] = acc * inv
    return L


def cholesky_solve_floats(L: list[list[float]], b: list[float]) -> list[float]:
    """Solve ``L L' x = b`` with the factor of :func:`cholesky_floats`."""
    n = len(L)
    y = list(b)
    for i in range(n):
        Li = L[i]
        acc = y[i]
        for k in range(i):
            acc -= Li[k] * y[k]
        y[i] = acc / Li[i]
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, n):
            acc -= L[k][i] * y[k]
        y[i] = acc / L[i][i]
    return y


class NewtonRaphson:
    """Damped Newton-Raphson on ``1/2 U'QU + c'U + barrier(U)`` (eqs. 20-25), LU solves.

    Entry points: :meth:`minimize` (start point, then Newton; what the controller calls) and
    :meth:`solve` (Newton from a given start), each returning an :class:`NRResult`. Both run the
    compiled kernels of :mod:`gpc_controller.kernels` unless ``reference=True``, which runs the
    plain-Python reference below (:meth:`start_point`, :meth:`crash`, :meth:`solve_floats`): the
    kernels repeat its operations in the same order.

    In the reference the LU (partial pivoting) is LAPACK getrf/getrs (the numpy path above
    ``SMALL_NU``); on the plain-float path (``Nu <= SMALL_NU``) it is unrolled for ``Nu <= 2``,
    :func:`ludcmp`/:func:`lubksb` up to ``LU_FLOATS_NU`` and LAPACK dgesv (getrf then getrs, one
    call) above; the kernels use the ludcmp/lubksb loop for every ``Nu > 2``. The instance's
    parameters are fixed at construction (constants are precomputed).

    Every iterate stays in ``[u_min + inner, u_max - inner]``, strictly inside the box, so that no
    barrier term or step-length ratio divides by a non-positive distance: the Newton step is shortened
    to a fraction ``tau`` of the distance to the box, then backtracked (Armijo) on the cost, and an
    entry that rounding (or a barrier optimum beyond the bound, ``sqrt(s/|g_i|) < eps_b``) would put
    closer to a bound than ``inner`` is projected back to that distance (the cost is then evaluated at
    the projected point). Stop rule: ``|dU_i| <= eps * max(|U_i|, floor)`` for every i (``converged``
    only if the cost there is finite), or ``max_iter`` iterations.

    Parameters
    ----------
    Q : numpy.ndarray
        Constant Hessian of the quadratic part (``2 D'(G'G + Lambda) D``).
    u_min, u_max : float
        The box of the barrier (eqs. 24-25).
    s, eps_b : float
        Barrier weight and the epsilon inside its denominators (both finite, >= 0).
    eps, floor : float
        Stop rule ``|dU_i| <= eps * max(|U_i|, floor)``.
    max_iter : int
        Iteration cap.

    Raises
    ------
    ValueError
        If the box is not finite with ``u_min < u_max``, or ``s`` or ``eps_b`` is negative or not finite.
    """

    tau = 0.995
    armijo = 1e-4
    max_backtracks = 40
    crash_max = 12
    """Cap on the primal-dual active-set passes of :meth:`crash` (each one reduced solve)."""
    primal_max = 4
    """Cap on the passes of the primal active-set fallback, :meth:`_primal_active_set`, per input."""

    def __init__(self, Q: np.ndarray, u_min: float, u_max: float, s: float, eps_b: float,
                 eps: float, floor: float, max_iter: int) -> None:
        self.Q = np.asfortranarray(Q, dtype=float)
        self.nu = Q.shape[0]
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.s = float(s)
        self.eps_b = float(eps_b)
        self.eps = float(eps)
        self.floor = float(floor)
        self._max_iter = int(max_iter)
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max) and self.u_min < self.u_max):
            raise ValueError(f"barrier box [{self.u_min!r}, {self.u_max!r}] must be finite with u_min < u_max")
        for name, v in (("s", self.s), ("eps_b", self.eps_b)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"barrier {name}={v!r} must be finite and >= 0")
        self.margin = 1e-6 * (self.u_max - self.u_min)
        # Iterates may come much closer to a bound than ``margin`` (the barrier optimum of a saturated
        # input is ~sqrt(s/|g|) away); ``inner`` only keeps a start point strictly inside in floating point.
        width = self.u_max - self.u_min
        big = max(abs(self.u_min), abs(self.u_max), 1.0)
        self.inner = max(1e-12 * width, 8.0 * math.ulp(big))
        self._lo_i = self.u_min + self.inner
        self._hi_i = self.u_max - self.inner
        self._diag = slice(None, None, self.nu + 1)
        self._Ql = [[float(v) for v in row] for row in self.Q]
        self.small = self.nu <= SMALL_NU
        self._Hb = self.Q.copy(order="F")  # Hessian buffer: Q with the diagonal rewritten per iteration
        self._Hdiag = np.lib.stride_tricks.as_strided(self._Hb, shape=(self.nu,), strides=((self.nu + 1) * self._Hb.itemsize,))
        self._Qd = np.diag(self.Q).copy()
        self._rowsum = [math.fsum(row) for row in self._Ql]
        self._Qdl = self._Qd.tolist()
        n = self.nu
        self._lu_mode = n if n <= 2 else 3 if n <= LU_FLOATS_NU else 4
        near = 1e-3 * width
        self._near_hi = self.u_max - near
        self._near_lo = self.u_min + near
        self._dmax = 0.25 * width
        # the curvature-limited distance of _place, (s/Q_ii)^(1/3) - eps_b, per input
        self._urs_hi = [self.u_max * r for r in self._rowsum]  # Q 1 u_max
        self._urs_lo = [self.u_min * r for r in self._rowsum]
        self._lo_m = self.u_min + self.margin
        self._hi_m = self.u_max - self.margin
        self._pk = (self.s, 2.0 * self.s, self.eps_b, self.u_min - self.eps_b, self.u_max + self.eps_b,
                    self.inner, self._dmax)
        self._pre: _FirstIteration | None = None  # barrier terms at the last crash point, see _solve_small
        if self.small:
            self.solve_floats = self._solve_small  # type: ignore[method-assign]  # one call less per step
        self._k = _LoopConstants(self._Ql, self.Q, n, self.s, 2.0 * self.s, self.u_min, self.u_max,
                                 self.u_min - self.eps_b, self.u_max + self.eps_b, self.u_min + self.inner,
                                 self.u_max - self.inner, self.eps, self.floor, self.tau, self._Qdl, self._lu_mode,
                                 n > MATVEC_FLOATS_NU, self.eps * self.floor)
        self._dcurv = [(self.s / q) ** (1.0 / 3.0) - self.eps_b if q > 0.0 else math.inf for q in self._Qdl]
        par = np.empty(kernels.N_PAR)
        par[[kernels.P_UMIN, kernels.P_UMAX, kernels.P_S, kernels.P_S2, kernels.P_EPSB, kernels.P_EPS,
             kernels.P_FLOOR, kernels.P_MARGIN, kernels.P_INNER]] = (
            self.u_min, self.u_max, self.s, 2.0 * self.s, self.eps_b, self.eps, self.floor, self.margin, self.inner)
        par[[kernels.P_NEAR_HI, kernels.P_NEAR_LO, kernels.P_DMAX, kernels.P_TAU, kernels.P_ARMIJO, kernels.P_LIM]] = (
            self._near_hi, self._near_lo, self._dmax, self.tau, self.armijo, self.eps * self.floor)
        par[[kernels.P_LO_B, kernels.P_HI_B, kernels.P_LO_I, kernels.P_HI_I, kernels.P_LO_M, kernels.P_HI_M]] = (
            self.u_min - self.eps_b, self.u_max + self.eps_b, self._lo_i, self._hi_i, self._lo_m, self._hi_m)
        self._par = par
        self._ipar = np.array([self._max_iter, self.max_backtracks, self.crash_max, self.primal_max], dtype=np.int64)
        self._rowsum_a = np.array(self._rowsum)
        self._urs_hi_a = np.array(self._urs_hi)
        self._urs_lo_a = np.array(self._urs_lo)
        self._dcurv_a = np.array(self._dcurv)
        self._no_pre = np.zeros((5, self.nu))

    @property
    def kernel_args(self) -> tuple:
        """``Q, rowsum, urs_hi, urs_lo, Qd, dcurv, par, ipar``: this instance as the kernels take it
        (:func:`gpc_controller.kernels.nr_solve`)."""
        return (self.Q, self._rowsum_a, self._urs_hi_a, self._urs_lo_a, self._Qd, self._dcurv_a, self._par, self._ipar)

    @property
    def max_iter(self) -> int:
        """Iteration cap (settable)."""
        return self._max_iter

    @max_iter.setter
    def max_iter(self, value: int) -> None:
        self._max_iter = int(value)
        self._ipar[kernels.I_MAX_ITER] = self._max_iter

    def cost(self, U: np.ndarray, c: np.ndarray) -> float:
        """``1/2 U'QU + c'U + barrier`` (without the constant k0)."""
        val = 0.5 * float(U @ (self.Q @ U)) + float(c @ U)
        if self.s:
            val += barrier(U, self.u_min, self.u_max, self.s, self.eps_b)
        return val

    def gradient(self, U: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Eq. (24) (corrected sign)."""
        return self.Q @ U + c + barrier_grad(U, self.u_min, self.u_max, self.s, self.eps_b)

    def hessian(self, U: np.ndarray) -> np.ndarray:
        """Eq. (25): the constant quadratic part plus the diagonal barrier curvature."""
        Hm = self.Q.copy(order="F")
        Hm.flat[self._diag] += barrier_hess_diag(U, self.u_min, self.u_max, self.s, self.eps_b)
        return Hm

    def newton_step(self, U: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The undamped Newton step of eq. (21) at ``U`` (LU solve)."""
        lu, piv, info = _getrf(self.hessian(U), overwrite_a=1)
        if info != 0:
            raise SolverError(f"Hessian is singular (getrf info={info})")
        dU, _ = _getrs(lu, piv, -self.gradient(U, c))
        return dU

    def minimize(self, c: np.ndarray | list[float], U_unc: np.ndarray | list[float],
                 U_prev: np.ndarray | list[float], *, reference: bool = False) -> NRResult:
        """Minimise ``1/2 U'QU + c'U + barrier``: :meth:`start_point` then Newton-Raphson from it.

        Parameters
        ----------
        c : array_like
            Linear term of the U-form of eq. (9).
        U_unc : array_like
            The unconstrained optimum ``-Q^-1 c``.
        U_prev : array_like
            The previous solution, shifted (the other warm-start candidate).
        reference : bool
            Run the plain-Python reference (:meth:`start_point`, :meth:`solve_floats`) instead of the
            compiled kernel (:func:`gpc_controller.kernels.nr_solve`); same results (bitwise for
            ``Nu <= 3``, to rounding above, where the reference's LU is LAPACK).

        Raises
        ------
        SolverError
            The Newton system was singular.
        """
        if reference:
            cl = [float(v) for v in c]
            U, it, conv, phi = self.solve_floats(cl, self.start_point(cl, [float(v) for v in U_unc],
                                                                      [float(v) for v in U_prev]))
            return NRResult(np.array(U, dtype=float), it, conv, phi)
        U = np.empty(self.nu)
        Q, rowsum, urs_hi, urs_lo, Qd, dcurv, par, ipar = self.kernel_args
        it, conv, phi, status = kernels.nr_solve(Q, np.asarray(c, dtype=float), np.asarray(U_unc, dtype=float),
                                                 np.asarray(U_prev, dtype=float), rowsum, urs_hi, urs_lo, Qd, dcurv,
                                                 par, ipar, U)
        if status != kernels.NR_OK:
            raise SolverError("Hessian is singular (zero pivot)")
        return NRResult(U, it, conv, phi)

    def solve(self, c: np.ndarray, U0: np.ndarray, *, reference: bool = False) -> NRResult:
        """Minimise from ``U0`` (projected into the interior) by Newton-Raphson (eqs. 20-25).

        ``reference=True`` runs the plain-Python loop (:meth:`solve_floats`, LAPACK above
        ``SMALL_NU``) instead of the compiled kernel (:func:`gpc_controller.kernels.newton`).
        """
        if reference:
            if self.small:
                U, it, conv, phi = self._solve_small(np.asarray(c, dtype=float).tolist(), np.asarray(U0, dtype=float).tolist())
                return NRResult(np.array(U), it, conv, phi)
            return NRResult(*self._solve_numpy(np.asarray(c, dtype=float), np.asarray(U0, dtype=float)))
        U = np.array(U0, dtype=float)
        it, conv, phi, status = kernels.newton(self.Q, np.asarray(c, dtype=float), U, False, self._no_pre, self._Qd,
                                               self._par, self._ipar)
        if status != kernels.NR_OK:
            raise SolverError("Hessian is singular (zero pivot)")
        return NRResult(U, it, conv, phi)

    def solve_lapack(self, c: np.ndarray, U0: np.ndarray) -> tuple[np.ndarray, int, bool, float]:
        """:meth:`solve` by the numpy/LAPACK iteration whatever ``Nu`` (what the plain-float path of
        small ``Nu`` is checked against)."""
        return self._solve_numpy(np.asarray(c, dtype=float), np.asarray(U0, dtype=float))

    def solve_floats(self, c: list[float], U0: list[float]) -> tuple[list[float], int, bool, float]:
        """:meth:`solve` on plain lists (the controller's per-step path; no array round trip for small Nu)."""
        if self.small:
            return self._solve_small(c, U0)
        U, it, conv, phi = self._solve_numpy(np.array(c, dtype=float), np.array(U0, dtype=float))
        return U.tolist(), it, conv, phi

    def cost_floats(self, U: list[float], c: list[float]) -> float:
        """:meth:`cost` on plain lists (``inf`` outside the open box)."""
        lo_b = self.u_min - self.eps_b
        hi_b = self.u_max + self.eps_b
        n = self.nu
        Q = self._Ql
        val = 0.0
        for i in range(n):
            ui = U[i]
            if not self.u_min < ui < self.u_max:
                return math.inf
            qi = Q[i]
            acc = 0.0
            for k in range(n):
                acc += qi[k] * U[k]
            val += ui * (0.5 * acc + c[i]) + self.s * (1.0 / (ui - lo_b) + 1.0 / (hi_b - ui))
        return val

    # ------------------------------------------------------------------ start point
    def start_point(self, c: list[float], U_unc: list[float], U_prev: list[float]) -> list[float]:
        """Warm start for :meth:`solve_floats`.

        Inside the box: the unconstrained optimum ``U* = -Q^-1 c`` (with a small barrier weight Newton
        converges from there in one iteration). Otherwise the bounded QP
        ``min 1/2 U'QU + c'U, u_min <= U <= u_max`` is solved and every active input moved onto the
        barrier's central path: first the KKT test of "every input at one bound" (the saturated phase;
        :meth:`_place_all`, O(Nu) from the row sums of Q), which also prepares the first Newton
        iteration for :meth:`solve_floats` (used if the returned list is passed to it unchanged, as
        the controller does); else the active-set crash (:meth:`crash`). Should the crash fail
        (singular reduced Hessian, non-finite data, no convergence), the better by cost of its last
        point and the shifted previous solution ``U_prev`` is returned.
        """
        lo = self._lo_m
        hi = self._hi_m
        for v in U_unc:
            if not lo < v < hi:
                break
        else:
            return list(U_unc)
        # every input at one bound (the saturated phase) when the previous solution, else U*, says so
        a = 0
        if U_prev is not None and len(U_prev) == self.nu:
            a = 1 if min(U_prev) > self._near_hi else -1 if max(U_prev) < self._near_lo else 0
        if not a:
            a = 1 if min(U_unc) > self.u_max else -1 if max(U_unc) < self.u_min else 0
        if a:
            U = self._place_all(c, a)
            if U is not None:
                return U
        try:
            U, ok = self.crash(c, U_unc, U_prev)
        except (ArithmeticError, ValueError):
            U, ok = self._project(c, U_unc), False
        if ok:
            return U
        Uq = [lo if v < lo else hi if v > hi else v for v in U_prev]
        if all(v == v for v in Uq) and self.cost_floats(Uq, c) < self.cost_floats(U, c):
            return Uq
        return U

    def _project(self, c: list[float], U_unc: list[float]) -> list[float]:
        """Fallback start: ``U*`` clipped into the interior (NaN entries at the box centre)."""
        lo = self.u_min + self.margin
        hi = self.u_max - self.margin
        mid = 0.5 * (self.u_min + self.u_max)
        return [mid if v != v else lo if v < lo else hi if v > hi else v for v in U_unc]

    def crash(self, c: list[float], U_unc: list[float], U_prev: list[float] | None = None) -> tuple[list[float], bool]:
        """Active-set crash start: the bounded QP's active set, then the barrier's central path.

        Primal-dual active-set passes on ``min 1/2 U'QU + c'U, u_min <= U <= u_max``, starting from the
        inputs at a bound in the shifted previous solution ``U_prev`` (receding horizon: the active set
        changes little from step to step) or else where ``U*`` is outside: fix the active inputs at their bounds, solve the reduced system
        ``Q_FF U_F = -(c_F + Q_FA U_A)`` (Cholesky), then free active inputs whose multiplier
        ``g_i = (QU + c)_i`` has the wrong sign and fix free inputs that left the box. Once the set
        repeats, every active input is placed at the distance ``delta_i`` from its bound where the
        barrier slope balances the multiplier, ``s/(delta_i + eps_b)^2 = |g_i|`` (limited by the
        curvature bound ``s/(delta_i + eps_b)^2 = Q_ii delta_i`` when ``g_i`` is ~0), and the free
        inputs are re-solved for that placement. Newton then starts within its quadratic region.
        Primal-dual passes can cycle (seen where a bang-bang input reverses); then the monotone primal
        active-set method (:meth:`_primal_active_set`) finds the set.

        Returns
        -------
        U, ok
            The start point (strictly inside) and whether the active set settled.
        """
        n = self.nu
        Q = self._Ql
        umin = self.u_min
        umax = self.u_max
        hi_n = self._near_hi
        lo_n = self._near_lo
        if U_prev is not None and len(U_prev) == n and (max(U_prev) > hi_n or min(U_prev) < lo_n):
            # the previous solution had inputs at a bound: its active set (the other inputs free) is
            # the better guess; U* far outside the box says little about which inputs are free
            act = [1 if w > hi_n else -1 if w < lo_n else 0 for w in U_prev]
        else:
            act = [1 if v > umax else -1 if v < umin else 0 for v in U_unc]
        ok = False
        L: list[list[float]] | None = None
        F: list[int] = []
        U: list[float] = []
        g: list[float] = []
        seen: set[tuple[int, ...]] = set()
        for _ in range(self.crash_max):
            key = tuple(act)
            if key in seen:
                break
            seen.add(key)
            U = [umax if a > 0 else umin if a < 0 else 0.0 for a in act]
            F = [i for i, a in enumerate(act) if a == 0]
            if F:
                L = cholesky_floats([[Q[i][j] for j in F] for i in F])
                self._free_solve(L, F, act, U, c)
                if not math.isfinite(sum(U)):
                    break  # non-finite data: the start falls back to the projection below
            if not F and (min(act) == max(act)):
                # every input at the same bound: g = c + Q 1 u_bound from the precomputed row sums
                ub = U[0]
                g = [ci + ub * r for ci, r in zip(c, self._rowsum)]
            elif n > MATVEC_FLOATS_NU:
                g = list(map(_add, self.Q.dot(U).tolist(), c))
            else:
                g = [sum(map(_mul, qi, U), ci) for qi, ci in zip(Q, c)]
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
        if not U or not math.isfinite(sum(U) + sum(g)):
            return self._project(c, U_unc), False
        if not ok:
            # the primal-dual passes cycled or ran out: the (slower, monotone) primal active-set
            # method from the previous solution, or from the last pass's point
            x0 = U_prev if U_prev is not None and len(U_prev) == n and math.isfinite(sum(U_prev)) else U
            res = self._primal_active_set(c, x0)
            if res is None:
                # the last pass's point, clipped: a fair start, no better
                return self._project(c, U), False
            act, U, g, F, L = res
        self._place(act, U, g)
        if F:
            assert L is not None
            self._free_solve(L, F, act, U, c)
            lo = umin + self.margin
            hi = umax - self.margin
            for i in F:
                v = U[i]
                U[i] = lo if v < lo else hi if v > hi else v
        return U, True

    def _primal_active_set(self, c: list[float], x0: list[float]) -> tuple[list[int], list[float], list[float], list[int], list[list[float]] | None] | None:
        """Primal active-set method on ``min 1/2 U'QU + c'U, u_min <= U <= u_max`` from ``x0`` (clipped).

        Each pass minimises over the free inputs (Cholesky of ``Q_FF``) and moves towards that point
        until an input meets a bound (which is then fixed), or, at the subspace optimum, frees the
        fixed input whose multiplier ``g_i = (QU + c)_i`` has the most wrong sign. The cost decreases
        monotonically, so unlike the primal-dual passes of :meth:`crash` it does not cycle; it changes
        one input per pass. Returns ``act, U, g, F, L`` (as in :meth:`crash`) or ``None`` after
        :attr:`primal_max` passes or on non-finite data.
        """
        n = self.nu
        Q = self._Ql
        umin = self.u_min
        umax = self.u_max
        x = [umin if v < umin else umax if v > umax else v for v in x0]
        act = [1 if v >= umax else -1 if v <= umin else 0 for v in x]
        L: list[list[float]] | None = None
        for _ in range(self.primal_max * n):
            F = [i for i, a in enumerate(act) if a == 0]
            L = None
            if F:
                L = cholesky_floats([[Q[i][j] for j in F] for i in F])
                xs = list(x)
                self._free_solve(L, F, act, xs, c)
                if not math.isfinite(sum(xs)):
                    return None
                alpha = 1.0
                block = -1
                for i in F:
                    d = xs[i] - x[i]
                    if d > 0.0 and xs[i] > umax:
                        t = (umax - x[i]) / d
                        if t < alpha:
                            alpha, block = t, i
                    elif d < 0.0 and xs[i] < umin:
                        t = (umin - x[i]) / d
                        if t < alpha:
                            alpha, block = t, i
                if block >= 0:
                    for i in F:
                        x[i] += alpha * (xs[i] - x[i])
                    act[block] = 1 if xs[block] > umax else -1
                    x[block] = umax if act[block] > 0 else umin
                    continue
                for i in F:
                    x[i] = xs[i]
            if n > MATVEC_FLOATS_NU:
                g = list(map(_add, self.Q.dot(x).tolist(), c))
            else:
                g = [sum(map(_mul, qi, x), ci) for qi, ci in zip(Q, c)]
            if not math.isfinite(sum(g)):
                return None
            worst = 0.0
            wi = -1
            for i, a in enumerate(act):
                v = g[i] if a > 0 else -g[i] if a < 0 else 0.0
                if v > worst:
                    worst, wi = v, i
            if wi < 0:
                return act, x, g, F, L
            act[wi] = 0
        return None

    def _place_all(self, c: list[float], a: int) -> list[float] | None:
        """The KKT test and :meth:`_place` when every input is active at one bound (``a = +1`` upper, ``-1`` lower).

        The multipliers ``t = c + Q 1 u_b`` come from the precomputed row sums of Q; if they all
        have the right sign the bounded QP's solution is every input at the bound ``u_b``. The inputs
        are then placed at ``U = u_b 1 + delta`` on the barrier's central path, and the terms of the
        first Newton iteration there are kept for :meth:`_solve_small`: the barrier terms and the
        right-hand side ``r = h delta - (t + b')`` of the Newton system written for the new point,
        ``(Q + diag h) y = r``, ``U_new - u_b 1 = y`` (the gradient ``Q U + c + b'`` is
        ``Q 1 u_b + Q delta + c + b'``, and ``(Q + diag h)(delta - y)`` equals it). Returns ``None``
        when a multiplier has the wrong sign or is not finite (the general passes of :meth:`crash`
        handle that).
        """
        s, s2, eb, lo_b, hi_b, dmin, dmax = self._pk
        if not s > 0.0:
            return None  # no central path: the general passes place the inputs at the margin
        sqrt = _sqrt
        inf = _inf
        U = []
        delta = []
        cb = []
        h = []
        hq = []
        rhs = []
        # sg folds the bound's side in: the multiplier m = sg t must be >= 0, and U = u_b + sg d
        # (multiplying by +-1 is exact, so both sides round as if written out separately)
        if a > 0:
            ub, sg, urs_b = self.u_max, -1.0, self._urs_hi
        else:
            ub, sg, urs_b = self.u_min, 1.0, self._urs_lo
        for ci, urs, qd, d1 in zip(c, urs_b, self._Qdl, self._dcurv):
            t = ci + urs
            m = sg * t
            if not 0.0 <= m < inf:
                return None
            if m > 0.0:
                d = sqrt(s / m) - eb
                if d1 < d and qd * (d + eb) > 0.1 * m:  # the curvature, not the multiplier, holds it
                    d = d1
                ui = ub + sg * (dmin if d < dmin else dmax if d > dmax else d)
            else:
                ui = ub + sg * dmax
            U.append(ui)
            dl = ui - ub  # exact (Sterbenz)
            delta.append(dl)
            ia = 1.0 / (ui - lo_b)
            ib = 1.0 / (hi_b - ui)
            a2 = ia * ia
            b2 = ib * ib
            bg = s * (b2 - a2)
            cb.append(ci + bg)
            hi = s2 * (a2 * ia + b2 * ib)
            h.append(hi)
            hq.append(qd + hi)
            rhs.append(hi * dl - (t + bg))
        self._pre = _FirstIteration(U, list(U), c, list(c), cb, h, hq, rhs, delta, ub)
        return U

    def _free_solve(self, L: list[list[float]], F: list[int], act: list[int], U: list[float], c: list[float]) -> None:
        """``U_F = -Q_FF^-1 (c_F + Q_FA U_A)`` in place."""
        Q = self._Ql
        for i in F:
            U[i] = 0.0  # so that the full row products are the products with U_A
        x = cholesky_solve_floats(L, [-sum(map(_mul, Q[i], U), c[i]) for i in F])
        for k, i in enumerate(F):
            U[i] = x[k]

    def _place(self, act: list[int], U: list[float], g: list[float]) -> None:
        """Move the active inputs from their bounds onto the barrier's central path (in place)."""
        s = self.s
        eb = self.eps_b
        Qd = self._Qdl
        dc = self._dcurv
        dmin = self.inner
        dmax = self._dmax
        for i, a in enumerate(act):
            if a == 0:
                continue
            if s > 0.0:
                m = -g[i] if a > 0 else g[i]
                d = math.sqrt(s / m) - eb if m > 0.0 else dmax
                if Qd[i] > 0.0 and Qd[i] * (d + eb) > 0.1 * m and dc[i] < d:  # the curvature, not the multiplier, holds it
                    d = dc[i]
            else:
                d = self.margin
            d = dmin if d < dmin else dmax if d > dmax else d
            U[i] = self.u_max - d if a > 0 else self.u_min + d

    # ------------------------------------------------------------------ Newton-Raphson loops
    def _hsolve(self, hq: list[float], b: list[float]) -> list[float]:
        """Solve ``H x = b``, ``H`` = Q with the diagonal ``hq`` (eq. 21's Hessian): LU with partial pivoting.

        Nu = 1, 2 unrolled, ludcmp/lubksb up to LU_FLOATS_NU, LAPACK dgesv (getrf + getrs) above.
        """
        mode = self._lu_mode
        if mode == 1:
            if hq[0] == 0.0:
                raise SolverError("Hessian is singular (zero pivot in column 0)")
            return [b[0] / hq[0]]
        if mode == 2:
            (_q00, q01), (q10, _q11) = self._Ql
            a00, a11 = hq
            b0, b1 = b
            if abs(q10) > abs(a00):  # row swap
                a00, q01, q10, a11, b0, b1 = q10, a11, a00, q01, b1, b0
            if a00 == 0.0:
                raise SolverError("Hessian is singular (zero pivot in column 0)")
            m = q10 * (1.0 / a00)  # as ludcmp: the multiplier by the pivot's reciprocal
            u11 = a11 - m * q01
            if u11 == 0.0:
                raise SolverError("Hessian is singular (zero pivot in column 1)")
            x1 = (b1 - m * b0) / u11
            return [(b0 - q01 * x1) / a00, x1]
        if mode == 3:
            Hm = [row[:] for row in self._Ql]
            for i, v in enumerate(hq):
                Hm[i][i] = v
            return lubksb(Hm, ludcmp(Hm), b)
        self._Hdiag[:] = hq
        _lu, _piv, x, info = _gesv(self._Hb, b)
        if info != 0:
            raise SolverError(f"Hessian is singular (getrf info={info})")
        return x.tolist()

    def _solve_small(self, c: list[float], U0: list[float]) -> tuple[list[float], int, bool, float]:
        # Plain floats, loops fused: one pass for the barrier terms, one for the stop test, the step
        # limit and the trial point at alpha = 1 together. With p = -dU the solution of
        # (Q + diag h) p = g, the cost at U + alpha dU needs Q(U + alpha dU) = QU + alpha (h p - g)
        # (at alpha = 1: h p - cb, cb = c + barrier gradient), from the Newton system itself, so only
        # the gradient at each iterate costs a product with Q. When U0 is the crash point of
        # :meth:`start_point` (all inputs at one bound), the first iteration's terms were computed
        # there (see :meth:`_place_all`) and no product with Q is needed.
        (Q, Qa, n, s, s2, umin, umax, lo_b, hi_b, lo_i, hi_i, eps, floor, tau, Qd, mode, numpy_mv, lim) = self._k
        pre = self._pre
        self._pre = None
        rhs = None
        if pre is not None and U0 is pre.U and c is pre.c and U0 == pre.U_copy and c == pre.c_copy:
            U = U0
            cb, h, hq, rhs, delta = pre.cb, pre.h, pre.hq, pre.rhs, pre.delta
        else:
            U = [lo_i if v < lo_i else hi_i if v > hi_i else v for v in U0]
            chk = sum(U)
            if chk != chk:  # NaN warm start (the clipped entries are finite otherwise)
                U = [0.5 * (umin + umax)] * n
        phi = math.nan
        have_phi = False
        converged = False
        it = 0
        while it < self.max_iter:
            it += 1
            if rhs is not None:
                if mode == 4:
                    self._Hdiag[:] = hq
                    _lu, _piv, y, info = _gesv(self._Hb, rhs)
                    if info != 0:
                        raise SolverError(f"Hessian is singular (getrf info={info})")
                    p = list(map(_sub, delta, y.tolist()))
                else:
                    p = list(map(_sub, delta, self._hsolve(hq, rhs)))
                rhs = QU = g = None
            else:
                if numpy_mv:
                    QU = Qa.dot(U).tolist()
                elif n == 1:
                    QU = [Q[0][0] * U[0]]
                else:
                    QU = [sum(map(_mul, qi, U)) for qi in Q]
                g = []
                cb = []
                h = []
                hq = []  # the Hessian's diagonal, Q_ii + h_i
                for ui, qu, ci, qd in zip(U, QU, c, Qd):
                    a = 1.0 / (ui - lo_b)
                    b = 1.0 / (hi_b - ui)
                    a2 = a * a
                    b2 = b * b
                    bg = s * (b2 - a2)
                    cb.append(ci + bg)
                    g.append(qu + ci + bg)
                    hi = s2 * (a2 * a + b2 * b)
                    h.append(hi)
                    hq.append(qd + hi)
                p = self._hsolve(hq, g)
            small = True
            r = 0.0  # largest step / distance to the bound it heads for
            Un = []
            quad = 0.0
            bar = 0.0
            try:
                for d, ui, hi, cbi, ci in zip(p, U, h, cb, c):
                    # |dU_i| > eps max(|U_i|, floor) as two tests, the first one cheap
                    if d > 0.0:  # heading for u_min
                        if d > lim and d > eps * (ui if ui > 0.0 else -ui):
                            small = False
                        if d > tau * (ui - umin):
                            r = max(r, d / (ui - umin))
                    elif d < 0.0:
                        if -d > lim and -d > eps * (ui if ui > 0.0 else -ui):
                            small = False
                        if -d > tau * (umax - ui):
                            r = max(r, -d / (umax - ui))
                    un = ui - d
                    Un.append(un)
                    quad += un * (0.5 * (hi * d - cbi) + ci)
                    bar += 1.0 / (un - lo_b) + 1.0 / (hi_b - un)
                phin = quad + s * bar
            except ZeroDivisionError:  # the full step lands on a pole: outside the box, r > 1
                small, r = self._step_test(p, U)
                phin = math.nan
            if phin == phin and (min(Un) < lo_i or max(Un) > hi_i):
                Un, phin = self._hold_inside(Un, c)
            if r > tau or not small:
                if QU is None:
                    QU = Qa.dot(U).tolist()
                    g = list(map(_add, QU, cb))
                alpha = tau / r if r > tau else 1.0
                if not small and not have_phi:
                    phi = 0.0
                    for ui, qu, ci in zip(U, QU, c):
                        phi += ui * (0.5 * qu + ci) + s * (1.0 / (ui - lo_b) + 1.0 / (hi_b - ui))
                slope = 0.0
                if not small:
                    for gi, d in zip(g, p):
                        slope -= gi * d
                    slope *= self.armijo
                for k in range(self.max_backtracks):
                    if k or alpha != 1.0 or phin != phin:
                        Un = []
                        phin = 0.0
                        for d, ui, qu, gi, hi, ci in zip(p, U, QU, g, h, c):
                            un = ui - alpha * d
                            Un.append(un)
                            phin += un * (0.5 * (qu + alpha * (hi * d - gi)) + ci) + s * (1.0 / (un - lo_b) + 1.0 / (hi_b - un))
                        if min(Un) < lo_i or max(Un) > hi_i:
                            Un, phin = self._hold_inside(Un, c)
                    if small or phin <= phi + alpha * slope:
                        break
                    alpha *= 0.5
            U, phi = Un, phin
            have_phi = True
            if small:
                converged = phi - phi == 0.0  # not at a NaN/inf point (non-finite data)
                break
        return U, it, converged, phi

    def _hold_inside(self, U: list[float], c: list[float]) -> tuple[list[float], float]:
        """``U`` projected onto ``[u_min + inner, u_max - inner]`` and the cost there (:meth:`cost_floats`)."""
        lo = self._lo_i
        hi = self._hi_i
        Up = [lo if v < lo else hi if v > hi else v for v in U]
        return Up, self.cost_floats(Up, c)

    def _step_test(self, p: list[float], U: list[float]) -> tuple[bool, float]:
        """Stop test ``|dU_i| <= eps max(|U_i|, floor)`` and the largest ``|dU_i|`` / distance to its bound."""
        eps = self.eps
        floor = self.floor
        small = True
        r = 0.0
        for d, ui in zip(p, U):
            if abs(d) > eps * max(abs(ui), floor):
                small = False
            if d > 0.0:
                r = max(r, d / (ui - self.u_min))
            elif d < 0.0:
                r = max(r, -d / (self.u_max - ui))
        return small, r

    def _solve_numpy(self, c: np.ndarray, U0: np.ndarray) -> tuple[np.ndarray, int, bool, float]:
        # The iteration of _solve_small with few numpy calls (each costs about as much as the
        # arithmetic at this size): ``.dot`` rather than ``@``, no broadcasting, the Hessian written
        # into a buffer through a view of its diagonal.
        Q = self.Q
        Hb = self._Hb
        dv = self._Hdiag
        Qd = self._Qd
        s = self.s
        s2 = 2.0 * s
        lo_b = self.u_min - self.eps_b
        hi_b = self.u_max + self.eps_b
        umin = self.u_min
        umax = self.u_max
        eps = self.eps
        floor = self.floor
        tau = self.tau
        armijo = self.armijo
        lo_i = self._lo_i
        hi_i = self._hi_i
        U = np.minimum(np.maximum(U0, lo_i), hi_i)
        chk = U.dot(U)
        if chk != chk:  # NaN warm start
            U = np.full(self.nu, 0.5 * (umin + umax))
        QU = Q.dot(U)
        ia = 1.0 / (U - lo_b)
        ib = 1.0 / (hi_b - U)
        phi = math.nan  # computed when the Armijo test first needs it
        have_phi = False
        converged = False
        it = 0
        while it < self.max_iter:
            it += 1
            ia2 = ia * ia
            ib2 = ib * ib
            g = QU + c + s * (ib2 - ia2)
            np.add(Qd, s2 * (ia2 * ia + ib2 * ib), out=dv)
            lu, piv, info = _getrf(Hb)
            if info != 0:
                raise SolverError(f"Hessian is singular (getrf info={info})")
            p = _getrs(lu, piv, g)[0]  # the Newton step is dU = -p
            pl = p.tolist()
            Ul = U.tolist()
            small = True
            r = 0.0  # largest |dU_i| / distance to the bound it heads for
            for d, u in zip(pl, Ul):
                if small:
                    a = u if u > 0.0 else -u
                    if (d if d > 0.0 else -d) > eps * (a if a > floor else floor):
                        small = False
                if d > 0.0:
                    a = d / (u - umin)
                elif d < 0.0:
                    a = -d / (umax - u)
                else:
                    continue
                if a > r:
                    r = a
            alpha = tau / r if r > tau else 1.0
            if small:
                U = np.minimum(np.maximum(U - alpha * p, lo_i), hi_i)
                QU = Q.dot(U)
                phi = float(U.dot(0.5 * QU + c) + s * ((1.0 / (U - lo_b)).sum() + (1.0 / (hi_b - U)).sum()))
                converged = phi - phi == 0.0
                break
            if not have_phi:
                phi = float(U.dot(0.5 * QU + c) + s * (ia.sum() + ib.sum()))
            slope = -float(g.dot(p))
            for _ in range(self.max_backtracks):
                Un = U - alpha * p
                np.maximum(Un, lo_i, out=Un)
                np.minimum(Un, hi_i, out=Un)
                QUn = Q.dot(Un)
                ian = 1.0 / (Un - lo_b)
                ibn = 1.0 / (hi_b - Un)
                phin = float(Un.dot(0.5 * QUn + c) + s * (ian.sum() + ibn.sum()))
                if phin <= phi + armijo * alpha * slope:
                    break
                alpha *= 0.5
            U, QU, ia, ib, phi = Un, QUn, ian, ibn, phin
            have_phi = True
        return U, it, converged, phi
