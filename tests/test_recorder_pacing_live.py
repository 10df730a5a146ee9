"""A starved recorder paces a lockstep run instead of losing its states (puma_sim.recorder_pacing).

The stack runs the paper's experiment while this test freezes the recorder's process (SIGSTOP)
long enough for the loop to publish more states than a reliable writer keeps (``STREAM_DEPTH``):

- with ``recorder_lag_limit`` at :data:`PACED_LIMIT` (so that even a slow run reaches it during the
  freeze) the simulator holds its loop at the limit, the recorder takes
  everything once it is thawed, the run is valid (exit 0) and its bag equals the offline engine's run;
  in both layouts (composed: the loop thread waits; processes: the command callback and the progress
  callback step, the watchdog retries);
- with ``recorder_lag_limit: 0`` (no pacing) the same freeze loses states, and the run is invalid
  (exit 3) with the one reason that names them: the pacing is what keeps the bag whole.
"""
from __future__ import annotations

import json
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from gpc_bringup.offline import run_offline
from gpc_msgs_py.contract import EXIT_OK, EXIT_RUN_INVALID, JOINT_STATES_TOPIC, RECORDER_NODE, STREAM_DEPTH
from gpc_msgs_py.executables import resolve_executable, share_file
from rostest_utils import finish_experiment, launch_experiment, wait_until

pytestmark = pytest.mark.ros

DURATION_S = 8.0
DT_S = 1e-3
FREEZE_WITH_PACING_S = 6.0
"""How long the recorder is frozen when the loop is paced: below the simulator's 10 s stall timeout."""
PACED_LIMIT = 100
"""``recorder_lag_limit`` of the paced runs: reached within the freeze above at a real-time factor of 0.02."""
EQUAL_TOL_RAD = 1e-9
"""Lockstep is deterministic: a held step changes when it is taken, not what it computes."""
PROGRESS = re.compile(r"sim t =\s+([\d.]+)/")
SIM_FINISHED = re.compile(r"\]: finished \d+ steps")


def _sim_time_s(log: Path) -> float:
    found = PROGRESS.findall(log.read_text(errors="replace"))
    return float(found[-1]) if found else -1.0


def _sim_finished(out: Path, composed: bool) -> bool:
    """Whether the simulator has stepped to its end (its log says so before the launcher stops the recorder)."""
    log = out / "nr" / "logs" / ("composed.log" if composed else "puma_sim.log")
    return log.exists() and SIM_FINISHED.search(log.read_text(errors="replace")) is not None


def _recorder_pid(out: Path) -> int:
    return int(json.loads((out / "nr" / "processes.json").read_text())[RECORDER_NODE]["pid"])


def _run_with_frozen_recorder(tmp_path: Path, limit: int, composed: bool = True) -> tuple[int, str, Path]:
    out = tmp_path / "exp"
    paced = limit > 0
    layer = tmp_path / "layer.yaml"
    layer.write_text(f"/puma_sim:\n  ros__parameters:\n    recorder_lag_limit: {limit}\n")
    args = ["--mode", "nr", "--duration", f"{DURATION_S:g}", "--no-report", *(["--composed"] if composed else []),
            "--config", str(share_file("gpc_bringup", "config/paper.yaml")), "--config", str(layer)]
    proc, log = launch_experiment(resolve_executable("gpc_bringup", "gpc_experiment"), out, *args)
    try:
        wait_until(lambda: proc.poll() is not None or _sim_time_s(log) >= 0.0, 120.0, f"a progress line in {log}")
        assert proc.poll() is None, log.read_text(errors="replace")
        t_frozen = _sim_time_s(log)
        pid = _recorder_pid(out)
        os.kill(pid, signal.SIGSTOP)
        try:
            if paced:
                time.sleep(FREEZE_WITH_PACING_S)
            else:
                # Frozen until the loop has published more states than a writer's history keeps, or has
                # ended (a fast loop may end between two progress lines; the recorder is released before
                # the launcher stops it).
                need_s = t_frozen + 1.5 * STREAM_DEPTH * DT_S
                wait_until(lambda: proc.poll() is not None or _sim_time_s(log) >= min(need_s, DURATION_S - 0.5)
                           or _sim_finished(out, composed), 120.0, f"sim t >= {need_s:.3f} s in {log}")
        finally:
            os.kill(pid, signal.SIGCONT)
        code = finish_experiment(proc, 240.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    return code, log.read_text(errors="replace"), out


def _bag_positions(bag: Path) -> np.ndarray:
    states: dict[int, np.ndarray] = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == JOINT_STATES_TOPIC]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            states.setdefault(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.position.copy())
    return np.asarray([states[k] for k in sorted(states)])


@pytest.mark.parametrize("layout", ["composed", "processes"])
def test_a_frozen_recorder_holds_the_loop_and_loses_nothing(tmp_path: Path, layout: str) -> None:
    code, text, out = _run_with_frozen_recorder(tmp_path, PACED_LIMIT, composed=layout == "composed")
    assert code == EXIT_OK, text
    log_name = "composed.log" if layout == "composed" else "puma_sim.log"
    sim_log = (out / "nr" / "logs" / log_name).read_text(errors="replace")
    held = re.search(r"recorder pacing: held (\d+) times, ([\d.]+) s in all; largest lag (\d+) states \(limit (\d+)\)",
                     sim_log)
    assert held, sim_log
    assert int(held[1]) >= 1 and float(held[2]) >= 0.5 * FREEZE_WITH_PACING_S, held[0]
    assert int(held[4]) == PACED_LIMIT and int(held[3]) <= PACED_LIMIT + 1, held[0]
    q = _bag_positions(out / "nr" / "bag")
    assert q.shape[0] == round(DURATION_S / DT_S) + 1
    offline = run_offline(out / "nr" / "params.yaml", "nr", duration_s=DURATION_S)
    np.testing.assert_allclose(q, offline.q_rad, rtol=0, atol=EQUAL_TOL_RAD)


def test_without_pacing_the_same_freeze_loses_states_and_the_run_is_invalid(tmp_path: Path) -> None:
    code, text, _out = _run_with_frozen_recorder(tmp_path, 0)
    assert code == EXIT_RUN_INVALID, text
    block = text[text.index("INVALID:"):].split("permitted by --allow-short:")[0]
    reasons = re.findall(r"^  - (.*)$", block, flags=re.M)
    assert len(reasons) == 1 and re.fullmatch(
        r"nr: \d+ of its 8001 states \(t = 0\.000 to 8\.000 s every 0\.001 s\) are missing from /joint_states: "
        r"the recorder did not take them", reasons[0]), text
