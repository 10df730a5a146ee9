"""The README's headline results, asserted: the offline engine on the shipped ``config/paper.yaml``.

The offline engine steps the same cores in the order lockstep steps them (``tests/
test_offline_equivalence.py`` holds the two equal), so these are the numbers of the README's
"Results against the paper" table. The full 10 s run of each mode is computed once per session
(the ``offline_run`` fixture) and every measure comes from :func:`gpc_bringup.metrics.compute_metrics`.
Bounds are about 10x what the runs achieve (README: final error 2.4e-12 / 4.8e-12 rad, max
tracking error 7.0e-6 / 2.9e-6 rad, final end-effector error 9.2e-10 / 2.9e-9 mm, 0 s at a limit,
100 % converged), and never looser than the README's "about 10x" headline claims, so a tenfold
regression of any headline figure fails here.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from config_data import TableII

PAPER = ("config/paper.yaml",)
DURATION_S = 10.0

# measure (compute_metrics "overall" key) -> {mode: bound}; achieved values in the module docstring
# and the README; lower bounds on effort keep "nothing moved" from passing.
BOUNDS: dict[str, dict[str, float]] = {
    "final_error_max_abs_rad": {"nr": 3e-11, "rls": 1e-10},
    "track_max_motion_max_rad": {"nr": 1e-5, "rls": 1e-5},
    "track_rms_motion_max_rad": {"nr": 5e-5, "rls": 7e-6},
    "track_max_run_max_rad": {"nr": 1e-5, "rls": 1e-5},
    "ee_final_error_mm": {"nr": 1e-8, "rls": 4e-8},
    "ee_max_error_mm": {"nr": 0.06, "rls": 0.03},
    "vel_err_sq_mean_max_rad2_s2": {"nr": 3.3e-8, "rls": 3.3e-8},
}


@pytest.fixture(scope="module", params=["nr", "rls"])
def headline(request: pytest.FixtureRequest, offline_run) -> tuple[str, Any, dict[str, Any]]:
    mode = request.param
    run, metrics = offline_run(PAPER, mode)
    return mode, run, metrics


def test_the_run_is_the_full_paper_experiment(headline, table_ii: TableII) -> None:
    mode, run, metrics = headline
    assert run.mode == mode
    assert metrics["overall"]["duration_s"] == pytest.approx(DURATION_S, abs=1e-12)
    assert run.t_s.size == round(DURATION_S / run.dt_s) + 1
    np.testing.assert_allclose(run.q_initial_rad, table_ii.initial_rad, atol=1e-12)
    np.testing.assert_allclose(run.q_desired_rad, table_ii.desired_rad, atol=1e-12)
    assert np.min(np.abs(run.q_desired_rad - run.q_initial_rad)) > 0.08, "every joint moves"


@pytest.mark.parametrize("measure", sorted(BOUNDS))
def test_headline_measure_within_bound(headline, measure: str) -> None:
    mode, _run, metrics = headline
    value = metrics["overall"][measure]
    bound = BOUNDS[measure][mode]
    assert np.isfinite(value) and 0.0 <= value <= bound, f"{mode}: {measure} = {value:.3g}, bound {bound:.3g}"


def test_no_time_at_a_torque_limit(headline) -> None:
    """Neither the applied torque nor the COMMANDED torque reaches a limit (the simulator would clip it)."""
    mode, run, metrics = headline
    assert metrics["overall"]["time_at_limit_max_s"] == 0.0
    u = np.column_stack([run.status[j]["u"] for j in run.joint_names])
    ratio = np.max(np.abs(u) / run.tau_max_nm)
    assert ratio < 0.5, f"{mode}: commanded torque reached {ratio:.3f} of the actuator limit (0.40 achieved)"
    # the applied torque is the command, unclipped, on every step that answered a state
    np.testing.assert_array_equal(run.tau_nm[:-1], u)
    assert metrics["overall"]["effort_max_abs_max_nm"] > 50.0, "the arm carries its 5 kg load against gravity"


def test_every_step_converged(headline) -> None:
    mode, _run, metrics = headline
    overall = metrics["overall"]
    assert overall["status_count"] == 6 * round(DURATION_S / overall["dt_s"])
    assert overall["converged_pct"] == 100.0
    assert overall["fallback_count"] == 0.0
    if mode == "nr":
        assert overall["iterations_mean_max"] <= 1.5, "N-R needs about one iteration per step (1.0 achieved)"
