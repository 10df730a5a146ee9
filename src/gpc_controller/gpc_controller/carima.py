"""CARIMA model of one joint, eqs. (1)-(2): ``A(q^-1) y(t) = q^-d B(q^-1) u(t-1) + xi(t)/Delta``.

Pure numpy, no rclpy. ``a = (a1, ..., a_na)`` (A is monic), ``b = (b0, ..., b_nb)``, ``delay = d`` is the
dead time in samples beyond the one already in ``u(t-1)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpc_controller.errors import ModelError


__all__ = ["CARIMAModel", "ModelError", "simulate_increments"]


@dataclass(frozen=True)
class CARIMAModel:
    """Coefficients of eq. (2) plus dead time.

    Attributes
    ----------
    a : tuple of float
        ``a1 .. a_na`` of ``A = 1 + a1 q^-1 + ... + a_na q^-na`` (may be empty: A = 1).
    b : tuple of float
        ``b0 .. b_nb`` of ``B = b0 + b1 q^-1 + ...`` (at least one coefficient).
    delay : int
        Extra dead-time samples ``d >= 0``.
    """

    a: tuple[float, ...]
    b: tuple[float, ...]
    delay: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", tuple(float(x) for x in self.a))
        object.__setattr__(self, "b", tuple(float(x) for x in self.b))
        if len(self.b) == 0:
            raise ModelError("model b must have at least one coefficient (b0)")
        if not all(np.isfinite(self.a)) or not all(np.isfinite(self.b)):
            raise ModelError(f"model coefficients must be finite: a={self.a}, b={self.b}")
        if int(self.delay) != self.delay or self.delay < 0:
            raise ModelError(f"model delay={self.delay} must be an integer >= 0")

    @property
    def na(self) -> int:
        return len(self.a)

    @property
    def nb(self) -> int:
        """Degree of B (``len(b) - 1``)."""
        return len(self.b) - 1

    @property
    def n_past_du(self) -> int:
        """Past increments ``du(t-1) .. du(t-nb-d)`` the free response depends on."""
        return self.nb + self.delay

    def a_poly(self) -> np.ndarray:
        """``[1, a1, ..., a_na]``."""
        return np.concatenate(([1.0], np.asarray(self.a, dtype=float)))

    def a_tilde(self) -> np.ndarray:
        """Coefficients of ``Delta A = (1 - q^-1) A`` (degree na + 1)."""
        return np.convolve(self.a_poly(), [1.0, -1.0])

    def b_delayed(self) -> np.ndarray:
        """``q^-d B`` as coefficients: ``d`` zeros then ``b0 .. b_nb``."""
        return np.concatenate((np.zeros(self.delay), np.asarray(self.b, dtype=float)))

    def theta(self) -> np.ndarray:
        """Parameter vector of eq. (13): ``(-a1, ..., -a_na, b0, ..., b_nb)``."""
        return np.concatenate((-np.asarray(self.a, dtype=float), np.asarray(self.b, dtype=float)))

    @classmethod
    def from_theta(cls, theta: np.ndarray, na: int, delay: int) -> "CARIMAModel":
        """Inverse of :meth:`theta`."""
        th = np.asarray(theta, dtype=float)
        return cls(a=tuple(-th[:na]), b=tuple(th[na:]), delay=delay)


def simulate_increments(model: CARIMAModel, y_hist: np.ndarray, du_hist: np.ndarray, du_future: np.ndarray) -> np.ndarray:
    """Run the CARIMA recursion ``Delta A y(t+j) = q^-d B du(t+j-1)`` forward (eq. 1 without noise).

    Parameters
    ----------
    y_hist : numpy.ndarray
        ``[y(t), y(t-1), ..., y(t-na)]`` (length na + 1).
    du_hist : numpy.ndarray
        ``[du(t-1), ..., du(t-nb-d)]`` (length nb + d).
    du_future : numpy.ndarray
        ``[du(t), du(t+1), ...]``; its length is the number of predicted steps.

    Returns
    -------
    numpy.ndarray
        ``[y(t+1), ..., y(t+len(du_future))]``.
    """
    at = model.a_tilde()
    bd = model.b_delayed()
    n = len(du_future)
    # ys[k] = y(t + k - na); dus[k] = du(t - 1 + k - nbd + 1)... kept as plain time-indexed buffers.
    na1 = len(at) - 1
    ys = list(np.asarray(y_hist, dtype=float)[::-1])  # y(t-na) .. y(t)
    nbd = len(bd) - 1
    dus = list(np.asarray(du_hist, dtype=float)[::-1]) + list(np.asarray(du_future, dtype=float))  # du(t-nbd) ..
    out = np.empty(n)
    for j in range(1, n + 1):
        # y(t+j) = -sum_{i=1}^{na+1} at_i y(t+j-i) + sum_k bd_k du(t+j-1-k)
        acc = 0.0
        for i in range(1, na1 + 1):
            acc -= at[i] * ys[len(ys) - i]
        for k in range(nbd + 1):
            idx = nbd + (j - 1 - k)  # position of du(t+j-1-k) in dus (dus[nbd] = du(t))
            if idx >= 0:
                acc += bd[k] * dus[idx]
        ys.append(acc)
        out[j - 1] = acc
    return out
