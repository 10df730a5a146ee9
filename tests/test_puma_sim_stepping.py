"""Stepping core (no ROS): lockstep answers, realtime late/missing counts, timeout hold/brake, re-adoption.

Plus the node's parameter validation, with the node composed in this process.
"""
from __future__ import annotations

import numpy as np

from gpc_msgs_py.contract import TABLE_II_INITIAL_RAD
import pytest

from gpc_msgs_py.contract import JOINT_NAMES
from puma_sim.dynamics import ArmDynamics, ArmSimulator
from puma_sim.robot import load_robot
from puma_sim.stepping import SimStepper

Q0 = np.array(TABLE_II_INITIAL_RAD)


@pytest.fixture(scope="module")
def dyn() -> ArmDynamics:
    return ArmDynamics(load_robot())


def make(dyn: ArmDynamics, **kw) -> SimStepper:
    sim = ArmSimulator(dyn, dt_s=1e-3, q0_rad=Q0)
    return SimStepper(sim, joint_names=JOINT_NAMES, controlled=kw.pop("controlled", JOINT_NAMES), total_steps=kw.pop("total_steps", 0), **kw)


def test_lockstep_waits_for_every_controlled_joint(dyn: ArmDynamics) -> None:
    st = make(dyn)
    st.begin(0.0)
    g = dyn.gravity_torque(Q0)
    assert st.offer(JOINT_NAMES[:3], g[:3], 0, 0.0).kind is None and not st.ready()
    assert st.offer(JOINT_NAMES[3:], g[3:], 0, 0.0).kind is None and st.ready()
    st.advance(0.001)
    assert st.step_index == 1 and not st.ready()
    assert st.offer(JOINT_NAMES, g, 0, 0.0).kind == "stale_stamp"
    assert st.offer(JOINT_NAMES, g, 5_000_000, 0.0).kind == "unknown_stamp"
    assert st.offer(JOINT_NAMES, g, 1_000_000, 0.0).kind is None and st.ready()


def test_timeout_hold_then_brake_bounds_motion(dyn: ArmDynamics) -> None:
    st = make(dyn, command_timeout_s=0.5, hold_steps=10, total_steps=3000)
    st.begin(0.0)
    others = [j for j in JOINT_NAMES if j != "joint2"]
    now = 0.0
    # A fault after a few normal steps with the held command far from gravity: joint 2 starts falling.
    for _ in range(5):
        last_cmd = dyn.gravity_torque(st.sim.q_rad) + np.array([0, -20.0, 0, 0, 0, 0])
        st.offer(JOINT_NAMES, last_cmd, st.pending_stamp_ns, now)
        st.advance(now)
    q_fault = st.sim.q_rad[1]
    g = dyn.gravity_torque(st.sim.q_rad)
    st.offer(others, [g[JOINT_NAMES.index(j)] for j in others], st.pending_stamp_ns, now)
    assert st.check_timeouts(now + 0.4) == []
    events = st.check_timeouts(now + 0.6)
    assert [(e.joint, e.started, e.step) for e in events] == [("joint2", True, 5)]
    assert st.ready()  # joint 2 no longer waited for
    qs = []
    for k in range(2000):
        g = dyn.gravity_torque(st.sim.q_rad)
        st.offer(others, [g[JOINT_NAMES.index(j)] for j in others], st.pending_stamp_ns, now)
        assert st.ready()
        tau = st.advance(now)
        if k < 10:
            assert tau[1] == last_cmd[1]  # the last command is held first
        qs.append(st.sim.q_rad[1])
    qs = np.array(qs)
    assert np.max(np.abs(qs - q_fault)) < 0.01 and abs(qs[-1] - q_fault) < 1e-3
    assert st.counts()["timeouts"]["joint2"] == 1
    # Without the brake the same fault runs away.
    free = ArmSimulator(dyn, dt_s=1e-3, q0_rad=Q0)
    for _ in range(500):
        free.step(dyn.gravity_torque(free.q_rad) + np.array([0, -20.0, 0, 0, 0, 0]))
    assert abs(free.q_rad[1] - Q0[1]) > 0.1
    # A command for the pending state re-adopts the joint.
    g = dyn.gravity_torque(st.sim.q_rad)
    res = st.offer(JOINT_NAMES, g, st.pending_stamp_ns, now)
    assert res.kind is None and [(e.joint, e.started) for e in res.events] == [("joint2", False)]
    assert st.timed_out == [] and st.ready()


def test_readopt_with_recent_stamp(dyn: ArmDynamics) -> None:
    st = make(dyn, command_timeout_s=0.1, hold_steps=0)
    st.begin(0.0)
    assert st.check_timeouts(1.0) == [] and st.timed_out == []  # never answered: still starting
    assert st.offer(list(JOINT_NAMES), [0.0] * 6, 0, 1.0).kind is None
    st.advance(1.0)
    st.check_timeouts(2.0)
    assert st.timed_out == list(JOINT_NAMES)
    for _ in range(60):
        st.advance(1.0)
    res = st.offer(["joint4"], [0.0], st.pending_stamp_ns - 2_000_000, 1.0)
    assert res.kind is None and [e.joint for e in res.events] == ["joint4"]
    assert not st.ready()  # joint 4 is waited for again, from the pending state on
    assert st.offer(["joint4"], [7.0], st.pending_stamp_ns, 1.0).kind is None
    assert st.torque()[3] == 7.0


def test_readopt_after_a_long_lag_waits_without_applying_the_stale_command(dyn: ArmDynamics) -> None:
    """A controller that fell far behind (or was restarted) answers a state long past but after the fault."""
    st = make(dyn, command_timeout_s=0.1, hold_steps=0)
    st.begin(0.0)
    st.offer(list(JOINT_NAMES), [0.0] * 6, 0, 0.0)
    st.advance(0.0)
    fault_stamp_ns = st.pending_stamp_ns
    st.check_timeouts(1.0)
    assert st.timed_out == list(JOINT_NAMES)
    for _ in range(60):
        st.advance(1.0)
    braking_nm = st.torque()[4]
    assert st.offer(["joint5"], [0.0], 0, 1.0).kind == "stale_stamp"  # answers a state before the fault
    res = st.offer(["joint5"], [55.0], fault_stamp_ns + 5_000_000, 1.0)  # 55 states behind
    assert res.kind is None and [e.joint for e in res.events] == ["joint5"]
    assert st.active == ["joint5"] and not st.ready() and st.steps_due(1.5) == 0
    np.testing.assert_allclose(st.torque()[4], braking_nm)  # the stale 55 N m is not applied
    assert st.offer(["joint5"], [3.0], st.pending_stamp_ns, 1.0).kind is None and st.ready()
    assert st.torque()[4] == 3.0


def test_a_timeout_with_the_others_answered_is_one_lockstep_step_not_a_free_run(dyn: ArmDynamics) -> None:
    """The joints still controlled must be waited for after the step; free-run is for none left."""
    st = make(dyn, command_timeout_s=0.5)
    st.begin(0.0)
    g = dyn.gravity_torque(Q0)
    st.offer(JOINT_NAMES, g, 0, 0.0)
    st.advance(0.0)
    st.offer(JOINT_NAMES[:5], g[:5], st.pending_stamp_ns, 0.0)  # joint6 goes silent
    assert st.steps_due(0.4) == 0
    st.check_timeouts(0.6)
    assert st.timed_out == ["joint6"] and st.ready()
    assert st.steps_due(0.6) == 1 and st.steps_due(5.0) == 1  # however long it has been
    st.advance(0.6)
    assert not st.ready() and st.steps_due(5.0) == 0  # joints 1-5 are waited for again


@pytest.mark.parametrize("elapsed_s, due", [(0.0, 0), (0.0005, 0), (0.001, 1), (0.0999, 99), (0.25, 250)])
def test_every_joint_timed_out_runs_at_wall_clock_pace(dyn: ArmDynamics, elapsed_s: float, due: int) -> None:
    st = make(dyn, command_timeout_s=0.5)
    st.begin(0.0)
    st.offer(JOINT_NAMES, dyn.gravity_torque(Q0), 0, 0.0)
    st.advance(0.0)
    st.check_timeouts(1.0)
    assert st.active == []
    assert st.steps_due(1.0) == 0  # free-running starts now
    assert st.steps_due(1.0 + elapsed_s) == due
    for _ in range(due):
        st.advance(1.0 + elapsed_s)
    assert st.steps_due(1.0 + elapsed_s) == 0


def test_steps_due_is_zero_in_realtime_and_before_the_start(dyn: ArmDynamics) -> None:
    assert make(dyn).steps_due(10.0) == 0
    st = make(dyn, lockstep=False)
    st.begin(0.0)
    assert st.steps_due(10.0) == 0


def test_realtime_counts_late_and_missing(dyn: ArmDynamics) -> None:
    st = make(dyn, lockstep=False, controlled=["joint1", "joint2"], command_timeout_s=10.0)
    st.begin(0.0)
    st.offer(["joint1"], [0.0], 0, 0.0)
    st.advance(0.001)                       # joint1 on time, joint2 missing
    st.advance(0.002)                       # joint1 late (answers state 0, leaving state 1)
    st.offer(["joint1", "joint2"], [1.0, 2.0], 2_000_000, 0.002)
    st.advance(0.003)
    c = st.counts()
    assert (c["late"]["joint1"], c["missing"]["joint2"], c["late"]["joint2"]) == (1, 2, 0)
    assert st.offer(["joint1"], [0.0], 1_000_000, 0.003).kind == "stale_stamp"
    assert st.offer(["joint1"], [0.0], 9_000_000, 0.003).kind == "unknown_stamp"
    np.testing.assert_array_equal(st.sim.last_tau_applied_nm[:2], [1.0, 2.0])
    # Uncontrolled joints with no command are held by the brake at their initial position.
    assert abs(st.sim.q_rad[3] - Q0[3]) < 1e-4


@pytest.mark.ros
def test_node_parameter_validation(rclpy_context) -> None:
    from rclpy.parameter import Parameter

    from puma_sim.sim_node import PumaSimNode

    node = PumaSimNode(context=rclpy_context, parameter_overrides=[Parameter("duration", value=0.1)])
    try:
        assert node.stepper.total_steps == 100
        bad = node.set_parameters([Parameter("hold_steps", value=-3)])[0]
        assert not bad.successful
        assert node.get_parameter("hold_steps").value == 20
        assert not node.set_parameters([Parameter("dt", value=0.002)])[0].successful  # read-only
        good = node.set_parameters([Parameter("command_timeout", value=1.5)])[0]
        assert good.successful and node.stepper.command_timeout_s == 1.5
    finally:
        node.destroy_node()
