"""Core GPC maths: predictor, published example, RLS, minimisers, JointGPC (no rclpy)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from gpc_controller.carima import CARIMAModel, ModelError
from gpc_controller.controller import GPCConfig, GPCConfigError, JointGPC
from gpc_controller.minimizers import (
    NewtonRaphson, analytic_increments, barrier, barrier_grad, barrier_hess_diag, ludcmp, lubksb,
    quadratic_in_u,
)
from gpc_controller.nominal import nominal_joint_model
from gpc_controller.predictor import (
    diophantine, free_response, free_response_matrix, free_response_t, predictor_matrices, step_response,
)
from gpc_controller.rls import RLSError, RLSEstimator

CB = CARIMAModel(a=(-0.8,), b=(0.4, 0.6), delay=0)  # Camacho & Bordons, GPC chapter


# ---------------------------------------------------------------- predictor
def test_camacho_bordons_G_free_response_and_gains() -> None:
    p = predictor_matrices(CB, 1, 3, 3)
    np.testing.assert_allclose(p.G, [[0.4, 0, 0], [1.32, 0.4, 0], [2.056, 1.32, 0.4]], atol=1e-12)
    # f(t+1) = 1.8 y(t) - 0.8 y(t-1) + 0.6 du(t-1), etc. (Camacho & Bordons, eq. for the first-order example)
    np.testing.assert_allclose(p.Fy, [[1.8, -0.8], [2.44, -1.44], [2.952, -1.952]], atol=1e-12)
    np.testing.assert_allclose(p.Fu[:, 0], [0.6, 1.08, 1.464], atol=1e-12)
    K = np.linalg.inv(p.G.T @ p.G + 0.8 * np.eye(3)) @ p.G.T  # independent: explicit inverse in the test only
    np.testing.assert_allclose(K[0], [0.133, 0.286, 0.147], atol=5e-4)  # published gains
    du, _ = analytic_increments(p.G, np.full(3, 0.8), np.zeros(3), np.ones(3))
    np.testing.assert_allclose(du, K @ np.ones(3), rtol=1e-12)


def test_dead_time_shifts_step_response() -> None:
    m = CARIMAModel(a=(-0.8,), b=(0.4, 0.6), delay=1)
    p = predictor_matrices(m, 1, 4, 3)
    np.testing.assert_allclose(p.G, [[0, 0, 0], [0.4, 0, 0], [1.32, 0.4, 0], [2.056, 1.32, 0.4]], atol=1e-12)
    assert p.Fu.shape == (4, 2)
    # the first prediction with one dead-time sample: y(t+1) = 1.8y(t) - 0.8y(t-1) + 0.4du(t-1) + 0.6du(t-2)
    np.testing.assert_allclose(p.Fu[0], [0.4, 0.6], atol=1e-12)


@pytest.mark.parametrize("model", [
    CB, CARIMAModel((-0.8,), (0.4, 0.6), 2), CARIMAModel((-2.0, 1.0), (1e-3, 1e-3), 0),
    CARIMAModel((-1.5, 0.7), (0.5, 0.3, 0.1), 1), CARIMAModel((), (0.7,), 0), CARIMAModel((0.2,), (1.0,), 3),
])
def test_diophantine_and_simulated_forms_agree(model: CARIMAModel) -> None:
    rng = np.random.default_rng(1)
    n2 = 12
    E, F, EB = diophantine(model, n2)
    at = model.a_tilde()
    for j in range(1, n2 + 1):  # the identity 1 = E_j Delta A + q^-j F_j
        lhs = np.zeros(j + len(at))
        lhs[: j + len(at) - 1] += np.convolve(E[j - 1, :j], at)
        lhs[j : j + F.shape[1]] += F[j - 1]
        np.testing.assert_allclose(lhs[0], 1.0, atol=1e-9)
        np.testing.assert_allclose(lhs[1:], 0.0, atol=1e-9)
    p = predictor_matrices(model, 1, n2, 4)
    g = step_response(model, n2)
    np.testing.assert_allclose(p.G[:, 0], g, atol=1e-9)
    for _ in range(3):
        yh = rng.normal(size=model.na + 1)
        duh = rng.normal(size=model.n_past_du)
        np.testing.assert_allclose(p.free(yh, duh), free_response(model, yh, duh, n2), atol=1e-9)


def _camacho_law(w: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed loop on the C&B plant with the law written out by hand (independent of the package)."""
    G = np.array([[0.4, 0, 0], [1.32, 0.4, 0], [2.056, 1.32, 0.4]])
    K = np.linalg.solve(G.T @ G + 0.8 * np.eye(3), G.T)[0]
    y = np.zeros(n + 2)  # y[t+1] is y(t); y[0] = y(-1)
    u = np.zeros(n + 2)  # u[t+1] is u(t)
    for t in range(n):
        yt, ytm1 = y[t + 1], y[t]
        dum1 = u[t] - u[t - 1] if t >= 1 else 0.0
        f = np.array([1.8 * yt - 0.8 * ytm1 + 0.6 * dum1,
                      2.44 * yt - 1.44 * ytm1 + 1.08 * dum1,
                      2.952 * yt - 1.952 * ytm1 + 1.464 * dum1])
        u[t + 1] = u[t] + K @ (w - f)
        # plant (1 - 0.8q^-1) y = (0.4 + 0.6 q^-1) u(t-1)
        y[t + 2] = 0.8 * yt + 0.4 * u[t + 1] + 0.6 * u[t]
    return y[1 : n + 1], u[1 : n + 1]


@pytest.mark.parametrize("mode", ["rls", "nr"])
def test_closed_loop_step_matches_hand_written_law(mode: str) -> None:
    n = 40
    y_ref, u_ref = _camacho_law(1.0, n)
    cfg = GPCConfig(mode=mode, N1=1, N2=3, Nu=3, lam=0.8, a=(-0.8,), b=(0.4, 0.6), terminal="none",
                    u_min=-1e3, u_max=1e3, nr_s=1e-12, rls_forgetting=1.0, rls_dead_zone=1e9)
    ctl = JointGPC(cfg)
    y = np.zeros(n + 1)
    u = np.zeros(n + 1)
    for t in range(n):
        st = ctl.step(y[t], np.ones(3))
        u[t] = st.u_nm
        y[t + 1] = 0.8 * y[t] + 0.4 * u[t] + 0.6 * (u[t - 1] if t else 0.0)
    np.testing.assert_allclose(u[:n], u_ref, atol=1e-8)
    np.testing.assert_allclose(y[:n], y_ref, atol=1e-8)
    assert abs(y[n - 1] - 1.0) < 1e-4  # integral action: no offset
    assert abs(u_ref[0] - 0.5664) < 1e-3  # first move = sum of the published gains


# ---------------------------------------------------------------- config
@pytest.mark.parametrize("changes, match", [
    ({"N1": 5, "N2": 3}, r"N2=3 must be >= N1=5"),
    ({"u_min": 5.0, "u_max": 1.0, "u_init": 1.0}, r"u_min=5 must be < u_max=1"),
    ({"mode": "pid"}, r"mode='pid'"),
    ({"Nu": 11}, r"Nu=11 must be in \[1, N2=10\]"),
    ({"N1": 0}, r"N1=0 must be >= 1"),
    ({"lam": (1.0, 2.0, 3.0)}, r"lambda has 3 values; needs 1 or Nu=2"),
    ({"lam": -1.0}, r"lambda=.* must be finite and > 0"),
    ({"b": (0.0, 1e-7)}, r"b0=0.0 must be non-zero"),
    ({"b": ()}, r"at least one coefficient"),
    ({"delay": -1}, r"delay=-1"),
    ({"delay": 10}, r"N2=10 must be > delay=10"),
    ({"u_init": 200.0}, r"u_init=200 must be in"),
    ({"rls_forgetting": 1.5}, r"rls_forgetting=1.5"),
    ({"rls_delta": 0.0}, r"rls_delta=0.0"),
    ({"nr_s": -1.0}, r"nr_s=-1.0"),
    ({"nr_s": 0.0}, r"nr_s=0.0 must be finite and > 0: the barrier of eqs. \(24\)-\(25\) needs a "
                    r"positive weight"),
    ({"nr_eps": 0.0}, r"nr_eps=0.0"),
    ({"nr_max_iter": 0}, r"nr_max_iter=0"),
    ({"nr_max_iter": float("inf")}, r"nr_max_iter=inf must be an integer"),
    ({"N2": float("nan")}, r"N2=nan must be an integer"),
    ({"a": (float("nan"),)}, r"finite"),
    ({"terminal": "lqr"}, r"terminal='lqr' must be one of \['lq', 'none'\]"),
    ({"N2": 2, "Nu": 1}, r"terminal='lq' needs N2 - na >= N1 .* but N2=2, na=2, N1=1"),
    ({"N2": 3, "Nu": 3}, r"terminal='lq' needs N2 >= Nu \+ nb \+ delay = 4 .* but N2=3"),
    ({"b": (1e-7, -1e-7), "lam_relative": True}, r"lambda relative to B\(1\)\^2 needs a weight > 0, but B\(1\)"),
    ({"lam": -1.0, "lam_relative": True}, r"lambda=\[-1.0, -1.0\] must be finite and > 0"),
])
def test_config_validation(changes: dict, match: str) -> None:
    cfg = dataclasses.replace(GPCConfig(), **changes)
    with pytest.raises(GPCConfigError, match=match):
        cfg.validate()
    with pytest.raises(GPCConfigError, match=match):
        JointGPC(cfg)


def test_lambda_per_step_weights_moves() -> None:
    p = predictor_matrices(CB, 1, 3, 3)
    lam = np.array([0.1, 1.0, 10.0])
    du, J = analytic_increments(p.G, lam, np.zeros(3), np.ones(3))
    expect = np.linalg.solve(p.G.T @ p.G + np.diag(lam), p.G.T @ np.ones(3))
    np.testing.assert_allclose(du, expect, rtol=1e-12)
    ctl = JointGPC(GPCConfig(mode="rls", N2=3, Nu=3, lam=tuple(lam), a=(-0.8,), b=(0.4, 0.6), terminal="none"))
    assert ctl.step(0.0, np.ones(3)).u_nm == pytest.approx(expect[0], rel=1e-9)


# ---------------------------------------------------------------- barrier and Newton-Raphson
def _nr_problem(nu: int = 3, s: float = 1e-2) -> tuple[NewtonRaphson, np.ndarray]:
    p = predictor_matrices(CARIMAModel((-1.5, 0.7), (0.5, 0.3), 1), 1, 10, nu)
    _H, Q, _R1, _v0 = quadratic_in_u(p.G, np.full(nu, 0.3))
    c = np.random.default_rng(2).normal(size=nu) * 3
    return NewtonRaphson(Q, -1.0, 2.0, s, 1e-6, 1e-7, 1.0, 50), c


def test_barrier_derivatives_match_finite_differences() -> None:
    U = np.array([-0.9, 0.1, 1.95])
    s, eb, h = 0.3, 1e-3, 1e-6
    g = barrier_grad(U, -1.0, 2.0, s, eb)
    hd = barrier_hess_diag(U, -1.0, 2.0, s, eb)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (barrier(U + e, -1.0, 2.0, s, eb) - barrier(U - e, -1.0, 2.0, s, eb)) / (2 * h)
        np.testing.assert_allclose(g[i], fd, rtol=1e-5)
        fd2 = (barrier_grad(U + e, -1.0, 2.0, s, eb)[i] - barrier_grad(U - e, -1.0, 2.0, s, eb)[i]) / (2 * h)
        np.testing.assert_allclose(hd[i], fd2, rtol=1e-5)
    assert g[0] < 0 < g[2]  # pushed away from the lower bound, away from the upper bound (eq. 24 erratum)


def test_cost_gradient_and_hessian_match_finite_differences() -> None:
    nr, c = _nr_problem()
    U = np.array([0.2, -0.5, 1.4])
    h = 1e-6
    g = nr.gradient(U, c)
    Hm = nr.hessian(U)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        np.testing.assert_allclose(g[i], (nr.cost(U + e, c) - nr.cost(U - e, c)) / (2 * h), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(Hm[:, i], (nr.gradient(U + e, c) - nr.gradient(U - e, c)) / (2 * h), rtol=1e-5, atol=1e-6)


def test_cost_in_u_equals_eq9() -> None:
    rng = np.random.default_rng(3)
    p = predictor_matrices(CB, 1, 5, 3)
    lam = np.array([0.2, 0.5, 0.8])
    _H, Q, R1, v0 = quadratic_in_u(p.G, lam)
    f, w, u0, U = rng.normal(size=5), rng.normal(size=5), 0.7, rng.normal(size=3)
    du = np.diff(np.concatenate(([u0], U)))
    J9 = np.sum((p.G @ du + f - w) ** 2) + du @ (lam * du)
    c = R1 @ (f - w) - v0 * u0
    r = f - w
    k0 = u0 * u0 * (p.G[:, 0] @ p.G[:, 0] + lam[0]) - 2 * u0 * r @ p.G[:, 0] + r @ r
    np.testing.assert_allclose(0.5 * U @ Q @ U + c @ U + k0, J9, rtol=1e-10)


@pytest.mark.parametrize("start", [np.zeros(3), np.array([1.9, -0.9, 0.5]), np.array([-0.99, -0.99, 1.99])])
def test_one_newton_step_without_barrier_is_the_analytic_solution(start: np.ndarray) -> None:
    p = predictor_matrices(CB, 1, 6, 3)
    lam = np.full(3, 0.8)
    _H, Q, R1, v0 = quadratic_in_u(p.G, lam)
    f, w, u0 = np.full(6, 0.1), np.full(6, 0.4), 0.05
    nr = NewtonRaphson(Q, -1.0, 2.0, 0.0, 1e-6, 1e-7, 1.0, 20)
    c = R1 @ (f - w) - v0 * u0
    U1 = start + nr.newton_step(start, c)
    du, _ = analytic_increments(p.G, lam, f, w)
    np.testing.assert_allclose(U1, u0 + np.cumsum(du), atol=1e-12)


@pytest.mark.parametrize("nu", [2, 6])
def test_constrained_solution_stays_inside_and_is_optimal(nu: int) -> None:
    nr, _ = _nr_problem(nu, s=1e-4)
    c = -50.0 * np.ones(nu)  # asks for far more than u_max=2
    U, it, conv, _ = nr.solve(c, np.zeros(nu))
    assert conv and it <= 50
    assert np.all(U > -1.0) and np.all(U < 2.0)
    assert U[0] > 1.9
    np.testing.assert_allclose(nr.gradient(U, c), 0.0, atol=1e-6 * np.abs(c).max())


def test_small_and_lapack_paths_agree_and_lu_solves() -> None:
    rng = np.random.default_rng(4)
    for _ in range(5):
        A = rng.normal(size=(4, 4)) + 4 * np.eye(4)
        b = rng.normal(size=4)
        LU = A.tolist()
        x = lubksb(LU, ludcmp(LU), b.tolist())
        np.testing.assert_allclose(A @ np.array(x), b, atol=1e-12)
    nr, c = _nr_problem(3, s=1e-3)
    assert nr.small  # solve_floats takes the plain-float path
    a = nr.solve_floats(c.tolist(), [0.0] * 3)
    b_ = nr.solve_lapack(c, np.zeros(3))
    np.testing.assert_allclose(a[0], b_[0], atol=1e-12)
    assert a[1] == b_[1]


def test_saturating_reference_keeps_input_inside_limits() -> None:
    ctl = JointGPC(GPCConfig(mode="nr", u_min=-5.0, u_max=5.0, N2=10, Nu=2))
    y, v = 0.0, 0.0
    for _ in range(200):
        st = ctl.step(y, np.full(10, 1.0))  # 1 rad in 10 ms: needs far more than 5 N m
        assert -5.0 < st.u_nm < 5.0 and st.converged and not st.fallback
        v += st.u_nm * 1e-3 / 5.0
        y += v * 1e-3
    assert st.u_nm > 4.9


@pytest.mark.parametrize("compiled", [True, False])
def test_nonfinite_solver_result_falls_back_to_clipped_analytic_law(monkeypatch: pytest.MonkeyPatch, compiled: bool) -> None:
    init = NewtonRaphson.__init__

    def no_iterations(self: NewtonRaphson, *args: object) -> None:
        init(self, *args[:-1], 0)  # type: ignore[arg-type]  # max_iter = 0: the cost is never evaluated (NaN)

    monkeypatch.setattr(NewtonRaphson, "__init__", no_iterations)
    ctl = JointGPC(GPCConfig(mode="nr", u_min=-5.0, u_max=5.0, terminal="none"), compiled=compiled)
    st = ctl.step(0.0, np.full(10, 1.0))
    assert st.fallback and not st.converged
    p = predictor_matrices(CARIMAModel((-2.0, 1.0), (1e-7, 1e-7)), 1, 10, 2)
    du, _ = analytic_increments(p.G, np.full(2, 1e-3), np.zeros(10), np.full(10, 1.0))
    assert st.u_nm == pytest.approx(du[0], rel=1e-9)
    st = ctl.step(0.0, np.full(10, 1e3))  # the analytic move exceeds u_max: clipped
    assert st.fallback and st.u_nm == 5.0


@pytest.mark.parametrize("adapt", [False, True])
def test_nonfinite_reference_holds_the_last_input_and_recovers(adapt: bool) -> None:
    # a NaN in w makes c (and the analytic law) NaN: N-R reports not converged, the fallback is
    # not finite either, so the last applied input is held; a NaN never reaches the command
    cfg = GPCConfig(mode="nr", adapt=adapt, u_min=-5.0, u_max=5.0)
    ctl = JointGPC(cfg)
    w = np.full(10, 1e-3)
    u1 = ctl.step(0.0, w).u_nm
    assert u1 != 0.0
    bad = w.copy()
    bad[3] = math.nan
    st = ctl.step(0.0, bad)
    assert st.u_nm == u1 and st.du_nm == 0.0 and st.fallback and not st.converged and st.J == math.inf
    st = ctl.step(0.0, w)
    assert math.isfinite(st.u_nm) and st.converged and not st.fallback


# ---------------------------------------------------------------- nominal model
def test_nominal_joint_model_is_zoh_double_integrator() -> None:
    inertia, dt = 2.5, 1e-3
    a, b = nominal_joint_model(inertia, dt)
    num, den, _ = cont2discrete(([1.0 / inertia], [1.0, 0.0, 0.0]), dt, method="zoh")
    num = np.trim_zeros(np.ravel(num), "f")
    np.testing.assert_allclose(a, np.ravel(den)[1:], atol=1e-12)
    np.testing.assert_allclose(b, num, rtol=1e-9)
    with pytest.raises(ModelError, match="inertia_kgm2=0"):
        nominal_joint_model(0.0, dt)
    with pytest.raises(ModelError, match="dt_s=-1"):
        nominal_joint_model(1.0, -1.0)


# ---------------------------------------------------------------- RLS
def test_zero_prior_is_refused() -> None:
    with pytest.raises(RLSError, match="all zero"):
        RLSEstimator(np.array([2.0, -1.0, 0.0, 0.0]), 2)


def test_rls_converges_on_noisy_arx_plant() -> None:
    rng = np.random.default_rng(5)
    a1, a2, b0, b1 = -1.5, 0.7, 0.5, 0.3
    true = np.array([-a1, -a2, b0, b1])
    est = RLSEstimator(np.array([1.0, 0.0, 0.1, 0.1]), 2, forgetting=0.98, delta=1e-6, dead_zone=0.0)
    n = 3000
    u = np.sign(rng.normal(size=n))  # PRBS-like excitation
    y = np.zeros(n)
    noise = np.cumsum(rng.normal(scale=0.01, size=n))  # xi/Delta of eq. (1)
    for t in range(2, n):
        y[t] = -a1 * y[t - 1] - a2 * y[t - 2] + b0 * u[t - 1] + b1 * u[t - 2] + noise[t]
    dy, du = np.diff(y), np.diff(u)
    for t in range(3, n - 1):
        est.update(np.array([dy[t - 1], dy[t - 2], du[t - 1], du[t - 2]]), dy[t])
    np.testing.assert_allclose(est.theta, true, atol=0.03)  # stated tolerance
    assert est.trace_P < est.trace_max


def test_quiet_period_does_not_burst_next_step() -> None:
    rng = np.random.default_rng(6)
    cfg = GPCConfig(mode="rls", N2=5, Nu=2, lam=0.5, a=(-0.7,), b=(0.5, 0.4), u_min=-50, u_max=50,
                    rls_dead_zone=1e-4)
    ctl = JointGPC(cfg)
    y = np.zeros(2)
    u_prev = 0.0
    ys, us = [], []
    def run(w: float, n: int) -> None:
        nonlocal u_prev
        for _ in range(n):
            meas = y[0] + rng.normal(scale=1e-5)
            st = ctl.step(meas, np.full(5, w))
            assert np.all(np.isfinite(st.theta)) and st.trace_P <= ctl.estimator.trace_max * (1 + 1e-9)
            y[1], y[0] = y[0], 0.8 * y[0] + 0.4 * st.u_nm + 0.6 * u_prev
            u_prev = st.u_nm
            ys.append(y[0])
            us.append(st.u_nm)
    run(1.0, 300)
    theta_before = ctl.estimator.theta.copy()
    run(1.0, 20000)  # long quiet hold: 0.95^-20000 would overflow P without the safeguards
    np.testing.assert_allclose(ctl.estimator.theta, theta_before, atol=0.05)
    run(2.0, 300)
    tail_y, tail_u = np.array(ys[-300:]), np.array(us[-300:])
    assert tail_y.max() < 2.3  # at most 30 % overshoot on the unit step
    assert np.abs(tail_u).max() < 5.0  # the first step needed < 2.5; a burst would hit the 50 limit
    assert abs(tail_y[-1] - 2.0) < 1e-3


# ---------------------------------------------------------------- reconfigure and reset
def test_mode_switch_and_horizon_change_are_bumpless() -> None:
    cfg = GPCConfig(mode="nr", N2=10, Nu=2, a=(-0.8,), b=(0.4, 0.6), lam=0.5, u_min=-20, u_max=20, nr_s=1e-8)
    ctl = JointGPC(cfg)
    y, u_prev, us = 0.0, 0.0, []
    for k in range(120):
        if k == 40:
            ctl.reconfigure(dataclasses.replace(cfg, mode="rls"))
        if k == 80:
            ctl.reconfigure(dataclasses.replace(cfg, mode="nr", N2=20, Nu=4))
        st = ctl.step(y, np.full(20, 1.0))
        us.append(st.u_nm)
        y, u_prev = 0.8 * y + 0.4 * st.u_nm + 0.6 * u_prev, st.u_nm
    assert abs(us[40] - us[39]) < 1e-3 and abs(us[80] - us[79]) < 1e-3
    assert abs(y - 1.0) < 1e-6
    with pytest.raises(GPCConfigError):
        ctl.reconfigure(dataclasses.replace(cfg, N1=4, N2=3))
    assert ctl.config.N2 == 20


def test_reset_restarts_from_new_state_without_stale_increments() -> None:
    cfg = GPCConfig(mode="rls", N2=5, Nu=2, a=(-0.8,), b=(0.4, 0.6), lam=0.5, u_min=-20, u_max=20)
    ctl = JointGPC(cfg)
    for _ in range(5):
        ctl.step(0.0, np.zeros(5))
    theta = ctl.estimator.theta.copy()
    ctl.reset(3.0, 1.0)
    assert ctl.last_u_nm == 1.0
    st = ctl.step(3.0, np.full(5, 3.0))
    np.testing.assert_allclose(ctl.estimator.theta, theta)  # the 0 -> 3 rad jump was not learned
    assert abs(st.du_nm) < 1e-9  # at rest at the reference under u=1 with the right model: nothing to do? (B(1)=1 -> y=5u)


# ---------------------------------------------------------------- observer polynomial T
T_OBS = (-1.6, 0.64)  # T = (1 - 0.8 q^-1)^2


def _diophantine_t_free(model: CARIMAModel, t_poly: list[float], yf: np.ndarray, duf: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Independent T-predictor (Camacho & Bordons sec. 4.4): ``T = E_j Delta A + q^-j F_j`` and
    ``E_j q^-d B = G'_j T + q^-j Gamma_j``; ``f_j = F_j y_f(t) + Gamma_j du_f(t-1)``. Returns f and g."""
    at = model.a_tilde()
    bd = model.b_delayed()
    T = np.asarray(t_poly, dtype=float)
    f, g = np.zeros(n), np.zeros(n)

    def series(num: np.ndarray, den: np.ndarray, k: int) -> np.ndarray:  # first k terms of num/den
        out, rem = np.zeros(k), np.concatenate((num, np.zeros(k + len(den))))
        for i in range(k):
            out[i] = rem[i] / den[0]
            rem[i : i + len(den)] -= out[i] * den
        return out

    for j in range(1, n + 1):
        E = series(T, at, j)
        R = np.concatenate((T, np.zeros(j + len(at))))
        R[: j + len(at) - 1] -= np.convolve(E, at)
        F = R[j:]
        EB = np.convolve(E, bd)
        Gp = series(EB, T, j)
        R2 = np.concatenate((EB, np.zeros(j + len(T))))
        R2[: j + len(T) - 1] -= np.convolve(Gp, T)
        Gam = R2[j:]
        yv = np.concatenate((yf, np.zeros(len(F))))[: len(F)]
        dv = np.concatenate((duf, np.zeros(len(Gam))))[: len(Gam)]
        f[j - 1] = F @ yv + Gam @ dv
        g[j - 1] = Gp[-1]
    return f, g


@pytest.mark.parametrize("model, t", [
    (CB, T_OBS), (CARIMAModel((-2.0, 1.0), (1e-3, 1e-3)), (-1.8, 0.81)),
    (CARIMAModel((-1.5, 0.7), (0.5, 0.3), delay=2), (-0.5,)), (CB, (-0.9, 0.2, -0.05)),
])
def test_t_free_response_equals_t_diophantine(model: CARIMAModel, t: tuple[float, ...]) -> None:
    rng = np.random.default_rng(11)
    tp = [1.0, *t]
    n_yf, n_duf = max(model.na + 1, len(t)), max(model.n_past_du, len(t))
    yf, duf = rng.normal(size=n_yf), rng.normal(size=n_duf)
    f_ref, g_ref = _diophantine_t_free(model, tp, yf, duf, 12)
    f = free_response_t(list(model.a_tilde()), list(model.b_delayed()), tp, yf.tolist(), duf.tolist(), 12)
    np.testing.assert_allclose(f, f_ref, rtol=1e-10, atol=1e-12)
    # G is unchanged by T: the step-response coefficients of E_j B / T are those of the model
    g = np.array([predictor_matrices(model, 1, 12, 1).G[j, 0] for j in range(12)])
    np.testing.assert_allclose(g_ref, g, rtol=1e-10, atol=1e-14)
    M = free_response_matrix(model, tp, 1, 12, n_yf, n_duf)
    np.testing.assert_allclose(M @ np.concatenate((yf, duf)), f_ref, rtol=1e-10, atol=1e-12)


def _cb_loop(cfg: GPCConfig, n: int, ref: float = 1.0, disturbance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    ctl = JointGPC(cfg)
    y, u = np.zeros(n + 1), np.zeros(n)
    for t in range(n):
        u[t] = ctl.step(y[t], np.full(cfg.N2, ref)).u_nm
        y[t + 1] = 0.8 * y[t] + 0.4 * u[t] + 0.6 * (u[t - 1] if t else 0.0) + (disturbance if t >= n // 2 else 0.0)
    return y, u


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_t_leaves_noise_free_closed_loop_unchanged(mode: str) -> None:
    base = GPCConfig(mode=mode, N1=1, N2=8, Nu=3, lam=0.3, a=(-0.8,), b=(0.4, 0.6), u_min=-1e3, u_max=1e3,
                     nr_s=1e-12)
    y1, u1 = _cb_loop(base, 60)
    yt, ut = _cb_loop(dataclasses.replace(base, t=T_OBS), 60)
    np.testing.assert_allclose(yt, y1, atol=1e-10)
    np.testing.assert_allclose(ut, u1, atol=1e-10)
    # ... but the response to an output disturbance differs (T is the disturbance model)
    yd1, _ = _cb_loop(base, 60, disturbance=0.1)
    ydt, _ = _cb_loop(dataclasses.replace(base, t=T_OBS), 60, disturbance=0.1)
    assert np.abs(yd1 - ydt).max() > 1e-3


def test_t_zero_coefficients_equal_t_one() -> None:
    base = GPCConfig(mode="nr", N2=8, Nu=2, lam=0.3, a=(-0.8,), b=(0.4, 0.6), u_min=-1e3, u_max=1e3, nr_s=1e-12)
    y1, u1 = _cb_loop(base, 30, disturbance=0.1)
    y0, u0 = _cb_loop(dataclasses.replace(base, t=(0.0, 0.0)), 30, disturbance=0.1)
    np.testing.assert_allclose(u0, u1, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("t, match", [
    ((-2.0, 1.0), r"T must be stable, but a root has \|z\|=1"),
    ((-1.1,), r"T must be stable"),
    ((float("nan"),), r"t=\[nan\] must be finite"),
])
def test_unstable_or_nonfinite_t_is_refused(t: tuple[float, ...], match: str) -> None:
    with pytest.raises(GPCConfigError, match=match):
        GPCConfig(t=t).validate()


def _noisy_hold(t: tuple[float, ...], mode: str) -> tuple[float, float]:
    """Double integrator (1 kg m^2, 1 ms) held at 0 through a quantised (1e-4 rad) noisy encoder."""
    a, b = nominal_joint_model(1.0, 1e-3)
    cfg = GPCConfig(mode=mode, N2=20, Nu=3, lam=1e-8, a=a, b=b, t=t, u_min=-50.0, u_max=50.0, nr_s=1e-12,
                    rls_dead_zone=1e-3, rls_forgetting=0.99)
    ctl = JointGPC(cfg)
    rng = np.random.default_rng(3)
    q, v, qs, us = 0.0, 0.0, [], []
    for k in range(3000):
        y = round((q + rng.normal(scale=2e-5)) / 1e-4) * 1e-4
        u = ctl.step(y, np.zeros(20)).u_nm
        v += u * 1e-3
        q += v * 1e-3
        if k >= 1000:
            qs.append(q)
            us.append(u)
    return float(np.sqrt(np.mean(np.square(qs)))), float(np.std(us))


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_t_attenuates_measurement_noise(mode: str) -> None:
    q_rms_1, u_std_1 = _noisy_hold((), mode)
    q_rms_t, u_std_t = _noisy_hold((-1.8, 0.81), mode)
    assert q_rms_t < 2e-4  # within 2 counts
    assert q_rms_t < 0.5 * q_rms_1 and u_std_t < 0.2 * u_std_1


# ---------------------------------------------------------------- errors and estimator retuning
def test_errors_share_one_hierarchy_and_the_old_import_paths() -> None:
    from gpc_controller import errors
    from gpc_controller.joint_loop import CatchUpError
    from gpc_controller.limits import EffortLimitError
    from gpc_controller.minimizers import SolverError

    for exc in (GPCConfigError, ModelError, RLSError, CatchUpError, EffortLimitError, SolverError):
        assert issubclass(exc, errors.GPCError) and issubclass(exc, ValueError)
        assert getattr(errors, exc.__name__) is exc
    assert issubclass(SolverError, ArithmeticError)


@pytest.mark.parametrize(("changes", "match"), [
    ({"theta0": np.array([1.0, 0.0, 2.0])}, r"theta0 has 3 entries; the estimator has 4"),
    ({"theta0": np.array([1.0, 0.0, 0.0, 2.0])}, r"prior b0=0"),
    ({"forgetting": 1.5}, r"forgetting=1.5 must be in \(0, 1\]"),
    ({"delta": 0.0}, r"delta=0.0 must be > 0"),
])
def test_rls_retune_refuses_bad_settings(changes: dict, match: str) -> None:
    est = RLSEstimator(np.array([2.0, -1.0, 1e-3, 1e-3]), 2)
    args = {"theta0": np.array([2.0, -1.0, 2e-3, 2e-3]), "forgetting": 0.9, "delta": 1e-3, "trace_max": None,
            "dead_zone": 0.0, "b0_min_ratio": 0.1, **changes}
    with pytest.raises(RLSError, match=match):
        est.retune(**args)


def test_rls_retune_keeps_the_estimate_and_takes_the_settings() -> None:
    est = RLSEstimator(np.array([2.0, -1.0, 1e-3, 1e-3]), 2)
    est.update(np.array([1e-3, 0.0, 1.0, 0.0]), 0.5)
    theta, P = est.theta.copy(), est.P.copy()
    est.retune(np.array([2.0, -1.0, -2e-3, 2e-3]), 0.9, 1e-3, None, 1e-9, 0.5)
    np.testing.assert_array_equal(est.theta, theta)
    np.testing.assert_array_equal(est.P, P)
    assert (est.mu, est.trace_max, est.dead_zone, est.b0_min_ratio) == (0.9, 4 / 1e-3, 1e-9, 0.5)
    est.reset()
    np.testing.assert_array_equal(est.theta, [2.0, -1.0, -2e-3, 2e-3])
    np.testing.assert_array_equal(est.P, np.eye(4) / 1e-3)
