"""Closed-loop poles and stability margins of a joint's NOMINAL loop: the GPC on its own model.

No rclpy. The unconstrained GPC with a fixed model is a linear time-invariant controller (Clarke,
Mohtadi & Tuffs 1987, Part I, sec. 4: the RST equivalent of the law). From the move
``u(t) = k_y' y_f + k_d' du_f + k_w' w + k_u u(t-1)`` (:attr:`~gpc_controller.controller.JointGPC.linear_law`),
with ``T y_f = y`` and ``T du_f = Delta u``, multiplying by T gives the feedback part (``w = 0``)

    R(q^-1) u(t) = S(q^-1) y(t),   R = T (1 - k_u q^-1) - q^-1 K_d Delta,   S = K_y,

with ``K_y = sum k_y,i q^-i`` and ``K_d = sum k_d,i q^-i``. The plant is the CARIMA model
``A y(t) = q^-d B u(t-1)``, ``P = q^-(1+d) B / A``. With the usual negative-feedback sign the loop
transfer is ``L = -C P = -(S q^-(1+d) B) / (R A)`` and the closed-loop characteristic polynomial
``R A - q^-(1+d) B S`` (its roots in z are the closed-loop poles; T is among its factors).

Margins (Åström & Murray, *Feedback Systems*, 2008, sec. 9.3 and 10.3) come from the frequency
response ``L(e^{j w})`` on a dense log grid of ``w`` in (0, pi] rad/sample, refined by Brent's method
at every crossing:

- gain margins: at each phase crossover (``L`` real and negative) the loop gain can be scaled by
  ``k = 1 / |L|`` before a pole reaches the unit circle. The double integrator makes the loop
  conditionally stable: the **upper** margin is the smallest such ``k > 1``, the **lower** the
  largest ``k < 1`` (a loop gain reduced below it, e.g. by an inertia larger than modelled, is unstable);
- phase margin: ``180 deg + arg L`` at the gain crossovers (``|L| = 1``), the smallest;
- delay margin: the smallest extra dead time ``phase margin / crossover frequency`` over the gain
  crossovers (samples; seconds with ``dt``). An extra delay of fewer whole samples keeps the loop stable.

Every figure can be checked against :func:`closed_loop_poles` (the tests do).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import brentq

from gpc_controller.controller import GPCConfig, JointGPC
from gpc_controller.errors import GPCConfigError

__all__ = [
    "DELAY_MARGIN_MIN_SAMPLES", "FrequencyMargins", "GAIN_MARGIN_MIN_DB", "NominalMargins", "PHASE_MARGIN_MIN_DEG",
    "check_nominal_stability", "closed_loop_poles", "controller_polynomials", "frequency_margins",
    "loop_polynomials", "margin_warnings", "nominal_margins",
]

GAIN_MARGIN_MIN_DB = 6.0
"""Least upper gain margin, dB (and the lower one must be at most minus this)."""
PHASE_MARGIN_MIN_DEG = 30.0
"""Least phase margin, degrees."""
DELAY_MARGIN_MIN_SAMPLES = 1.0
"""Least delay margin, samples: the loop must survive one sample of extra dead time."""

_GRID_POINTS = 20000
_W_MIN = 1e-7  # rad/sample


@dataclass(frozen=True)
class FrequencyMargins:
    """Margins of a discrete loop ``L = num / den`` (polynomials in ``q^-1``), from its frequency response.

    Attributes
    ----------
    gain_margin_upper : float
        Smallest factor ``k > 1`` on the loop gain at a phase crossover; ``inf`` if none.
    gain_margin_lower : float
        Largest such ``k < 1``; ``0.0`` if none.
    phase_margin_deg : float
        Smallest ``180 + arg L`` (wrapped to (-180, 180]) over the gain crossovers; ``inf`` if none.
    delay_margin_samples : float
        Smallest ``(phase margin mod 360 deg) / w_c`` over the gain crossovers; ``inf`` if none.
    crossover_rad_sample : float
        The gain crossover of the phase margin, rad/sample (``nan`` if none).
    gain_crossovers_rad_sample, phase_crossovers_rad_sample : tuple of float
        Every gain crossover (``|L| = 1``) and phase crossover (``L < 0`` real) found.
    """

    gain_margin_upper: float
    gain_margin_lower: float
    phase_margin_deg: float
    delay_margin_samples: float
    crossover_rad_sample: float
    gain_crossovers_rad_sample: tuple[float, ...]
    phase_crossovers_rad_sample: tuple[float, ...]


@dataclass(frozen=True)
class NominalMargins:
    """Poles and margins of one joint's nominal loop (:func:`nominal_margins`).

    Attributes
    ----------
    joint : str
    poles : numpy.ndarray
        Closed-loop poles (complex, in z).
    spectral_radius : float
        Largest pole modulus; the loop is stable iff it is < 1.
    gain_margin_upper, gain_margin_lower : float
        As in :class:`FrequencyMargins` (factors); ``nan`` when the loop is unstable.
    gain_margin_upper_db, gain_margin_lower_db : float
        The same in dB (``20 log10``).
    phase_margin_deg : float
    delay_margin_samples, delay_margin_s : float
        In samples and in seconds (``samples * dt``).
    crossover_rad_s : float
        The gain crossover of the phase margin, rad/s.
    dt : float
        Sample period, s.
    settings : str
        ``lambda, N2, Nu, terminal`` of the configuration, for messages.
    """

    joint: str
    poles: np.ndarray
    spectral_radius: float
    gain_margin_upper: float
    gain_margin_lower: float
    gain_margin_upper_db: float
    gain_margin_lower_db: float
    phase_margin_deg: float
    delay_margin_samples: float
    delay_margin_s: float
    crossover_rad_s: float
    dt: float
    settings: str

    @property
    def stable(self) -> bool:
        """Whether every closed-loop pole is strictly inside the unit circle."""
        return self.spectral_radius < 1.0

    def as_dict(self) -> dict[str, float | str | None]:
        """The scalar figures, JSON-ready (a non-finite number becomes ``None``)."""
        out: dict[str, float | str | None] = {"joint": self.joint}
        for key in ("spectral_radius", "gain_margin_upper_db", "gain_margin_lower_db", "phase_margin_deg",
                    "delay_margin_samples", "delay_margin_s", "crossover_rad_s"):
            v = float(getattr(self, key))
            out[key] = v if math.isfinite(v) else None
        out["settings"] = self.settings
        return out


def _poly_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.convolve(np.asarray(p, dtype=float), np.asarray(q, dtype=float))


def _poly_add(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    n = max(p.size, q.size)
    out = np.zeros(n)
    out[: p.size] += p
    out[: q.size] += q
    return out


def controller_polynomials(cfg: GPCConfig) -> tuple[np.ndarray, np.ndarray]:
    """``R, S`` (coefficients of ``q^0, q^-1, ..``) of the feedback law ``R u = S y`` of ``cfg``'s nominal loop.

    See the module docstring; the reference feedforward is left out. Raises :class:`GPCConfigError`
    for an invalid configuration.
    """
    law = JointGPC(cfg, compiled=False).linear_law
    k = np.asarray(law.gain, dtype=float)
    ky = k[: law.n_yf]
    kd = k[law.n_yf : law.n_yf + law.n_duf]
    ku = float(k[-1])
    if abs(ku - 1.0) <= 1e-9:  # the law is on increments (integral action): R = Delta (T - q^-1 K_d) exactly
        ku = 1.0
    t = np.array(cfg.t_poly(), dtype=float)
    r = _poly_add(_poly_mul(t, np.array([1.0, -ku])), -np.concatenate(([0.0], _poly_mul(kd, np.array([1.0, -1.0])))))
    return r, ky.copy()


def loop_polynomials(cfg: GPCConfig) -> tuple[np.ndarray, np.ndarray]:
    """``num, den`` of the loop transfer ``L = -C P = num / den`` (polynomials in ``q^-1``) of ``cfg``'s nominal loop."""
    r, s = controller_polynomials(cfg)
    model = cfg.model()
    a = np.concatenate(([1.0], np.asarray(model.a, dtype=float)))
    bd = np.concatenate((np.zeros(1 + model.delay), np.asarray(model.b, dtype=float)))
    return -_poly_mul(s, bd), _poly_mul(r, a)


def closed_loop_poles(num: np.ndarray, den: np.ndarray, *, gain: float = 1.0, extra_delay: int = 0) -> np.ndarray:
    """Closed-loop poles (in z) of the loop ``gain * q^-extra_delay * num / den`` under unit negative feedback.

    The roots of ``den + gain q^-extra_delay num`` (a polynomial in ``q^-1`` read as one in z).
    """
    shifted = np.concatenate((np.zeros(int(extra_delay)), float(gain) * np.asarray(num, dtype=float)))
    char = np.trim_zeros(_poly_add(np.asarray(den, dtype=float), shifted), "b")
    return np.roots(char)


def _deflate_integrators(den: np.ndarray, tol: float = 1e-10) -> tuple[np.ndarray, int]:
    """``den = (1 - q^-1)^n den_r``: the roots at z = 1 divided out (while ``|den(1)| <= tol * sum |den|``).

    Near ``w = 0`` the full polynomial is a difference of numbers of order one that cancel to
    ``w^n``; its factors are evaluated separately (:func:`_response`) so that the response stays
    accurate down to the bottom of the grid.
    """
    n = 0
    while den.size > 1 and abs(float(den.sum())) <= tol * float(np.abs(den).sum()):
        den = np.cumsum(den)[:-1]  # synthetic division by (1 - x)
        n += 1
    return den, n


def _response(num: np.ndarray, den: tuple[np.ndarray, int], w: np.ndarray | float) -> np.ndarray:
    """``L(e^{jw})`` with ``den`` as :func:`_deflate_integrators` returns it."""
    w = np.asarray(w, dtype=float)
    x = np.exp(-1j * w)
    poly = np.polynomial.polynomial.polyval
    delta = 2j * np.sin(0.5 * w) * np.exp(-0.5j * w)  # 1 - e^{-jw}, accurate for small w
    return np.asarray(poly(x, num) / (poly(x, den[0]) * delta ** den[1]))


def _crossings(f: np.ndarray, grid: np.ndarray, fun: Callable[[float], float]) -> list[float]:
    """Refined roots of ``fun`` on every sign change of its samples ``f`` on ``grid``."""
    out: list[float] = []
    idx = np.nonzero(np.signbit(f[:-1]) != np.signbit(f[1:]))[0]
    for i in idx:
        lo, hi = float(grid[i]), float(grid[i + 1])
        if not (np.isfinite(f[i]) and np.isfinite(f[i + 1])):
            continue
        f_lo, f_hi = fun(lo), fun(hi)
        if f_lo == 0.0 or f_hi == 0.0 or (f_lo < 0.0) == (f_hi < 0.0):  # a zero on the grid (rounding)
            out.append(lo if abs(f_lo) <= abs(f_hi) else hi)
            continue
        out.append(float(brentq(fun, lo, hi, xtol=1e-15, rtol=1e-13)))
    return out


def frequency_margins(num: np.ndarray, den: np.ndarray, *, n_grid: int = _GRID_POINTS,
                      w_min: float = _W_MIN) -> FrequencyMargins:
    """Gain, phase and delay margins of the discrete loop ``L(q^-1) = num / den`` (Åström & Murray 2008, ch. 9-10).

    Parameters
    ----------
    num, den : numpy.ndarray
        Coefficients of ``q^0, q^-1, ...`` of the loop transfer (negative feedback around it).
    n_grid : int
        Points of the log grid on ``[w_min, pi]`` rad/sample; every sign change is refined by
        :func:`scipy.optimize.brentq`, and ``w = pi`` is checked as a phase crossover.
    w_min : float
        Lowest frequency, rad/sample.

    Returns
    -------
    FrequencyMargins
        Meaningful when the closed loop is stable (check with :func:`closed_loop_poles`).
    """
    num = np.asarray(num, dtype=float)
    dfl = _deflate_integrators(np.asarray(den, dtype=float))
    grid = np.geomspace(w_min, math.pi, n_grid)
    L = _response(num, dfl, grid)
    mag = np.abs(L)

    def log_mag(w: float) -> float:
        return float(np.log(np.abs(_response(num, dfl, w))))

    def sin_phase(w: float) -> float:
        v = complex(_response(num, dfl, w))
        return v.imag / abs(v)

    with np.errstate(divide="ignore", invalid="ignore"):
        wg = _crossings(np.log(mag), grid, log_mag)
        wp = [w for w in _crossings(L.imag / mag, grid, sin_phase) if complex(_response(num, dfl, w)).real < 0.0]
    l_pi = complex(_response(num, dfl, math.pi))
    if l_pi.real < 0.0 and (not wp or wp[-1] < math.pi * (1 - 1e-9)):
        wp.append(math.pi)
    ks = [1.0 / abs(complex(_response(num, dfl, w))) for w in wp]
    upper = min((k for k in ks if k > 1.0), default=math.inf)
    lower = max((k for k in ks if k < 1.0), default=0.0)
    pm = math.inf
    dm = math.inf
    wc = math.nan
    for w in wg:
        phi = float(np.angle(-complex(_response(num, dfl, w))))  # 180 deg + arg L, in (-pi, pi]
        if math.degrees(phi) < pm:
            pm, wc = math.degrees(phi), w
        dm = min(dm, (phi % (2.0 * math.pi)) / w)
    return FrequencyMargins(upper, lower, pm, dm, wc, tuple(wg), tuple(wp))


def _settings(cfg: GPCConfig) -> str:
    lam = cfg.lam
    lam_text = (", ".join(f"{float(x):g}" for x in lam) if isinstance(lam, (tuple, list)) else f"{float(lam):g}")
    rel = " (relative)" if cfg.lam_relative else ""
    return f"lambda={lam_text}{rel}, N2={cfg.N2}, Nu={cfg.Nu}, terminal={cfg.terminal}"


def _db(k: float) -> float:
    if k == 0.0:
        return -math.inf
    return 20.0 * math.log10(k) if math.isfinite(k) else k


def nominal_margins(cfg: GPCConfig, dt: float, joint: str = "") -> NominalMargins:
    """Closed-loop poles and margins of ``cfg``'s nominal loop (the GPC on its own fixed model).

    Parameters
    ----------
    cfg : GPCConfig
        Validated here (:class:`GPCConfigError`). Only the model, T, horizons and weights matter:
        the nominal loop is the same in both modes.
    dt : float
        Sample period, s (for the delay margin in seconds and the crossover in rad/s).
    joint : str
        Name for messages.
    """
    num, den = loop_polynomials(cfg)
    poles = closed_loop_poles(num, den)
    rho = float(np.abs(poles).max()) if poles.size else 0.0
    fm = frequency_margins(num, den)
    stable = rho < 1.0
    up = fm.gain_margin_upper if stable else math.nan
    low = fm.gain_margin_lower if stable else math.nan
    return NominalMargins(
        joint=joint, poles=poles, spectral_radius=rho, gain_margin_upper=up, gain_margin_lower=low,
        gain_margin_upper_db=_db(up), gain_margin_lower_db=_db(low),
        phase_margin_deg=fm.phase_margin_deg if stable else math.nan,
        delay_margin_samples=fm.delay_margin_samples if stable else math.nan,
        delay_margin_s=fm.delay_margin_samples * dt if stable else math.nan,
        crossover_rad_s=fm.crossover_rad_sample / dt, dt=float(dt), settings=_settings(cfg))


def margin_warnings(m: NominalMargins) -> list[str]:
    """One line per margin of a stable nominal loop below its threshold (none for an unstable loop:
    :func:`check_nominal_stability` refuses it)."""
    if not m.stable:
        return []
    who = m.joint or "the joint"
    out: list[str] = []
    if m.gain_margin_upper_db < GAIN_MARGIN_MIN_DB:
        out.append(f"{who}: nominal upper gain margin {m.gain_margin_upper_db:.3g} dB < {GAIN_MARGIN_MIN_DB:g} dB "
                   f"({m.settings})")
    if m.gain_margin_lower_db > -GAIN_MARGIN_MIN_DB:
        out.append(f"{who}: nominal lower gain margin {m.gain_margin_lower_db:.3g} dB > -{GAIN_MARGIN_MIN_DB:g} dB "
                   f"(a loop gain {m.gain_margin_lower:.3g} times the model's is unstable; {m.settings})")
    if m.phase_margin_deg < PHASE_MARGIN_MIN_DEG:
        out.append(f"{who}: nominal phase margin {m.phase_margin_deg:.3g} deg < {PHASE_MARGIN_MIN_DEG:g} deg "
                   f"({m.settings})")
    if m.delay_margin_samples < DELAY_MARGIN_MIN_SAMPLES:
        out.append(f"{who}: nominal delay margin {m.delay_margin_samples:.3g} samples "
                   f"({m.delay_margin_s * 1e3:.3g} ms) < {DELAY_MARGIN_MIN_SAMPLES:g} sample ({m.settings})")
    return out


def check_nominal_stability(m: NominalMargins) -> None:
    """Raise :class:`GPCConfigError` when the nominal loop is unstable (spectral radius >= 1).

    The message names the joint, the largest pole modulus and the settings (lambda, N2, Nu, terminal).
    """
    if not m.stable:
        who = m.joint or "the joint"
        raise GPCConfigError(f"{who}: the nominal loop is unstable: a closed-loop pole has |z|={m.spectral_radius:.6g}"
                             f" >= 1 ({m.settings}); use terminal=lq, a smaller lambda or a longer N2")
