"""A rogue publisher sends every kind of malformed message into a live lockstep run.

The rogue (this test process, on the launcher's domain) cycles through wrong joint names,
mismatched lengths, NaN and inf, empty and huge (10^5-element) arrays, out-of-limit efforts and
stale stamps, on ``/joint_states`` (read by the six controllers) and ``/effort_commands`` (read by
the simulator), for the whole run. Every one must be rejected and counted where it arrives, and,
because a rejected message leaves no trace in the loop, the run must equal the offline engine's on
the same parameter file to 1e-9 rad.
"""
from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gpc_bringup.offline import run_offline
from gpc_bringup.rundata import run_data_from_bag
from gpc_bringup.supervisor import reserve_domain
from gpc_msgs_py.bag.reader import BagReader
from gpc_msgs_py.contract import SimDiag, EFFORT_COMMANDS_TOPIC, JOINT_NAMES, JOINT_STATES_TOPIC
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_joint_state

pytestmark = pytest.mark.ros

DURATION_S = 1.0
HUGE = 100_000


def bad_states() -> list:
    """Malformed ``/joint_states`` messages, each with a stamp ahead of the run (never a real one)."""
    t = 50_000_000_000
    six = list(JOINT_NAMES)
    return [
        make_joint_state(["jointX"] + six[1:], t, position=[0.0] * 6),                  # wrong joint name
        make_joint_state(six, t, position=[0.0] * 5),                                    # mismatched length
        make_joint_state(six, t, position=[0.0, math.nan, 0, 0, 0, 0]),                  # NaN
        make_joint_state(six, t, position=[0.0, 0, math.inf, 0, 0, 0]),                  # inf
        make_joint_state([], t),                                                         # empty
        bad_nanosec(make_joint_state(six, t, position=[0.0] * 6)),                       # nanosec >= 1e9
        make_joint_state([f"j{i}" for i in range(HUGE)], t, position=np.zeros(HUGE)),    # huge (last: sent 1/s)
    ]


def bad_nanosec(msg: Any) -> Any:
    """``msg`` with a stamp ``nanosec`` of 1e9, outside builtin_interfaces/Time's [0, 1e9)."""
    msg.header.stamp.nanosec = 1_000_000_000
    return msg


def bad_commands() -> list:
    """Malformed or stray ``/effort_commands``."""
    return [
        make_joint_state(["jointX"], 0, effort=[1.0]),                                   # unknown joint
        make_joint_state(["joint1", "joint2"], 0, effort=[1.0]),                         # mismatched length
        make_joint_state(["joint1"], 0, effort=[math.nan]),                              # NaN
        make_joint_state(["joint1"], 0, effort=[-math.inf]),                             # inf
        make_joint_state(["joint2"], 90_000_000_001, effort=[1e4]),                      # beyond the limit, no state
        make_joint_state(["joint3"], 0, effort=np.zeros(HUGE)),                          # huge, mismatched
        make_joint_state([], 0, effort=[]),                                              # empty
        make_joint_state(["joint1"], 90_000_000_000, effort=[0.0]),                      # answers no state
    ]


def last_diagnostics(bag: Path) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    with BagReader(bag) as reader:
        for _topic, msg, _log, _pub in reader.messages(["/diagnostics"]):
            for st in msg.status:
                out[st.name] = {kv.key: kv.value for kv in st.values}
    return out


def test_rogue_messages_are_rejected_and_leave_no_trace(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import JointState

    from gpc_msgs_py.qos import COMMAND_QOS, STATE_QOS

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    out = tmp_path / "exp"
    with reserve_domain() as domain:
        launcher = subprocess.Popen(
            [str(resolve_executable("gpc_bringup", "gpc_experiment")), "--mode", "nr", "--duration", str(DURATION_S), "--allow-short",
             "--domain-id", str(domain), "--out", str(out), "--allow-node", "/rogue", "--no-report"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        sent = {"states": 0, "commands": 0}
        try:
            node = rclpy.create_node("rogue", context=ctx)
            state_pub = node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
            cmd_pub = node.create_publisher(JointState, EFFORT_COMMANDS_TOPIC, COMMAND_QOS)
            states, commands = bad_states(), bad_commands()
            huge_state, huge_command = states.pop(), commands.pop(5)
            deadline = time.monotonic() + 300.0
            cycle = 0
            while launcher.poll() is None and time.monotonic() < deadline:
                # The 10^5-element messages (1-2 MB each) go out once a second: at the full rate they
                # would be a bandwidth flood (tests/test_load_flood.py), not malformed input.
                batch_states = states + ([huge_state] if cycle % 50 == 0 else [])
                batch_commands = commands + ([huge_command] if cycle % 50 == 25 else [])
                for msg in batch_states:
                    state_pub.publish(msg)
                    sent["states"] += 1
                for msg in batch_commands:
                    cmd_pub.publish(msg)
                    sent["commands"] += 1
                cycle += 1
                time.sleep(0.02)
            node.destroy_node()
        finally:
            ctx.try_shutdown()
            if launcher.poll() is None:
                launcher.kill()
        text = launcher.communicate(timeout=60)[0]
    assert launcher.returncode == 0, text[-2000:]
    bag = out / "nr" / "bag"
    diag = last_diagnostics(bag)
    sim = diag["puma_sim"]
    assert int(sim["steps"]) == round(DURATION_S * 1000) and sim["timed_out"] == "", sim
    # The simulator counted each kind of bad command (the rogue ran before, during and after stepping).
    for kind in ("unknown_joint", "length_mismatch", "non_finite", "unknown_stamp"):
        assert int(sim.get(f"rejected.{kind}", 0)) > 0, (kind, sim)
    # nothing of the rogue's reached the arm: no command was applied at the actuator limit
    assert all(int(sim[SimDiag.per_joint(SimDiag.SATURATION, j)]) == 0 for j in JOINT_NAMES), sim
    for joint in JOINT_NAMES:
        assert int(diag[f"gpc_node: {joint}"]["rejected"]) > 0, (joint, diag[f"gpc_node: {joint}"])
    assert sent["states"] > 100 and sent["commands"] > 100, sent
    live = run_data_from_bag(bag)
    offline = run_offline(out / "nr" / "params.yaml", "nr", duration_s=DURATION_S)
    np.testing.assert_array_equal(live.t_s, offline.t_s)
    np.testing.assert_array_equal(live.q_rad, offline.q_rad)  # rejected input changes nothing: bitwise
