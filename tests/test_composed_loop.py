"""The simulator's in-loop mode (the composed layout): controllers stepped in its own loop thread.

The simulator node is built in this process with ``in_loop=True``; stand-in controllers (plain objects
with ``joint`` and ``answer``) hold the arm with its gravity torque. The loop runs on a thread while the
test spins a listener on the main thread, as ``gpc_bringup.composed`` does.
"""
from __future__ import annotations

import threading
import time
from typing import Sequence

import numpy as np
import pytest

from gpc_msgs_py.contract import EFFORT_COMMANDS_TOPIC, JOINT_NAMES

pytestmark = pytest.mark.ros

DT_S = 1e-3


class HoldGravity:
    """Answers every state with the joint's gravity torque at the initial pose; can be told to fail."""

    def __init__(self, joint: str, tau_nm: float, fail_after: int | None = None) -> None:
        self.joint = joint
        self.tau_nm = tau_nm
        self.fail_after = fail_after
        self.calls = 0
        self.stamps: list[int] = []

    def answer(self, stamp_ns: int, names: Sequence[str], position_rad: Sequence[float],
               velocity_rad_s: Sequence[float], effort_nm: Sequence[float]) -> float | None:
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("controller fault")
        self.stamps.append(stamp_ns)
        return self.tau_nm


def run_in_loop(ctx, sim, listener, timeout_s: float = 60.0) -> None:
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor(context=ctx)
    executor.add_node(sim)
    executor.add_node(listener)
    errors: list[BaseException] = []

    def loop() -> None:
        try:
            sim.run_loop()
        except BaseException as exc:  # re-raised by the test thread
            errors.append(exc)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    deadline = time.monotonic() + timeout_s
    while thread.is_alive() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    for _ in range(20):  # what is still queued for the listener
        executor.spin_once(timeout_sec=0.02)
    assert not thread.is_alive(), f"the loop did not finish within {timeout_s} s"
    assert not errors, errors
    executor.shutdown()


@pytest.fixture
def gravity_nm() -> np.ndarray:
    from puma_sim.setup_from_parameters import simulator_from_parameters

    sim = simulator_from_parameters({})
    return np.asarray(sim.dynamics.gravity_torque(sim.q_rad), dtype=float)


def make_sim(ctx, duration_s: float, **params):
    from rclpy.parameter import Parameter

    from puma_sim.sim_node import PumaSimNode

    overrides = [Parameter("duration", value=duration_s), Parameter("start_settle", value=0.0),
                 *(Parameter(k, value=v) for k, v in params.items())]
    return PumaSimNode(context=ctx, in_loop=True, parameter_overrides=overrides)


def make_listener(ctx, got: list[tuple[int, tuple[str, ...]]]):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from gpc_msgs_py.qos import COMMAND_QOS

    node = Node("listener", context=ctx)
    node.create_subscription(JointState, EFFORT_COMMANDS_TOPIC,
                             lambda m: got.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, tuple(m.name))),
                             COMMAND_QOS)
    return node


def test_in_loop_lockstep_answers_every_state_with_one_command_message(rclpy_context, gravity_nm) -> None:
    n = 50
    got: list[tuple[int, tuple[str, ...]]] = []
    listener = make_listener(rclpy_context, got)
    sim = make_sim(rclpy_context, n * DT_S, wait_for_subscribers=[f"{EFFORT_COMMANDS_TOPIC}:1"])
    controllers = [HoldGravity(j, float(gravity_nm[i])) for i, j in enumerate(JOINT_NAMES)]
    sim.attach_in_loop(controllers)
    q0_rad = sim.sim.q_rad.copy()
    run_in_loop(rclpy_context, sim, listener)
    assert sim.done and sim.exit_code == 0
    assert sim.stepper.step_index == n
    want = [round(k * DT_S * 1e9) for k in range(n + 1)]
    for c in controllers:
        assert c.stamps[:n] == want[:n]
    # one message per answered state, naming the six joints
    assert [s for s, _names in got][:n] == want[:n]
    assert all(names == tuple(JOINT_NAMES) for _s, names in got)
    # held by gravity compensation: the arm stays put
    assert np.max(np.abs(sim.sim.q_rad - q0_rad)) < 1e-6
    assert sim.stepper.deadline_misses == 0 and sim.rejections.total == 0


def test_a_faulty_in_loop_controller_is_counted_and_the_loop_goes_on(rclpy_context, gravity_nm) -> None:
    n = 300
    got: list[tuple[int, tuple[str, ...]]] = []
    listener = make_listener(rclpy_context, got)
    sim = make_sim(rclpy_context, n * DT_S, command_timeout=0.05, hold_steps=5, max_uncontrolled_time=10.0)
    controllers = [HoldGravity(j, float(gravity_nm[i]), fail_after=20 if j == "joint3" else None)
                   for i, j in enumerate(JOINT_NAMES)]
    sim.attach_in_loop(controllers)
    run_in_loop(rclpy_context, sim, listener)
    assert sim.done and sim.stepper.step_index == n
    assert sim.rejections.counts.get("controller_error", 0) > 0
    assert sim.stepper.counts()["timeouts"]["joint3"] == 1
    assert "joint3" in sim.stepper.timed_out
    # the others answered every state
    for c in controllers:
        if c.joint != "joint3":
            assert len(c.stamps) >= n


def test_attach_needs_in_loop_and_distinct_joints(rclpy_context) -> None:
    from rclpy.parameter import Parameter

    from puma_sim.sim_node import PumaSimNode

    plain = PumaSimNode(context=rclpy_context, parameter_overrides=[Parameter("duration", value=0.01)])
    with pytest.raises(RuntimeError, match="in_loop=True"):
        plain.attach_in_loop([HoldGravity("joint1", 0.0)])
    plain.destroy_node()
    sim = make_sim(rclpy_context, 0.01)
    with pytest.raises(ValueError, match=r"must be distinct joints"):
        sim.attach_in_loop([HoldGravity("joint1", 0.0), HoldGravity("joint1", 0.0)])
    with pytest.raises(ValueError, match=r"must be distinct joints"):
        sim.attach_in_loop([HoldGravity("elbow", 0.0)])
    sim.destroy_node()


def _fifo_allowed() -> bool:
    """Whether this process may put a thread under SCHED_FIFO (probed on a throwaway thread)."""
    import os

    allowed: list[bool] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            allowed.append(True)
        except OSError:
            allowed.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return allowed[0]


class RecordPolicy(HoldGravity):
    """Also records the scheduling policy of the thread that calls it (the loop's)."""

    def __init__(self, joint: str, tau_nm: float) -> None:
        super().__init__(joint, tau_nm)
        self.policies: set[int] = set()

    def answer(self, stamp_ns: int, names: Sequence[str], position_rad: Sequence[float],
               velocity_rad_s: Sequence[float], effort_nm: Sequence[float]) -> float | None:
        import os

        self.policies.add(os.sched_getscheduler(0))
        return super().answer(stamp_ns, names, position_rad, velocity_rad_s, effort_nm)


@pytest.mark.parametrize("priority", [0, 50])
def test_the_realtime_loop_thread_runs_under_sched_fifo_at_thread_priority(rclpy_context, gravity_nm,
                                                                            priority: int) -> None:
    import os

    got: list[tuple[int, tuple[str, ...]]] = []
    listener = make_listener(rclpy_context, got)
    sim = make_sim(rclpy_context, 200 * DT_S, stepping="realtime", thread_priority=priority,
                   max_deadline_miss_ratio=1.0)
    controllers = [RecordPolicy(j, float(gravity_nm[i])) for i, j in enumerate(JOINT_NAMES)]
    sim.attach_in_loop(controllers)
    run_in_loop(rclpy_context, sim, listener)
    assert sim.done
    fifo = priority > 0 and _fifo_allowed()
    assert controllers[0].policies == {os.SCHED_FIFO if fifo else os.SCHED_OTHER}
    # the caller's own thread keeps its policy
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
