"""The compiled kernels (:mod:`gpc_controller.kernels`) against the plain reference implementations.

Bitwise where the kernel repeats the reference's operations (N-R for Nu <= 3 and its crash start, RLS,
the prediction, the whole N-R step); to rounding (1e-12) where the reference calls LAPACK (the
Cholesky of eq. 10, the LU of N-R above Nu = 3). The last test runs this file again with
``NUMBA_DISABLE_JIT=1`` (the kernels as plain Python).
"""
from __future__ import annotations

import copy
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from gpc_controller import kernels
from gpc_controller.carima import CARIMAModel
from gpc_controller.controller import GPCConfig, JointGPC
from gpc_controller.minimizers import NewtonRaphson, analytic_increments, quadratic_in_u
from gpc_controller.predictor import free_response_t, predictor_matrices, step_response_fast
from gpc_controller.rls import RLSEstimator

U_MIN, U_MAX = -1.0, 2.0
INTERPRETED = os.environ.get("NUMBA_DISABLE_JIT") == "1"
"""The kernels run as plain Python: fewer random draws (the subprocess run stays short)."""
NR_NUS = [1, 3, 4] if INTERPRETED else [1, 2, 3, 4, 6, 10]
SEEDS = range(4 if INTERPRETED else 8)


def _nr_problem(nu: int, seed: int) -> tuple[NewtonRaphson, np.ndarray, np.ndarray, np.ndarray]:
    """A GPC quadratic (eq. 9) with ``U*`` often outside the box, and a previous solution."""
    rng = np.random.default_rng(seed)
    p = predictor_matrices(CARIMAModel((-1.5, 0.7), (0.5, 0.3), 1), 1, max(10, nu + 2), nu)
    _H, Q, _R1, _v0 = quadratic_in_u(p.G, np.full(nu, 10.0 ** rng.uniform(-3, 0)))
    kind = seed % 4
    if kind == 0:  # saturated phase: every input beyond one bound
        U_star = np.full(nu, U_MAX + 2.0) + rng.uniform(0.0, 1.0, nu)
        U_prev = np.full(nu, U_MAX - 1e-9)
    elif kind == 1:  # inside: the unconstrained optimum is the start
        U_star = rng.uniform(U_MIN + 0.1, U_MAX - 0.1, nu)
        U_prev = rng.uniform(U_MIN, U_MAX, nu)
    else:  # mixed active set, a previous solution at the other bound or inside
        U_star = rng.uniform(U_MIN - 3.0, U_MAX + 3.0, nu)
        U_star[seed % nu] = U_MIN - 1.0
        U_prev = np.full(nu, U_MIN + 1e-9) if kind == 2 else rng.uniform(U_MIN, U_MAX, nu)
    s = 10.0 ** rng.uniform(-12, -4)
    nr = NewtonRaphson(Q, U_MIN, U_MAX, s, 1e-6, 1e-7, 1.0, 20)
    return nr, -Q @ U_star, U_star, U_prev


def _same(a: float | np.ndarray, b: float | np.ndarray, bitwise: bool) -> None:
    if bitwise:
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("nu", NR_NUS)
@pytest.mark.parametrize("seed", SEEDS)
def test_newton_raphson_kernel_equals_reference(nu: int, seed: int) -> None:
    nr, c, U_star, U_prev = _nr_problem(nu, seed)
    fast = nr.minimize(c, U_star, U_prev)
    ref = nr.minimize(c, U_star, U_prev, reference=True)
    bitwise = nu <= 3
    _same(fast.U, ref.U, bitwise)
    _same(fast.cost, ref.cost, bitwise)
    assert fast.converged == ref.converged
    if bitwise:
        assert fast.iterations == ref.iterations
    assert np.all((fast.U > U_MIN) & (fast.U < U_MAX))
    # from a given start (no crash)
    U0 = np.clip(U_prev, U_MIN + 1e-3, U_MAX - 1e-3)
    a, b = nr.solve(c, U0), nr.solve(c, U0, reference=True)
    _same(a.U, b.U, bitwise)


def test_newton_raphson_kernel_with_active_bounds_solves_the_bounded_qp() -> None:
    # every input saturated: the start point's first-iteration terms are used (kernels._place_all)
    nr, c, U_star, U_prev = _nr_problem(3, 0)
    res = nr.minimize(c, U_star, U_prev)
    assert res.converged and res.iterations <= 3
    assert np.all(res.U > U_MAX - 1e-3)
    np.testing.assert_allclose(nr.gradient(res.U, c), 0.0, atol=1e-6 * np.abs(c).max())


@pytest.mark.parametrize("seed", range(6))
def test_rls_kernel_equals_reference_bitwise(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    na = int(rng.integers(1, n))
    th = rng.normal(size=n)
    th[na] = abs(th[na]) + 0.1
    # dead zone active on the small errors, trace bound and b0 projection active on the large ones
    a = RLSEstimator(th, na, 0.9, 1e-3, 20.0 if seed % 2 else None, 1e-3, 0.9)
    b = copy.deepcopy(a)
    outcomes = set()
    for k in range(60):
        phi = rng.normal(size=n) * 10.0 ** rng.uniform(-3, 1)
        y = float(a.theta @ phi) if k % 5 == 0 else rng.normal() * 10.0 ** rng.uniform(-5, 1)
        ra = a.update(phi, y)
        rb = b.update_reference(phi, y)
        assert ra == rb
        outcomes.add(ra)
        np.testing.assert_array_equal(a.theta, b.theta)
        np.testing.assert_array_equal(a.P, b.P)
    assert outcomes == {True, False}
    assert (a.updates, a.skipped) == (b.updates, b.skipped)


@pytest.mark.parametrize(("t", "delay", "n1"), [((), 0, 1), ((-1.8, 0.81), 0, 1), ((-0.5,), 2, 3), ((0.0, 0.3), 1, 2)])
def test_prediction_kernel_equals_reference_bitwise(t: tuple[float, ...], delay: int, n1: int) -> None:
    rng = np.random.default_rng(len(t) + delay)
    na, nb1, n2, nu = 2, 2, 15, 3
    theta = rng.normal(size=na + nb1)
    nt = len(t)
    yf = rng.normal(size=max(na + 1, nt, 1))
    duf = rng.normal(size=max(nb1 - 1 + delay + 1, nt))
    G = np.zeros((n2 - n1 + 1, nu))
    f = np.zeros(n2 - n1 + 1)
    tp = np.array([1.0, *t])
    kernels.adaptive_prediction(theta, na, delay, tp, yf, duf, n1, n2, G, f)
    model = CARIMAModel.from_theta(theta, na, delay)
    at = model.a_tilde().tolist()
    bd = model.b_delayed().tolist()
    np.testing.assert_array_equal(f, free_response_t(at, bd, tp.tolist(), yf.tolist(), duf.tolist(), n2)[n1 - 1:])
    g = step_response_fast(at, bd, n2)
    G_ref = np.array([[g[j - k - 1] if j - k >= 1 else 0.0 for k in range(nu)] for j in range(n1, n2 + 1)])
    np.testing.assert_array_equal(G, G_ref)
    np.testing.assert_allclose(G, predictor_matrices(model, n1, n2, nu).G, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_analytic_law_kernel_equals_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nw, nu = int(rng.integers(3, 25)), int(rng.integers(1, 4))
    G = rng.normal(size=(nw, nu))
    lam = 10.0 ** rng.uniform(-3, 0, size=nu)
    f, w = rng.normal(size=nw), rng.normal(size=nw)
    u0 = float(rng.normal())
    u, J = kernels.analytic_law(G, f, w, lam, u0)
    du, J_ref = analytic_increments(G, lam, f, w)
    np.testing.assert_allclose(u, u0 + du[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(J, J_ref, rtol=1e-12, atol=1e-12)


def _closed_loop(cfg: GPCConfig, compiled: bool, n: int = 40 if INTERPRETED else 120) -> np.ndarray:
    ctl = JointGPC(cfg, compiled=compiled)
    rng = np.random.default_rng(0)
    q = v = 0.0
    rows = []
    for k in range(n):
        st = ctl.step(q + 1e-6 * rng.normal(), np.full(cfg.N2, 0.5 if k < n // 2 else -0.3))
        rows.append([st.u_nm, st.du_nm, st.J, st.iterations, st.converged, st.fallback, st.trace_P, *st.theta])
        v += st.u_nm * 1e-3
        q += v * 1e-3
    return np.array(rows)


LOOPS = {
    "nr": GPCConfig(mode="nr", Nu=3, N2=20, t=(-1.8, 0.81), u_min=-20.0, u_max=20.0, b=(5e-7, 5e-7), nr_s=1e-12),
    "nr_nu5": GPCConfig(mode="nr", Nu=5, N2=25, u_min=-20.0, u_max=20.0, b=(5e-7, 5e-7)),
    "nr_adapt": GPCConfig(mode="nr", adapt=True, Nu=2, N2=15, u_min=-20.0, u_max=20.0, b=(5e-7, 5e-7)),
    "rls": GPCConfig(mode="rls", Nu=3, N2=20, t=(-1.8, 0.81), u_min=-20.0, u_max=20.0, b=(5e-7, 5e-7),
                     rls_trace_max=100.0),
    "rls_quiet": GPCConfig(mode="rls", Nu=2, N2=10, u_min=-20.0, u_max=20.0, b=(5e-7, 5e-7), rls_dead_zone=1e-7),
}


@pytest.mark.parametrize("name", list(LOOPS))
def test_compiled_step_equals_reference_step(name: str) -> None:
    cfg = LOOPS[name]
    fast = _closed_loop(cfg, True)
    ref = _closed_loop(cfg, False)
    if cfg.mode == "nr":
        # J (column 2) ends in r'r, a BLAS ddot whose rounding depends on how numpy and numba align r
        np.testing.assert_array_equal(np.delete(fast, 2, axis=1), np.delete(ref, 2, axis=1))
        np.testing.assert_allclose(fast[:, 2], ref[:, 2], rtol=1e-13, atol=0.0)
    else:
        # eq. (10) by a plain Cholesky instead of LAPACK's: rounding, fed back through the estimator
        np.testing.assert_allclose(fast, ref, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("mode", ["nr", "rls"])
@pytest.mark.parametrize("w", [1e300, math.nan])
def test_compiled_and_reference_steps_fall_back_alike(mode: str, w: float) -> None:
    cfg = GPCConfig(mode=mode, u_min=-5.0, u_max=5.0)
    steps = []
    for compiled in (True, False):
        ctl = JointGPC(cfg, compiled=compiled)
        ctl.step(0.0, np.full(10, 1e-3))
        bad = np.full(10, 1e-3)
        bad[3] = w
        steps.append([(st.u_nm, st.J, st.fallback, st.converged) for st in (ctl.step(0.0, bad), ctl.step(0.0, bad))])
    if mode == "nr":
        assert steps[0] == steps[1]
    else:  # eq. (10) by a plain Cholesky in the kernel, LAPACK's in the reference: rounding
        for fast, ref in zip(*steps):
            assert fast[2:] == ref[2:] and fast[:2] == pytest.approx(ref[:2], rel=1e-12)


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="already the interpreted run")
def test_kernels_pass_as_plain_python() -> None:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    run = subprocess.run([sys.executable, "-m", "pytest", __file__, "-q", "-x", "-p", "no:cacheprovider",
                          "-k", "not plain_python"],
                         env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
