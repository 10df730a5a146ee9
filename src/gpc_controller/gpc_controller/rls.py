"""Recursive least squares on increments, eqs. (11)-(19), with documented safeguards.

The regression is the CARIMA form on increments (eq. 11 differenced):
``dy(t) = -a1 dy(t-1) - ... - a_na dy(t-na) + b0 du(t-1-d) + ... + b_nb du(t-1-d-nb) + xi(t)``,
so a constant load (gravity) does not bias the estimate.

Safeguards against covariance windup and bursting (mu = 0.95 remembers about 20 samples):

1. **Dead zone**: if the a-priori error ``|e(t)|`` of eq. (18) is at most ``dead_zone``, the whole update
   (including the division of P by mu in eq. 17) is skipped, so a quiet loop does not inflate P.
2. **Trace bound**: after eq. (17), if ``trace(P) > trace_max`` P is scaled down to ``trace_max``
   (equivalent to a data-dependent forgetting factor closer to 1).
3. **b0 projection**: ``b0`` (the first input coefficient after the dead time) is kept with the prior's
   sign and magnitude at least ``b0_min_ratio * |b0_prior|``; a GPC on ``b0 ~ 0`` has ``G ~ 0``.

With ``scaled_prior``, ``P(0) = diag(1, .., 1, b0^2, .., b0^2) / delta`` (``b0`` of the prior): the same
relative uncertainty on every coefficient. The paper's ``P(0) = I / delta`` gives the input coefficients
(about 1e-7 rad/(N m) for a joint) the same absolute variance as the a's (about 1), which is an
uncertainty 1e7 times their size: the first samples of a load disturbance (a payload other than the
model's, at the start) then move b by orders of magnitude (Ljung & Söderström 1983, ch. 5, on scaling
the regressors).
"""
from __future__ import annotations

import math

import numpy as np

from gpc_controller import kernels
from gpc_controller.errors import RLSError


__all__ = ["RLSError", "RLSEstimator"]


class RLSEstimator:
    """RLS estimator of ``theta = (-a1..-a_na, b0..b_nb)`` (eq. 13).

    Parameters
    ----------
    theta0 : numpy.ndarray
        Prior; its b part must not be all zero (then G = 0, du = 0 forever: nothing is learned).
    na : int
        Number of a coefficients (the b part starts at index ``na``).
    forgetting : float
        mu of eqs. (16)-(17), in (0, 1].
    delta : float
        ``P(0) = I / delta``.
    trace_max : float or None
        Trace bound; ``None`` means ``n / delta`` (never more uncertain than at start).
    dead_zone : float
        Dead zone on ``|e(t)|`` (rad); 0 disables it.
    b0_min_ratio : float
        Projection bound for b0 as a fraction of ``|b0_prior|``; 0 disables it.
    scaled_prior : bool
        ``P(0) = diag(1 (a's), b0_prior^2 (b's)) / delta`` instead of ``I / delta`` (see the module docstring).
    """

    def __init__(self, theta0: np.ndarray, na: int, forgetting: float = 0.95, delta: float = 1e-6,
                 trace_max: float | None = None, dead_zone: float = 0.0, b0_min_ratio: float = 0.1,
                 scaled_prior: bool = False) -> None:
        th = np.array(theta0, dtype=float)
        if th.ndim != 1 or th.size <= na:
            raise RLSError(f"theta0 has {th.size} entries; needs na={na} a-terms and at least one b-term")
        if not np.all(np.isfinite(th)):
            raise RLSError(f"theta0={th.tolist()} must be finite")
        if not np.any(th[na:] != 0.0):
            raise RLSError(f"prior b={th[na:].tolist()} is all zero: G would be 0 and the loop deadlocks; "
                           "give a physical prior (nominal_joint_model)")
        if th[na] == 0.0:
            raise RLSError("prior b0=0 gives no sign for the b0 projection; give a non-zero b0")
        if not 0.0 < forgetting <= 1.0:
            raise RLSError(f"forgetting={forgetting} must be in (0, 1]")
        if not delta > 0.0:
            raise RLSError(f"delta={delta} must be > 0")
        self.na = na
        self.n = th.size
        self.mu = float(forgetting)
        self.delta = float(delta)
        self.trace_max = float(trace_max) if trace_max else self.n / self.delta
        if not self.trace_max > 0.0:
            raise RLSError(f"trace_max={trace_max} must be > 0")
        self.dead_zone = float(dead_zone)
        self.b0_min_ratio = float(b0_min_ratio)
        self.theta0 = th.copy()
        self._b0_sign = math.copysign(1.0, th[na])
        self._b0_min = abs(th[na]) * self.b0_min_ratio
        self.theta = th.copy()
        self.scaled_prior = bool(scaled_prior)
        self.P = np.diag(self.p0_diagonal())
        self.updates = 0
        self.skipped = 0
        self.kernel_settings = np.empty(7 + self.n)
        self._pack()

    def p0_diagonal(self) -> np.ndarray:
        """The diagonal of ``P(0)``: ``1 / delta``, times ``b0_prior^2`` on the b's with ``scaled_prior``."""
        d = np.full(self.n, 1.0 / self.delta)
        if self.scaled_prior:
            d[self.na:] *= self.theta0[self.na] ** 2
        return d

    def _pack(self) -> None:
        """The settings as :func:`gpc_controller.kernels.filter_and_estimate` takes them."""
        self.kernel_settings[:7] = (self.mu, self.dead_zone, self.trace_max, self.b0_min_ratio, self._b0_sign,
                                    self._b0_min, self.delta)
        self.kernel_settings[7:] = self.p0_diagonal()

    def retune(self, theta0: np.ndarray, forgetting: float, delta: float, trace_max: float | None,
               dead_zone: float, b0_min_ratio: float, scaled_prior: bool = False) -> None:
        """New settings and prior, keeping the current theta and P (a bumpless reconfiguration).

        ``theta0`` (same size and ``na``) is the prior a later :meth:`reset` returns to and the b0
        projection's reference; the other parameters are those of the constructor.
        """
        th = np.array(theta0, dtype=float)
        if th.shape != (self.n,):
            raise RLSError(f"theta0 has {th.size} entries; the estimator has {self.n}")
        if th[self.na] == 0.0:
            raise RLSError("prior b0=0 gives no sign for the b0 projection; give a non-zero b0")
        if not 0.0 < forgetting <= 1.0:
            raise RLSError(f"forgetting={forgetting} must be in (0, 1]")
        if not delta > 0.0:
            raise RLSError(f"delta={delta} must be > 0")
        self.mu = float(forgetting)
        self.delta = float(delta)
        self.trace_max = float(trace_max) if trace_max else self.n / self.delta
        self.dead_zone = float(dead_zone)
        self.b0_min_ratio = float(b0_min_ratio)
        self._b0_sign = math.copysign(1.0, th[self.na])
        self._b0_min = abs(th[self.na]) * self.b0_min_ratio
        self.theta0 = th
        self.scaled_prior = bool(scaled_prior)
        self._pack()

    def reset(self) -> None:
        """Back to the prior with ``P = P(0)`` (in place)."""
        self.theta[:] = self.theta0
        self.P[:] = np.diag(self.p0_diagonal())

    def soften(self) -> None:
        """Keep theta but reset P to ``P(0)``, in place (when rounding destroyed its positive definiteness)."""
        self.P[:] = np.diag(self.p0_diagonal())

    @property
    def trace_P(self) -> float:
        return float(np.trace(self.P))

    def update(self, phi: np.ndarray, y: float) -> bool:
        """One RLS step, eqs. (16)-(19), by the compiled kernel; returns False when the dead zone skipped it.

        Same operations as :meth:`update_reference` (:func:`gpc_controller.kernels.rls_update`).
        """
        status = kernels.rls_update(self.theta, self.P, np.asarray(phi, dtype=float), float(y), self.mu,
                                    self.dead_zone, self.trace_max, self.na, self.b0_min_ratio, self._b0_sign,
                                    self._b0_min)
        if status == kernels.RLS_RESET:
            self.reset()
        elif status == kernels.RLS_SOFTEN:
            self.soften()
        return self.count(status)

    def count(self, status: int) -> bool:
        """Book an update done by a kernel (:data:`gpc_controller.kernels.RLS_SKIPPED`, ...); returns
        whether theta was updated."""
        if status == kernels.RLS_SKIPPED:
            self.skipped += 1
            return False
        self.updates += 1
        return True

    def update_reference(self, phi: np.ndarray, y: float) -> bool:
        """One RLS step, eqs. (16)-(19), in numpy; returns False when the dead zone skipped it."""
        theta = self.theta
        e = y - float(theta @ phi)  # eq. (18), a-priori error
        if not abs(e) > self.dead_zone:
            self.skipped += 1
            return False
        P = self.P
        Pphi = P @ phi
        den = self.mu + float(phi @ Pphi)
        inv_den = 1.0 / den
        theta += (e * inv_den) * Pphi  # eqs. (16), (19): K = P phi / den
        # eq. (17) in the exactly symmetric form P - (P phi)(P phi)'/den, then / mu or trace bound
        P -= np.outer(Pphi, Pphi) * inv_den
        tr = float(P.trace()) / self.mu
        if tr > self.trace_max:
            P *= self.trace_max / (tr * self.mu)
        else:
            P /= self.mu
        if self.b0_min_ratio > 0.0:
            b0 = theta[self.na] * self._b0_sign
            if b0 < self._b0_min:
                theta[self.na] = self._b0_sign * self._b0_min
        if not (np.all(np.isfinite(theta)) and math.isfinite(tr)):
            self.reset()
        elif not den > 0.0 or float(P.diagonal().min()) <= 0.0:
            self.soften()  # rounding destroyed positive definiteness: covariance reset
        self.updates += 1
        return True
