"""Every metric of gpc_bringup.metrics against hand-computed values on a 5-sample synthetic run."""
from __future__ import annotations

import math

import numpy as np

from gpc_msgs_py.contract import TABLE_II_DESIRED_RAD, TABLE_II_INITIAL_RAD
import pytest

from gpc_bringup.metrics import (
    compute_metrics,
    control_effort,
    end_effector_errors,
    final_angle_errors,
    processing_time_ms,
    solver_statistics,
    tracking_errors,
    velocity_error_squares,
)
from gpc_bringup.rundata import RunData, RunDataError, empty_status
from gpc_msgs_py.status import STATUS_FIELDS

JOINTS = ("joint1", "joint2")
T_S = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
Q = np.array([[0.0, 0.0], [0.1, 0.2], [0.2, 0.4], [0.3, 0.5], [0.4, 0.5]])
E = np.array([[0.0, 0.0], [0.1, -0.2], [0.2, 0.0], [0.0, 0.1], [0.0, 0.0]])  # q_ref - q
QD = np.array([[0.5, 0.0], [1.0, 1.0], [1.0, 2.0], [0.5, 1.0], [0.0, 0.0]])
DQD = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])  # qd_ref - qd
TAU = np.array([[10.0, 1.0], [-10.0, -1.0], [0.0, 4.999999999999], [3.0, 2.0], [4.0, 0.0]])
TAU_MAX = np.array([10.0, 5.0])


def _status(it, conv, fb, st_us) -> dict[str, np.ndarray]:
    m = len(it)
    block = {f: np.zeros(m) for f in STATUS_FIELDS}
    block.update(iterations=np.asarray(it, float), converged=np.asarray(conv, float),
                 fallback=np.asarray(fb, float), solve_time_us=np.asarray(st_us, float),
                 J=np.linspace(1.0, 2.0, m), t_s=np.arange(m) * 0.1)
    return block


@pytest.fixture
def run() -> RunData:
    return RunData(
        label="nr", mode="nr", joint_names=JOINTS, t_s=T_S, q_rad=Q, qd_rad_s=QD, tau_nm=TAU,
        q_ref_rad=Q + E, qd_ref_rad_s=QD + DQD, q_initial_rad=np.array([0.0, 0.0]),
        q_desired_rad=np.array([0.5, 0.45]), tau_max_nm=TAU_MAX, dt_s=0.1, move_end_s=0.2,
        status={"joint1": _status([1, 2, 3, 2], [1, 1, 0, 1], [0, 0, 1, 0], [100, 200, 300, 400]),
                "joint2": _status([1, 1], [1, 1], [0, 0], [1000, 3000])},
    )


def linear_fk(q: np.ndarray) -> np.ndarray:
    """p = [q1, q2, 0] m, so the flange error is the joint error's norm."""
    return np.array([q[0], q[1], 0.0])


def test_table_ii(run: RunData) -> None:
    t2 = final_angle_errors(run)
    np.testing.assert_allclose(t2["initial_rad"], [0.0, 0.0])
    np.testing.assert_allclose(t2["desired_rad"], [0.5, 0.45])
    np.testing.assert_allclose(t2["final_rad"], [0.4, 0.5])
    np.testing.assert_allclose(t2["final_error_rad"], [0.1, -0.05], atol=1e-15)


def test_table_iii(run: RunData) -> None:
    t3 = velocity_error_squares(run)
    np.testing.assert_allclose(t3["vel_err_sq_mean_rad2_s2"], [2.0 / 5, 4.0 / 5])
    np.testing.assert_allclose(t3["vel_err_sq_integral_rad2_s"], [0.2, 0.4])


def test_tracking(run: RunData) -> None:
    tr = tracking_errors(run)
    np.testing.assert_allclose(tr["track_rms_motion_rad"], [math.sqrt(0.05 / 3), math.sqrt(0.04 / 3)])
    np.testing.assert_allclose(tr["track_max_motion_rad"], [0.2, 0.2])
    np.testing.assert_allclose(tr["track_rms_run_rad"], [0.1, 0.1])
    np.testing.assert_allclose(tr["track_max_run_rad"], [0.2, 0.2])


def test_effort_and_limits(run: RunData) -> None:
    ef = control_effort(run)
    np.testing.assert_allclose(ef["effort_sq_integral_nm2_s"], [22.5, 3.1], rtol=1e-9)
    np.testing.assert_allclose(ef["effort_rms_nm"], [math.sqrt(45.0), math.sqrt(6.2)], rtol=1e-9)
    np.testing.assert_allclose(ef["effort_max_abs_nm"], [10.0, 5.0], rtol=1e-9)
    # joint2's 4.999999999999 is within the 1e-9 relative tolerance of its 5 N m limit
    np.testing.assert_allclose(ef["time_at_limit_s"], [0.2, 0.1])
    np.testing.assert_allclose(ef["fraction_at_limit"], [0.4, 0.2])


def test_solver_statistics(run: RunData) -> None:
    s = solver_statistics(run)
    j1, j2, pooled = s["joint1"], s["joint2"], s["overall"]
    assert (j1["iterations_mean"], j1["iterations_max"], j1["converged_pct"], j1["fallback_count"]) == (2.0, 3.0, 75.0, 1.0)
    np.testing.assert_allclose([j1["solve_time_p50_us"], j1["solve_time_p90_us"], j1["solve_time_p99_us"],
                                j1["solve_time_max_us"], j1["solve_time_total_ms"]], [250, 370, 397, 400, 1.0])
    np.testing.assert_allclose([j2["solve_time_p50_us"], j2["solve_time_p90_us"], j2["solve_time_p99_us"],
                                j2["solve_time_total_ms"]], [2000, 2800, 2980, 4.0])
    np.testing.assert_allclose([pooled["iterations_mean"], pooled["iterations_max"], pooled["converged_pct"],
                                pooled["fallback_count"], pooled["status_count"]], [10 / 6, 3, 500 / 6, 1, 6])
    np.testing.assert_allclose([pooled["solve_time_p50_us"], pooled["solve_time_p90_us"],
                                pooled["solve_time_p99_us"], pooled["solve_time_max_us"]], [350, 2000, 2900, 3000])
    assert processing_time_ms(run) == pytest.approx(5.0)


def test_solver_statistics_without_status(run: RunData) -> None:
    run.status = {"joint1": empty_status()}
    s = solver_statistics(run)
    assert math.isnan(s["joint2"]["iterations_mean"]) and s["joint2"]["status_count"] == 0.0
    assert s["overall"]["solve_time_total_ms"] == 0.0


def _aggregated(block: dict[str, np.ndarray], every: int) -> dict[str, np.ndarray]:
    """The rows a controller publishing one status per ``every`` steps would give for ``block``."""
    m = block["t_s"].size
    ends = list(range(every - 1, m, every)) + ([m - 1] if m % every else [])
    out = {f: np.asarray(block[f])[ends] for f in (*STATUS_FIELDS, "t_s")}
    groups = [slice(0 if i == 0 else ends[i - 1] + 1, e + 1) for i, e in enumerate(ends)]
    st, it = block["solve_time_us"], block["iterations"]
    out.update(steps=np.array([g.stop - g.start for g in groups], float),
               solve_time_us_sum=np.array([st[g].sum() for g in groups]),
               solve_time_us_max=np.array([st[g].max() for g in groups]),
               iterations_sum=np.array([it[g].sum() for g in groups]),
               iterations_max=np.array([it[g].max() for g in groups]),
               not_converged=np.array([(1 - block["converged"][g]).sum() for g in groups]),
               fallbacks=np.array([block["fallback"][g].sum() for g in groups]))
    return out


@pytest.mark.parametrize("every", [1, 3, 10])
def test_solver_statistics_from_aggregated_status_are_exact(run: RunData, every: int) -> None:
    rng = np.random.default_rng(every)
    m = 95
    run.status = {"joint1": _status(rng.integers(0, 20, m), rng.random(m) > 0.3, rng.random(m) > 0.8,
                                    rng.uniform(10, 900, m)),
                  "joint2": _status(rng.integers(0, 20, m), rng.random(m) > 0.3, rng.random(m) > 0.8,
                                    rng.uniform(10, 900, m))}
    per_step = solver_statistics(run)
    total = processing_time_ms(run)
    run.status = {j: _aggregated(b, every) for j, b in run.status.items()}
    run.validate()
    agg = solver_statistics(run)
    for key in ("joint1", "joint2", "overall"):
        for name in ("iterations_max", "fallback_count", "status_count", "solve_time_max_us"):
            assert agg[key][name] == per_step[key][name], (key, name)
        for name in ("iterations_mean", "converged_pct", "solve_time_mean_us", "solve_time_total_ms"):
            np.testing.assert_allclose(agg[key][name], per_step[key][name], rtol=1e-13, err_msg=f"{key} {name}")
        for p in (50, 90, 99):
            name = f"solve_time_p{p}_us"
            if every == 1:
                assert agg[key][name] == per_step[key][name]
            else:
                assert math.isnan(agg[key][name])
    np.testing.assert_allclose(processing_time_ms(run), total, rtol=1e-13)


def test_aggregate_fields_all_or_none(run: RunData) -> None:
    block = _aggregated(run.status["joint1"], 2)
    del block["fallbacks"]
    run.status = {"joint1": block}
    with pytest.raises(RunDataError, match=r"status of joint1 lacks fields \['fallbacks'\]"):
        run.validate()


def test_end_effector(run: RunData) -> None:
    ee = end_effector_errors(run, linear_fk)
    assert ee["ee_final_error_mm"] == pytest.approx(1000 * math.sqrt(0.0125))
    assert ee["ee_rms_error_mm"] == pytest.approx(1000 * math.sqrt(0.02))
    assert ee["ee_max_error_mm"] == pytest.approx(1000 * math.sqrt(0.05))
    assert ee["ee_rms_motion_mm"] == pytest.approx(1000 * math.sqrt(0.03))
    assert ee["ee_max_motion_mm"] == pytest.approx(1000 * math.sqrt(0.05))
    assert "ee_final_error_true_mm" not in ee


def test_true_state_metrics(run: RunData) -> None:
    run.q_true_rad = Q + 0.01
    run.validate()
    m = compute_metrics(run, linear_fk)
    np.testing.assert_allclose([m["joints"][j]["final_error_true_rad"] for j in JOINTS], [0.09, -0.06])
    assert m["overall"]["final_error_true_max_abs_rad"] == pytest.approx(0.09)
    assert m["overall"]["ee_final_error_true_mm"] == pytest.approx(1000 * math.hypot(0.09, 0.06))


def test_compute_metrics_overall(run: RunData) -> None:
    m = compute_metrics(run, linear_fk)
    o = m["overall"]
    assert m["mode"] == "nr" and set(m["joints"]) == set(JOINTS)
    assert o["final_error_max_abs_rad"] == pytest.approx(0.1)
    assert o["vel_err_sq_mean_max_rad2_s2"] == pytest.approx(0.8)
    assert o["track_rms_motion_max_rad"] == pytest.approx(math.sqrt(0.05 / 3))
    assert o["effort_sq_integral_total_nm2_s"] == pytest.approx(25.6)
    assert o["time_at_limit_max_s"] == pytest.approx(0.2)
    assert o["processing_time_ms"] == pytest.approx(5.0)
    assert o["iterations_mean_max"] == pytest.approx(2.0)
    assert o["n_samples"] == 5 and o["duration_s"] == pytest.approx(0.4)
    assert o["ee_final_error_mm"] == pytest.approx(1000 * math.sqrt(0.0125))
    assert "ee_final_error_mm" not in compute_metrics(run)["overall"]


def test_puma_forward_kinematics_matches_table_i() -> None:
    """The default FK is the flange of the seed's DH table (Table I), in metres."""
    from gpc_bringup.metrics import robot_forward_kinematics

    dh = [(-math.pi / 2, 0.0, 0.0), (0.0, 0.4318, 0.1491), (math.pi / 2, -0.0203, 0.0),
          (-math.pi / 2, 0.0, 0.4331), (math.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.056)]

    def dh_fk(q: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        for (alpha, a, d), th in zip(dh, q):
            ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha), math.sin(alpha)
            T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                              [0, sa, ca, d], [0, 0, 0, 1]])
        return T[:3, 3]

    fk = robot_forward_kinematics()
    for q in (TABLE_II_INITIAL_RAD, TABLE_II_DESIRED_RAD):
        np.testing.assert_allclose(fk(np.array(q)), dh_fk(np.array(q)), atol=1e-12)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"mode": "mpc"}, "mode 'mpc' is not one of"),
        ({"t_s": np.array([0.0, 0.1, 0.1, 0.3, 0.4])}, "not strictly increasing at 1"),
        ({"q_rad": Q[:4]}, r"q_rad has shape \(4, 2\), expected \(5, 2\)"),
        ({"tau_nm": np.where(TAU == 0.0, np.nan, TAU)}, "tau_nm has 2 non-finite"),
        ({"tau_max_nm": np.array([10.0, 0.0])}, r"tau_max_nm=\[10.0, 0.0\] must be > 0"),
        ({"q_desired_rad": np.array([0.5])}, "q_desired_rad must be 2 finite values"),
        ({"dt_s": 0.0}, "dt_s=0.0 must be > 0"),
        ({"status": {"joint9": {}}}, "status joint 'joint9' not in"),
        ({"status": {"joint1": {"t_s": np.zeros(2)}}}, "status of joint1 lacks fields"),
    ],
)
def test_run_data_rejects_bad_arrays(run: RunData, change: dict, match: str) -> None:
    fields = {k: getattr(run, k) for k in run.__dataclass_fields__}
    fields.update(change)
    with pytest.raises(RunDataError, match=match):
        RunData(**fields)
