"""Per-joint GPC: configuration, the two controllers of the paper, and their shared state.

No rclpy. :class:`JointGPC` is what ``gpc_node`` and the offline engine step once per sample:

- ``mode="rls"`` (the paper's baseline): RLS on increments (eqs. 11-19, :mod:`gpc_controller.rls`),
  then G and f are rebuilt from the estimate and the analytic law (10) gives the move;
- ``mode="nr"``: the cost (4) plus the input barriers is minimised over U by Newton-Raphson
  (eqs. 20-25, :class:`~gpc_controller.minimizers.NewtonRaphson`). With ``adapt=False`` the model is
  the fixed ``(a, b, delay)`` and everything but the barrier is precomputed; with ``adapt=True`` the
  RLS estimate is used.

Receding horizon: only ``u(t)`` is applied, saturated to ``[u_min, u_max]``.
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gpc_controller import kernels
from gpc_controller.carima import CARIMAModel
from gpc_controller.errors import GPCConfigError, ModelError
from gpc_controller.minimizers import (
    CholeskyFactor, NewtonRaphson, analytic_increments, difference_matrix, quadratic_in_u,
)
from gpc_controller.predictor import free_response_matrix, free_response_t, predictor_matrices, step_response_fast
from gpc_controller.rls import RLSEstimator
from gpc_controller.errors import SolverError
from gpc_controller.terminal import TERMINALS, append_terminal, terminal_factor, terminal_rows

__all__ = ["GPCConfig", "GPCConfigError", "GPCStep", "JointGPC", "LinearLaw", "MAX_HORIZON", "MODES", "QUIET_STEPS"]

MODES = ("nr", "rls")
MAX_HORIZON = 1000
QUIET_STEPS = 20
"""Steps without an RLS update after which the estimate's matrices are precomputed (:meth:`JointGPC._quiet_model`)."""


@dataclass(frozen=True)
class GPCConfig:
    """All settings of one joint controller.

    Attributes
    ----------
    mode : {"nr", "rls"}
    N1, N2, Nu : int
        Costing horizons and control horizon of eq. (4): ``1 <= N1 <= N2``, ``1 <= Nu <= N2``.
    lam : float or tuple of float
        lambda(j) of eq. (4): one value, or one per future move ``j = 1..Nu``; each > 0. Absolute
        (rad^2/(N m)^2), or relative to the model's gain when ``lam_relative``.
    lam_relative : bool
        ``lam`` is relative: the weight of eq. (4) is ``lam * B(1)^2``, with ``B(1) = b0 + .. + b_nb``
        the gain of the configured model from an input increment to the output's ``Delta A`` response
        (for the double integrator, ``dt^2 / J``). The loop of a double integrator then depends on
        ``lam`` only, not on the joint's inertia, so one number tunes every joint alike.
    terminal : {"lq", "none"}
        ``lq``: eq. (4) plus the LQ cost-to-go beyond N2 (:mod:`gpc_controller.terminal`), which makes
        the nominal loop stable for every weight and horizon; ``none``: eq. (4) as printed.
    a, b, delay
        Model of eq. (2) (the fixed model in N-R mode without adaptation, the RLS prior otherwise).
    t : tuple of float
        ``t1 .. t_nt`` of the observer polynomial ``T = 1 + t1 q^-1 + ...`` of the CARIMA model
        ``A y = B u(t-1) + T xi / Delta`` (Clarke, Mohtadi & Tuffs 1987, Part II; Camacho & Bordons,
        *Model Predictive Control*, sec. 4.4). Empty: ``T = 1``, the paper's eq. (1). T must be stable.
        It changes only the response to disturbances and measurement noise: the free response is
        predicted from the T-filtered signals (:func:`~gpc_controller.predictor.free_response_t`) and RLS
        regresses the T-filtered increments; G, and the noise-free closed loop, are unchanged.
    adapt : bool
        N-R mode only: use the RLS estimate (True) or the fixed model (False).
    u_min, u_max : float
        Input limits, N m (saturation of the applied input, and the N-R barrier box).
    u_init : float
        Input assumed applied before the first step (bumpless start).
    rls_forgetting, rls_delta
        mu and delta of eqs. (16)-(17).
    rls_trace_max : float
        Trace bound on P; 0 means ``n_theta / rls_delta``.
    rls_dead_zone : float
        Dead zone on the a-priori error of eq. (18), rad; 0 disables.
    rls_b0_min_ratio : float
        b0 projection bound as a fraction of ``|b0_prior|``; 0 disables.
    rls_scaled_prior : bool
        ``P(0) = diag(1, .., b0^2, ..) / rls_delta`` (the same relative uncertainty on every coefficient)
        instead of the paper's ``I / rls_delta`` (:class:`~gpc_controller.rls.RLSEstimator`).
    nr_s : float
        Barrier weight s of eqs. (24)-(25) (> 0; without the barrier N-R has nothing that holds a
        saturated input at its limit).
    nr_eps, nr_floor : float
        Stop rule ``|dU| <= nr_eps * max(|U|, nr_floor)``.
    nr_max_iter : int
    nr_barrier_eps : float
        epsilon inside the barrier denominators (> 0).
    """

    mode: str = "nr"
    N1: int = 1
    N2: int = 10
    Nu: int = 2
    lam: float | tuple[float, ...] = 1e-3
    lam_relative: bool = False
    terminal: str = "lq"
    a: tuple[float, ...] = (-2.0, 1.0)
    b: tuple[float, ...] = (1e-7, 1e-7)
    delay: int = 0
    t: tuple[float, ...] = ()
    adapt: bool = False
    u_min: float = -100.0
    u_max: float = 100.0
    u_init: float = 0.0
    rls_forgetting: float = 0.95
    rls_delta: float = 1e-6
    rls_trace_max: float = 0.0
    rls_dead_zone: float = 1e-12
    rls_b0_min_ratio: float = 0.1
    rls_scaled_prior: bool = False
    nr_s: float = 1e-8
    nr_eps: float = 1e-7
    nr_max_iter: int = 20
    nr_floor: float = 1.0
    nr_barrier_eps: float = 1e-6

    def lam_vector(self) -> np.ndarray:
        """The absolute lambda(j) of eq. (4), ``j = 1..Nu``, as an array (``lam * B(1)^2`` if relative)."""
        lam = self._lam_as_given()
        return lam * self.lam_scale() if self.lam_relative else lam

    def _lam_as_given(self) -> np.ndarray:
        """``lam`` as configured (absolute or relative), one value per move ``j = 1..Nu``."""
        if isinstance(self.lam, (tuple, list, np.ndarray)):
            lam = np.array([float(x) for x in self.lam], dtype=float)
            return np.full(self.Nu, lam[0]) if lam.size == 1 else lam
        return np.full(self.Nu, float(self.lam))

    def lam_scale(self) -> float:
        """``B(1)^2`` of the configured model: what a relative ``lam`` is multiplied by."""
        return float(sum(float(x) for x in self.b)) ** 2

    def t_poly(self) -> list[float]:
        """``[1, t1, ..., t_nt]``."""
        return [1.0] + [float(x) for x in self.t]

    def model(self) -> CARIMAModel:
        return CARIMAModel(a=tuple(self.a), b=tuple(self.b), delay=int(self.delay))

    @property
    def adaptive(self) -> bool:
        """Whether the RLS estimator runs (RLS mode, or N-R with adapt)."""
        return self.mode == "rls" or bool(self.adapt)

    def validate(self) -> None:
        """Raise :class:`GPCConfigError` naming the first inconsistent setting (also for wrong types)."""
        try:
            self._validate()
        except GPCConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise GPCConfigError(f"invalid GPC settings: {exc}") from None

    def _validate(self) -> None:
        if self.mode not in MODES:
            raise GPCConfigError(f"mode={self.mode!r} must be one of {list(MODES)}")
        for name in ("N1", "N2", "Nu", "delay", "nr_max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or int(v) != v:
                raise GPCConfigError(f"{name}={v!r} must be an integer")
        if self.N1 < 1:
            raise GPCConfigError(f"N1={self.N1} must be >= 1")
        if self.N2 < self.N1:
            raise GPCConfigError(f"N2={self.N2} must be >= N1={self.N1}")
        if self.N2 > MAX_HORIZON:
            raise GPCConfigError(f"N2={self.N2} must be <= {MAX_HORIZON}")
        if not 1 <= self.Nu <= self.N2:
            raise GPCConfigError(f"Nu={self.Nu} must be in [1, N2={self.N2}]")
        if isinstance(self.lam, (tuple, list, np.ndarray)):
            n = len(self.lam)
            if n not in (1, self.Nu):
                raise GPCConfigError(f"lambda has {n} values; needs 1 or Nu={self.Nu}")
        lam = self._lam_as_given()
        if not (np.all(np.isfinite(lam)) and np.all(lam > 0.0)):
            raise GPCConfigError(f"lambda={lam.tolist()} must be finite and > 0")
        try:
            model = self.model()
        except ModelError as exc:
            raise GPCConfigError(str(exc)) from None
        if self.lam_relative:
            lam = self.lam_vector()
            if not np.all(lam > 0.0):
                raise GPCConfigError(f"lambda relative to B(1)^2 needs a weight > 0, but B(1) = b0 + .. + b_nb = "
                                     f"{sum(model.b):.3g} (b={list(model.b)}) gives lambda * B(1)^2 = {lam.tolist()}")
        if self.N2 <= model.delay:
            raise GPCConfigError(f"N2={self.N2} must be > delay={model.delay} (else no output is affected)")
        if model.b[0] == 0.0:
            raise GPCConfigError(f"b0={model.b[0]} must be non-zero (a zero prior deadlocks the loop; use delay for dead time)")
        self._validate_terminal(model, lam)
        t = tuple(self.t)
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in t):
            raise GPCConfigError(f"t={list(t)} must be finite numbers")
        if any(x != 0.0 for x in t):
            roots = np.roots([1.0, *t])
            if roots.size and float(np.abs(roots).max()) >= 1.0:
                raise GPCConfigError(f"t={list(t)}: T must be stable, but a root has |z|="
                                     f"{float(np.abs(roots).max()):.6g} >= 1")
        for name in ("u_min", "u_max", "u_init"):
            if not math.isfinite(getattr(self, name)):
                raise GPCConfigError(f"{name}={getattr(self, name)} must be finite")
        if not self.u_min < self.u_max:
            raise GPCConfigError(f"u_min={self.u_min:g} must be < u_max={self.u_max:g}")
        if not self.u_min <= self.u_init <= self.u_max:
            raise GPCConfigError(f"u_init={self.u_init:g} must be in [u_min={self.u_min:g}, u_max={self.u_max:g}]")
        if not 0.0 < self.rls_forgetting <= 1.0:
            raise GPCConfigError(f"rls_forgetting={self.rls_forgetting} must be in (0, 1]")
        if not (math.isfinite(self.rls_delta) and self.rls_delta > 0.0):
            raise GPCConfigError(f"rls_delta={self.rls_delta} must be > 0")
        for name in ("rls_trace_max", "rls_dead_zone", "rls_b0_min_ratio"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise GPCConfigError(f"{name}={v} must be finite and >= 0")
        if not (math.isfinite(self.nr_s) and self.nr_s > 0.0):
            raise GPCConfigError(f"nr_s={self.nr_s} must be finite and > 0: the barrier of eqs. (24)-(25) "
                                 "needs a positive weight")
        if self.rls_b0_min_ratio >= 1.0:
            raise GPCConfigError(f"rls_b0_min_ratio={self.rls_b0_min_ratio} must be < 1")
        for name in ("nr_eps", "nr_floor", "nr_barrier_eps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise GPCConfigError(f"{name}={v} must be finite and > 0")
        if self.nr_max_iter < 1:
            raise GPCConfigError(f"nr_max_iter={self.nr_max_iter} must be >= 1")

    def _validate_terminal(self, model: CARIMAModel, lam: np.ndarray) -> None:
        if self.terminal not in TERMINALS:
            raise GPCConfigError(f"terminal={self.terminal!r} must be one of {list(TERMINALS)}")
        if self.terminal == "none":
            return
        if self.N2 - model.na < self.N1:
            raise GPCConfigError(f"terminal='lq' needs N2 - na >= N1 (the errors at N2-na..N2 are costed), "
                                 f"but N2={self.N2}, na={model.na}, N1={self.N1}")
        if self.N2 < self.Nu + model.n_past_du:
            raise GPCConfigError(f"terminal='lq' needs N2 >= Nu + nb + delay = {self.Nu + model.n_past_du} (the "
                                 f"moves are zero at N2), but N2={self.N2}")
        try:
            self.terminal_factor()
        except SolverError as exc:
            raise GPCConfigError(f"terminal='lq': {exc} (lambda={float(lam[-1]):.3g}, b={list(model.b)})") from None

    def terminal_factor(self) -> np.ndarray | None:
        """The factor ``R`` of the terminal cost (:func:`~gpc_controller.terminal.terminal_factor`) for
        the configured model and the last move's weight; ``None`` with ``terminal='none'``."""
        if self.terminal == "none":
            return None
        return terminal_factor(self.model(), float(self.lam_vector()[-1]))


@dataclass
class GPCStep:
    """Result of one :meth:`JointGPC.step`.

    ``J`` is eq. (4) at the applied solution (plus the barrier in N-R mode); ``theta`` is the model
    used this step (eq. 13 layout; do not modify); ``converged`` is False when N-R stopped at
    ``nr_max_iter`` (its last iterate, inside the limits, is applied) or failed; ``fallback`` is True
    when the minimiser failed (:class:`~gpc_controller.minimizers.SolverError`) or its result was not
    finite and the clipped analytic law was applied instead, or, were that not finite either, the
    last applied input held (a NaN never reaches the command).
    """

    u_nm: float
    du_nm: float
    J: float
    iterations: int
    converged: bool
    solve_time_us: float
    theta: np.ndarray
    trace_P: float
    fallback: bool


class LinearLaw(NamedTuple):
    """The unconstrained move ``u(t) = gain @ z`` of the configured model (eq. 10 in absolute inputs).

    ``z = [y_f(t) .. y_f(t-n_yf+1), du_f(t-1) .. du_f(t-n_duf), w(t+N1) .. w(t+N2), u(t-1)]``, with
    ``y_f = y / T`` and ``du_f = du / T``; ``n_w`` reference rows. Read-only (:mod:`gpc_controller.margins`).
    """

    gain: np.ndarray
    n_yf: int
    n_duf: int
    n_w: int


def _history_lengths(model: CARIMAModel, nt: int) -> tuple[int, int]:
    """Lengths of the filtered histories: ``y_f(t) ..`` and ``du_f(t-1) ..``.

    The prediction needs ``na + 1`` outputs and ``nb + d`` increments of the model, and ``nt`` of each
    for the T recursions; the regression of eq. (14) needs ``du_f(t-1-d-nb)``.
    """
    return max(model.na + 1, nt, 1), max(model.n_past_du + 1, nt)


class _Fixed:
    """Everything about a fixed model that does not depend on the measurements.

    With ``z = [y_f history, du_f history, w, u_last]`` every measurement-dependent quantity of a step
    is linear in ``z``: one matrix ``Mz`` gives, stacked, the linear term ``c`` of the U-form of eq. (9),
    the unconstrained optimum ``U* = -Q^-1 c`` (eq. 10 in absolute inputs), ``g1'(f - w)`` and
    ``r = f - w`` (for J).
    """

    def __init__(self, cfg: GPCConfig, model: CARIMAModel, n_yf: int, n_duf: int,
                 terminal: np.ndarray | None) -> None:
        pred = predictor_matrices(model, cfg.N1, cfg.N2, cfg.Nu)
        lam = cfg.lam_vector()
        tp = cfg.t_poly()
        if len(tp) == 1 and n_yf >= model.na + 1 and n_duf >= model.n_past_du:
            Fh = np.zeros((pred.G.shape[0], n_yf + n_duf))
            Fh[:, : model.na + 1] = pred.Fy
            Fh[:, n_yf : n_yf + model.n_past_du] = pred.Fu
        else:
            Fh = free_response_matrix(model, tp, cfg.N1, cfg.N2, n_yf, n_duf)
        nw = pred.G.shape[0]
        nu = cfg.Nu
        n_h = n_yf + n_duf
        # r = f - w = [Fh, -I, 0] z; the terminal cost adds the rows S r (and S G to G)
        Rz = np.hstack((Fh, -np.eye(nw), np.zeros((nw, 1))))
        G = pred.G
        if terminal is not None:
            S, _cols = terminal_rows(terminal, cfg.N1, cfg.N2)
            G = np.vstack((G, S @ G))
            Rz = np.vstack((Rz, S @ Rz))
        H, Q, R1, v0 = quadratic_in_u(G, lam)
        g1 = G[:, 0]
        Cz = R1 @ Rz
        Cz[:, -1] = -v0
        Qf = CholeskyFactor(Q)
        Kz = -Qf.solve(np.ascontiguousarray(Cz))
        self.Mz = np.ascontiguousarray(np.vstack((Cz, Kz, g1 @ Rz, Rz)))
        self.z = np.zeros(n_h + nw + 1)
        self.n_h = n_h
        self.nu = nu
        self.G = G
        self.g1 = np.ascontiguousarray(g1)
        self.Fh = Fh
        self.H11 = float(H[0, 0])
        self.Q = Q
        self.R1 = R1
        self.v0 = v0
        # first row of (G'G + Lambda)^-1 G' by a Cholesky solve (the analytic law's gain)
        self.k1 = np.ascontiguousarray(CholeskyFactor(H).solve(np.ascontiguousarray(G.T))[0])
        self.nr = NewtonRaphson(Q, cfg.u_min, cfg.u_max, cfg.nr_s, cfg.nr_barrier_eps, cfg.nr_eps,
                                cfg.nr_floor, cfg.nr_max_iter)
        th = model.theta()
        th.flags.writeable = False
        self.theta = th
        # the constants of kernels.fixed_step_packed
        Qn, rowsum, urs_hi, urs_lo, Qd, dcurv, par, ipar = self.nr.kernel_args
        tc = np.array(cfg.t_poly()[1:], dtype=float)
        fs, iv = kernels.pack_fixed(tc, model.delay, cfg.N1, cfg.N2, cfg.mode == "rls", self.H11, rowsum, urs_hi,
                                    urs_lo, Qd, dcurv, par)
        self.packed = (self.Mz, self.z, Qn, fs, ipar, iv)


class JointGPC:
    """GPC of one joint (see the module docstring).

    Parameters
    ----------
    config : GPCConfig
        Validated on construction (raises :class:`GPCConfigError`).
    compiled : bool
        Step with the compiled kernels of :mod:`gpc_controller.kernels` (default), or with the plain
        reference implementation (:meth:`_step_reference`, what the kernels are tested against).
    """

    def __init__(self, config: GPCConfig, *, compiled: bool = True) -> None:
        config.validate()
        self.config = config
        self.compiled = bool(compiled)
        if self.compiled:
            kernels.ensure_loaded()
        self._estimator: RLSEstimator | None = None
        self._build(config)
        self.last_u_nm = float(config.u_init)
        self.reset(None, config.u_init)

    # -- configuration -------------------------------------------------------------------------
    def _build(self, cfg: GPCConfig) -> None:
        model = cfg.model()
        self._model = model
        self._na = model.na
        self._nb1 = model.nb + 1
        self._d = model.delay
        self._nbd = model.n_past_du
        self._N1 = cfg.N1
        self._N2 = cfg.N2
        self._Nu = cfg.Nu
        self._lam = cfg.lam_vector()
        self._tp = cfg.t_poly()
        self._tc = self._tp[1:]
        self._tp_a = np.array(self._tp)
        self._tc_a = np.array(self._tc)
        self._t_sum = sum(self._tp)
        self._n_yf, self._n_duf = _history_lengths(model, len(self._tc))
        self._terminal = cfg.terminal_factor()
        self._fixed = _Fixed(cfg, model, self._n_yf, self._n_duf, self._terminal)
        self._nr = self._fixed.nr
        self._u_min = float(cfg.u_min)
        self._u_max = float(cfg.u_max)
        self._adaptive = cfg.adaptive
        self._rls_mode = cfg.mode == "rls"
        self._D = difference_matrix(cfg.Nu)
        theta0 = model.theta()
        est = self._estimator
        trace_max = float(cfg.rls_trace_max) if cfg.rls_trace_max else None
        if est is None or est.n != theta0.size or est.na != model.na:
            est = RLSEstimator(theta0, model.na, cfg.rls_forgetting, cfg.rls_delta, trace_max, cfg.rls_dead_zone,
                               cfg.rls_b0_min_ratio, cfg.rls_scaled_prior)
        else:
            est.retune(theta0, cfg.rls_forgetting, cfg.rls_delta, trace_max, cfg.rls_dead_zone, cfg.rls_b0_min_ratio,
                       cfg.rls_scaled_prior)
        self._estimator = est
        self._trace_fixed = est.trace_P  # the estimator does not run with a fixed model
        self._cache: _Fixed | None = None
        self._quiet = 0
        nw = self._N2 - self._N1 + 1
        n_term = 0 if self._terminal is None else self._terminal.shape[0]
        # rows N1..N2 of eq. (8), then the terminal rows
        self._G = np.zeros((nw + n_term, self._Nu))
        self._f = np.zeros(nw + n_term)
        self._out = np.zeros(7)  # u, du, J, fallback, iterations, converged, trace(P)
        # a writeable copy: the kernels take writeable arrays (a read-only one would be another signature)
        self._rt = np.zeros(0) if self._terminal is None else np.array(self._terminal.ravel())
        self._apacked = kernels.pack_adaptive(self._tp_a, self._lam, self._u_min, self._u_max, self._d, self._na,
                                              self._N1, self._N2, self._rt)

    def reconfigure(self, config: GPCConfig) -> None:
        """Apply a new configuration between steps, bumplessly.

        The estimator keeps theta and P when the model structure (na, nb) is unchanged (the new
        a, b then only serve as prior for a later reset); the last input, the histories and the
        warm start are kept (resized when the structure or Nu changes). A change of T restarts the
        filtered histories at rest at the last measurement (their meaning changed). A mode switch
        takes effect at the next :meth:`step`.
        """
        config.validate()
        old_U = self._U.tolist()
        old_yf = self._yf.tolist()
        old_duf = self._duf.tolist()
        old_dyf = self._dyf.tolist()
        old_tp = self._tp
        self.config = config
        self._build(config)
        self._U = np.array(_resize(old_U, self._Nu, old_U[-1] if old_U else self.last_u_nm))
        if self._tp != old_tp:
            self._yf = np.zeros(self._n_yf)
            self._duf = np.zeros(self._n_duf)
            self._dyf = np.zeros(self._na)
            if self._started:
                self._start(self._y_last)
            return
        self._yf = np.array(_resize(old_yf, self._n_yf, old_yf[-1] if old_yf else 0.0))
        self._dyf = np.array(_resize(old_dyf, self._na, 0.0))
        self._duf = np.array(_resize(old_duf, self._n_duf, 0.0))

    def reset(self, y_rad: float | None = None, u_nm: float | None = None, *, estimator: bool = False) -> None:
        """Re-initialise the histories as if the joint had rested at ``y_rad`` under ``u_nm``.

        ``y_rad=None`` defers to the first measurement. The jump in y is never used as a
        regression sample. With ``estimator=False`` the estimate and its covariance are kept (the
        plant did not change); ``estimator=True`` also returns the RLS estimator to its physical
        prior with ``P = I / delta``, as at the start of a run (a restarted simulator is a new run).
        """
        if estimator and self._estimator is not None:
            self._estimator.reset()
            self._cache = None
            self._quiet = 0
        u = self.config.u_init if u_nm is None else float(u_nm)
        self.last_u_nm = min(max(u, self._u_min), self._u_max)
        self._yf = np.zeros(self._n_yf)
        self._dyf = np.zeros(self._na)
        self._duf = np.zeros(self._n_duf)
        self._U = np.full(self._Nu, self.last_u_nm)
        self._y_last = 0.0
        self._started = False
        if y_rad is not None:
            self._start(float(y_rad))

    def take_applied_input(self, u_applied_nm: float) -> None:
        """Take ``u_applied_nm`` as the input the plant received over the last step, in place of ``last_u_nm``.

        When the plant was driven by another torque than the last command (a held or braked joint, a late
        command held over), the histories are corrected so that the last increment is the applied one:
        ``u(t-1)`` becomes the applied torque (clipped to ``[u_min, u_max]``) and the newest filtered
        increment ``du_f(t-1)`` (``du`` through ``1/T``) changes by the same amount. The next move is
        then relative to what the plant got, and the predictor and the RLS regressor (eq. 14) see the
        real input: the GPC's integral action does not wind up while it does not drive the joint.
        Nothing changes when the applied torque is the last command (bitwise). Before the first
        sample it does nothing.
        """
        if not self._started:
            return
        u = min(max(float(u_applied_nm), self._u_min), self._u_max)
        delta = u - self.last_u_nm
        if delta == 0.0:
            return
        self._duf[0] += delta
        self.last_u_nm = u

    def _start(self, y: float) -> None:
        # at rest y is constant, so y_f = y / T(1)
        self._yf = np.full(self._n_yf, y / self._t_sum)
        self._dyf = np.zeros(self._na)
        self._duf = np.zeros(self._n_duf)
        self._y_last = y
        self._started = True

    @property
    def linear_law(self) -> LinearLaw:
        """The unconstrained law of the configured (nominal) model: ``u(t) = gain @ z`` (see :class:`LinearLaw`)."""
        fx = self._fixed
        gain = fx.Mz[fx.nu].copy()
        gain.flags.writeable = False
        return LinearLaw(gain, self._n_yf, self._n_duf, gain.size - self._n_yf - self._n_duf - 1)

    @property
    def estimator(self) -> RLSEstimator:
        assert self._estimator is not None
        return self._estimator

    @property
    def U(self) -> np.ndarray:
        """The last minimiser solution ``[u(t), ..., u(t+Nu-1)]`` (N-R modes; the next warm start)."""
        return self._U.copy()

    # -- the step ------------------------------------------------------------------------------
    def step(self, y_rad: float, yr_future_rad: np.ndarray) -> GPCStep:
        """One sample: filter by 1/T, estimate (if active), minimise, apply ``u(t)``.

        Parameters
        ----------
        y_rad : float
            Measured ``y(t)``.
        yr_future_rad : numpy.ndarray
            ``yr_future_rad[j-1] = y_r(t+j)``, ``j = 1..N2`` (longer is fine).
        """
        t0 = time.perf_counter()
        if not math.isfinite(y_rad):
            raise ValueError(f"y_rad={y_rad} is not finite")
        if len(yr_future_rad) < self._N2:
            raise ValueError(f"yr_future_rad has {len(yr_future_rad)} samples; needs N2={self._N2}")
        if not self._started:
            self._start(y_rad)
        self._y_last = y_rad
        if not self.compiled:
            return self._step_reference(y_rad, yr_future_rad, t0)
        est = self._estimator
        assert est is not None
        yr = yr_future_rad if type(yr_future_rad) is np.ndarray else np.asarray(yr_future_rad, dtype=float)
        u0 = self.last_u_nm
        out = self._out
        if not self._adaptive:
            fx = self._fixed
            Mz, z, Q, fs, ipar, iv = fx.packed
            kernels.fixed_step_packed(y_rad, yr, u0, self._yf, self._dyf, self._duf, self._U, out, Mz, z, Q, fs, ipar,
                                      iv)
            u = float(out[0])
            self.last_u_nm = u
            return GPCStep(u, float(out[1]), float(out[2]), int(out[4]), bool(out[5]), (time.perf_counter() - t0) * 1e6,
                           fx.theta, self._trace_fixed, bool(out[3]))
        if self._rls_mode:
            fs, iv = self._apacked
            status = kernels.adaptive_step_packed(y_rad, yr, u0, self._yf, self._dyf, self._duf, est.theta, est.P,
                                                  est.theta0, est.kernel_settings, self._G, self._f, out, fs, iv)
            solved = status != kernels.RLS_SKIPPED
        else:
            status = kernels.filter_and_estimate(y_rad, *self._step_args(), True, est.theta, est.P, est.theta0,
                                                 est.kernel_settings, out)
            solved = False
        est.count(status)
        fx = self._quiet_model(est, status != kernels.RLS_SKIPPED)
        trace_P = float(out[6])
        if solved:
            theta = est.theta.copy()
        elif fx is not None:
            theta = fx.theta
            Mz, z, Q, fs, ipar, iv = fx.packed
            kernels.fixed_solve_packed(self._yf, self._duf, yr, u0, self._U, out, Mz, z, Q, fs, ipar, iv)
        else:
            theta = est.theta.copy()
            if self._rls_mode:
                kernels.adaptive_solve(theta, self._na, self._d, self._tp_a, self._yf, self._duf, yr, self._N1, self._N2,
                                       self._lam, u0, self._u_min, self._u_max, self._G, self._f, out, self._rt)
            else:
                kernels.adaptive_prediction(theta, self._na, self._d, self._tp_a, self._yf, self._duf, self._N1,
                                            self._N2, self._G, self._f)
                w = append_terminal(self._G, self._f, yr[self._N1 - 1 : self._N2], self._terminal, self._N1, self._N2)
                u, J, it, conv, fb = self._nr_adaptive(self._G, self._f, w, u0)
                kernels.finish(u, J, u0, fb, self._u_min, self._u_max, self._tc_a, self._duf, out)
                out[4] = it
                out[5] = conv
        u = float(out[0])
        self.last_u_nm = u
        return GPCStep(u, float(out[1]), float(out[2]), int(out[4]), bool(out[5]), (time.perf_counter() - t0) * 1e6,
                       theta, trace_P, bool(out[3]))

    def _step_args(self) -> tuple:
        """The history arguments of :func:`~gpc_controller.kernels.filter_and_estimate`."""
        return (self._tc_a, self._yf, self._dyf, self._duf, self._d)

    def _step_reference(self, y_rad: float, yr_future_rad: np.ndarray, t0: float) -> GPCStep:
        """:meth:`step` in plain Python/numpy: the reference the compiled kernels are tested against."""
        N2 = self._N2
        yf = self._yf.tolist()
        duf = self._duf.tolist()
        dyfh = self._dyf.tolist()
        yf_now = y_rad
        i = 0
        for ti in self._tc:
            yf_now -= ti * yf[i]
            i += 1
        dyf = yf_now - yf[0]
        est = self._estimator
        updated = False
        if self._adaptive:
            assert est is not None
            d = self._d
            updated = est.update_reference(np.array(dyfh + duf[d : d + self._nb1]), dyf)  # eq. (14), filtered increments
        yf.insert(0, yf_now)
        yf.pop()
        if dyfh:
            dyfh.insert(0, dyf)
            dyfh.pop()
        u0 = self.last_u_nm
        fallback = False
        iterations = 0
        converged = True
        fx: _Fixed | None = self._fixed
        if self._adaptive:
            assert est is not None
            fx = self._quiet_model(est, updated)
            trace_P = est.trace_P
            theta = est.theta.copy() if fx is None else fx.theta
        else:
            theta = fx.theta
            trace_P = self._trace_fixed
        if fx is None:
            G, f, w = self._adaptive_prediction(theta, yf, duf, np.asarray(yr_future_rad[self._N1 - 1 : N2], dtype=float))
            if self._rls_mode:
                try:
                    dut, J = analytic_increments(G, self._lam, f, w)
                    u = u0 + float(dut[0])
                except SolverError:
                    u = J = math.nan
            else:
                u, J, iterations, converged, fallback = self._nr_adaptive(G, f, w, u0, reference=True)
        else:
            u, J, iterations, converged, fallback = self._fast(fx, yf, duf, yr_future_rad, u0)
        if not math.isfinite(u):
            fallback = True
            u = u0
        if not math.isfinite(J):
            J = math.inf
        u = min(max(u, self._u_min), self._u_max)
        du = u - u0
        duf_now = du
        i = 0
        for ti in self._tc:
            duf_now -= ti * duf[i]
            i += 1
        duf.insert(0, duf_now)
        duf.pop()
        self._yf[:] = yf
        self._duf[:] = duf
        self._dyf[:] = dyfh
        self.last_u_nm = u
        return GPCStep(u_nm=u, du_nm=du, J=J, iterations=iterations, converged=converged,
                       solve_time_us=(time.perf_counter() - t0) * 1e6, theta=theta,
                       trace_P=trace_P, fallback=fallback)

    def _fast(self, fx: _Fixed, yf: list[float], duf: list[float], yr_future_rad: np.ndarray,
              u0: float) -> tuple[float, float, int, bool, bool]:
        """One reference step with a model whose matrices are precomputed (:class:`_Fixed`).

        N-R mode: Newton-Raphson (eqs. 20-25) warm started at the unconstrained optimum when it is
        inside the box (:meth:`NewtonRaphson.start_point`); RLS mode: the analytic law (eq. 10), which
        is the first entry of that optimum. Returns ``u, J, iterations, converged, fallback``.
        """
        z = fx.z
        nh = fx.n_h
        n_yf = self._n_yf
        z[:n_yf] = yf
        z[n_yf:nh] = duf
        z[nh:-1] = yr_future_rad[self._N1 - 1 : self._N2]
        z[-1] = u0
        out = fx.Mz @ z
        nu = fx.nu
        head = out[: 2 * nu + 1].tolist()
        r = out[2 * nu + 1 :]
        c = head[:nu]
        U_unc = head[nu : 2 * nu]
        k0 = u0 * u0 * fx.H11 - 2.0 * u0 * head[2 * nu] + float(r @ r)
        if self._rls_mode:
            phi = 0.0
            for i in range(nu):
                phi += c[i] * U_unc[i]
            return U_unc[0], 0.5 * phi + k0, 0, True, False
        nr = fx.nr
        try:
            U, iterations, converged, phi = nr.minimize(c, U_unc, self._shifted(), reference=True)
            u = U[0]
            J = phi + k0
        except SolverError:
            u = J = math.nan
            iterations, converged = 0, False
        if math.isfinite(u) and math.isfinite(J):
            self._U[:] = U
            return u, J, iterations, converged, False
        return U_unc[0], J, iterations, False, True

    def _quiet_model(self, est: RLSEstimator, updated: bool) -> _Fixed | None:
        """Precomputed matrices for the current estimate once it has been still for a while.

        While the dead zone keeps skipping RLS updates theta does not change, so the step can use the
        fixed-model path (:meth:`_fast`) built for it; any update invalidates them.
        """
        if updated:
            self._quiet = 0
            self._cache = None
            return None
        self._quiet += 1
        if self._cache is None and self._quiet >= QUIET_STEPS:
            try:
                model = CARIMAModel.from_theta(est.theta, self._na, self._d)
                self._cache = _Fixed(self.config, model, self._n_yf, self._n_duf, self._terminal)
            except (ModelError, SolverError, ValueError):
                self._cache = None
                self._quiet = -10 * QUIET_STEPS
        return self._cache

    def _shifted(self) -> list[float]:
        U = self._U.tolist()
        return U[1:] + U[-1:] if len(U) > 1 else list(U)

    def _adaptive_prediction(self, theta: np.ndarray, yf: list[float], duf: list[float],
                             w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """G (rows N1..N2) and f of eq. (8) for the current estimate, by simulating the model, then the
        terminal rows (:func:`~gpc_controller.terminal.append_terminal`); returns ``G, f, w`` with them.

        f comes from the T-filtered histories (:func:`~gpc_controller.predictor.free_response_t`).
        """
        na = self._na
        th = theta.tolist()
        a_poly = [1.0] + [-x for x in th[:na]]
        at = [a_poly[0]] + [a_poly[i] - a_poly[i - 1] for i in range(1, na + 1)] + [-a_poly[na]]
        bd = [0.0] * self._d + th[na:]
        N1, N2, Nu = self._N1, self._N2, self._Nu
        gs = np.array(step_response_fast(at, bd, N2))
        nw = N2 - N1 + 1
        f = np.zeros(self._f.shape[0])
        f[:nw] = free_response_t(at, bd, self._tp, yf, duf, N2)[N1 - 1 :]
        G = np.zeros(self._G.shape)
        for k in range(Nu):
            # G[r, k] = g_{j-k} for j = N1 + r, j - k >= 1
            start = max(0, k + 1 - N1)
            G[start:nw, k] = gs[N1 - 1 + start - k : N2 - k]
        return G, f, append_terminal(G, f, w, self._terminal, N1, N2)

    def _nr_adaptive(self, G: np.ndarray, f: np.ndarray, w: np.ndarray, u0: float,
                     reference: bool = False) -> tuple[float, float, int, bool, bool]:
        """N-R with the estimate (``adapt=True``): the U-form of eq. (9) rebuilt, then minimised."""
        cfg = self.config
        H, Q, R1, v0 = quadratic_in_u(G, self._lam)
        r = f - w
        c = R1 @ r - u0 * v0
        nr = NewtonRaphson(Q, cfg.u_min, cfg.u_max, cfg.nr_s, cfg.nr_barrier_eps, cfg.nr_eps, cfg.nr_floor, cfg.nr_max_iter)
        try:
            U_unc = np.linalg.solve(Q, -c).tolist()
            U, it, conv, phi = nr.minimize(c.tolist(), U_unc, self._shifted(), reference=reference)
        except (SolverError, np.linalg.LinAlgError):
            U, it, conv, phi = [math.nan] * self._Nu, 0, False, math.nan
        u = float(U[0])
        J = phi + u0 * u0 * float(H[0, 0]) - 2.0 * u0 * float(r @ G[:, 0]) + float(r @ r)
        if math.isfinite(u) and math.isfinite(J):
            self._U[:] = U
            return u, J, it, conv, False
        try:
            dut, J_a = analytic_increments(G, self._lam, f, w)
            u_a = u0 + float(dut[0])
        except SolverError:
            u_a, J_a = math.nan, math.nan
        return u_a, (J_a if math.isfinite(J_a) else math.inf), it, False, True


def _resize(arr: list[float], n: int, fill: float) -> list[float]:
    out = list(arr[:n])
    return out + [float(fill)] * (n - len(out))
