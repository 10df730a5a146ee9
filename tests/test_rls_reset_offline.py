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


def run_with_reset(mode: str, fault_k: int, reset_estimator: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the paper file, reset the simulator at ``fault_k``.

    Returns the final errors, the controllers' COMMANDED torques (status ``u``, one row per step),
    the torques the simulator applied for them, and the actuator limits.
    """
    dt_s = float(load_experiment(PAPER).sim["dt"])
    run = run_offline(PAPER, mode, duration_s=(fault_k + RECOVERY_STEPS) * dt_s, reset_at_step=fault_k,
                      reset_estimator=reset_estimator)
    u = np.column_stack([run.status[j]["u"] for j in run.joint_names])
    return run.q_ref_rad[-1] - run.q_rad[-1], u, run.tau_nm[:-1], run.tau_max_nm


@pytest.mark.parametrize("reset_estimator", [False, True], ids=["estimate-kept", "estimate-reset"])
@pytest.mark.parametrize("fault_k", [300, 800, 2500])
def test_rls_recovers_from_a_simulator_reset(fault_k: int, reset_estimator: bool) -> None:
    err, u, applied, limits = run_with_reset("rls", fault_k, reset_estimator)
    # the controllers' own limits (u_max = the actuator's in paper.yaml) hold the command: the
    # simulator never had to clip one, so what it applied is exactly what was commanded
    assert np.all(np.abs(u) <= limits), f"commanded {np.max(np.abs(u), axis=0)} N m, limits {limits}"
    np.testing.assert_array_equal(applied, u)
    # the reset is a large step, but the controllers rejoin their references along a bounded catch-up,
    # not bang-bang: no commanded torque reaches a limit (peaks 0.54 to 0.91 of it, depending on the step)
    assert np.all(np.abs(u) < limits * (1 - 1e-9)), f"commanded {np.max(np.abs(u), axis=0)} N m, limits {limits}"
    # achieved: 1.8e-7 .. 3.3e-5 rad (the worst: reset at 800, mid-move)
    assert np.max(np.abs(err)) < FINAL_TOL_RAD, f"final errors {err} rad {RECOVERY_STEPS} steps after a reset at {fault_k}"


@pytest.mark.parametrize("step", [-1, 10**6])
def test_reset_step_outside_the_run_is_refused(step: int) -> None:
    with pytest.raises(OfflineError, match=rf"reset_at_step={step} must be within the run's steps 0\.\.100"):
        run_offline(PAPER, "nr", duration_s=0.1, reset_at_step=step)
