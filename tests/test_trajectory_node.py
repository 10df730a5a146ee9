"""trajectory_publisher as its own process: latched delivery to a late subscriber, continuous replan, stream."""
from __future__ import annotations

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from config_data import TableII
from gpc_msgs_py.contract import CLOCK_TOPIC, REFERENCE_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import ns_to_stamp, stamp_to_ns
from gpc_msgs_py.qos import CLOCK_QOS, LATCHED_QOS, STATE_QOS
from gpc_msgs_py.trajectory import ReferenceTrajectory
from rostest_utils import wait_until

pytestmark = pytest.mark.ros

NEW_GOAL = [0.05, -0.05, 0.40, -0.30, 0.10, 0.20]


def _double_array(name: str, values: list[float]) -> ParameterMsg:
    return ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=values))


def _double(name: str, value: float) -> ParameterMsg:
    return ParameterMsg(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))


def test_late_subscriber_gets_latched_trajectory_and_replan_is_continuous(rclpy_context, start_node,
                                                                          table_ii: TableII) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    exe = resolve_executable("trajectory_publisher", "trajectory_publisher")
    proc = start_node([str(exe), "--ros-args", "-p", "move_time:=3.0", "-p", "start_time:=0.5"])

    node = rclpy.create_node("trajectory_test", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731
    try:
        clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        wait_until(lambda: node.count_publishers(REFERENCE_TRAJECTORY_TOPIC) > 0 or not proc.alive(), 30.0,
                   "the trajectory publisher to appear", spin)
        assert proc.alive(), proc.output
        # Give the node time to have published before we subscribe: we must be a LATE joiner.
        wait_until(lambda: "published reference #1" in proc.output, 30.0, "the first publish", spin)

        received: list[JointTrajectory] = []
        node.create_subscription(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, received.append, LATCHED_QOS)
        wait_until(lambda: len(received) >= 1, 20.0, "the latched trajectory", spin)
        first = ReferenceTrajectory.from_msg(received[0])
        assert first.start_time_ns == 500_000_000 and first.end_time_ns == 3_500_000_000
        np.testing.assert_allclose(first.state_at_ns(0)[0], table_ii.initial_rad)

        # Sim time 1.7 s: mid-move, so velocity and acceleration are non-zero at the switch.
        t_switch_ns = 1_700_000_000
        wait_until(lambda: clock_pub.get_subscription_count() > 0, 20.0, "the node's /clock subscription", spin)
        sent = {"n": 0}

        def tick() -> None:
            clock_pub.publish(Clock(clock=ns_to_stamp(t_switch_ns)))
            sent["n"] += 1
            spin()

        wait_until(lambda: sent["n"] >= 20, 10.0, "clock ticks", tick)

        client = node.create_client(SetParameters, "/trajectory_publisher/set_parameters")
        wait_until(client.service_is_ready, 20.0, "the set_parameters service", spin)

        def call(params: list[ParameterMsg]):
            future = client.call_async(SetParameters.Request(parameters=params))
            wait_until(future.done, 20.0, "set_parameters", tick)
            return future.result().results

        bad = call([_double_array("goal_positions", [0.1, 0.2])])
        assert not bad[0].successful and "goal_positions has 2 values but joints has 6" in bad[0].reason
        too_far = call([_double_array("goal_positions", [0.1, 3.0, 0.5, 0.0, 0.0, 0.0])])
        assert not too_far[0].successful and "joint2" in too_far[0].reason and "limit" in too_far[0].reason

        ok = call([_double_array("goal_positions", NEW_GOAL)])
        assert ok[0].successful, ok[0].reason
        wait_until(lambda: len(received) >= 2, 20.0, "the replanned trajectory", tick)
        assert len(received) == 2, "a rejected parameter must not publish"
        new = ReferenceTrajectory.from_msg(received[1])
        assert new.start_time_ns == t_switch_ns, new
        assert new.end_time_ns == t_switch_ns + 3_000_000_000
        old_state, new_state = first.state_at_ns(t_switch_ns), new.state_at_ns(t_switch_ns)
        assert np.max(np.abs(old_state[1])) > 0.01 and np.max(np.abs(old_state[2])) > 0.01
        for label, x_old, x_new in zip(("position", "velocity", "acceleration"), old_state, new_state):
            np.testing.assert_allclose(x_new, x_old, atol=1e-12, rtol=0, err_msg=label)
        np.testing.assert_allclose(new.state_at_ns(new.end_time_ns)[0], NEW_GOAL, atol=1e-12)

        # Streamed reference: advancing sim time drives the stream timer.
        states: list[JointState] = []
        node.create_subscription(JointState, REFERENCE_STATES_TOPIC, states.append, STATE_QOS)
        for bad in (-1.0, float("nan"), float("inf")):
            assert not call([_double("stream_rate", bad)])[0].successful, f"stream_rate={bad} was accepted"
        assert call([_double("stream_rate", 100.0)])[0].successful
        clock = {"t": t_switch_ns}

        def advance() -> None:
            clock["t"] += 5_000_000
            clock_pub.publish(Clock(clock=ns_to_stamp(clock["t"])))
            spin()

        wait_until(lambda: len(states) >= 5, 30.0, "streamed reference states", advance)
        for msg in states:
            t_ns = stamp_to_ns(msg.header.stamp)
            p, v, a = new.state_at_ns(t_ns)
            np.testing.assert_allclose(msg.position, p, atol=1e-12)
            np.testing.assert_allclose(msg.velocity, v, atol=1e-12)
            np.testing.assert_allclose(msg.effort, a, atol=1e-12)
        assert proc.alive(), proc.output
    finally:
        executor.shutdown()
        node.destroy_node()


def test_invalid_startup_configuration_exits_with_code_2(start_node) -> None:
    exe = resolve_executable("trajectory_publisher", "trajectory_publisher")
    proc = start_node([str(exe), "--ros-args", "-p", "profile:=zigzag"])
    proc.proc.wait(30)
    assert proc.proc.returncode == 2, proc.output
    assert "profile='zigzag' must be one of" in proc.output


@pytest.mark.parametrize(("override", "message"), [
    ("move_tme:=3.0", "move_tme: no such parameter of /trajectory_publisher; did you mean move_time?"),
    ("sinusoid.phasee:=1.0", "sinusoid.phasee: no such parameter of /trajectory_publisher; did you mean sinusoid.phase?"),
])
def test_undeclared_override_is_refused_in_one_line(start_node, override: str, message: str) -> None:
    exe = resolve_executable("trajectory_publisher", "trajectory_publisher")
    proc = start_node([str(exe), "--ros-args", "-p", override])
    proc.proc.wait(30)
    assert proc.proc.returncode == 2, proc.output
    lines = [ln for ln in proc.output.splitlines() if "configuration error" in ln]
    assert len(lines) == 1 and lines[0].endswith(message), proc.output
    assert "Traceback" not in proc.output


def test_parameter_table_is_what_the_node_declares(rclpy_context) -> None:
    from trajectory_publisher.parameters import PARAMETERS, PLAN_PARAMETERS
    from trajectory_publisher.profiles import PlanRequest, plan_request_from_parameters
    from trajectory_publisher.publisher_node import TrajectoryPublisherNode

    node = TrajectoryPublisherNode(context=rclpy_context)
    try:
        declared = set(node.list_parameters([], 0).names) - {"use_sim_time", "start_type_description_service"}
        assert declared == set(PARAMETERS)
        for name, spec in PARAMETERS.items():
            assert node.get_parameter(name).value == spec.default, name
    finally:
        node.destroy_node()
    assert set(PLAN_PARAMETERS) <= set(PARAMETERS)
    request = plan_request_from_parameters({})
    assert isinstance(request, PlanRequest)
    assert request.move_time_s == PARAMETERS["move_time"].default
    assert list(request.goal_positions) == PARAMETERS["goal_positions"].default
