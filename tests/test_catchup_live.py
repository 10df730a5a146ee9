"""A gpc_node killed mid-move and restarted rejoins its reference smoothly, in a real lockstep stack.

The stack of ``tests/test_fault_stack.py`` (``puma_sim`` waiting for joints 2 and 3, their two
``gpc_node`` processes, ``trajectory_publisher``, this process as observer) on ``paper.yaml``. Joint 3's
controller is SIGKILLed during the 4 s move; the simulator holds, then brakes the joint while the
reference runs on; a new ``gpc_node`` for joint 3 starts, finds the joint far from its reference and
catches up (:mod:`gpc_controller.joint_loop`). Asserted: overshoot <= 5 % of the gap, no command
saturated by the simulator on either joint, joint 3 back on its reference.
"""
from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest

from gpc_bringup.supervisor import RESPAWN_ENV
from gpc_msgs_py.contract import JOINT_NAMES, SimDiag
from rostest_utils import wait_until
from test_fault_stack import Observer, gpc_argv, observer, start_stack, write_params  # noqa: F401

pytestmark = pytest.mark.ros

FAULT_K = 1500
OVERSHOOT_MAX_FRACTION = 0.05  # the requirement: overshoot <= 5 % of the gap
OVERSHOOT_MAX_RAD = 1.5e-4  # achieved 1.1e-5 rad on a 0.1265 rad gap (as offline, tests/test_catchup_offline.py)
MIN_GAP_RAD = 0.02
FINAL_TOL_RAD = 1e-6


def test_restarted_controller_catches_up_mid_move(start_node, observer: Observer, tmp_path: Path) -> None:  # noqa: F811
    params = write_params(tmp_path, "nr", 60.0, move_time_s=4.0)
    procs = start_stack(start_node, params, observer)
    observer.wait_step(FAULT_K)
    procs["joint3"].proc.send_signal(signal.SIGKILL)
    procs["joint3"].proc.wait(10)
    wait_until(lambda: any(e["joint"] == "joint3" and e["event"] == "start" for e in observer.events), 30.0,
               "the joint3 timeout event", observer.spin)
    k_fault = int(next(e for e in observer.events if e["joint"] == "joint3" and e["event"] == "start")["step"])
    observer.wait_step(k_fault + 1500)  # the reference runs on while the joint is braked
    restarted = start_node(gpc_argv(params, "joint3"), "gpc_joint3_restarted", extra_env=RESPAWN_ENV)
    try:
        wait_until(lambda: any(e["joint"] == "joint3" and e["event"] == "end" for e in observer.events), 60.0,
                   "joint3 re-adopted", observer.spin)
    except AssertionError as exc:
        raise AssertionError(f"{exc}\nsimulator: {observer.sim_diag}\nrestarted joint3:\n{restarted.output[-2000:]}") from None
    k_back = int(next(e for e in observer.events if e["joint"] == "joint3" and e["event"] == "end")["step"])
    n = max(k_back, 4000) + 3000
    observer.wait_step(n, timeout_s=120.0)
    for _ in range(300):  # the simulator's diagnostics (1 Hz) after the catch-up
        observer.spin()
    sat = {j: observer.sim_diag.get(SimDiag.per_joint(SimDiag.SATURATION, j)) for j in ("joint2", "joint3")}
    assert procs["sim"].stop() == 0, procs["sim"].output[-2000:]
    ks, q, _tau = observer.arrays()
    assert list(ks[:n + 1]) == list(range(n + 1)), "lockstep lost or duplicated states"
    j3 = JOINT_NAMES.index("joint3")
    col = observer.traj.joint_index("joint3")
    q_ref = np.array([observer.traj.state_at_ns(int(k) * 1_000_000)[0][col] for k in ks[k_back:n + 1]])
    gap = float(q_ref[0] - q[k_back, j3])
    assert abs(gap) > MIN_GAP_RAD, f"re-adopted at step {k_back} only {gap} rad from the reference"
    over = max(0.0, float(np.max(-(q_ref - q[k_back:n + 1, j3]) * np.sign(gap))))
    assert over <= OVERSHOOT_MAX_FRACTION * abs(gap), f"overshoot {over:.3g} rad on a gap of {gap:.3g} rad"
    assert over <= OVERSHOOT_MAX_RAD, f"overshoot {over:.3g} rad on a gap of {gap:.3g} rad"
    assert sat == {"joint2": "0", "joint3": "0"}, f"saturated commands: {sat}"
    assert abs(q_ref[-1] - q[n, j3]) < FINAL_TOL_RAD
    assert "catching up over" in restarted.output, restarted.output[-2000:]
    print(f"MEASURED live catch-up: fault step {k_fault}, back at {k_back}, gap {gap:.4f} rad, overshoot {over:.2e} rad")
