"""gpc_node in its own process: parameter service, lockstep answers, mode switch, holding a joint."""
from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from config_data import TableII
from gpc_bringup.param_client import CALL_ATTEMPTS, call_with_resend
from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, EXIT_CONFIG_ERROR, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
    status_topic,
)
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_joint_state, stamp_to_ns
from gpc_msgs_py.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS
from gpc_msgs_py.status import decode_status
from gpc_msgs_py.trajectory import ReferenceTrajectory
from rostest_utils import wait_until

pytestmark = pytest.mark.ros

INERTIA = 2.0
DT = 1e-3
B = DT * DT / (2 * INERTIA)
NODE = "gpc_joint2"
CALL_TIMEOUT_S = 15.0


def _args(*extra: str, lam: str = "1.0e-8") -> list[str]:
    return [str(resolve_executable("gpc_controller", "gpc_node")), "--ros-args", "-r", f"__node:={NODE}",
            "-p", "joint:=joint2", "-p", f"model.b:=[{B!r}, {B!r}]", "-p", f"lambda:={lam}",
            "-p", "N2:=20", "-p", "Nu:=2", "-p", "u_min:=-50.0", "-p", "u_max:=50.0", "-p", "nr.s:=1.0e-12", *extra]


class _Harness:
    def __init__(self, ctx) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node("gpc_node_test", context=ctx)
        self.exe = SingleThreadedExecutor(context=ctx)
        self.exe.add_node(self.node)
        self.cmds: list[JointState] = []
        self.status: list[JointState] = []
        self.state_pub = self.node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        self.traj_pub = self.node.create_publisher(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, LATCHED_QOS)
        self.node.create_subscription(JointState, EFFORT_COMMANDS_TOPIC, self.cmds.append, COMMAND_QOS)
        self.node.create_subscription(JointState, status_topic("joint2"), self.status.append, STATUS_QOS)
        self.diags: list[DiagnosticStatus] = []
        self.node.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC,
            lambda m: self.diags.extend(st for st in m.status if st.name == "gpc_node: joint2"
                                        and any(kv.key == "node" and kv.value == f"/{NODE}" for kv in st.values)),
            STATUS_QOS)
        self.set_cli = self.node.create_client(SetParameters, f"/{NODE}/set_parameters")
        self.get_cli = self.node.create_client(GetParameters, f"/{NODE}/get_parameters")

    def spin(self) -> None:
        self.exe.spin_once(timeout_sec=0.01)

    def call(self, cli, req):
        wait_until(cli.service_is_ready, 20.0, f"service {cli.srv_name}", self.spin)
        fut = call_with_resend(cli, req, self._spin_until_done, CALL_TIMEOUT_S)  # gpc_param's resend (rclcpp#625)
        assert fut is not None, f"no response from {cli.srv_name} to {CALL_ATTEMPTS} requests in {CALL_TIMEOUT_S:g} s"
        return fut.result()

    def _spin_until_done(self, fut, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while not fut.done() and time.monotonic() < deadline:
            self.spin()

    def set(self, name: str, value: ParameterValue):
        res = self.call(self.set_cli, SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
        return res.results[0]

    def get(self, name: str) -> ParameterValue:
        return self.call(self.get_cli, GetParameters.Request(names=[name])).values[0]

    def publish_hold(self, q: float) -> None:
        traj = ReferenceTrajectory.from_knots(["joint2"], 0, [0.0], [[q]], [[0.0]], [[0.0]])
        self.traj_pub.publish(traj.to_msg())

    def answer(self, stamp_ns: int, q: float) -> float:
        """Publish a state and wait for the command that answers it."""
        self.state_pub.publish(make_joint_state(["joint1", "joint2"], stamp_ns, position=[0.0, q], velocity=[0.0, 0.0]))
        wait_until(lambda: any(stamp_to_ns(c.header.stamp) == stamp_ns for c in self.cmds), 10.0,
                   f"command for stamp {stamp_ns}", self.spin)
        return [c for c in self.cmds if stamp_to_ns(c.header.stamp) == stamp_ns][-1].effort[0]


def _dv(d: float) -> ParameterValue:
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=d)


def test_parameters_validated_through_the_service(rclpy_context, start_node,
                                                  effort_limits_nm: tuple[float, ...]) -> None:
    start_node(_args())
    h = _Harness(rclpy_context)
    bad = h.set("N1", ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=30))
    assert not bad.successful and "N2=20 must be >= N1=30" in bad.reason
    assert h.get("N1").integer_value == 1
    bad = h.set("u_min", _dv(60.0))
    assert not bad.successful and "u_min=60 must be < u_max=50" in bad.reason
    assert h.get("u_min").double_value == -50.0
    bad = h.set("lambda", ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[1.0, 2.0, 3.0]))
    assert not bad.successful and "lambda has 3 values" in bad.reason
    bad = h.set("mode", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="pid"))
    assert not bad.successful and "mode='pid'" in bad.reason
    ok = h.set("N2", ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=30))
    assert ok.successful
    assert h.get("N2").integer_value == 30
    # lambda: one number, or an array of 1 or Nu values (dynamically typed, validated as a whole)
    assert h.get("lambda").double_value == 1e-8  # started with -p lambda:=1.0e-8
    assert h.set("lambda", _dv(0.8)).successful
    assert h.set("lambda", ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0.8, 0.9])).successful
    bad = h.set("lambda", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="big"))
    assert not bad.successful and "lambda='big' must be a list of numbers" in bad.reason
    bad = h.set("lambda", _dv(-1.0))
    assert not bad.successful and "lambda=[-1.0, -1.0] must be finite and > 0" in bad.reason
    assert list(h.get("lambda").double_array_value) == [0.8, 0.9]
    # torque limits beyond joint 2's actuator (robot.limits.effort_max_nm) are rejected
    bad = h.set("u_max", _dv(500.0))
    limit = effort_limits_nm[1]
    assert not bad.successful and f"u_max=500 of /{NODE} exceeds joint2's actuator limit {limit:g} N m" in bad.reason
    assert h.get("u_max").double_value == 50.0
    ro = h.set("joint", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="joint3"))
    assert not ro.successful


SWITCH_TOL_RAD = 2e-14  # achieved 2e-15 rad at the end of the 1.5 s hold; ~10x margin
BUMP_TOL_NM = 5e-9  # achieved 4.3e-10 N m: the N-R to RLS switch is bumpless; ~10x margin


def test_holds_set_point_answers_repeats_and_switches_mode(rclpy_context, start_node) -> None:
    # lambda 1e-9: with the terminal cost the loop of 1e-8 is still settling 650 ms after the start, so
    # the window around the switch at 700 ms would see the approach (7e-7 N m per step), not the switch
    proc = start_node(_args(lam="1.0e-9"))
    h = _Harness(rclpy_context)
    target = 0.05
    h.publish_hold(target)
    wait_until(lambda: h.node.count_subscribers(JOINT_STATES_TOPIC) > 0, 20.0, "controller subscription", h.spin)
    q, v = 0.0, 0.0
    stamp = 0
    modes = []
    for k in range(1500):
        stamp += int(DT * 1e9)
        if k == 0:
            # no answer until the trajectory has arrived: retry the first state until one comes back
            def first() -> bool:
                h.state_pub.publish(make_joint_state(["joint2"], stamp, position=[q]))
                h.spin()
                return bool(h.cmds)
            wait_until(first, 20.0, "first command")
            u = h.cmds[-1].effort[0]
        else:
            u = h.answer(stamp, q)
        if k == 10:  # a repeated stamp gets the very same command
            assert h.answer(stamp, q) == u
        if k == 700:
            assert h.set("mode", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="rls")).successful
        v += u / INERTIA * DT
        q += v * DT
    wait_until(lambda: sum(decode_status(m).covered.steps for m in h.status) >= 1400, 10.0, "status messages",
               h.spin)
    st = [row for m in h.status for row in decode_status(m).each_step]
    modes = [s.mode for s in st]
    assert modes[0] == "nr" and modes[-1] == "rls"
    assert all(s.iterations > 0 for s in st if s.mode == "nr")
    assert abs(q - target) < SWITCH_TOL_RAD, f"joint at {q}, target {target}\n{proc.output[-2000:]}"
    # the switch is bumpless: no torque jump at the switch beyond the ordinary step-to-step change
    us = np.array([s.u for s in st])
    jump = np.abs(np.diff(us[650:750])).max()
    assert jump < BUMP_TOL_NM, f"largest step-to-step torque change around the switch: {jump} N m"


PAPER_YAML = Path(__file__).resolve().parents[1] / "src" / "gpc_bringup" / "config" / "paper.yaml"
HOLD_TOL_RAD = 1e-8  # achieved ~1e-9 rad (the nominal model and u_init hold joint 2); ~10x margin


def test_holds_joint2_against_the_real_simulator(rclpy_context, start_node, tmp_path: Path, table_ii: TableII) -> None:
    """gpc_node (paper.yaml tuning, /gpc/joint2) against the real puma_sim in lockstep; the other joints
    are held by the simulator's brake. The joint stays at its set point and all 1000 steps complete."""
    steps = 1000
    # node-specific entries in a file take precedence over -p, so the changes are a second file
    overlay = tmp_path / "sim_overlay.yaml"
    overlay.write_text(
        "puma_sim:\n  ros__parameters:\n    stepping: lockstep\n    duration: 1.0\n    controlled_joints: [joint2]\n"
        # start once the controller and this test listen; a slow controller start is no timeout
        "    wait_for_subscribers: ['/joint_states:2']\n    command_timeout: 10.0\n")
    sim = start_node([str(resolve_executable("puma_sim", "puma_sim")), "--ros-args", "--params-file", str(PAPER_YAML),
                      "--params-file", str(overlay)])
    ctl = start_node([str(resolve_executable("gpc_controller", "gpc_node")), "--ros-args", "-r", "__ns:=/gpc",
                      "-r", "__node:=joint2", "--params-file", str(PAPER_YAML)])
    h = _Harness(rclpy_context)
    states: list[JointState] = []
    h.node.create_subscription(JointState, JOINT_STATES_TOPIC, states.append, STATE_QOS)
    q_set = table_ii.initial_rad[1]  # joint 2 starts at rest there (paper.yaml initial_positions)
    h.publish_hold(q_set)
    wait_until(lambda: not sim.alive(), 90.0, "simulator to finish its 1000 lockstep steps", h.spin)
    assert sim.proc.returncode == 0, sim.output[-2000:]
    wait_until(lambda: bool(states) and stamp_to_ns(states[-1].header.stamp) >= steps * 1_000_000, 5.0,
               "last state", h.spin)
    by_stamp = {stamp_to_ns(m.header.stamp): m for m in states}
    assert max(by_stamp) == steps * 1_000_000, f"last state stamp {max(by_stamp)} ns\n{sim.output[-2000:]}"
    q2 = np.array([m.position[list(m.name).index("joint2")] for _, m in sorted(by_stamp.items())])
    assert np.abs(q2 - q_set).max() < HOLD_TOL_RAD, f"max deviation {np.abs(q2 - q_set).max()}\n{ctl.output[-2000:]}"
    assert ctl.alive(), ctl.output[-2000:]


@pytest.mark.parametrize("extra, lam, match", [
    (["-p", "u_max:=500.0"], "1.0e-8", rf"u_max=500 of /{NODE} exceeds joint2's actuator limit 186\.4 N m"),
    (["-p", "u_min:=-200.0"], "1.0e-8", rf"u_min=-200 of /{NODE} exceeds joint2's actuator limit -186\.4 N m"),
    ([], "[1.0, 2.0, 3.0]", r"lambda has 3 values; needs 1 or Nu=2"),
    ([], "-1.0", r"lambda=\[-1\.0, -1\.0\] must be finite and > 0"),
])
def test_bad_start_up_configuration_exits_2_with_one_line(start_node, extra: list[str], lam: str, match: str) -> None:
    proc = start_node(_args(*extra, lam=lam))
    wait_until(lambda: not proc.alive(), 30.0, "gpc_node to refuse its configuration")
    assert proc.proc.returncode == EXIT_CONFIG_ERROR, proc.output[-2000:]
    lines = [ln for ln in proc.output.splitlines() if "configuration error" in ln]
    assert len(lines) == 1 and re.search(match, lines[0]), proc.output[-2000:]


def test_params_file_without_a_block_for_the_node_is_refused(start_node) -> None:
    """The launch line of the old docstring matches no block of paper.yaml (it would run on defaults)."""
    proc = start_node([str(resolve_executable("gpc_controller", "gpc_node")), "--ros-args",
                       "-r", "__node:=gpc_joint2", "-p", "joint:=joint2", "--params-file", str(PAPER_YAML)])
    wait_until(lambda: not proc.alive(), 30.0, "gpc_node to refuse the parameter file")
    assert proc.proc.returncode == EXIT_CONFIG_ERROR, proc.output[-2000:]
    assert "parameter file " + str(PAPER_YAML) + " has no block for node /gpc_joint2" in proc.output, proc.output[-2000:]


def test_a_node_in_the_namespace_without_its_joint_block_is_refused(start_node) -> None:
    """/gpc/* applies to any node in /gpc, but only /gpc/jointN names its joint."""
    proc = start_node([str(resolve_executable("gpc_controller", "gpc_node")), "--ros-args", "-r", "__ns:=/gpc",
                       "-r", "__node:=gpc_joint1", "--params-file", str(PAPER_YAML)])
    wait_until(lambda: not proc.alive(), 30.0, "gpc_node to refuse its configuration")
    assert proc.proc.returncode == EXIT_CONFIG_ERROR, proc.output[-2000:]
    lines = [ln for ln in proc.output.splitlines() if "configuration error" in ln]
    assert lines == ["[GPCNode] configuration error: /gpc/gpc_joint1: joint='' must be one of "
                     "['joint1', 'joint2', 'joint3', 'joint4', 'joint5', 'joint6']"], proc.output[-2000:]


def test_without_a_reference_the_node_reports_error_every_second(rclpy_context, start_node) -> None:
    proc = start_node(_args())
    h = _Harness(rclpy_context)
    wait_until(lambda: len(h.diags) >= 2, 20.0, "two diagnostics", h.spin)
    assert all(d.level == DiagnosticStatus.ERROR and "no reference trajectory received" in d.message
               for d in h.diags), [(d.level, d.message) for d in h.diags]
    # a trajectory that lacks the node's joint is rejected, and the reason is reported
    h.traj_pub.publish(ReferenceTrajectory.from_knots(["joint1"], 0, [0.0], [[0.0]], [[0.0]], [[0.0]]).to_msg())
    n = len(h.diags)
    wait_until(lambda: len(h.diags) > n and "joint 'joint2' is not in the trajectory" in h.diags[-1].message,
               20.0, "diagnostics naming the rejected trajectory", h.spin)
    assert h.diags[-1].level == DiagnosticStatus.ERROR
    h.state_pub.publish(make_joint_state(["joint2"], 1_000_000, position=[0.0]))
    h.publish_hold(0.0)
    wait_until(lambda: h.diags[-1].level == DiagnosticStatus.WARN, 20.0, "diagnostics once the reference is there",
               h.spin)  # WARN: the rejected trajectory is counted
    assert "no reference trajectory received on /reference_trajectory; joint not controlled" in proc.output
    assert ("rejected the trajectory on /reference_trajectory: joint 'joint2' is not in the trajectory "
            "(joints=['joint1']): joint states are not answered") in proc.output


def test_a_node_without_a_trajectory_subscribes_again_and_then_takes_one(rclpy_context, start_node) -> None:
    """No trajectory message within RESUBSCRIBE_AFTER_S: a new reader (the latched history is sent to each
    new reader); the trajectory published after that reaches the node through it."""
    from gpc_controller.gpc_node import RESUBSCRIBE_AFTER_S

    proc = start_node(_args())
    h = _Harness(rclpy_context)
    t0 = time.monotonic()
    again = f"subscribing to {REFERENCE_TRAJECTORY_TOPIC} again"
    wait_until(lambda: proc.output.count(again) >= 2, 4 * RESUBSCRIBE_AFTER_S + 20.0, "two re-subscriptions", h.spin)
    assert time.monotonic() - t0 >= 2 * RESUBSCRIBE_AFTER_S - 1.0
    assert re.search(r"no reference trajectory [\d.]+ s after start \(1 publisher\(s\) matched\): " + again,
                     proc.output), proc.output
    h.publish_hold(0.0)
    stamp = 1_000_000

    def answered() -> bool:
        h.state_pub.publish(make_joint_state(["joint2"], stamp, position=[0.0]))
        h.spin()
        return any(stamp_to_ns(c.header.stamp) == stamp for c in h.cmds)

    wait_until(answered, 20.0, "a command once the trajectory is there")
    n = proc.output.count(again)
    watch_until = time.monotonic() + RESUBSCRIBE_AFTER_S + 1.5  # with a trajectory, no more re-subscriptions
    while time.monotonic() < watch_until:
        h.spin()
    assert proc.output.count(again) == n
