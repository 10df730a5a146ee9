"""The terminal cost that makes the finite-horizon GPC an infinite-horizon one (no rclpy).

Eq. (4) costs the output errors up to ``N2`` only. A heavier move weight, or a shorter ``N2``, then
asks for a loop slower than the horizon can see, and the receding-horizon law rings or goes unstable
(Clarke & Scattolini 1991; Kouvaritakis, Rossiter & Chang 1992; Rossiter, *Model-Based Predictive
Control*, 2003, ch. 6). The remedy used here is the dual-mode one: beyond ``N2`` the moves are taken to
follow the unconstrained LQ law of the same model and weights, and the cost of that tail,
``V(x(N2)) - e(N2)^2``, is added to eq. (4). With it the unconstrained law is the infinite-horizon LQ
optimum whatever ``N2`` is (for ``N2 = Nu``, exactly; for ``N2 > Nu``, up to the moves held at zero
between ``Nu`` and ``N2``), so the nominal loop is stable for every weight and horizon.

The state is that of the incremental CARIMA model (eq. 1 with ``xi = 0``),
``x(t) = [y(t), ..., y(t-na), du(t-1), ..., du(t-nb-d)]``, and the cost per sample is
``e(t)^2 + lambda du(t)^2``; ``V(x) = x' P x`` with ``P`` the stabilising solution of the discrete
algebraic Riccati equation. At ``t + N2`` the future increments are zero (``N2 >= Nu + nb + d``), so
the tail cost needs only the predicted output errors at ``N2 - na .. N2``, and it enters the
quadratic cost as ``na + 1`` more rows of the least-squares system of eq. (9): ``R e_tail`` with
``R' R = P_yy - e1 e1'``. The reference is continued beyond ``N2`` as a free response of the model
(for a double integrator: at constant acceleration).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from gpc_controller.carima import CARIMAModel
from gpc_controller.errors import SolverError

__all__ = ["TERMINALS", "append_terminal", "dare", "incremental_state_space", "terminal_factor", "terminal_rows"]

TERMINALS = ("lq", "none")
"""``terminal`` settings: the LQ cost-to-go beyond N2 (``lq``), or eq. (4) as printed (``none``)."""


def incremental_state_space(model: CARIMAModel, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``x(t+1) = A x(t) + B v(t)`` of ``Delta A y(t) = q^-d B du(t-1)`` with ``v = scale * du``.

    ``x = [y(t) .. y(t-na), v(t-1) .. v(t-nb-d)]``. ``scale`` (for example ``max |b|``) brings the
    input to the outputs' order of magnitude, so that the Riccati equation is well conditioned; the
    output block of ``P`` does not depend on it.
    """
    at = model.a_tilde()
    bd = model.b_delayed() / scale
    na1 = len(at) - 1
    nbd = len(bd) - 1
    n = na1 + nbd
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[0, :na1] = -at[1:]
    A[0, na1:] = bd[1:]
    B[0, 0] = bd[0]
    for i in range(1, na1):
        A[i, i - 1] = 1.0
    if nbd:
        B[na1, 0] = 1.0
        for i in range(1, nbd):
            A[na1 + i, na1 + i - 1] = 1.0
    return A, B


def dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, r: float, *, tol: float = 1e-14,
         max_iter: int = 60) -> np.ndarray:
    """Stabilising solution ``P`` of ``P = A'PA - A'PB (r + B'PB)^-1 B'PA + Q`` (one input).

    The structure-preserving doubling algorithm (Chu, Fan & Lin 2005): quadratic convergence, and
    well defined where the open loop has its poles on the unit circle, as the CARIMA model's
    integrators are (where a QZ-based solver reports the pencil as too ill-conditioned to reorder).

    Raises
    ------
    SolverError
        If it does not converge in ``max_iter`` doublings or leaves the finite numbers.
    """
    n = A.shape[0]
    eye = np.eye(n)
    Ak = np.array(A, dtype=float)
    Gk = (B @ B.T) / float(r)
    Hk = np.array(Q, dtype=float)
    for _ in range(max_iter):
        W = np.linalg.solve(eye + Gk @ Hk, eye)
        A_next = Ak @ W @ Ak
        G_next = Gk + Ak @ W @ Gk @ Ak.T
        H_next = Hk + Ak.T @ Hk @ W @ Ak
        if not np.all(np.isfinite(H_next)):
            break
        if np.max(np.abs(H_next - Hk)) <= tol * np.max(np.abs(H_next)):
            return 0.5 * (H_next + H_next.T)
        Ak, Gk, Hk = A_next, G_next, H_next
    raise SolverError(f"the Riccati equation of the terminal cost did not converge in {max_iter} doublings")


@lru_cache(maxsize=256)
def terminal_factor(model: CARIMAModel, lam: float) -> np.ndarray:
    """``R`` (upper triangular, ``(na+1, na+1)``, read-only) with ``R'R = P_yy - e1 e1'``.

    ``P_yy`` is the output block of the LQ value function of ``model`` with weight ``lam`` on
    ``du^2``; ``e1 e1'`` takes out the error at N2 itself, which eq. (4) already costs. Cached per
    ``(model, lam)``: a configuration's check (:meth:`GPCConfig.validate`) and its controller solve the
    same Riccati equation.

    Raises
    ------
    SolverError
        If the Riccati equation has no solution or the tail cost is not positive definite.
    """
    scale = float(np.max(np.abs(model.b_delayed())))
    A, B = incremental_state_space(model, scale)
    n = A.shape[0]
    Q = np.zeros((n, n))
    Q[0, 0] = 1.0
    P = dare(A, B, Q, lam / (scale * scale))
    na1 = model.na + 1
    tail = P[:na1, :na1] - Q[:na1, :na1]
    try:
        R = np.linalg.cholesky(0.5 * (tail + tail.T)).T
    except np.linalg.LinAlgError:
        raise SolverError("the terminal cost of the model is not positive definite") from None
    R.flags.writeable = False
    return R


def terminal_rows(R: np.ndarray, N1: int, N2: int) -> tuple[np.ndarray, np.ndarray]:
    """``S`` with ``S @ r`` the terminal rows of a vector ``r`` over the rows ``N1 .. N2`` of eq. (8).

    Returns ``(S, cols)``: ``S`` is ``(na+1, N2-N1+1)`` and nonzero only in ``cols``, the rows of
    ``j = N2, N2-1, .., N2-na``.
    """
    na1 = R.shape[0]
    cols = np.array([N2 - N1 - i for i in range(na1)], dtype=np.int64)
    S = np.zeros((na1, N2 - N1 + 1))
    S[:, cols] = R
    return S, cols


def append_terminal(G: np.ndarray, f: np.ndarray, w: np.ndarray, R: np.ndarray | None, N1: int,
                    N2: int) -> np.ndarray:
    """Fill the terminal rows of ``G`` and ``f`` in place and return the reference with theirs.

    ``G`` and ``f`` hold the rows ``N1 .. N2`` of eq. (8) and then ``na + 1`` rows to fill:
    ``S G`` and ``S (f - w)`` (:func:`terminal_rows`), whose reference is zero. With ``R = None`` they
    have no terminal rows and ``w`` is returned as it is.
    """
    if R is None:
        return w
    nw = N2 - N1 + 1
    _S, cols = terminal_rows(R, N1, N2)
    G[nw:] = R @ G[cols]
    f[nw:] = R @ (f[cols] - w[cols])
    return np.concatenate((w, np.zeros(R.shape[0])))
