"""Newton-Raphson with barriers (eqs. 20-25) on constrained problems: the active-set crash start
(:meth:`NewtonRaphson.start_point`) and the solve from it, against a bounded-QP reference.

Reference: ``min 1/2 U'QU + c'U, u_min <= U <= u_max`` by bounded least squares (scipy ``lsq_linear``,
BVLS, on ``Q = R'R``). The barrier optimum lies within ~``sqrt(s/|g_i|)`` of the bound of every active
input, so the stated agreement tolerance is ``TOL = 1e-4 (u_max - u_min)``, as in ``bench/bench_gpc.py``.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from gpc_controller.minimizers import NewtonRaphson, quadratic_in_u
from gpc_controller.carima import CARIMAModel
from gpc_controller.predictor import predictor_matrices

U_MIN, U_MAX = -1.0, 2.0
TOL = 1e-4 * (U_MAX - U_MIN)


def _problem(nu: int, seed: int, s: float = 1e-8) -> tuple[NewtonRaphson, np.ndarray, np.ndarray]:
    """A GPC quadratic (eq. 9) whose unconstrained optimum ``U*`` is well outside the box in places."""
    p = predictor_matrices(CARIMAModel((-1.5, 0.7), (0.5, 0.3), 1), 1, max(10, nu + 2), nu)
    _H, Q, _R1, _v0 = quadratic_in_u(p.G, np.full(nu, 0.3))
    rng = np.random.default_rng(seed)
    U_star = rng.uniform(U_MIN - 3.0, U_MAX + 3.0, size=nu)
    if np.all((U_star > U_MIN) & (U_star < U_MAX)):
        U_star[seed % nu] = U_MAX + 1.0  # an infeasible U* puts the bounded optimum on a limit
    c = -Q @ U_star
    return NewtonRaphson(Q, U_MIN, U_MAX, s, 1e-6, 1e-7, 1.0, 50), c, U_star


def _bounded_qp(Q: np.ndarray, c: np.ndarray) -> np.ndarray:
    R = np.linalg.cholesky(Q).T
    return lsq_linear(R, -np.linalg.solve(R.T, c), bounds=(U_MIN, U_MAX), method="bvls", tol=1e-15).x


CASES = [(nu, seed) for nu in range(1, 11) for seed in range(4)]


@pytest.mark.parametrize(("nu", "seed"), CASES)
def test_crash_start_solves_the_bounded_qp_in_few_iterations(nu: int, seed: int) -> None:
    nr, c, U_star = _problem(nu, seed)
    ref = _bounded_qp(nr.Q, c)
    assert np.any((ref <= U_MIN + 1e-6) | (ref >= U_MAX - 1e-6)), "the draw must make a limit active"
    cl = c.tolist()
    U0 = nr.start_point(cl, U_star.tolist(), [0.0] * nu)
    assert all(U_MIN < u < U_MAX for u in U0)
    U, it, conv, phi = nr.solve_floats(cl, U0)
    assert conv and it <= 3
    assert all(U_MIN < u < U_MAX for u in U)
    np.testing.assert_allclose(U, ref, atol=TOL)
    np.testing.assert_allclose(phi, nr.cost(np.array(U), c), rtol=1e-9, atol=1e-12)
    # stationary point of the barrier cost (eq. 24, corrected sign)
    np.testing.assert_allclose(nr.gradient(np.array(U), c), 0.0, atol=1e-6 * np.abs(c).max())


@pytest.mark.parametrize("nu", [1, 2, 3, 5, 8, 10])
def test_crash_finds_the_active_set_and_uses_the_previous_one(nu: int) -> None:
    nr, c, U_star = _problem(nu, 11)
    ref = _bounded_qp(nr.Q, c)
    U0, ok = nr.crash(c.tolist(), U_star.tolist())
    assert ok
    at_hi = ref > U_MAX - 1e-9
    at_lo = ref < U_MIN + 1e-9
    U0 = np.array(U0)
    assert np.all(U0[at_hi] > U_MAX - 0.01) and np.all(U0[at_lo] < U_MIN + 0.01)
    # the previous solution's active set is the first guess: the same point results
    U1, ok1 = nr.crash(c.tolist(), U_star.tolist(), nr.solve(c, U0)[0].tolist())
    assert ok1
    np.testing.assert_allclose(U1, U0, atol=1e-12)


@pytest.mark.parametrize("nu", [2, 4, 7, 10])
def test_every_iterate_stays_strictly_inside_from_a_poor_start(nu: int) -> None:
    nr, c, _ = _problem(nu, 5)
    start = np.full(nu, U_MAX - 1e-3)  # near one bound, whatever the optimum
    final, it_end, conv, _ = nr.solve(c, start)
    assert conv
    for k in range(1, it_end + 1):
        nr.max_iter = k
        U, it, _, phi = nr.solve(c, start)
        assert it == k
        assert np.all(U > U_MIN) and np.all(U < U_MAX) and math.isfinite(phi)
    np.testing.assert_allclose(U, final, atol=0.0)


@pytest.mark.parametrize("nu", [4, 6, 10])
def test_float_and_lapack_paths_agree_on_constrained_problems(nu: int) -> None:
    nr, c, U_star = _problem(nu, 7)
    U0 = nr.start_point(c.tolist(), U_star.tolist(), [0.0] * nu)
    assert nr.small, "the float path is the one for this Nu"
    a = nr.solve(c, np.array(U0))
    nr.small = False  # the public switch: the reference solve() takes the LAPACK path
    b = nr.solve(c, np.array(U0), reference=True)
    np.testing.assert_allclose(a[0], b[0], atol=1e-12)
    assert a[1] == b[1] and a[2] == b[2]
    np.testing.assert_allclose(a[3], b[3], rtol=1e-10)


def test_inside_start_is_the_unconstrained_optimum_unchanged() -> None:
    nr, _c, _ = _problem(3, 0)
    U_star = [0.1, 0.5, 1.2]
    c = (-nr.Q @ np.array(U_star)).tolist()
    assert nr.start_point(c, U_star, [9.0, 9.0, 9.0]) == U_star


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_data_give_a_finite_start_and_no_silent_result(bad: float) -> None:
    nr, c, U_star = _problem(4, 1)
    U_unc = U_star.tolist()
    U_unc[1] = bad
    U0 = nr.start_point(c.tolist(), U_unc, [bad] * 4)
    assert len(U0) == 4 and all(U_MIN < u < U_MAX for u in U0)
    cl = c.tolist()
    cl[2] = bad
    U0 = nr.start_point(cl, U_unc, [0.0] * 4)
    assert all(U_MIN < u < U_MAX for u in U0)
    # No silent result: the non-finite datum propagates into U (the solver does not raise) and is not
    # reported converged; the controller, which checks U for finiteness, falls back to the clipped
    # analytic law.
    with np.errstate(invalid="ignore"):  # inf - inf in the LAPACK path's products
        lapack_res = nr.solve_lapack(np.array(cl), np.array(U0))
    for res in (nr.solve_floats(cl, U0), lapack_res):
        U, _it, conv, phi = res
        assert len(U) == 4 and not any(math.isfinite(u) for u in U), U
        assert not math.isfinite(phi) and not conv


@pytest.mark.parametrize("nu", [1, 2, 3, 6, 12])
@pytest.mark.parametrize("s", [0.0, 1e-15, 1e-8])
@pytest.mark.parametrize("start", ["upper", "lower", "beyond", "mixed"])
def test_iterates_on_or_beyond_a_bound_never_divide_by_zero(nu: int, s: float, start: str) -> None:
    # With a barrier optimum beyond the bound (sqrt(s/|g|) < eps_b, or s = 0) the fraction-to-boundary
    # steps used to round an iterate onto the bound, and the next step ratio divided by zero. Every
    # iterate is now held at least `inner` inside the box, on both paths, which agree.
    nr, c, U_star = _problem(nu, 2, s=s)
    nr.max_iter = 60
    U0 = {"upper": [U_MAX] * nu, "lower": [U_MIN] * nu, "beyond": [U_MAX + 1.0] * nu,
          "mixed": [U_MIN if i % 2 else U_MAX for i in range(nu)]}[start]
    for push in (1.0, -1.0):  # the unconstrained optimum beyond the upper, then the lower bound
        cp = (-nr.Q @ np.full(nu, U_MAX + 5.0 if push > 0 else U_MIN - 5.0)).tolist()
        a = nr.solve_floats(cp, U0)
        b = nr.solve_lapack(np.array(cp), np.array(U0, dtype=float))
        for U, _it, _conv, phi in (a, b):
            assert all(U_MIN < u < U_MAX for u in U), U
            assert math.isfinite(phi)
        np.testing.assert_allclose(a[0], b[0], rtol=0.0, atol=1e-12)
        assert a[1] == b[1] and a[2] == b[2]
        # from the controller's warm start the result is the bounded optimum (every input at the bound
        # pushed against) up to the barrier's bias; from a start at the opposite bound a held input
        # limits the step of the others (no projected Newton), so only the above is claimed there
        U1, _it, _conv, phi = nr.solve_floats(cp, nr.start_point(cp, np.linalg.solve(nr.Q, -np.array(cp)).tolist(), U0))
        np.testing.assert_allclose(U1, _bounded_qp(nr.Q, np.array(cp)), atol=TOL)


def test_barrier_box_and_weights_are_checked() -> None:
    Q = np.eye(2)
    with pytest.raises(ValueError, match=r"barrier box \[1.0, 1.0\] must be finite with u_min < u_max"):
        NewtonRaphson(Q, 1.0, 1.0, 1e-8, 1e-6, 1e-7, 1.0, 5)
    with pytest.raises(ValueError, match=r"barrier s=-1e-08 must be finite and >= 0"):
        NewtonRaphson(Q, -1.0, 1.0, -1e-8, 1e-6, 1e-7, 1.0, 5)
    with pytest.raises(ValueError, match=r"barrier eps_b=nan must be finite and >= 0"):
        NewtonRaphson(Q, -1.0, 1.0, 1e-8, math.nan, 1e-7, 1.0, 5)


@pytest.mark.parametrize(("nu", "seed"), CASES)
@pytest.mark.parametrize("start", ["zero", "upper", "lower"])
def test_start_point_and_newton_solve_the_bounded_qp_from_any_previous_solution(nu: int, seed: int, start: str) -> None:
    # the warm start (the active-set crash, with its primal fallback) from a previous solution at
    # zero or all at one bound, then Newton: the bounded QP's optimum, up to the barrier's bias
    nr, c, U_star = _problem(nu, seed)
    ref = _bounded_qp(nr.Q, c)
    x0 = {"zero": [0.0] * nu, "upper": [U_MAX] * nu, "lower": [U_MIN] * nu}[start]
    U0 = nr.start_point(c.tolist(), U_star.tolist(), x0)
    assert all(U_MIN < u < U_MAX for u in U0)
    U, _it, conv, phi = nr.solve_floats(c.tolist(), U0)
    assert conv and math.isfinite(phi)
    np.testing.assert_allclose(U, ref, atol=TOL)  # 2.3e-4 achieved at most (s = 1e-8)
    g = nr.Q @ np.asarray(U) + c  # KKT: at an active bound the gradient points out of the box
    for u, gi in zip(U, g):
        if u - U_MIN < 1e-2:
            assert gi > 0.0
        elif U_MAX - u < 1e-2:
            assert gi < 0.0


@pytest.mark.parametrize("nu", [1, 2, 3, 5, 10])
@pytest.mark.parametrize("bound", [U_MIN, U_MAX])
def test_crash_point_terms_give_the_same_newton_iteration(nu: int, bound: float) -> None:
    # every input at one bound: the first iteration uses the terms computed by start_point (no product
    # with Q); from a copy of the same point it computes them itself. Both are eq. (21) at that point.
    nr, _c, _ = _problem(nu, 3)
    U_star = np.full(nu, bound + (5.0 if bound > 0 else -5.0))
    c = (-nr.Q @ U_star).tolist()
    U0 = nr.start_point(c, U_star.tolist(), [bound] * nu)
    a = nr.solve_floats(c, U0)
    b = nr.solve_floats(c, list(U0))
    assert a[1] == b[1] and a[2] and b[2]
    np.testing.assert_allclose(a[0], b[0], rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(a[3], b[3], rtol=1e-12)
    np.testing.assert_allclose(a[0], _bounded_qp(nr.Q, np.array(c)), atol=TOL)


def test_active_set_transition_needs_few_newton_iterations() -> None:
    # Closed loop, Nu = 10, N2 = 100, +-20 N m (as in bench/bench_gpc.py): where the bang-bang input
    # reverses, the primal-dual passes cycle; the primal fallback still gives the optimal active set.
    from gpc_controller.controller import GPCConfig, JointGPC
    from gpc_controller.nominal import nominal_joint_model

    a, b = nominal_joint_model(1.0, 1e-3)
    ctl = JointGPC(GPCConfig(N1=1, N2=100, Nu=10, lam=1e-8, a=a, b=b, u_min=-20.0, u_max=20.0, nr_s=1e-12, mode="nr"))
    q = v = 0.0
    yr = np.full(100, 0.5)
    iters = []
    for _ in range(500):
        st = ctl.step(q, yr)
        assert st.converged and not st.fallback
        iters.append(st.iterations)
        v += st.u_nm * 1e-3
        q += v * 1e-3
    assert max(iters) <= 6
