"""``gpc_experiment`` supervising a live stack: progress on a terminal, respawns, intruders, timeouts.

Each test runs the real console script as a process (its own reserved domain unless the test gives
``--domain-id`` from the ``ros_domain`` fixture) and reads what it prints, its exit code and its outputs.
"""
from __future__ import annotations

import json
import os
import pty
import re
import select
import signal
import subprocess
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from gpc_bringup.offline import run_offline
from gpc_msgs_py.contract import EXIT_OK, EXIT_RUN_FAILED, EXIT_RUN_INVALID, JOINT_NAMES
from gpc_msgs_py.executables import resolve_executable
from rostest_utils import finish_experiment, launch_experiment, NodeProcess, wait_until

pytestmark = pytest.mark.ros

FINAL_TOL_RAD = 1e-3
"""Final |q - q_goal| after a controller was killed mid-move and respawned (4 s run). It depends on when
in the move the kill lands (the first progress report, 0 to 0.3 s of simulated time) and on how long the
respawn takes: 2.4e-7 to 1.4e-4 rad measured in 5 runs. The bound says the arm was brought to the goal,
not how smoothly (the catch-up itself is the controller's, tested with it)."""
EQUAL_TOL_RAD = 1e-9
"""Lockstep is deterministic: an undisturbed run equals the offline engine on its parameter file."""


@pytest.fixture(scope="module")
def exe() -> Path:
    return resolve_executable("gpc_bringup", "gpc_experiment")


def launch(exe: Path, out: Path, *args: str) -> tuple[subprocess.Popen[bytes], Path]:
    return launch_experiment(exe, out, *args)


def finish(proc: subprocess.Popen[bytes], timeout_s: float = 240.0) -> int:
    return finish_experiment(proc, timeout_s)


def text_of(log: Path) -> str:
    return log.read_text(errors="replace")


def wait_for_line(proc: subprocess.Popen[bytes], log: Path, pattern: str, timeout_s: float = 120.0) -> None:
    wait_until(lambda: proc.poll() is not None or re.search(pattern, text_of(log)) is not None, timeout_s,
               f"{pattern!r} in {log}")
    assert proc.poll() is None, text_of(log)


def pids(out: Path, mode: str = "nr") -> dict[str, int]:
    return {k: v["pid"] for k, v in json.loads((out / mode / "processes.json").read_text()).items()}


def final_errors(out: Path, mode: str = "nr") -> dict[str, float]:
    run = json.loads((out / "report.json").read_text())[mode]
    return {j: abs(run["joints"][j]["final_error_rad"]) for j in JOINT_NAMES}


# ------------------------------------------------------------------------------------ progress


def run_in_pty(argv: list[str], timeout_s: float = 180.0) -> tuple[int, str]:
    """Run ``argv`` with a pseudo-terminal as its stdin/stdout/stderr; return (exit code, everything it wrote)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    data = os.read(master, 4096)
                except OSError:  # EIO: the child closed the terminal
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        code = proc.wait(30)
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    return code, b"".join(chunks).decode(errors="replace")


def test_progress_line_on_a_terminal(exe: Path, tmp_path: Path) -> None:
    code, text = run_in_pty([str(exe), "--mode", "nr", "--duration", "2", "--allow-short", "--out", str(tmp_path / "exp"),
                               "--no-report"])
    assert code == EXIT_OK, text
    # Redrawn in place (carriage return, erase line) between "graph ready" and "done".
    body = text[text.index("graph ready"):text.index("[nr] done")]
    lines = re.findall(r"\r\x1b\[2K  (sim t = [^\r\n]*)", body)
    assert lines, body
    assert any(re.fullmatch(r"sim t =\s+\d\.\d{3}/2 s\s+steps\s+\d+\s+RTF\s+\d+\.\d\d \(mean\s+\d+\.\d\d\)\s+ETA\s+\d+\.\d s", ln)
               for ln in lines), lines


# ------------------------------------------------------------------------------------ respawn


RESPAWN_UNCONTROLLED_S = "3.5"
"""``--max-uncontrolled`` of the respawn runs: the simulator steps on while a controller restarts (6 to 9 s
of wall on a loaded 2-core machine), and at the lockstep's real-time factor there (0.2 to 0.36) that is
more than the default 2 s of simulated time."""


def test_killed_controller_is_respawned_and_the_run_completes(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "4", "--max-uncontrolled", RESPAWN_UNCONTROLLED_S)
    try:
        wait_for_line(proc, log, r"sim t = ")
        os.kill(pids(out)["/gpc/joint3"], signal.SIGKILL)
        code = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = text_of(log)
    assert code == EXIT_OK, text
    assert re.search(r"\[nr\] node /gpc/joint3 died \(killed by SIGKILL\) at sim t = [\d.]+ s; respawning it in 1 s "
                     r"\(1 of 3\)", text), text
    assert re.search(r"\[nr\] respawned /gpc/joint3 \(pid \d+, 1 of 3\)", text), text
    node_log = text_of(out / "nr" / "logs" / "gpc_joint3.log")
    assert node_log.count("GPC for joint3") == 2 and "--- respawned by gpc_experiment (1 of 3) ---" in node_log
    timing = json.loads((out / "timing.json").read_text())["nr"]
    assert timing["respawns"] == {"/gpc/joint3": 1}
    errors = final_errors(out)
    assert max(errors.values()) < FINAL_TOL_RAD, errors


def test_killed_trajectory_publisher_and_controller_are_respawned(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "4", "--max-uncontrolled", RESPAWN_UNCONTROLLED_S)
    try:
        wait_for_line(proc, log, r"sim t = ")
        running = pids(out)
        os.kill(running["/trajectory_publisher"], signal.SIGKILL)
        os.kill(running["/gpc/joint2"], signal.SIGKILL)
        code = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = text_of(log)
    assert code == EXIT_OK, text
    for fqn in ("/trajectory_publisher", "/gpc/joint2"):
        assert re.search(rf"\[nr\] respawned {fqn} \(pid \d+, 1 of 3\)", text), text
    # the respawned controller got its reference from the respawned publisher
    assert text_of(out / "nr" / "logs" / "gpc_joint2.log").count("reference trajectory received") >= 2
    errors = final_errors(out)
    assert max(errors.values()) < FINAL_TOL_RAD, errors


def test_a_node_dying_beyond_its_respawns_fails_the_run(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "30", "--respawn-max", "1", "--respawn-delay", "0.5",
                       "--no-report")
    try:
        wait_for_line(proc, log, r"sim t = ")
        first = pids(out)["/gpc/joint3"]
        os.kill(first, signal.SIGKILL)
        wait_for_line(proc, log, r"respawned /gpc/joint3 \(pid \d+, 1 of 1\)")
        second = pids(out)["/gpc/joint3"]  # the pid list follows the respawn
        assert second != first and f"pid {second}, 1 of 1" in text_of(log)
        os.kill(second, signal.SIGKILL)
        code = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = text_of(log)
    assert code == EXIT_RUN_FAILED, text
    assert ("node /gpc/joint3 died again after 1 respawns (limit --respawn-max 1) (killed by SIGKILL)") in text
    assert (out / "nr" / "bag" / "metadata.yaml").is_file(), "the bag was not closed"


# ------------------------------------------------------------------------------------ intruders


def stray_controller(start_node: Callable[..., NodeProcess], name: str, joint: str) -> NodeProcess:
    """A controller started by hand: ``gpc_node`` named ``/gpc/<name>`` for ``joint``, default tuning
    within the joint's actuator limit (a node refuses limits beyond it)."""
    argv = [str(resolve_executable("gpc_controller", "gpc_node")), "--ros-args", "-r", "__ns:=/gpc",
            "-r", f"__node:={name}", "-p", f"joint:={joint}", "-p", "u_min:=-20.0", "-p", "u_max:=20.0"]
    return start_node(argv, name=f"stray_{name}")


# The stray must be discovered within the launcher's DISCOVERY_S (2 s): beside another live stack it
# once took longer, and the run was stopped as invalid only after its own nodes had started.
@pytest.mark.exclusive
def test_stray_controller_before_the_start_is_an_intruder(exe: Path, tmp_path: Path, ros_domain: int,
                                                          start_node: Callable[..., NodeProcess]) -> None:
    stray = stray_controller(start_node, "joint3", "joint3")
    wait_until(lambda: "GPC for joint3" in stray.output or not stray.alive(), 60.0, "the stray controller")
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "1", "--domain-id", str(ros_domain))
    code = finish(proc, 120.0)
    text = text_of(log)
    assert code == EXIT_RUN_INVALID, text
    assert (f"[nr] another node uses the run's ROS domain {ros_domain}: node /gpc/joint3 is already running "
            "(1 on the graph, none of them the run's)") in text, text
    assert not (out / "nr" / "bag").exists()  # nothing of the run was started
    assert stray.alive()


def test_stray_controller_during_the_run_is_an_intruder(exe: Path, tmp_path: Path, ros_domain: int,
                                                        start_node: Callable[..., NodeProcess]) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "30", "--domain-id", str(ros_domain), "--no-report")
    try:
        wait_for_line(proc, log, r"sim t = ")
        stray_controller(start_node, "joint7", "joint3")
        code = finish(proc, 120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = text_of(log)
    assert code == EXIT_RUN_INVALID, text
    assert re.search(r"node /gpc/joint7 (publishes /effort_commands \(7 publishers, the run's nodes make 6\)|"
                     r"subscribes to /joint_states \(9 subscribers, the run's nodes make 8\))", text), text
    assert (out / "nr" / "bag" / "metadata.yaml").is_file(), "the bag was not closed"


def test_two_experiments_in_one_domain(exe: Path, tmp_path: Path, ros_domain: int) -> None:
    runs = [launch(exe, tmp_path / name, "--mode", "nr", "--duration", "1", "--domain-id", str(ros_domain),
                   "--no-report") for name in ("a", "b")]
    try:
        codes = [finish(p) for p, _log in runs]
    finally:
        for p, _log in runs:
            if p.poll() is None:
                p.kill()
    texts = [text_of(log) for _p, log in runs]
    print(f"two experiments in domain {ros_domain}: exit codes {codes}")
    assert EXIT_RUN_INVALID in codes, texts
    assert set(codes) <= {EXIT_OK, EXIT_RUN_INVALID}, texts
    for code, text, name in zip(codes, texts, ("a", "b")):
        if code == EXIT_RUN_INVALID:
            assert f"another node uses the run's ROS domain {ros_domain}" in text, text
            continue
        # a run that passed is uncorrupted: it equals the offline engine on its own parameter file
        from rosbags.highlevel import AnyReader

        out = tmp_path / name
        with AnyReader([out / "nr" / "bag"]) as reader:
            conns = [c for c in reader.connections if c.topic == "/joint_states"]
            states = {}
            for conn, _t, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                states.setdefault(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.position.copy())
        q = np.asarray([states[k] for k in sorted(states)])
        offline = run_offline(out / "nr" / "params.yaml", "nr", duration_s=1.0)
        np.testing.assert_allclose(q, offline.q_rad, rtol=0, atol=EQUAL_TOL_RAD)


# ------------------------------------------------------------------------------------ timeouts


def test_start_timeout(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "1", "--start-timeout", "0.2")
    code = finish(proc, 120.0)
    text = text_of(log)
    assert code == EXIT_RUN_FAILED, text
    assert re.search(r"\[nr\] start failed: not ready after 0.2 s: still waiting for .*/gpc/joint\d on /joint_states",
                     text), text


def test_stall_timeout(exe: Path, tmp_path: Path) -> None:
    out = tmp_path / "exp"
    proc, log = launch(exe, out, "--mode", "nr", "--duration", "30", "--stall-timeout", "3", "--grace", "3",
                       "--no-report")
    try:
        wait_for_line(proc, log, r"sim t = ")
        sim = pids(out)["/puma_sim"]
        os.kill(sim, signal.SIGSTOP)
        code = finish(proc, 120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = text_of(log)
    assert code == EXIT_RUN_FAILED, text
    assert re.search(r"\[nr\] the simulation stalled: no progress for 3 s at sim t = [\d.]+ s \(step \d+\)", text), text
    assert (out / "nr" / "bag" / "metadata.yaml").is_file(), "the bag was not closed"
