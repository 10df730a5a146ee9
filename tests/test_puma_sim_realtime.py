"""Realtime stepping, latency, the safety layer, saturation and the run verdict, in the ROS-free core.

Wall time is injected (a fake clock: plain numbers), so deadlines, overruns and the catch-up are
checked exactly.
"""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from config_data import load_effort_limits_nm, load_table_ii
from gpc_msgs_py.contract import JOINT_NAMES, SimDiag
from puma_sim.dynamics import ArmDynamics, ArmSimulator
from puma_sim.robot import load_robot
from puma_sim.run_health import LatencyHistogram, RunLimits, judge_run
from puma_sim.safety import BRAKE_NATURAL_FREQUENCY_RAD_S, SafetyLayer, SafetyTrip
from puma_sim.stepping import SimStepper

Q0 = np.array(load_table_ii().initial_rad)
TAU_MAX = np.array(load_effort_limits_nm())
DT = 1e-3
T0 = 100.0


@pytest.fixture(scope="module")
def dyn() -> ArmDynamics:
    return ArmDynamics(load_robot())


def make(dyn: ArmDynamics, q0: np.ndarray = Q0, **kw) -> SimStepper:
    sim = ArmSimulator(dyn, dt_s=DT, q0_rad=q0)
    return SimStepper(sim, joint_names=JOINT_NAMES, controlled=kw.pop("controlled", JOINT_NAMES),
                      total_steps=kw.pop("total_steps", 0), lockstep=kw.pop("lockstep", False),
                      command_timeout_s=kw.pop("command_timeout_s", 60.0), **kw)


def answer(st: SimStepper, now_s: float, joints=JOINT_NAMES, stamp_ns: int | None = None) -> None:
    g = st.sim.dynamics.gravity_torque(st.sim.q_rad)
    res = st.offer(list(joints), [g[JOINT_NAMES.index(j)] for j in joints],
                   st.pending_stamp_ns if stamp_ns is None else stamp_ns, now_s)
    assert res.kind is None, res.detail


def start(st: SimStepper) -> None:
    st.begin(T0)
    st.state_published(T0)


def step(st: SimStepper, now_s: float) -> None:
    st.advance(now_s)
    st.state_published(now_s)


# ---------------------------------------------------------------------------------------------- realtime
@pytest.mark.parametrize(("elapsed_steps", "due"), [(0.0, 0), (0.5, 0), (1.0, 1), (1.999, 1), (3.5, 3), (12.0, 10)])
def test_realtime_steps_are_due_at_their_deadlines_and_never_beyond_the_run(dyn, elapsed_steps, due) -> None:
    st = make(dyn, total_steps=10)
    assert st.realtime_steps_due(T0 + 5.0) == 0  # not started
    start(st)
    assert st.realtime_steps_due(T0 + elapsed_steps * DT) == due


def test_realtime_steps_due_is_zero_in_lockstep(dyn) -> None:
    st = make(dyn, lockstep=True)
    start(st)
    assert st.realtime_steps_due(T0 + 1.0) == 0


def test_on_time_answers_are_no_misses_and_give_the_latency(dyn) -> None:
    st = make(dyn, total_steps=5)
    start(st)
    for k in range(5):
        answer(st, T0 + k * DT + 200e-6)
        assert st.realtime_steps_due(T0 + (k + 1) * DT) == 1
        step(st, T0 + (k + 1) * DT)
    assert (st.deadline_misses, st.overruns, st.late_commands) == (0, 0, 0)
    assert st.latency.count == 5
    for p in (50, 99):
        assert 200.0 <= st.latency.percentile(p) <= 200.0 * 2 ** (1 / 32)
    assert st.latency.max_us == pytest.approx(200.0, abs=1e-6)
    assert st.verdict().valid and st.stepping_wall_s == pytest.approx(5 * DT)


def test_an_overrun_is_counted_and_the_loop_catches_up(dyn) -> None:
    """A stall of 4.5 dt: one step executed more than dt late, then the owed steps at once, on the deadline grid."""
    st = make(dyn, total_steps=20)
    start(st)
    answer(st, T0 + 100e-6)
    step(st, T0 + DT)                           # step 0 on time
    answer(st, T0 + DT + 100e-6)
    now = T0 + 5.5 * DT                         # steps 1..4 are due; step 1 is 3.5 dt late
    due = st.realtime_steps_due(now)
    assert due == 4
    for _ in range(due):
        st.advance(now)
    # Lateness of steps 1..4: 3.5, 2.5, 1.5, 0.5 dt -> three overruns; steps 2..4 ran without answers.
    # Step 1 had its answer but ran 3.5 dt late: a miss too (the loop missed the rate).
    assert st.overruns == 3
    assert st.deadline_misses == 4
    assert st.counts()["late"] == {j: 3 for j in JOINT_NAMES}
    assert st.late_commands == 18
    assert st.step_index == 5 and st.realtime_steps_due(now) == 0
    # Simulated time tracks wall time again: the next step is due at its own deadline, not 4.5 dt later.
    assert st.realtime_steps_due(T0 + 6.0 * DT - 1e-7) == 0
    assert st.realtime_steps_due(T0 + 6.0 * DT) == 1


def test_late_and_missing_commands_are_deadline_misses(dyn) -> None:
    st = make(dyn, total_steps=100, controlled=["joint1", "joint2"],
              limits=RunLimits(max_deadline_miss_ratio=0.02, max_uncontrolled_s=1.0))
    start(st)
    answer(st, T0, joints=["joint1"])
    step(st, T0 + DT)                           # joint2 missing: miss
    answer(st, T0 + DT, joints=["joint1", "joint2"])
    step(st, T0 + 2 * DT)                       # complete
    step(st, T0 + 3 * DT)                       # both late (answer state 1, leaving 2): miss
    assert st.deadline_misses == 2
    c = st.counts()
    assert (c["missing"]["joint2"], c["late"]["joint1"], c["late"]["joint2"]) == (1, 1, 1)
    assert st.verdict().valid                   # 2 misses are not more than 2 % of the 100 planned steps
    answer(st, T0 + 3 * DT, joints=["joint1"])
    step(st, T0 + 4 * DT)                       # joint2 late: the third miss
    v = st.verdict()
    assert not v.valid and v.reasons == ("controllers missed 3 of 4 deadlines (75.0 % > 2 %)",)


def test_latency_waits_for_the_last_active_joint_and_takes_a_late_answer(dyn) -> None:
    st = make(dyn)
    start(st)
    answer(st, T0 + 50e-6, joints=JOINT_NAMES[:3])
    assert st.latency.count == 0
    step(st, T0 + DT)                           # state 0 left incomplete
    answer(st, T0 + 1.3e-3, joints=JOINT_NAMES[3:], stamp_ns=0)   # the rest of state 0's answers, late
    assert st.latency.count == 1 and st.latency.max_us == pytest.approx(1300.0, abs=1e-6)
    answer(st, T0 + 1.4e-3, joints=JOINT_NAMES[3:], stamp_ns=0)   # a repeat is not a second sample
    assert st.latency.count == 1


def test_uncontrolled_time_counts_missing_and_timed_out_joints(dyn) -> None:
    st = make(dyn, total_steps=1000, controlled=["joint1", "joint2"], command_timeout_s=0.0505, hold_steps=3,
              limits=RunLimits(max_deadline_miss_ratio=1.0, max_uncontrolled_s=0.1))
    start(st)
    for k in range(200):                        # joint2 never commands; joint1 answers states 0..49
        now = T0 + (k + 1) * DT
        if k < 50:
            answer(st, now - DT, joints=["joint1"])
        st.check_timeouts(now)
        step(st, now)
    assert st.timed_out == ["joint1", "joint2"]
    u = st.uncontrolled_s()
    # joint2: every step. joint1: held (late, still controlled) until its timeout 50.5 ms after its last
    # command (sent at T0 + 49 dt), i.e. from the step leaving state 99 on: 101 steps.
    assert u == {"joint1": pytest.approx(101 * DT), "joint2": pytest.approx(200 * DT)}
    assert st.verdict().reasons == (
        "joint1 was without control for 0.101 s of simulated time (> 0.1 s)",
        "joint2 was without control for 0.200 s of simulated time (> 0.1 s)",
    )


# ---------------------------------------------------------------------------------------------- latency histogram
def test_latency_histogram_percentiles_within_one_bin_in_constant_memory() -> None:
    rng = np.random.default_rng(3)
    samples = np.exp(rng.uniform(np.log(20.0), np.log(5e5), 20_000))
    h = LatencyHistogram()
    for x in samples:
        h.add(x)
    assert h.count == samples.size and h.max_us == samples.max()
    ordered = np.sort(samples)
    for p in (1, 50, 90, 99, 99.9, 100):
        exact = ordered[max(1, math.ceil(p / 100 * samples.size)) - 1]
        assert exact <= h.percentile(p) <= exact * 2 ** (1 / 32), p
    assert math.isnan(LatencyHistogram().percentile(50))
    with pytest.raises(ValueError, match=r"p=0 must be in \(0, 100\]"):
        h.percentile(0)


# ---------------------------------------------------------------------------------------------- safety layer
def test_the_safety_layer_is_transparent_below_the_limits(dyn) -> None:
    """Until it trips, SafetyLayer.step is ArmSimulator.step, bitwise (what keeps lockstep results unchanged)."""
    a, b = ArmSimulator(dyn, dt_s=DT, q0_rad=Q0), ArmSimulator(dyn, dt_s=DT, q0_rad=Q0)
    safety = SafetyLayer(b)
    rng = np.random.default_rng(0)
    for _ in range(500):
        u = dyn.gravity_torque(a.q_rad) + rng.normal(0.0, 2.0, 6)
        np.testing.assert_array_equal(a.step(u), safety.step(b, u))
    np.testing.assert_array_equal(a.q_rad, b.q_rad)
    np.testing.assert_array_equal(a.qd_rad, b.qd_rad)
    assert safety.trip is None and np.max(np.abs(a.q_rad - Q0)) > 0.01


@pytest.mark.parametrize(
    ("q0", "push", "joint", "detail"),
    [
        (Q0, [0, 0, 60.0, 0, 0, 0], "joint3", r"joint3 velocity 2\.0\d* rad/s > 2$"),
        (Q0, [0, 0, -60.0, 0, 0, 0], "joint3", r"joint3 velocity -2\.0\d* rad/s < -2$"),
        (np.r_[Q0[:4], 1.74, Q0[5]], [0, 0, 0, 0, 2.0, 0], "joint5", r"joint5 position 1\.745\d* rad > 1\.7453$"),
        (np.r_[Q0[:4], -1.74, Q0[5]], [0, 0, 0, 0, -2.0, 0], "joint5", r"joint5 position -1\.745\d* rad < -1\.7453$"),
    ],
)
def test_the_safety_layer_trips_at_the_first_state_beyond_a_limit_and_stops_the_arm(dyn, q0, push, joint, detail) -> None:
    sim = ArmSimulator(dyn, dt_s=DT, q0_rad=q0)
    safety = SafetyLayer(sim)
    robot = dyn.robot
    i = JOINT_NAMES.index(joint)
    push = np.array(push)
    k_trip = None
    for k in range(3000):
        cmd = dyn.gravity_torque(sim.q_rad) + push
        applied = safety.step(sim, cmd)
        q, qd = sim.q_rad, sim.qd_rad
        beyond = abs(qd[i]) > robot.qd_max_rad_s[i] or not robot.q_min_rad[i] <= q[i] <= robot.q_max_rad[i]
        if k_trip is None:
            np.testing.assert_array_equal(applied, np.clip(cmd, -robot.tau_max_nm, robot.tau_max_nm))
            assert (safety.trip is not None) == beyond
            if beyond:
                k_trip, q_trip, qd_trip = sim.step_index, q.copy(), qd.copy()
        elif k == k_trip:
            assert not np.array_equal(applied, cmd)   # the brake, not the command
    trip = safety.trip
    assert isinstance(trip, SafetyTrip) and trip.joints == (joint,) and trip.step == k_trip
    assert trip.t_s == pytest.approx(k_trip * DT)
    assert trip.reason.startswith(f"the arm was stopped at t = {k_trip * DT:.3f} s: ")
    assert re.search(detail, trip.detail), trip.detail
    # Braked to rest at the trip pose clipped into the limits; the stop overshoots at most |qd| / (e wn).
    target = np.clip(q_trip, robot.q_min_rad, robot.q_max_rad)
    np.testing.assert_allclose(sim.q_rad[i], target[i], atol=1e-6)
    assert np.max(np.abs(sim.qd_rad)) < 1e-6
    assert np.max(np.abs(qd_trip)) / (math.e * BRAKE_NATURAL_FREQUENCY_RAD_S) < 0.05


def test_the_trip_is_kept_after_a_reset_release(dyn) -> None:
    sim = ArmSimulator(dyn, dt_s=DT, q0_rad=Q0)
    safety = SafetyLayer(sim)
    while safety.trip is None:
        safety.step(sim, dyn.gravity_torque(sim.q_rad) + np.array([0, 0, 60.0, 0, 0, 0]))
    sim.reset()
    safety.release()
    u = dyn.gravity_torque(sim.q_rad) + 1.0
    assert safety.tripped and not safety.stopping
    np.testing.assert_array_equal(safety.step(sim, u), u)   # commands apply again


def test_a_stepper_safety_stop_invalidates_the_run_and_brakes_every_joint(dyn) -> None:
    st = make(dyn, lockstep=True, total_steps=2000)
    start(st)
    push = np.array([0, 0, 60.0, 0, 0, 0])
    for k in range(2000):
        g = dyn.gravity_torque(st.sim.q_rad)
        st.offer(JOINT_NAMES, g + push, st.pending_stamp_ns, T0)
        assert st.ready()
        step(st, T0)
    trip = st.safety.trip
    assert trip is not None
    v = st.verdict()
    assert v.reasons == (trip.reason,)
    d = dict(st.diagnostics())
    assert (d[SimDiag.SAFETY_TRIPPED], d[SimDiag.VALID], d[SimDiag.SAFETY_REASON]) == ("1", "0", trip.reason)
    assert float(d[SimDiag.SAFETY_TIME_S]) == pytest.approx(trip.t_s, abs=1e-6)
    # Time under the safety stop is not "uncontrolled" (the stop is its own reason).
    assert all(float(d[SimDiag.per_joint(SimDiag.UNCONTROLLED_S, j)]) == 0.0 for j in JOINT_NAMES)
    assert np.max(np.abs(st.sim.qd_rad)) < 1e-6


# ---------------------------------------------------------------------------------------------- saturation
def test_saturation_is_one_function_for_node_and_offline(dyn) -> None:
    """A command beyond the limit is applied at it and counted per joint, through ArmSimulator.step."""
    sim = ArmSimulator(dyn, dt_s=DT, q0_rad=Q0)
    safety = SafetyLayer(sim)
    cmd = np.array([0.0, 500.0, -500.0, TAU_MAX[3], 1e9, -np.inf])
    applied = safety.step(sim, cmd)
    np.testing.assert_array_equal(applied, [0.0, TAU_MAX[1], -TAU_MAX[2], TAU_MAX[3], TAU_MAX[4], -TAU_MAX[5]])
    np.testing.assert_array_equal(sim.saturation_counts, [0, 1, 1, 0, 1, 1])
    assert sim.saturated_last_step
    np.testing.assert_array_equal(sim.last_saturated_command_nm, cmd)
    safety.step(sim, np.zeros(6))
    assert not sim.saturated_last_step
    np.testing.assert_array_equal(sim.saturation_counts, [0, 1, 1, 0, 1, 1])


# ---------------------------------------------------------------------------------------------- verdict
@pytest.mark.parametrize(
    ("kw", "reasons"),
    [
        ({}, ()),
        ({"deadline_misses": 10}, ()),
        ({"deadline_misses": 11}, ("controllers missed 11 of 1000 deadlines (1.1 % > 1 %)",)),
        ({"deadline_misses": 11, "lockstep": True}, ()),
        ({"deadline_misses": 11, "steps": 100}, ("controllers missed 11 of 100 deadlines (11.0 % > 1 %)",)),
        ({"deadline_misses": 2, "steps": 100, "total_steps": 0}, ("controllers missed 2 of 100 deadlines (2.0 % > 1 %)",)),
        ({"uncontrolled_s": {"joint2": 2.0}}, ()),
        ({"uncontrolled_s": {"joint2": 2.001}}, ("joint2 was without control for 2.001 s of simulated time (> 2 s)",)),
        ({"uncontrolled_s": {"joint4": 9.0}, "controlled": ("joint1",)}, ()),
        ({"safety_trip": SafetyTrip(1.27, 1270, ("joint3",), "joint3 velocity 4.1 rad/s > 2")},
         ("the arm was stopped at t = 1.270 s: joint3 velocity 4.1 rad/s > 2",)),
    ],
)
def test_judge_run(kw, reasons) -> None:
    args = dict(limits=RunLimits(), lockstep=False, steps=1000, total_steps=1000, deadline_misses=0,
                uncontrolled_s={}, safety_trip=None, controlled=JOINT_NAMES)
    args.update(kw)
    v = judge_run(**args)
    assert v.reasons == reasons and v.valid == (not reasons) and v.text() == "; ".join(reasons)
