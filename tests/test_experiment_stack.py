"""The whole stack through the real ``gpc_experiment`` console script: a short lockstep run, faults, Ctrl-C.

Each test starts the launcher as a process; the launcher reserves its own free ROS domain (localhost
only), starts the nine nodes and, at the end, writes the report. About 1 s of simulated time keeps
each run near 10-20 s of wall time on 2 cores.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gpc_bringup.offline import run_offline
from gpc_msgs_py.contract import EXIT_INTERRUPTED, EXIT_RUN_FAILED, JOINT_NAMES
from gpc_msgs_py.executables import resolve_executable
from rostest_utils import finish_experiment, launch_experiment, wait_until

pytestmark = pytest.mark.ros

DURATION_S = 1.0
DT_S = 0.001
TRACK_TOL_RAD = 4e-5
"""Max |q_ref - q| over the 1 s run, per joint: 3.9e-6 rad (N-R) and 2.8e-6 rad (RLS) achieved; ~10x."""
EQUAL_TOL_RAD = 1e-12
"""Lockstep is deterministic: every state of the live run equals the offline engine's on the run's parameter file."""


@pytest.fixture(scope="module")
def exe() -> Path:
    return resolve_executable("gpc_bringup", "gpc_experiment")


def launch(exe: Path, out: Path, *args: str) -> tuple[subprocess.Popen[bytes], Path]:
    return launch_experiment(exe, out, *args)


def finish(proc: subprocess.Popen[bytes], timeout_s: float = 180.0) -> int:
    return finish_experiment(proc, timeout_s)


def read_joint_states(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps s, positions) of ``/joint_states`` read with ``rosbags`` (an independent reader)."""
    from rosbags.highlevel import AnyReader

    stamps, q = [], []
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        assert conns, f"no /joint_states in {bag}: {[c.topic for c in reader.connections]}"
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            q.append(np.asarray(msg.position))
    return np.asarray(stamps), np.asarray(q)


def count_commands(bag: Path) -> dict[str, set[int]]:
    """For each joint, the state indices its ``/effort_commands`` answered (read with ``rosbags``)."""
    from rosbags.highlevel import AnyReader

    answered: dict[str, set[int]] = {j: set() for j in JOINT_NAMES}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/effort_commands"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            k = round((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9) / DT_S)
            for name in msg.name:
                answered[name].add(k)
    return answered


def check_run(out: Path, mode: str, layout: str) -> None:
    bag = out / mode / "bag"
    assert (bag / "metadata.yaml").is_file()
    t, q = read_joint_states(bag)
    n_steps = round(DURATION_S / DT_S)
    # Lockstep with the start gate: every state 0..N reaches the recorder, in order. A state the
    # simulator re-published (unanswered for republish_period under load) appears again with the
    # same stamp and the same content; it is a repeat, not a step.
    assert np.all(np.diff(t) >= 0), "states out of order"
    unique, first = np.unique(t, return_index=True)
    np.testing.assert_allclose(unique, np.arange(n_steps + 1) * DT_S, atol=1e-9)
    for k in np.flatnonzero(np.diff(t) == 0):
        np.testing.assert_array_equal(q[k], q[k + 1])
    assert len(t) - len(unique) <= n_steps // 20, f"{len(t) - len(unique)} re-published states"
    # Nothing lost on the busiest topic either: every controller answered every state 0..N-1.
    answered = count_commands(bag)
    for joint in JOINT_NAMES:
        assert answered[joint] >= set(range(n_steps)), f"{joint}: {n_steps - len(answered[joint])} commands missing"
    assert np.max(np.abs(q[-1] - q[0])) > 1e-3, "the arm did not move"
    offline = run_offline(out / mode / "params.yaml", mode, duration_s=DURATION_S)
    print(f"{mode} {layout}: max |live - offline| = {np.max(np.abs(q[first] - offline.q_rad)):.3g} rad")
    np.testing.assert_allclose(q[first], offline.q_rad, rtol=0, atol=EQUAL_TOL_RAD)

    report = json.loads((out / "report.json").read_text())
    assert (out / "report.md").read_text().strip()
    run = report[mode]
    assert run["mode"] == mode
    for joint in JOINT_NAMES:
        assert run["joints"][joint]["track_max_run_rad"] < TRACK_TOL_RAD, (joint, run["joints"][joint])
    timing = report["extra"]["timing"][mode]
    assert timing["layout"] == layout
    np.testing.assert_allclose(timing["sim_time_s"], DURATION_S, atol=2 * DT_S)
    np.testing.assert_allclose(timing["rtf"], timing["sim_time_s"] / timing["stepping_wall_s"], rtol=1e-12)
    assert timing["stepping_wall_s"] < timing["wall_s"]
    assert timing["respawns"] == {}
    params = (out / mode / "params.yaml").read_text()
    assert f"mode: {mode}" in params
    if layout == "processes":  # composed mode computes its start gate in-process
        assert "wait_for_subscribers" in params


def test_short_lockstep_run_processes(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", str(DURATION_S))
    code = finish(proc)
    text = log.read_text(errors="replace")
    assert code == 0, text
    check_run(out, "nr", "processes")
    assert "paper nr" in text  # the summary table was printed
    # not a terminal: plain progress lines, the first at the simulator's first report
    body = text[text.index("graph ready"):text.index("[nr] done")]
    assert re.search(r"\n  sim t =\s+\d\.\d{3}/1 s\s+steps\s+\d+\s+RTF", body), body
    assert "\r" not in body
    logs = sorted(p.name for p in (out / "nr" / "logs").glob("*.log"))
    assert logs == sorted(["puma_sim.log", "trajectory_publisher.log", "mcap_recorder.log", "robot_state_publisher.log",
                           *(f"gpc_{j}.log" for j in JOINT_NAMES)])


def test_short_lockstep_run_composed(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "rls", "--composed", "--duration", str(DURATION_S))
    code = finish(proc)
    assert code == 0, log.read_text(errors="replace")
    check_run(out, "rls", "composed")


def _wait_for_stepping(proc: subprocess.Popen[bytes], log: Path, out: Path) -> dict:
    wait_until(lambda: proc.poll() is not None or "simulator started" in log.read_text(errors="replace"),
               120.0, "the launcher to start the simulator")
    assert proc.poll() is None, log.read_text(errors="replace")
    return json.loads((out / "nr" / "processes.json").read_text())


def assert_nothing_left_running(pids: dict) -> None:
    """Every node process the launcher reported has exited (gone, or a zombie not yet reaped)."""
    for info in pids.values():
        status = Path(f"/proc/{info['pid']}/status")
        assert not status.parent.exists() or "zombie" in status.read_text(), info


def test_killed_node_stops_the_run_and_is_named(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "30", "--respawn-max", "0")
    try:
        pids = _wait_for_stepping(proc, log, out)
        os.kill(pids["/gpc/joint3"]["pid"], signal.SIGKILL)
        code = finish(proc, 60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = log.read_text(errors="replace")
    assert code == EXIT_RUN_FAILED, text
    assert "node /gpc/joint3 died before the simulator finished (killed by SIGKILL)" in text
    assert str(out / "nr" / "logs" / "gpc_joint3.log") in text
    assert (out / "nr" / "bag" / "metadata.yaml").is_file(), "the recorder was not stopped cleanly"
    assert not (out / "report.json").exists()
    assert_nothing_left_running(pids)


def test_killed_simulator_fails_the_run(exe: Path, tmp_path: Path) -> None:
    # the simulator is never respawned: its state is the run
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "30")
    try:
        pids = _wait_for_stepping(proc, log, out)
        os.kill(pids["/puma_sim"]["pid"], signal.SIGKILL)
        code = finish(proc, 60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = log.read_text(errors="replace")
    assert code == EXIT_RUN_FAILED, text
    assert "node /puma_sim failed (killed by SIGKILL)" in text
    assert (out / "nr" / "bag" / "metadata.yaml").is_file(), "the recorder was not stopped cleanly"
    assert_nothing_left_running(pids)


def test_ctrl_c_stops_cleanly(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "30")
    try:
        pids = _wait_for_stepping(proc, log, out)
        proc.send_signal(signal.SIGINT)
        code = finish(proc, 60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = log.read_text(errors="replace")
    assert code == EXIT_INTERRUPTED, text
    assert "interrupted" in text
    assert (out / "nr" / "bag" / "metadata.yaml").is_file()
    assert_nothing_left_running(pids)
