"""Benchmark of the GPC controller core: per-step cost in both modes, and the N-R minimiser against
general-purpose solvers on the same constrained problems. Prints JSON.

Plant: one joint as a double integrator (inertia 1 kg m^2, dt = 1 ms) with the nominal ZOH model,
tracking a 0.5 rad step with torque limits +-20 N m, so the limits are active for the first ~0.2 s.
Per (Nu, N2): the full ``JointGPC.step`` time (median, p99, µs) in N-R mode (fixed model) and RLS mode,
N-R iteration counts; then, on the recorded N-R problems of the saturated phase
(``min 1/2 U'QU + c'U, u_min <= U <= u_max``), the time of our Newton-Raphson minimiser (start point
as in the controller, :meth:`NewtonRaphson.minimize`, compiled kernel; ``ours_reference`` is the
plain-Python reference of the same algorithm, :meth:`NewtonRaphson.start_point`: the unconstrained optimum if inside, else the
active-set crash, seeded by the shifted previous solution (primal-dual passes, a primal active-set
fallback if they cycle), with the active inputs on the barrier's central path; its cost is included) against SLSQP (at ftol 1e-15, and at the loose ``SLSQP_LOOSE_FTOL``) and trust-constr (scipy, bounds, tight tolerances,
on the problem scaled to unit Hessian norm) and OSQP (warm started, polished). Agreement: max |U - U_ours| over the
problems, in N m; tolerance ``1e-4 * (u_max - u_min)`` (the barrier optimum is within ~s/gradient of
the bounded QP optimum). Every solver is timed on the same :data:`N_PROBLEMS` problems, in turns, keeping
each one's fastest of :data:`REPEAT` rounds (:func:`time_solvers`).

Usage: ``python bench/bench_gpc.py [--quick]``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, minimize

from gpc_controller.controller import GPCConfig, JointGPC
from gpc_controller.nominal import nominal_joint_model

U_MAX = 20.0
DT = 1e-3
N_PROBLEMS = 150
"""Recorded constrained problems per row; every solver is timed on the same ones."""
REPEAT = 5
"""Rounds for ours, SLSQP and OSQP (each keeps its fastest); trust-constr gets one."""
SLSQP_LOOSE_FTOL = 1e-6
"""SLSQP identifies the active set of these bounded QPs exactly: at this ftol its solutions are the same
(to the agreement tolerance) and 10-25 % faster, so ``slsqp_loose_ratio`` is the equal-accuracy ratio."""


def closed_loop(cfg: GPCConfig, steps: int, record: bool) -> tuple[list[float], list[int], list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    ctl = JointGPC(cfg)
    q, v = 0.0, 0.0
    times, iters, problems = [], [], []
    yr = np.full(cfg.N2, 0.5)
    fx = ctl._fixed
    for _ in range(steps):
        if record:
            U_prev = ctl._shifted()  # the previous solution, shifted (the other warm-start candidate)
        st = ctl.step(q, yr)
        if record and cfg.mode == "nr":
            # the problem the controller just solved: z holds this step's data (see JointGPC._fast)
            out = fx.Mz @ fx.z
            c, U_unc = out[: cfg.Nu], out[cfg.Nu : 2 * cfg.Nu]
            if np.abs(ctl.U).max() > 0.9 * U_MAX:
                problems.append((c, U_prev, ctl.U, U_unc))
        times.append(st.solve_time_us)
        iters.append(st.iterations)
        v += st.u_nm / 1.0 * DT
        q += v * DT
    return times, iters, problems


def time_solvers(solvers: dict[str, tuple], repeat: int) -> dict[str, tuple[float, list]]:
    """Per-problem time (µs) and solutions of each ``name: (fn, problems)``, all on the same problems.

    The solvers take turns, one pass over the problems each per round, for ``repeat`` rounds, and each
    keeps its fastest round (the least disturbed by the shared machine), so that load drifting during
    the run does not favour whichever solver ran in the quiet moment.
    """
    best: dict[str, tuple[float, list]] = {}
    for _ in range(repeat):
        for name, (fn, problems) in solvers.items():
            t0 = time.perf_counter()
            sols = [fn(p) for p in problems]
            us = (time.perf_counter() - t0) / len(problems) * 1e6
            if name not in best or us < best[name][0]:
                best[name] = (us, sols)
    return best


def main() -> None:
    real_stdout = os.dup(1)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer steps and problems")
    args = ap.parse_args()
    steps = 600 if args.quick else 2000
    n_problems = 30 if args.quick else N_PROBLEMS
    repeat = 2 if args.quick else REPEAT
    a, b = nominal_joint_model(1.0, DT)
    rows = []
    for nu in (1, 2, 3, 5, 10):
        for n2 in (10, 50, 100):
            base = GPCConfig(N1=1, N2=n2, Nu=nu, lam=1e-8, a=a, b=b, u_min=-U_MAX, u_max=U_MAX, nr_s=1e-12)
            row: dict = {"Nu": nu, "N2": n2}
            for mode in ("nr", "rls"):
                t, it, problems = closed_loop(GPCConfig(**{**base.__dict__, "mode": mode}), steps, record=(mode == "nr"))
                t = np.array(t[10:])
                row[mode] = {"step_median_us": round(float(np.median(t)), 1), "step_p99_us": round(float(np.percentile(t, 99)), 1)}
                if mode == "nr":
                    it = np.array(it)
                    row[mode].update(iter_mean=round(float(it.mean()), 2), iter_max=int(it.max()))
                    nr_problems = problems
            ctl = JointGPC(base)
            nr = ctl._nr
            Q = ctl._fixed.Q
            scale = 1.0 / np.linalg.norm(Q)
            probs = nr_problems[:n_problems]
            if not probs:
                rows.append(row)
                continue
            probs_a = [(np.ascontiguousarray(p[0]), np.array(p[1], dtype=float), np.ascontiguousarray(p[3])) for p in probs]

            def ours(p):
                return nr.minimize(p[0], p[2], p[1]).U

            def ours_reference(p):
                return nr.minimize(p[0], p[2], p[1], reference=True).U

            it_ours = [nr.minimize(p[0], p[2], p[1]).iterations for p in probs_a]
            bounds = Bounds(np.full(nu, -U_MAX), np.full(nu, U_MAX))

            def slsqp(p, ftol=1e-15):
                c, U0 = p[0] * scale, p[1]
                r = minimize(lambda x: 0.5 * x @ (Q * scale) @ x + c @ x, U0, jac=lambda x: (Q * scale) @ x + c,
                             method="SLSQP", bounds=bounds, options={"ftol": ftol, "maxiter": 500})
                return r.x

            def slsqp_loose(p):
                return slsqp(p, ftol=SLSQP_LOOSE_FTOL)

            def trust(p):
                c, U0 = p[0] * scale, p[1]
                r = minimize(lambda x: 0.5 * x @ (Q * scale) @ x + c @ x, np.clip(U0, -U_MAX * 0.999, U_MAX * 0.999),
                             jac=lambda x: (Q * scale) @ x + c, hess=lambda x: Q * scale,
                             method="trust-constr", bounds=bounds, options={"gtol": 1e-10, "xtol": 1e-12, "maxiter": 2000})
                return r.x

            import osqp
            solver = osqp.OSQP()
            solver.setup(P=sp.csc_matrix(np.triu(Q * scale)), q=probs[0][0] * scale, A=sp.eye(nu, format="csc"),
                         l=np.full(nu, -U_MAX), u=np.full(nu, U_MAX), eps_abs=1e-10, eps_rel=1e-10,
                         polishing=True, verbose=False, max_iter=20000)

            def osqp_warm(p):
                solver.update(q=p[0] * scale)
                solver.warm_start(x=np.asarray(p[1]))
                return solver.solve().x

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                timed = time_solvers({"ours": (ours, probs_a), "ours_reference": (ours_reference, probs_a),
                                      "slsqp": (slsqp, probs), "slsqp_loose": (slsqp_loose, probs),
                                      "osqp": (osqp_warm, probs)}, repeat)
                timed.update(time_solvers({"trust": (trust, probs)}, 1))  # 25-35 ms a problem: one round
            (t_ours, s_ours), (t_slsqp, s_slsqp), (t_slsqp_loose, s_slsqp_loose), (t_osqp, s_osqp), (t_trust, s_trust) = (
                timed[k] for k in ("ours", "slsqp", "slsqp_loose", "osqp", "trust"))
            tol = 1e-4 * 2 * U_MAX

            def dev(sols):
                return float(max(np.abs(np.asarray(x) - y).max() for x, y in zip(sols, s_ours)))

            devs = {"ours_reference": dev(timed["ours_reference"][1]), "slsqp": dev(s_slsqp), "slsqp_loose": dev(s_slsqp_loose), "trust_constr": dev(s_trust),
                    "osqp": dev(s_osqp)}
            row["constrained"] = {
                "problems": len(probs), "ours_us": round(t_ours, 1),
                "ours_reference_us": round(timed["ours_reference"][0], 1),
                "compiled_speedup": round(timed["ours_reference"][0] / t_ours, 1), "ours_iter_mean": round(float(np.mean(it_ours)), 2),
                "ours_iter_max": int(max(it_ours)), "slsqp_us": round(t_slsqp, 1),
                "trust_constr_us": round(t_trust, 1), "osqp_warm_us": round(t_osqp, 1),
                "slsqp_ratio": round(t_slsqp / t_ours, 1), "slsqp_loose_us": round(t_slsqp_loose, 1),
                "slsqp_loose_ratio": round(t_slsqp_loose / t_ours, 1), "trust_constr_ratio": round(t_trust / t_ours, 1),
                "osqp_ratio": round(t_osqp / t_ours, 2), "max_dev_nm": {k: float(f"{v:.3g}") for k, v in devs.items()},
                "tolerance_nm": tol, "agree": all(v <= tol for v in devs.values()),
            }
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True) if args.quick else None
    sys.stdout.flush()
    os.dup2(real_stdout, 1)  # OSQP's C code prints "Polishing not needed" on fd 1: keep stdout pure JSON
    print(json.dumps({"benchmark": "gpc_controller", "dt_s": DT, "u_limit_nm": U_MAX, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
