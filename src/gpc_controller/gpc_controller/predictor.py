"""GPC j-step predictor, eq. (3): ``y(t+j) = F_j y(t) + G'_j du(t-1) + G_j du(t+j-1)``.

Two independent forms that the tests check against each other:

- :func:`diophantine` solves ``1 = E_j Delta A + q^-j F_j`` recursively (Clarke et al. 1987) and gives
  the step-response matrix G (eq. 7) and the free-response matrices (``f = Fy y_hist + Fu du_hist``);
- :func:`step_response` and :func:`free_response` simulate the model (eq. 1) forward.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpc_controller.carima import CARIMAModel, simulate_increments


@dataclass(frozen=True)
class Predictor:
    """Matrices of eq. (8), ``y_hat = G du_tilde + f``, for rows ``j = N1 .. N2``.

    Attributes
    ----------
    G : numpy.ndarray
        ``(N2-N1+1, Nu)`` step-response matrix of eq. (7).
    Fy : numpy.ndarray
        ``(N2-N1+1, na+1)``; multiplies ``[y(t), ..., y(t-na)]``.
    Fu : numpy.ndarray
        ``(N2-N1+1, nb+d)``; multiplies ``[du(t-1), ..., du(t-nb-d)]``.
    """

    G: np.ndarray
    Fy: np.ndarray
    Fu: np.ndarray

    def free(self, y_hist: np.ndarray, du_hist: np.ndarray) -> np.ndarray:
        """Free response ``f`` (eq. 8) from the histories."""
        return self.Fy @ y_hist + self.Fu @ du_hist


def diophantine(model: CARIMAModel, n2: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve ``1 = E_j(q^-1) Delta A(q^-1) + q^-j F_j(q^-1)`` for ``j = 1 .. n2``.

    Returns
    -------
    E : numpy.ndarray
        ``(n2, n2)``; row ``j-1`` holds ``e_0 .. e_{j-1}`` of E_j (zero padded).
    F : numpy.ndarray
        ``(n2, na+1)``; row ``j-1`` holds the coefficients of F_j.
    EB : numpy.ndarray
        ``(n2, n2 + nb + d)``; row ``j-1`` holds ``E_j q^-d B`` (first j entries: step response
        ``g_0 .. g_{j-1}``; the next ``nb + d``: the coefficients on past increments).
    """
    at = model.a_tilde()
    bd = model.b_delayed()
    na1 = len(at) - 1
    E = np.zeros((n2, n2))
    F = np.zeros((n2, na1))
    EB = np.zeros((n2, n2 + len(bd) - 1))
    e = np.zeros(n2)
    e[0] = 1.0
    f = -at[1:].copy()  # F_1 = q (1 - Delta A)
    for j in range(1, n2 + 1):
        E[j - 1, :j] = e[:j]
        F[j - 1] = f
        eb = np.convolve(e[:j], bd)
        EB[j - 1, : len(eb)] = eb
        if j < n2:
            f0 = f[0]
            e[j] = f0
            # F_{j+1} = q (F_j - f_{j,0} Delta A)
            shifted = np.append(f, 0.0) - f0 * at
            f = shifted[1:]
    return E, F, EB


def predictor_matrices(model: CARIMAModel, n1: int, n2: int, nu: int) -> Predictor:
    """Build G (eq. 7) and the free-response matrices for rows ``N1 .. N2`` via :func:`diophantine`."""
    _E, F, EB = diophantine(model, n2)
    nbd = model.n_past_du
    rows = range(n1, n2 + 1)
    G = np.zeros((len(rows), nu))
    Fu = np.zeros((len(rows), nbd))
    for r, j in enumerate(rows):
        for k in range(min(j, nu)):
            G[r, k] = EB[j - 1, j - 1 - k]  # g_{j-1-k} multiplies du(t+k)
        Fu[r] = EB[j - 1, j : j + nbd]
    return Predictor(G=G, Fy=F[n1 - 1 : n2].copy(), Fu=Fu)


def step_response(model: CARIMAModel, n: int) -> np.ndarray:
    """``g_1 .. g_n``: output of the model to a unit step in u from rest (simulated)."""
    du = np.zeros(n)
    du[0] = 1.0
    return simulate_increments(model, np.zeros(model.na + 1), np.zeros(model.n_past_du), du)


def free_response(model: CARIMAModel, y_hist: np.ndarray, du_hist: np.ndarray, n: int) -> np.ndarray:
    """``y(t+1) .. y(t+n)`` with every future increment zero (simulated)."""
    return simulate_increments(model, y_hist, du_hist, np.zeros(n))


def step_response_fast(at: list[float], bd: list[float], n: int) -> list[float]:
    """Plain-float step response ``g_1 .. g_n`` for the per-step rebuild in adaptive mode.

    ``at`` are the coefficients of Delta A, ``bd`` those of ``q^-d B``.
    """
    na1 = len(at) - 1
    nbd1 = len(bd)
    y = [0.0] * (na1 + n)  # y[na1 + j - 1] = g_j; earlier entries: rest
    for j in range(1, n + 1):
        acc = bd[j - 1] if j - 1 < nbd1 else 0.0
        base = na1 + j - 1
        for i in range(1, na1 + 1):
            acc -= at[i] * y[base - i]
        y[base] = acc
    return y[na1:]


def free_response_fast(at: list[float], bd: list[float], y_hist: list[float], du_hist: list[float], n: int) -> list[float]:
    """Plain-float :func:`free_response` (``y_hist`` newest first, ``du_hist`` = du(t-1), ...)."""
    na1 = len(at) - 1
    nbd = len(bd) - 1
    ys = y_hist[na1::-1] if na1 else []
    ys = list(ys)
    out = []
    for j in range(1, n + 1):
        acc = 0.0
        m = len(ys)
        for i in range(1, na1 + 1):
            acc -= at[i] * ys[m - i]
        # past inputs: du(t+j-1-k) with t+j-1-k <= t-1  ->  k >= j; index in du_hist: k - j
        for k in range(j, nbd + 1):
            acc += bd[k] * du_hist[k - j]
        ys.append(acc)
        out.append(acc)
    return out


def free_response_t(at: list[float], bd: list[float], t_poly: list[float], yf_hist: list[float],
                    duf_hist: list[float], n: int) -> list[float]:
    """Free response ``y(t+1) .. y(t+n)`` of the CARIMA model with observer polynomial T.

    The model ``Delta A y = q^-d B du(t-1) + T xi`` (Clarke, Mohtadi & Tuffs 1987, Part II; Camacho &
    Bordons, *Model Predictive Control*, sec. 4.4) is run on the T-filtered signals ``y_f = y/T`` and
    ``du_f = du/T``: the filtered output is predicted forward with every future raw increment zero (so
    the future filtered increments follow ``T du_f = 0``), then un-filtered, ``y(t+j) = T y_f(t+j)``,
    with the actual past ``y_f`` where ``t+j-i <= t``. With ``T = 1`` this is :func:`free_response_fast`.

    Parameters
    ----------
    at, bd : list of float
        Coefficients of ``Delta A`` and ``q^-d B``.
    t_poly : list of float
        ``[1, t1, ..., t_nt]``.
    yf_hist : list of float
        ``[y_f(t), y_f(t-1), ...]``, at least ``max(na+1, nt)`` entries.
    duf_hist : list of float
        ``[du_f(t-1), du_f(t-2), ...]``, at least ``max(nb+d, nt)`` entries.
    """
    na1 = len(at) - 1
    nt = len(t_poly) - 1
    # Preallocated, oldest first; the terms are (lag, coefficient) pairs with the zero ones dropped,
    # signs folded in so that every update is a sum (same roundings as the textbook recursion).
    ys = list(reversed(yf_hist))
    dus = list(reversed(duf_hist))
    ny = len(ys)
    nd = len(dus)
    ys.extend([0.0] * n)
    dus.extend([0.0] * n)
    a_terms = [(i, -at[i]) for i in range(1, na1 + 1) if at[i] != 0.0]
    t_terms = [(i, t_poly[i]) for i in range(1, nt + 1) if t_poly[i] != 0.0]
    mt_terms = [(i, -c) for i, c in t_terms]
    b_terms = [(k, c) for k, c in enumerate(bd) if c != 0.0]
    out = [0.0] * n
    for j in range(n):
        p = nd + j
        d_new = 0.0
        for i, c in mt_terms:
            d_new += c * dus[p - i]
        dus[p] = d_new
        q = ny + j
        acc = 0.0
        for i, c in a_terms:
            acc += c * ys[q - i]
        for k, c in b_terms:
            acc += c * dus[p - k]
        ys[q] = acc
        for i, c in t_terms:
            acc += c * ys[q - i]
        out[j] = acc
    return out


def free_response_matrix(model: CARIMAModel, t_poly: np.ndarray | list[float], n1: int, n2: int,
                         n_yf: int, n_duf: int) -> np.ndarray:
    """``M`` with ``f = M [y_f(t) .. y_f(t-n_yf+1), du_f(t-1) .. du_f(t-n_duf)]`` for rows ``N1 .. N2``.

    :func:`free_response_t` is linear in the histories, so its columns are its responses to unit
    histories; with a fixed model the free response is then one small matrix-vector product.
    """
    at = [float(x) for x in model.a_tilde()]
    bd = [float(x) for x in model.b_delayed()]
    tp = [float(x) for x in t_poly]
    n_h = n_yf + n_duf
    M = np.zeros((n2 - n1 + 1, n_h))
    for col in range(n_h):
        h = [0.0] * n_h
        h[col] = 1.0
        M[:, col] = free_response_t(at, bd, tp, h[:n_yf], h[n_yf:], n2)[n1 - 1:]
    return M
