"""The installed ``puma_sim`` executable against an rclpy test client in this process.

Checks: exactly N steps with no lost or duplicated state; every kind of bad command rejected, counted
in /diagnostics, while the simulation goes on; a command beyond the actuator limit saturated and
counted, the run equal to the simulator core stepped with the same commands; the sensor model through
the node, equal to the core's; the command-timeout policy on a joint that is moving (held, then braked,
its motion bounded, the run invalid for the time without control); the safety layer on a velocity and
a position limit during motion (the arm braked to rest, exit code 3); realtime stepping (deadline
misses, latency, the verdict); start-up configuration errors exit with code 2.

Start-up is gated on the client's subscriptions (``wait_for_subscribers``) with no settle time: the
lockstep simulator re-publishes an unanswered state, and the client answers every copy, so a message
lost while discovery completes costs one re-publish, not the test.
"""
from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pytest

from config_data import load_table_ii
from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, EXIT_OK, EXIT_RUN_INVALID, JOINT_NAMES, JOINT_STATES_TOPIC,
    SIM_STATUS_NAME, TRUE_JOINT_STATES_TOPIC, SimDiag,
)
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_effort_command, make_joint_state, stamp_to_ns
from rostest_utils import wait_until

pytestmark = pytest.mark.ros

BENCH_FLOOD = Path(__file__).resolve().parents[1] / "bench" / "bench_flood.py"
DT = 0.01
DT_NS = 10_000_000
Q0 = np.array(load_table_ii().initial_rad)
ZERO = np.zeros(6)


def sim_argv(duration: float, *extra: str) -> list[str]:
    return [
        str(resolve_executable("puma_sim", "puma_sim")), "--ros-args",
        "-p", f"dt:={DT}", "-p", f"duration:={duration}",
        "-p", "wait_for_subscribers:=['/joint_states:1', '/diagnostics:1']",
        "-p", "start_settle:=0.0", *extra,
    ]


def sim_params(duration: float, **extra: object) -> dict[str, object]:
    """The parameters of :func:`sim_argv` as the core takes them (for the replays)."""
    return {"dt": DT, "duration": duration, **extra}


class SimClient:
    """Answers each state for ``answer(k)`` joints with gravity plus ``offset(k)``; records what it sees.

    Every copy of a state is answered (a re-published state too), always with the same command.
    """

    def __init__(self, ctx, answer: Callable[[int], Sequence[str]] | None = None,
                 offset: Callable[[int], np.ndarray] | None = None, true_states: bool = False) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        from gpc_msgs_py.qos import COMMAND_QOS, STATE_QOS, STATUS_QOS
        from puma_sim.dynamics import ArmDynamics
        from puma_sim.robot import load_robot

        self.dyn = ArmDynamics(load_robot())
        self.node = Node("puma_sim_test_client", context=ctx)
        self.answer = answer or (lambda _k: JOINT_NAMES)
        self.offset = offset or (lambda _k: ZERO)
        self.stamps: list[int] = []
        self.positions: list[np.ndarray] = []
        self.states: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.true_states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.extra_before: dict[int, list] = {}
        self.diag: dict[str, str] = {}
        self.events: list[dict[str, str]] = []
        self.pub = self.node.create_publisher(JointState, EFFORT_COMMANDS_TOPIC, COMMAND_QOS)
        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, STATE_QOS)
        if true_states:
            self.node.create_subscription(JointState, TRUE_JOINT_STATES_TOPIC, self._on_true, STATE_QOS)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, STATUS_QOS)
        self.executor = EventsExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.answered: set[int] = set()

    def command(self, k: int, q: np.ndarray) -> np.ndarray:
        """The full torque vector the client sends for state ``k`` at measured position ``q``."""
        return self.dyn.gravity_torque(q) + self.offset(k)

    def _on_state(self, msg) -> None:
        t = stamp_to_ns(msg.header.stamp)
        self.stamps.append(t)
        q = np.array(msg.position)
        self.positions.append(q)
        k = t // DT_NS
        self.states.setdefault(k, (q, np.array(msg.velocity), np.array(msg.effort)))
        for bad in self.extra_before.pop(k, []):
            self.pub.publish(bad)
        if k in self.answered:
            return  # a state re-published while the answer was on its way: answered once, not again (stale)
        joints = list(self.answer(k))
        if not joints:
            return
        self.answered.add(k)
        u = self.command(k, q)
        self.pub.publish(make_effort_command(joints, [u[JOINT_NAMES.index(j)] for j in joints], t))

    def _on_true(self, msg) -> None:
        k = stamp_to_ns(msg.header.stamp) // DT_NS
        self.true_states.setdefault(k, (np.array(msg.position), np.array(msg.velocity)))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == SIM_STATUS_NAME:
                self.diag = values
                self.diag["_level"] = str(int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else st.level)
                self.diag["_message"] = st.message
            elif st.name == "puma_sim/command_timeout":
                self.events.append({**values, "message": st.message})

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.01)

    def unique_stamps(self) -> list[int]:
        out: list[int] = []
        for t in self.stamps:
            if not out or t != out[-1]:
                out.append(t)
        return out

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def run_until_exit(proc, client: SimClient, timeout_s: float) -> int:
    """Spin the client until the simulator exits and its final /diagnostics has arrived."""
    wait_until(lambda: not proc.alive(), timeout_s, f"puma_sim to finish\n{proc.output[-3000:]}", poll=client.spin)
    wait_until(lambda: client.diag.get(SimDiag.FINISHED) == "1", 10.0, "the final /diagnostics", poll=client.spin)
    return proc.proc.returncode


def replay(params: dict[str, object], client: SimClient, n: int):
    """Step the simulator core (and its safety layer) with the client's rule; returns the simulator and states.

    The node's lockstep run with every joint answered applies exactly these commands, so its states
    must equal these bitwise.
    """
    from puma_sim.safety import SafetyLayer
    from puma_sim.setup_from_parameters import simulator_from_parameters

    sim = simulator_from_parameters(params)
    safety = SafetyLayer(sim)
    measured, true = [], []
    for k in range(n + 1):
        q_m, qd_m = sim.measured()
        measured.append((q_m, qd_m))
        true.append((sim.q_rad, sim.qd_rad))
        if k < n:
            safety.step(sim, client.command(k, q_m))
    return sim, safety, measured, true


def test_lockstep_exact_steps(rclpy_context, start_node) -> None:
    n = 200
    proc = start_node(sim_argv(n * DT))
    client = SimClient(rclpy_context)
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        stamps = client.unique_stamps()
        assert stamps == [k * DT_NS for k in range(n + 1)], f"got {len(stamps)} states: {stamps[:5]}...{stamps[-5:]}"
        assert all(b - a >= 0 for a, b in zip(client.stamps, client.stamps[1:]))  # re-publishes only repeat
        d = client.diag
        assert d[SimDiag.STEPS] == str(n) and d[SimDiag.FINISHED] == "1"
        assert d[SimDiag.REJECTED_TOTAL] == "0"
        assert (d[SimDiag.VALID], d[SimDiag.INVALID_REASONS], d[SimDiag.SAFETY_TRIPPED]) == ("1", "", "0")
        # Lockstep has no deadlines; every state was answered by all six, so each one has a latency.
        assert (d[SimDiag.DEADLINE_MISSES], d[SimDiag.OVERRUNS], d[SimDiag.LATE_COMMANDS]) == ("0", "0", "0")
        assert int(d[SimDiag.LATENCY_SAMPLES]) == n
        p50, p99, pmax = (float(d[k]) for k in (SimDiag.LATENCY_P50_US, SimDiag.LATENCY_P99_US, SimDiag.LATENCY_MAX_US))
        assert 0.0 < p50 <= p99 <= pmax
        assert float(d[SimDiag.STEPPING_WALL_S]) > 0.0
        assert all(float(d[SimDiag.per_joint(SimDiag.UNCONTROLLED_S, j)]) == 0.0 for j in JOINT_NAMES)
        # Answered with gravity torque: the arm holds still.
        assert np.max(np.abs(client.positions[-1] - Q0)) < 1e-12
    finally:
        client.close()


def test_flange_pose_is_the_forward_kinematics_of_the_state(rclpy_context, start_node) -> None:
    """/flange_pose (serialized by PoseStampedCdr) carries the flange placement of the state it is stamped with."""
    from geometry_msgs.msg import PoseStamped
    from scipy.spatial.transform import Rotation

    from gpc_msgs_py.contract import BASE_FRAME, FLANGE_POSE_TOPIC
    from gpc_msgs_py.qos import STATE_QOS

    n = 120
    proc = start_node(sim_argv(n * DT, "-p", "flange_pose_every:=1"))
    client = SimClient(rclpy_context, offset=lambda k: np.array([1.0, -1.0, 0.5, 0.1, 0.1, 0.05]))
    poses: list = []
    client.node.create_subscription(PoseStamped, FLANGE_POSE_TOPIC, poses.append, STATE_QOS)
    try:
        assert run_until_exit(proc, client, 60.0) == EXIT_OK, proc.output[-3000:]
        wait_until(lambda: any(stamp_to_ns(m.header.stamp) == n * DT_NS for m in poses), 10.0, "the last pose",
                   poll=client.spin)
        assert len(poses) >= n // 2, len(poses)
        moved = 0.0
        for msg in poses:
            k = stamp_to_ns(msg.header.stamp) // DT_NS
            q = client.states[k][0]
            rot, pos = client.dyn.flange_pose(q)
            p, o = msg.pose.position, msg.pose.orientation
            assert msg.header.frame_id == BASE_FRAME
            np.testing.assert_allclose([p.x, p.y, p.z], pos, rtol=0, atol=1e-15, err_msg=f"state {k}")
            np.testing.assert_allclose(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(), rot, rtol=0, atol=1e-12,
                                       err_msg=f"state {k}")
            moved = max(moved, float(np.linalg.norm(pos - client.dyn.flange_pose(Q0)[1])))
        assert moved > 1e-3, "the flange did not move: the check would not see a stale pose"
    finally:
        client.close()


def test_bad_commands_rejected_and_counted(rclpy_context, start_node) -> None:
    n = 150
    proc = start_node(sim_argv(n * DT))
    client = SimClient(rclpy_context)
    ok = list(JOINT_NAMES)

    def cmd(names, effort, stamp):
        return make_joint_state(names, stamp, effort=effort)

    bad_at_20 = [
        cmd(["joint1", "wrist9"], [0.0, 0.0], 20 * DT_NS),                     # unknown name
        cmd(ok, [0.0] * 5, 20 * DT_NS),                                          # length mismatch
        cmd(ok, [0.0, math.nan, 0, 0, 0, 0], 20 * DT_NS),                        # NaN
        cmd(ok, [0.0, 0, 0, math.inf, 0, 0], 20 * DT_NS),                        # inf
        cmd(ok, [0.0] * 6, 5 * DT_NS),                                           # stale stamp
        cmd(ok, [0.0] * 6, 10_000 * DT_NS),                                      # answers no state
    ]
    client.extra_before[20] = bad_at_20
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        d = client.diag
        assert d[SimDiag.STEPS] == str(n)
        expected = {"unknown_joint": 1, "length_mismatch": 1, "non_finite": 2, "stale_stamp": 1, "unknown_stamp": 1}
        got = {k: int(d.get(f"{SimDiag.REJECTED}.{k}", "0")) for k in expected}
        assert got == expected, d
        assert d[SimDiag.REJECTED_TOTAL] == str(sum(expected.values()))
        assert client.unique_stamps() == [k * DT_NS for k in range(n + 1)]
        # The bad torques never reached the arm.
        assert np.max(np.abs(client.positions[-1] - Q0)) < 1e-12
        assert all(d[SimDiag.per_joint(SimDiag.SATURATION, j)] == "0" for j in JOINT_NAMES)
    finally:
        client.close()


def test_command_beyond_the_actuator_limit_is_saturated_and_counted(rclpy_context, start_node,
                                                                    effort_limits_nm: tuple[float, ...]) -> None:
    """+-500 N m on joint 3 (beyond its limit) at two states: applied at the limit, counted, not rejected."""
    limit = effort_limits_nm[2]
    n = 60
    kick = {10: 500.0, 11: -500.0}

    def offset(k: int) -> np.ndarray:
        return np.array([0.0, 0.0, kick.get(k, 0.0), 0.0, 0.0, 0.0])

    proc = start_node(sim_argv(n * DT))
    client = SimClient(rclpy_context, offset=offset)
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        d = client.diag
        sim, safety, measured, _true = replay(sim_params(n * DT), client, n)
        assert safety.trip is None
        # The commanded torque is beyond the limit (what the client sent), the applied one at it.
        u10, u11 = client.command(10, client.states[10][0]), client.command(11, client.states[11][0])
        assert u10[2] > limit and u11[2] < -limit
        assert (client.states[11][2][2], client.states[12][2][2]) == (limit, -limit)
        expected = [int(c) for c in sim.saturation_counts]
        assert [int(d[SimDiag.per_joint(SimDiag.SATURATION, j)]) for j in JOINT_NAMES] == expected
        assert expected == [0, 0, 2, 0, 0, 0]
        assert d[SimDiag.REJECTED_TOTAL] == "0" and d[SimDiag.VALID] == "1"
        # One throttled warning for the two saturated steps, naming the command and the limit.
        warnings = re.findall(r"command beyond the actuator limit, saturated: joint3 ([\d.]+) N m at \+-89\.4 "
                              r"\(1 saturated steps so far\)", proc.output)
        assert warnings == [f"{u10[2]:.4g}"], proc.output[-3000:]
        # Live equals the core stepped with the same commands, bitwise (one saturation for both engines).
        for k in range(n + 1):
            np.testing.assert_array_equal(client.states[k][0], measured[k][0])
            np.testing.assert_array_equal(client.states[k][1], measured[k][1])
    finally:
        client.close()


def test_sensor_model_through_the_node_equals_the_core(rclpy_context, start_node) -> None:
    """Quantisation, noise and delay: /joint_states and /sim/true_joint_states equal the core's, bitwise."""
    n = 80
    cpr = [4096.0, 4096.0, 8192.0, 4096.0, 4096.0, 4096.0]
    params = sim_params(n * DT, **{
        "measurement.enabled": True, "measurement.counts_per_rev": cpr, "measurement.position_noise": 2e-4,
        "measurement.velocity_noise": 1e-3, "measurement.delay_steps": 3, "measurement.seed": 7})

    def offset(k: int) -> np.ndarray:
        return np.array([1.0, -2.0, 1.5, 0.1, -0.1, 0.05]) * (1.0 if k < 40 else -1.0)

    argv = sim_argv(n * DT, "-p", "measurement.enabled:=true", "-p", f"measurement.counts_per_rev:={cpr}",
                    "-p", "measurement.position_noise:=0.0002", "-p", "measurement.velocity_noise:=0.001",
                    "-p", "measurement.delay_steps:=3", "-p", "measurement.seed:=7")
    proc = start_node(argv)
    client = SimClient(rclpy_context, offset=offset, true_states=True)
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        _sim, _safety, measured, true = replay(params, client, n)
        assert sorted(client.states) == list(range(n + 1)) and sorted(client.true_states) == list(range(n + 1))
        for k in range(n + 1):
            np.testing.assert_array_equal(client.states[k][0], measured[k][0])
            np.testing.assert_array_equal(client.states[k][1], measured[k][1])
            np.testing.assert_array_equal(client.true_states[k][0], true[k][0])
            np.testing.assert_array_equal(client.true_states[k][1], true[k][1])
        # The model is on: measured differs from true by noise, and lags it by 3 states.
        q_m = np.array([measured[k][0] for k in range(n + 1)])
        q_t = np.array([true[k][0] for k in range(n + 1)])
        assert 1e-5 < np.max(np.abs(q_m[3:] - q_t[:-3])) < 2e-3
        assert np.max(np.abs(q_m[3:] - q_t[3:])) > np.max(np.abs(q_m[3:] - q_t[:-3]))
    finally:
        client.close()


def test_command_timeout_holds_then_brakes_a_moving_joint(rclpy_context, start_node) -> None:
    """Joint 3 moves under 2 N m over gravity, then falls silent: the moving command is held, then braked.

    The timeout (3 s) is far above any stall of this process, so only the silent joint times out.
    """
    n, fault_k, hold = 150, 50, 5
    push = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    proc = start_node(sim_argv(n * DT, "-p", "command_timeout:=3.0", "-p", f"hold_steps:={hold}",
                               "-p", "max_uncontrolled_time:=0.5"))
    client = SimClient(rclpy_context, answer=lambda k: JOINT_NAMES if k < fault_k else [j for j in JOINT_NAMES if j != "joint3"],
                       offset=lambda k: push if k < fault_k else ZERO)
    try:
        rc = run_until_exit(proc, client, 90.0)
        assert rc == EXIT_RUN_INVALID, proc.output[-3000:]
        assert client.unique_stamps() == [k * DT_NS for k in range(n + 1)]
        d = client.diag
        assert d[SimDiag.STEPS] == str(n) and d[SimDiag.per_joint(SimDiag.TIMEOUTS, "joint3")] == "1"
        assert all(d[SimDiag.per_joint(SimDiag.TIMEOUTS, j)] == "0" for j in JOINT_NAMES if j != "joint3")
        assert d[SimDiag.TIMED_OUT] == "joint3" and d[SimDiag.BRAKING] == "joint3"
        starts = [e for e in client.events if e["joint"] == "joint3" and e["event"] == "start"]
        assert starts and int(starts[0]["step"]) == fault_k
        # Uncontrolled from the fault to the end: the verdict says so, with the number, and exit code 3.
        assert float(d[SimDiag.per_joint(SimDiag.UNCONTROLLED_S, "joint3")]) == pytest.approx((n - fault_k) * DT, abs=1e-9)
        assert d[SimDiag.VALID] == "0"
        assert re.fullmatch(r"joint3 was without control for 1\.000 s of simulated time \(> 0\.5 s\)", d[SimDiag.INVALID_REASONS])
        assert "run invalid: joint3 was without control" in proc.output
        q3 = np.array([client.states[k][0][2] for k in range(n + 1)])
        qd3 = np.array([client.states[k][1][2] for k in range(n + 1)])
        tau3 = np.array([client.states[k][2][2] for k in range(n + 1)])
        # It was moving at the fault: the held command is a moving one, not gravity at rest.
        assert q3[fault_k] - Q0[2] > 0.1 and qd3[fault_k] > 0.5
        held = client.command(fault_k - 1, client.states[fault_k - 1][0])[2]
        np.testing.assert_array_equal(tau3[fault_k + 1:fault_k + 1 + hold], held)
        assert np.all(tau3[fault_k + 1 + hold:] != held)   # then the brake
        # Run-away bound of puma_sim.stepping: |qd_f| T_h + a T_h^2 / 2 + |qd_b| / (e wn), with a 1.5x margin.
        t_h = hold * DT
        a = (qd3[fault_k + hold] - qd3[fault_k]) / t_h
        qd_b = qd3[fault_k + hold]
        bound = abs(qd3[fault_k]) * t_h + abs(a) * t_h ** 2 / 2 + abs(qd_b) / (math.e * 20.0)
        excursion = np.max(np.abs(q3[fault_k:] - q3[fault_k]))
        assert 0.5 * bound < excursion < bound
        # The brake holds where the fault began, at rest.
        assert abs(q3[-1] - q3[fault_k]) < 2e-6 and abs(qd3[-1]) < 3e-5
    finally:
        client.close()


@pytest.mark.parametrize(
    ("initial", "push", "joint", "pattern"),
    [
        (Q0, np.array([0.0, 0.0, 60.0, 0.0, 0.0, 0.0]), "joint3", r"joint3 velocity [\d.]+ rad/s > 2"),
        (np.r_[Q0[:4], 1.70, Q0[5]], np.array([0.0, 0.0, 0.0, 0.0, 5.0, 0.0]), "joint5",
         r"joint5 position 1\.7\d* rad > 1\.745"),
    ],
    ids=["velocity", "position"],
)
def test_safety_layer_stops_the_arm_beyond_a_limit(rclpy_context, start_node, initial, push, joint, pattern) -> None:
    n = 150
    q0 = "[" + ", ".join(repr(float(x)) for x in initial) + "]"
    proc = start_node(sim_argv(n * DT, "-p", f"initial_positions:={q0}"))
    client = SimClient(rclpy_context, offset=lambda _k: push)
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_RUN_INVALID, proc.output[-3000:]
        d = client.diag
        _sim, safety, measured, _true = replay(sim_params(n * DT, initial_positions=list(initial)), client, n)
        trip = safety.trip
        assert trip is not None and trip.joints == (joint,)
        assert d[SimDiag.SAFETY_TRIPPED] == "1" and d[SimDiag.VALID] == "0"
        assert d[SimDiag.SAFETY_REASON] == trip.reason and d[SimDiag.INVALID_REASONS] == trip.reason
        assert float(d[SimDiag.SAFETY_TIME_S]) == pytest.approx(trip.t_s, abs=1e-9)
        assert re.search(r"the arm was stopped at t = [\d.]+ s: " + pattern, trip.reason), trip.reason
        assert f"run invalid: {trip.reason}" in proc.output and "safety stop:" in proc.output
        # The trip is at the first state beyond the limit the client saw, and the node equals the core.
        k_trip = round(trip.t_s / DT)
        i = JOINT_NAMES.index(joint)
        robot = client.dyn.robot
        beyond = [k for k in range(n + 1) if abs(client.states[k][1][i]) > robot.qd_max_rad_s[i]
                  or not robot.q_min_rad[i] <= client.states[k][0][i] <= robot.q_max_rad[i]]
        assert beyond and beyond[0] == k_trip
        for k in range(n + 1):
            np.testing.assert_array_equal(client.states[k][0], measured[k][0])
        # Stopped: at rest at the end, the joint held at where it tripped (clipped into its limits),
        # and the commands no longer applied after the trip.
        assert np.max(np.abs(client.states[n][1])) < 5e-6
        target = min(max(client.states[k_trip][0][i], robot.q_min_rad[i]), robot.q_max_rad[i])
        assert abs(client.states[n][0][i] - target) < 1e-5
        applied = client.states[k_trip + 2][2]
        assert not np.allclose(applied, client.command(k_trip + 1, client.states[k_trip + 1][0]))
    finally:
        client.close()


FLOOD_FINISH_WITHIN_S = 20.0
"""Wall time from the flood's start by which the run must be over: about 4 s of work (a 0.5 s timeout,
then 2.8 s of wall-clock-paced free-running); the rogue floods for up to 60 s, so a simulator whose
watchdog waits for the flood to pass cannot meet it."""


def test_watchdog_runs_through_a_command_flood(rclpy_context, start_node) -> None:
    """A rogue floods ``/effort_commands`` while every joint falls silent: the timeouts still fire and the
    loop still free-runs to its end.

    The EventsExecutor serves timers in the queue its messages go through, so a watchdog on an executor
    timer waited behind the flood (one CI run: no step for 30 s); the simulator's supervision thread does not.
    """
    n, fault_k = 300, 20
    proc = start_node(sim_argv(n * DT, "-p", "command_timeout:=0.5", "-p", "hold_steps:=5",
                               "-p", "max_uncontrolled_time:=0.5"))
    client = SimClient(rclpy_context, answer=lambda k: JOINT_NAMES if k < fault_k else [])
    try:
        wait_until(lambda: len(client.unique_stamps()) > fault_k, 60.0, f"state {fault_k}", poll=client.spin)
        rogue = start_node([sys.executable, str(BENCH_FLOOD), "rogue", "--topic", EFFORT_COMMANDS_TOPIC,
                            "--max-count", "3000000", "--max-seconds", "60", "--wait-subscribers", "1"], "rogue")
        wait_until(lambda: "rejected unknown_stamp" in proc.output, 30.0, "the flood to reach the simulator",
                   poll=client.spin)
        wait_until(lambda: not proc.alive(), FLOOD_FINISH_WITHIN_S,
                   f"puma_sim to finish under the flood\n{proc.output[-3000:]}", poll=client.spin)
        rogue.stop()
        wait_until(lambda: client.diag.get(SimDiag.FINISHED) == "1", 10.0, "the final /diagnostics", poll=client.spin)
        assert proc.proc.returncode == EXIT_RUN_INVALID, proc.output[-3000:]
        d = client.diag
        assert d[SimDiag.STEPS] == str(n)
        assert all(d[SimDiag.per_joint(SimDiag.TIMEOUTS, j)] == "1" for j in JOINT_NAMES), d
        assert int(d[SimDiag.REJECTED_TOTAL]) >= 1000, d
        assert client.unique_stamps() == [k * DT_NS for k in range(n + 1)]
    finally:
        client.close()


def test_realtime_silent_joint_misses_every_deadline(rclpy_context, start_node) -> None:
    """Realtime, joint 3 never answers: every step is a deadline miss, the run invalid, exit code 3."""
    n = 100
    proc = start_node(sim_argv(n * DT, "-p", "stepping:=realtime", "-p", "command_timeout:=30.0",
                               "-p", "max_uncontrolled_time:=0.5"))
    client = SimClient(rclpy_context, answer=lambda _k: [j for j in JOINT_NAMES if j != "joint3"])
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_RUN_INVALID, proc.output[-3000:]
        d = client.diag
        assert d[SimDiag.STEPPING] == "realtime" and d[SimDiag.STEPS] == str(n)
        assert d[SimDiag.DEADLINE_MISSES] == str(n) and d[SimDiag.per_joint(SimDiag.MISSING, "joint3")] == str(n)
        assert d[SimDiag.LATENCY_SAMPLES] == "0"   # no state was answered by every controlled joint
        assert float(d[SimDiag.per_joint(SimDiag.UNCONTROLLED_S, "joint3")]) == pytest.approx(n * DT, abs=1e-9)
        reasons = d[SimDiag.INVALID_REASONS]
        assert f"controllers missed {n} of {n} deadlines (100.0 % > 1 %)" in reasons
        assert "joint3 was without control for 1.000 s" in reasons
        # Stepped at wall-clock pace: n steps take at least n dt of wall time.
        assert float(d[SimDiag.STEPPING_WALL_S]) >= n * DT - 1e-6
    finally:
        client.close()


def test_realtime_answered_run_reports_latency_and_a_consistent_verdict(rclpy_context, start_node) -> None:
    """Every state answered: latency per state, counters consistent with each other and with the verdict."""
    n = 150
    proc = start_node(sim_argv(n * DT, "-p", "stepping:=realtime", "-p", "max_deadline_miss_ratio:=1.0",
                               "-p", "max_uncontrolled_time:=60.0", "-p", "command_timeout:=30.0"))
    client = SimClient(rclpy_context)
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        d = client.diag
        assert d[SimDiag.STEPS] == str(n) and d[SimDiag.VALID] == "1"
        misses, late = int(d[SimDiag.DEADLINE_MISSES]), int(d[SimDiag.LATE_COMMANDS])
        missing = sum(int(d[SimDiag.per_joint(SimDiag.MISSING, j)]) for j in JOINT_NAMES)
        assert sum(int(d[SimDiag.per_joint(SimDiag.LATE, j)]) for j in JOINT_NAMES) == late
        # A missed step has a late or missing joint; a late or missing joint makes the step a miss.
        assert (misses == 0) == (late + missing == 0) and misses <= late + missing
        assert 0 <= int(d[SimDiag.OVERRUNS]) <= n
        samples = int(d[SimDiag.LATENCY_SAMPLES])
        assert 0 < samples <= n + 1
        p50, p99, pmax = (float(d[k]) for k in (SimDiag.LATENCY_P50_US, SimDiag.LATENCY_P99_US, SimDiag.LATENCY_MAX_US))
        assert 0.0 < p50 <= p99 <= pmax
        assert "latency p50/p99/max" in proc.output
    finally:
        client.close()


def test_realtime_stall_is_counted_as_overruns_and_caught_up(rclpy_context, start_node) -> None:
    """The simulator process is stopped (SIGSTOP) for 1 s mid-run: the steps it owes are overruns, taken at
    once when it resumes, every state still published, and simulated time back on the wall clock.

    Without the catch-up the run would take at least ``n dt + stall`` of wall time.
    """
    import os
    import signal
    import time

    n, stall_s = 200, 1.0
    proc = start_node(sim_argv(n * DT, "-p", "stepping:=realtime", "-p", "max_deadline_miss_ratio:=1.0",
                               "-p", "max_uncontrolled_time:=60.0", "-p", "command_timeout:=30.0"))
    client = SimClient(rclpy_context)
    try:
        wait_until(lambda: len(client.states) >= 50, 60.0, "state 50", poll=client.spin)
        os.kill(proc.proc.pid, signal.SIGSTOP)
        resume_at = time.monotonic() + stall_s
        wait_until(lambda: time.monotonic() >= resume_at, 2 * stall_s, "the stall", poll=client.spin)
        os.kill(proc.proc.pid, signal.SIGCONT)
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        d = client.diag
        assert client.unique_stamps() == [k * DT_NS for k in range(n + 1)]
        assert int(d[SimDiag.OVERRUNS]) >= round(stall_s / DT) - 2
        assert int(d[SimDiag.DEADLINE_MISSES]) >= round(stall_s / DT) - 2   # no answers within a burst
        assert float(d[SimDiag.STEPPING_WALL_S]) < n * DT + 0.5 * stall_s
    finally:
        client.close()


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["-p", "initial_positions:=[0.0, -5.0, 0.3, 0.0, 0.0, 0.0]"], r"initial_positions\[1\]=-5"),
        (["-p", "integrator:=euler"], r"integrator='euler'"),
        (["-p", "stepping:=fast"], r"stepping='fast'"),
        (["-p", "controlled_joints:=['joint1', 'elbow']"], r"controlled_joints="),
        (["-p", "wait_for_subscribers:=['joint_states']"], r"wait_for_subscribers entry 'joint_states'"),
        (["-p", "model_file:=/nonexistent/robot.yaml"], r"model_file='/nonexistent/robot.yaml'"),
        (["-p", "dtt:=0.01"], r"dtt: no such parameter of /puma_sim; did you mean dt\?"),
        (["-p", "max_deadline_miss_ratio:=2.0"], r"max_deadline_miss_ratio"),
    ],
)
def test_bad_startup_config_exits_2(ros_domain, tmp_path, args: list[str], match: str) -> None:
    import re

    from rostest_utils import ros_env

    argv = [str(resolve_executable("puma_sim", "puma_sim")), "--ros-args", *args]
    res = subprocess.run(argv, env=ros_env(ros_domain, tmp_path / "log"), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert re.search(match, res.stderr), res.stderr
