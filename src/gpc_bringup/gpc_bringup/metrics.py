"""The measures of the seed paper's Tables II–IV, and the ones it lacks, computed from a :class:`RunData`.

Pure numpy, no rclpy. Every function states its exact definition; :data:`DEFINITIONS` repeats them
for the report. Sample convention: ``tau_nm[k]`` is held over ``[t_s[k], t_s[k+1])`` (see
:mod:`gpc_bringup.rundata`); sums over samples are multiplied by ``dt_s`` to give integrals.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Final

import numpy as np

from gpc_bringup.rundata import RunData
from gpc_msgs_py.status import AGGREGATE_FIELDS

ForwardKinematics = Callable[[np.ndarray], np.ndarray]
"""Maps joint angles ``q`` (n,) in rad to the flange position (3,) in m, base frame."""

LIMIT_TOLERANCE: Final = 1e-9
PERCENTILES: Final[tuple[int, ...]] = (50, 90, 99)

DEFINITIONS: Final[dict[str, str]] = {
    "final_error_rad": "Table II: desired - final, final = last measured sample q_rad[-1].",
    "vel_err_sq_mean_rad2_s2": "Table III: mean over all N samples of the run of (qd_ref - qd)^2, rad^2/s^2.",
    "vel_err_sq_integral_rad2_s": "Table III, sum form: dt * sum over the run of (qd_ref - qd)^2, rad^2/s.",
    "ee_final_error_mm": "Table IV: |p(q_final) - p(q_desired)|, p = flange position by forward kinematics, mm.",
    "ee_rms_error_mm": "sqrt(mean over the run of |p(q_k) - p(q_ref_k)|^2), mm.",
    "ee_max_error_mm": "max over the run of |p(q_k) - p(q_ref_k)|, mm.",
    "processing_time_ms": "Table IV: sum of the controllers' solve_time_us over all joints and steps / 1000, ms "
                          "(from the status totals solve_time_us_sum where a status row covers several steps).",
    "track_rms_motion_rad": "sqrt(mean of (q_ref - q)^2) over samples with t <= move_end_s, rad.",
    "track_max_motion_rad": "max |q_ref - q| over samples with t <= move_end_s, rad.",
    "track_rms_run_rad": "sqrt(mean of (q_ref - q)^2) over the whole run, rad.",
    "track_max_run_rad": "max |q_ref - q| over the whole run, rad.",
    "effort_sq_integral_nm2_s": "dt * sum over the run of tau^2 (tau held over each step), N^2 m^2 s.",
    "effort_rms_nm": "sqrt(mean over the run of tau^2), N m.",
    "effort_max_abs_nm": "max |tau| over the run, N m.",
    "time_at_limit_s": "dt * number of samples with |tau| >= tau_max * (1 - 1e-9), s.",
    "fraction_at_limit": "fraction of samples with |tau| >= tau_max * (1 - 1e-9).",
    "status_count": "number of controller steps the joint's status messages cover (sum of 'steps').",
    "iterations_mean": "mean of the N-R iterations over the joint's steps: sum of 'iterations_sum' / steps (0 in RLS mode).",
    "iterations_max": "max of the N-R iterations over the steps (max of 'iterations_max').",
    "converged_pct": "100 * (1 - sum of 'not_converged' / steps): share of steps that met the stop rule.",
    "fallback_count": "number of steps that used the fallback law (sum of 'fallbacks').",
    "solve_time_mean_us": "mean of the step's solve_time_us: sum of 'solve_time_us_sum' / steps, us.",
    "solve_time_pXX_us": "XX-th percentile (numpy linear interpolation) of the per-step 'solve_time_us', us; "
                         "null when a status row covers several steps (a layout with totals and no step rows).",
    "solve_time_max_us": "max of the step's solve_time_us (max of 'solve_time_us_max'), us.",
    "final_error_true_rad": "desired - last true state (only when the sim's measurement model was on).",
}


def final_angle_errors(run: RunData) -> dict[str, np.ndarray]:
    """Table II per joint: initial, desired, final angle and ``desired - final`` (rad).

    ``final`` is the last measured sample ``q_rad[-1]``.
    """
    final = run.q_rad[-1]
    return {
        "initial_rad": run.q_initial_rad.copy(),
        "desired_rad": run.q_desired_rad.copy(),
        "final_rad": final.copy(),
        "final_error_rad": run.q_desired_rad - final,
    }


def velocity_error_squares(run: RunData) -> dict[str, np.ndarray]:
    """Table III per joint, the "squares of angular velocity errors".

    ``mean_k (qd_ref[k] - qd[k])^2`` over all samples (rad^2/s^2) and its sum form
    ``dt * sum_k (qd_ref[k] - qd[k])^2`` (rad^2/s).
    """
    sq = (run.qd_ref_rad_s - run.qd_rad_s) ** 2
    return {"vel_err_sq_mean_rad2_s2": sq.mean(axis=0), "vel_err_sq_integral_rad2_s": sq.sum(axis=0) * run.dt_s}


def tracking_errors(run: RunData) -> dict[str, np.ndarray]:
    """RMS and max of ``e = q_ref - q`` per joint, during the motion (``t <= move_end_s``) and over the run."""
    e = run.q_ref_rad - run.q_rad
    during = run.t_s <= run.move_end_s
    if not during.any():  # a reference that ended before the first state: the motion window is that state
        during = np.zeros_like(during)
        during[0] = True
    em = e[during]
    return {
        "track_rms_motion_rad": np.sqrt(np.mean(em ** 2, axis=0)),
        "track_max_motion_rad": np.max(np.abs(em), axis=0),
        "track_rms_run_rad": np.sqrt(np.mean(e ** 2, axis=0)),
        "track_max_run_rad": np.max(np.abs(e), axis=0),
    }


def control_effort(run: RunData) -> dict[str, np.ndarray]:
    """Per joint: ``dt * sum tau^2`` (N^2 m^2 s), RMS and max ``|tau|``, and the time at the torque limit.

    A sample is at the limit when ``|tau| >= tau_max * (1 - 1e-9)``; time at limit is ``dt`` times
    their count.
    """
    tau = run.tau_nm
    at_limit = np.abs(tau) >= run.tau_max_nm * (1.0 - LIMIT_TOLERANCE)
    return {
        "effort_sq_integral_nm2_s": np.sum(tau ** 2, axis=0) * run.dt_s,
        "effort_rms_nm": np.sqrt(np.mean(tau ** 2, axis=0)),
        "effort_max_abs_nm": np.max(np.abs(tau), axis=0),
        "time_at_limit_s": at_limit.sum(axis=0) * run.dt_s,
        "fraction_at_limit": at_limit.mean(axis=0),
    }


def status_totals(block: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The totals (:data:`gpc_msgs_py.status.AGGREGATE_FIELDS`) of each status row of ``block``.

    A block without them (one row per step: the offline engine, a controller that publishes every
    step) gets the totals of one step: ``steps = 1``, ``solve_time_us_sum = solve_time_us_max =
    solve_time_us``, ``iterations_sum = iterations_max = iterations``, ``not_converged = 1 - converged``,
    ``fallbacks = fallback``.
    """
    if "steps" in block:
        return {f: np.asarray(block[f], dtype=float) for f in AGGREGATE_FIELDS}
    st = np.asarray(block["solve_time_us"], dtype=float)
    it = np.asarray(block["iterations"], dtype=float)
    return {"steps": np.ones(st.size), "solve_time_us_sum": st, "solve_time_us_max": st, "iterations_sum": it,
            "iterations_max": it, "not_converged": 1.0 - np.asarray(block["converged"], dtype=float),
            "fallbacks": np.asarray(block["fallback"], dtype=float)}


def _solver_stats(blocks: list[dict[str, np.ndarray]]) -> dict[str, float]:
    totals = [status_totals(b) for b in blocks]
    cat = {f: np.concatenate([t[f] for t in totals]) if totals else np.zeros(0) for f in AGGREGATE_FIELDS}
    steps = float(np.sum(cat["steps"]))
    nan = float("nan")
    if steps == 0:
        out = {"iterations_mean": nan, "iterations_max": nan, "converged_pct": nan, "fallback_count": 0.0,
               "status_count": 0.0, "solve_time_max_us": nan, "solve_time_mean_us": nan, "solve_time_total_ms": 0.0}
        out.update({f"solve_time_p{p}_us": nan for p in PERCENTILES})
        return out
    st_sum = float(np.sum(cat["solve_time_us_sum"]))
    out = {
        "iterations_mean": float(np.sum(cat["iterations_sum"]) / steps),
        "iterations_max": float(np.max(cat["iterations_max"])),
        "converged_pct": float(100.0 * (1.0 - np.sum(cat["not_converged"]) / steps)),
        "fallback_count": float(np.sum(cat["fallbacks"])),
        "status_count": steps,
        "solve_time_mean_us": st_sum / steps,
        "solve_time_max_us": float(np.max(cat["solve_time_us_max"])),
        "solve_time_total_ms": st_sum / 1000.0,
    }
    if np.all(cat["steps"] == 1):
        st_us = np.concatenate([np.asarray(b["solve_time_us"], dtype=float) for b in blocks])
        out.update({f"solve_time_p{p}_us": float(np.percentile(st_us, p)) for p in PERCENTILES})
    else:
        out.update({f"solve_time_p{p}_us": nan for p in PERCENTILES})
    return out


def solver_statistics(run: RunData) -> dict[str, dict[str, float]]:
    """N-R iteration and solve-time statistics per joint and pooled over joints (key ``"overall"``).

    Over the controller steps the status covers (:func:`status_totals`), exact whether a status
    row covers one step or several: iterations mean and max; ``converged_pct`` (share of steps
    that met the stop rule); fallback count; solve time mean, max (µs) and total (ms). The
    p50/p90/p99 of the solve time (numpy linear interpolation) need one row per step (every status
    layout but one with totals and no step rows) and are NaN otherwise. The pooled row treats all joints' steps as one sample.
    """
    out: dict[str, dict[str, float]] = {}
    blocks = [run.status[j] for j in run.joint_names if j in run.status]
    for joint in run.joint_names:
        block = run.status.get(joint)
        out[joint] = _solver_stats([block] if block is not None else [])
    out["overall"] = _solver_stats(blocks)
    return out


def processing_time_ms(run: RunData) -> float:
    """Table IV processing time: ``sum over joints and steps of solve_time_us / 1000`` (ms), from the status totals."""
    return float(sum(np.sum(status_totals(b)["solve_time_us_sum"]) for b in run.status.values()) / 1000.0)


def flange_positions(q_rad: np.ndarray, fk: ForwardKinematics) -> np.ndarray:
    """Apply ``fk`` to each row of ``q_rad`` (N, n); return (N, 3) positions in m."""
    q = np.atleast_2d(np.asarray(q_rad, dtype=float))
    return np.array([np.asarray(fk(row), dtype=float).reshape(3) for row in q])


def end_effector_errors(run: RunData, fk: ForwardKinematics) -> dict[str, float]:
    """Table IV end-effector position error through forward kinematics ``p = fk(q)`` (mm).

    ``ee_final_error_mm = |p(q_rad[-1]) - p(q_desired)|``; ``ee_rms_error_mm`` and ``ee_max_error_mm``
    are the RMS and max over the run of ``|p(q_k) - p(q_ref_k)|``; ``ee_rms_motion_mm`` and
    ``ee_max_motion_mm`` the same over ``t <= move_end_s``.
    """
    p = flange_positions(run.q_rad, fk)
    p_ref = flange_positions(run.q_ref_rad, fk)
    d_mm = 1000.0 * np.linalg.norm(p - p_ref, axis=1)
    during = run.t_s <= run.move_end_s
    if not during.any():
        during[0] = True
    final_mm = 1000.0 * float(np.linalg.norm(p[-1] - flange_positions(run.q_desired_rad, fk)[0]))
    out = {
        "ee_final_error_mm": final_mm,
        "ee_rms_error_mm": float(np.sqrt(np.mean(d_mm ** 2))),
        "ee_max_error_mm": float(np.max(d_mm)),
        "ee_rms_motion_mm": float(np.sqrt(np.mean(d_mm[during] ** 2))),
        "ee_max_motion_mm": float(np.max(d_mm[during])),
    }
    if run.q_true_rad is not None:
        p_true_final = flange_positions(run.q_true_rad[-1], fk)[0]
        out["ee_final_error_true_mm"] = 1000.0 * float(
            np.linalg.norm(p_true_final - flange_positions(run.q_desired_rad, fk)[0]))
    return out


def robot_forward_kinematics(robot_file: str | Path | None = None) -> ForwardKinematics:
    """Flange position of the robot model: ``puma_sim.dynamics.ArmDynamics(robot).flange_position``."""
    from puma_sim.dynamics import ArmDynamics
    from puma_sim.robot import load_robot

    arm = ArmDynamics(load_robot(robot_file))
    return lambda q: np.asarray(arm.flange_position(np.asarray(q, dtype=float)), dtype=float)


def _nan_max(values: list[float]) -> float:
    arr = np.asarray(values, dtype=float)
    return float(np.nanmax(arr)) if np.any(np.isfinite(arr)) else float("nan")


def compute_metrics(run: RunData, fk: ForwardKinematics | None = None) -> dict[str, Any]:
    """Every metric of one run as ``{"mode", "joints": {joint: {...}}, "overall": {...}}`` (plain floats).

    ``fk`` is the forward kinematics for Table IV; ``None`` leaves the end-effector keys out.
    Overall rows: max over joints of ``|final_error|``, of the Table III mean, of the tracking and
    effort measures and time at limit; sums of the effort integrals; pooled solver statistics.
    """
    per_joint_arrays: dict[str, np.ndarray] = {}
    for part in (final_angle_errors(run), velocity_error_squares(run), tracking_errors(run), control_effort(run)):
        per_joint_arrays.update(part)
    if run.q_true_rad is not None:
        per_joint_arrays["final_error_true_rad"] = run.q_desired_rad - run.q_true_rad[-1]
    solver = solver_statistics(run)
    joints: dict[str, dict[str, float]] = {}
    for j, joint in enumerate(run.joint_names):
        row = {k: float(v[j]) for k, v in per_joint_arrays.items()}
        row["tau_max_nm"] = float(run.tau_max_nm[j])
        row.update(solver[joint])
        joints[joint] = row

    a = per_joint_arrays
    overall: dict[str, float] = {
        "n_samples": float(run.t_s.size),
        "duration_s": float(run.t_s[-1] - run.t_s[0]),
        "dt_s": run.dt_s,
        "move_end_s": run.move_end_s,
        "processing_time_ms": processing_time_ms(run),
        "final_error_max_abs_rad": float(np.max(np.abs(a["final_error_rad"]))),
        "vel_err_sq_mean_max_rad2_s2": float(np.max(a["vel_err_sq_mean_rad2_s2"])),
        "vel_err_sq_integral_max_rad2_s": float(np.max(a["vel_err_sq_integral_rad2_s"])),
        "track_rms_motion_max_rad": float(np.max(a["track_rms_motion_rad"])),
        "track_max_motion_max_rad": float(np.max(a["track_max_motion_rad"])),
        "track_rms_run_max_rad": float(np.max(a["track_rms_run_rad"])),
        "track_max_run_max_rad": float(np.max(a["track_max_run_rad"])),
        "effort_sq_integral_total_nm2_s": float(np.sum(a["effort_sq_integral_nm2_s"])),
        "effort_rms_max_nm": float(np.max(a["effort_rms_nm"])),
        "effort_max_abs_max_nm": float(np.max(a["effort_max_abs_nm"])),
        "time_at_limit_max_s": float(np.max(a["time_at_limit_s"])),
        "iterations_mean_max": _nan_max([solver[j]["iterations_mean"] for j in run.joint_names]),
    }
    overall.update(solver["overall"])
    if run.q_true_rad is not None:
        overall["final_error_true_max_abs_rad"] = float(np.max(np.abs(a["final_error_true_rad"])))
    if fk is not None:
        overall.update(end_effector_errors(run, fk))
    return {"label": run.label, "mode": run.mode, "joints": joints, "overall": overall}
