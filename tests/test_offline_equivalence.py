"""A lockstep ROS run and an offline run of the same parameter file give the same trajectories.

The live stack runs both modes for the paper's whole 10 s experiment (the move and the settling), in
both layouts: nine node processes over Fast DDS, and composed (the controllers in the simulator's
loop); the recorder records each. The offline engine then runs the exact parameter file each live
run used (``<out>/<mode>/params.yaml``). Lockstep makes the live run deterministic, every value
crosses the wire as a float64 and all engines step the same cores in the same order, so the states,
the applied torques and the controllers' commands must be bitwise the same (``-s`` prints the
largest differences: 0 in every run so far).
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from gpc_bringup.offline import run_offline
from gpc_bringup.rundata import run_data_from_bag
from gpc_msgs_py.executables import resolve_executable

# The recorder paces lockstep (puma_sim.recorder_pacing): beside the other worker's live runs the composed
# recorder lost 13 and 52 of 10001 states in two fresh-clone suite runs before it did (exit 3 since missing_states).
pytestmark = pytest.mark.ros

DURATION_S = 10.0


@pytest.fixture(scope="module", params=["processes", "composed"])
def live_runs(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp(f"equivalence_{request.param}") / "exp"
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    layout = ["--composed"] if request.param == "composed" else []
    proc = subprocess.run([str(exe), "--mode", "both", "--duration", str(DURATION_S), "--out", str(out), "--no-report",
                           *layout],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    return out


def _command_difference(live: dict, offline: dict) -> float:
    """Largest |u_live - u_offline| over the states both answered (the live run may answer the last too)."""
    n = offline["u"].size
    assert live["u"].size in (n, n + 1), (live["u"].size, n)
    np.testing.assert_array_equal(live["t_s"][:n], offline["t_s"])
    return float(np.max(np.abs(live["u"][:n] - offline["u"])))


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_lockstep_equals_offline(live_runs: Path, mode: str) -> None:
    live = run_data_from_bag(live_runs / mode / "bag")
    offline = run_offline(live_runs / mode / "params.yaml", mode, duration_s=DURATION_S)
    assert live.mode == offline.mode == mode
    np.testing.assert_array_equal(live.t_s, offline.t_s)
    assert live.t_s[-1] == pytest.approx(DURATION_S, abs=1e-12)
    diffs = {
        "q_rad": float(np.max(np.abs(live.q_rad - offline.q_rad))),
        "qd_rad_s": float(np.max(np.abs(live.qd_rad_s - offline.qd_rad_s))),
        "tau_nm": float(np.max(np.abs(live.tau_nm[:-1] - offline.tau_nm[:-1]))),
        "u_nm": max(_command_difference(live.status[j], offline.status[j]) for j in offline.joint_names),
    }
    print(f"MEASURED live - offline, {mode}, {DURATION_S} s: {diffs}")
    assert diffs == {"q_rad": 0.0, "qd_rad_s": 0.0, "tau_nm": 0.0, "u_nm": 0.0}, diffs
    assert np.max(np.abs(live.q_rad[-1] - live.q_rad[0])) > 0.08, "the arm did not make the paper's move"
    assert np.max(np.abs(live.q_rad[-1] - live.q_desired_rad)) < 1e-10, "the live run did not settle"
