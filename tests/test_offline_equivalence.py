"""A lockstep ROS run and an offline run of the same parameter file give the same trajectories.

The live stack (nine node processes, Fast DDS, the recorder) runs both modes for a shortened
experiment; the offline engine then runs the exact parameter file each live run used
(``<out>/<mode>/params.yaml``). Lockstep makes the live run deterministic and every value crosses
the wire as a float64, so the joint trajectories must agree to 1e-9 rad.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from gpc_bringup.offline import run_offline
from gpc_bringup.rundata import run_data_from_bag
from gpc_msgs_py.executables import resolve_executable

pytestmark = pytest.mark.ros

DURATION_S = 1.0
TOLERANCE_RAD = 1e-9


@pytest.fixture(scope="module")
def live_runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("equivalence") / "exp"
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    proc = subprocess.run([str(exe), "--mode", "both", "--duration", str(DURATION_S), "--allow-short", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    return out


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_lockstep_equals_offline(live_runs: Path, mode: str) -> None:
    live = run_data_from_bag(live_runs / mode / "bag")
    offline = run_offline(live_runs / mode / "params.yaml", mode, duration_s=DURATION_S)
    assert live.mode == offline.mode == mode
    np.testing.assert_array_equal(live.t_s, offline.t_s)
    np.testing.assert_allclose(live.q_rad, offline.q_rad, rtol=0, atol=TOLERANCE_RAD)
    np.testing.assert_allclose(live.qd_rad_s, offline.qd_rad_s, rtol=0, atol=TOLERANCE_RAD)
    np.testing.assert_allclose(live.tau_nm[:-1], offline.tau_nm[:-1], rtol=0, atol=1e-6)
    assert np.max(np.abs(live.q_rad[-1] - live.q_rad[0])) > 1e-3, "the arm did not move"
