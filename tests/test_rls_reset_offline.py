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

from gpc_bringup.offline import build_reference, build_simulator, gpc_config_from_parameters, load_experiment
from gpc_controller.controller import JointGPC
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.executables import share_file

RECOVERY_STEPS = 1500
FINAL_TOL_RAD = 1e-4


def run_with_reset(mode: str, fault_k: int, reset_estimator: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the paper file, reset the simulator at ``fault_k``; return final errors, |tau| peaks, limits."""
    params = load_experiment(share_file("gpc_bringup", "config/paper.yaml"))
    sim = build_simulator(params.sim)
    reference = build_reference(params.trajectory)
    controllers = [JointGPC(gpc_config_from_parameters(params.controllers[j], mode=mode)) for j in JOINT_NAMES]
    columns = [reference.joint_index(j) for j in JOINT_NAMES]
    cmd = np.zeros(len(JOINT_NAMES))
    tau_peak = np.zeros(len(JOINT_NAMES))
    for k in range(fault_k + RECOVERY_STEPS):
        if k == fault_k:
            sim.reset()
        q_m, _ = sim.measured()
        for i, ctl in enumerate(controllers):
            if k == fault_k:
                ctl.reset(float(q_m[i]), ctl.last_u_nm, estimator=reset_estimator)
            yr = reference.sample_positions(columns[i], sim.t_ns, sim.dt_ns, ctl.config.N2)
            cmd[i] = ctl.step(float(q_m[i]), yr).u_nm
        tau_peak = np.maximum(tau_peak, np.abs(sim.step(cmd)))
    q_ref = np.array([reference.sample(sim.t_ns * 1e-9, c)[0] for c in columns], dtype=float).ravel()
    limits = np.asarray(sim.dynamics.robot.tau_max_nm, dtype=float)
    return q_ref - sim.q_rad, tau_peak, limits


@pytest.mark.parametrize("reset_estimator", [False, True], ids=["estimate-kept", "estimate-reset"])
@pytest.mark.parametrize("fault_k", [300, 800, 2500])
def test_rls_recovers_from_a_simulator_reset(fault_k: int, reset_estimator: bool) -> None:
    err, tau_peak, limits = run_with_reset("rls", fault_k, reset_estimator)
    assert np.all(np.isfinite(err))
    assert np.all(tau_peak <= limits + 1e-9)
    assert np.max(np.abs(err)) < FINAL_TOL_RAD, f"final errors {err} rad {RECOVERY_STEPS} steps after a reset at {fault_k}"
