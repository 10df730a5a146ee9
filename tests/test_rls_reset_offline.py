"""RLS mode through a simulator reset, on the cores (no ROS): the estimator must not burst.

The fault is what ``/puma_sim/reset`` does: the arm goes back to its initial pose at rest while the
simulated time (and so the reference) runs on, which is a large set-point step on every joint. The
controllers restart their histories from the new state as ``gpc_node`` does, keeping (or, after a
stamp that went back, resetting) the estimate. The torque limits are hit and every joint sees the
coupling torques of the others: with trace(P) unbounded (n/delta = 4e6) the a-coefficients drifted
and the estimate burst (offline: final errors up to 1 rad); ``paper.yaml`` bounds it
(``rls.trace_max``), and this test holds RLS to the same recovery bound as N-R.
"""
from __future__ import annotations

import numpy as np
import pytest

from gpc_bringup.offline import OfflineError, load_experiment, run_offline
from gpc_msgs_py.executables import share_file

RECOVERY_STEPS = 1500
FINAL_TOL_RAD = 1e-4
PAPER = share_file("gpc_bringup", "config/paper.yaml")


def run_with_reset(mode: str, fault_k: int, reset_estimator: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the paper file, reset the simulator at ``fault_k``; return final errors, |tau| peaks, limits."""
    dt_s = float(load_experiment(PAPER).sim["dt"])
    run = run_offline(PAPER, mode, duration_s=(fault_k + RECOVERY_STEPS) * dt_s, reset_at_step=fault_k,
                      reset_estimator=reset_estimator)
    tau_peak = np.max(np.abs(run.tau_nm[:-1]), axis=0)
    return run.q_ref_rad[-1] - run.q_rad[-1], tau_peak, run.tau_max_nm


@pytest.mark.parametrize("reset_estimator", [False, True], ids=["estimate-kept", "estimate-reset"])
@pytest.mark.parametrize("fault_k", [300, 800, 2500])
def test_rls_recovers_from_a_simulator_reset(fault_k: int, reset_estimator: bool) -> None:
    err, tau_peak, limits = run_with_reset("rls", fault_k, reset_estimator)
    assert np.all(np.isfinite(err))
    assert np.all(tau_peak <= limits + 1e-9)
    assert np.max(np.abs(err)) < FINAL_TOL_RAD, f"final errors {err} rad {RECOVERY_STEPS} steps after a reset at {fault_k}"


@pytest.mark.parametrize("step", [-1, 10**6])
def test_reset_step_outside_the_run_is_refused(step: int) -> None:
    with pytest.raises(OfflineError, match=rf"reset_at_step={step} must be within the run's steps 0\.\.100"):
        run_offline(PAPER, "nr", duration_s=0.1, reset_at_step=step)
