"""A controller killed mid-move and restarted later rejoins its reference smoothly (no ROS).

The lockstep loop of ``puma_sim`` is reproduced with its ROS-free policy (:class:`puma_sim.stepping.SimStepper`)
and the per-state core ``gpc_node`` runs (:class:`gpc_controller.joint_loop.JointLoop`), on the shipped
``paper.yaml``: one joint's controller goes silent at t = 1.5 s (the simulator holds, then brakes the
joint where it was), and a fresh controller (a restarted ``gpc_node``) takes it over 10 s later, far
from its reference. Without the catch-up it closed the gap bang-bang between its torque limits and
overshot by 0.080 rad on a 0.12 rad gap; with it the overshoot must be <= 5 % of the gap and no
commanded torque may reach a limit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from gpc_bringup.offline import build_reference, build_simulator, load_experiment
from gpc_controller.joint_loop import CatchUp, CatchUpLimits
from gpc_controller.parameters import joint_loop_from_parameters
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.executables import share_file
from puma_sim.stepping import SimStepper

PAPER = share_file("gpc_bringup", "config/paper.yaml")
KILL_S = 1.5
RESTART_S = 11.5
END_S = 14.0
COMMAND_TIMEOUT_S = 2.0
OVERSHOOT_MAX_FRACTION = 0.05  # the requirement (issue 12, item 3)
OVERSHOOT_MAX_RAD = 1.5e-4  # achieved on the 0.126 rad gap of joint 3: 1.2e-5 (N-R), 1.4e-5 rad (RLS); ~10x margin


@dataclass
class OutageRun:
    t_s: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    u_cmd: np.ndarray  # commanded (before the simulator saturates), NaN while silent
    u_limit: np.ndarray  # per joint, min(controller limit, actuator limit)
    restart_k: int
    catch_up: CatchUp | None
    saturation_counts: np.ndarray
    safety_trip: object  # puma_sim.safety.SafetyTrip or None


def run_outage(victim: str, mode: str = "nr", overrides: dict | None = None, lost: bool = False) -> OutageRun:
    """The outage of ``victim``'s controller from KILL_S to RESTART_S: killed and restarted fresh, or with
    ``lost`` alive throughout, answering every state while its commands are lost on the way (a flood
    evicting them), so that the simulator holds and brakes the joint under a controller that runs on."""
    params = load_experiment(PAPER, {"/gpc/*": overrides} if overrides else None)
    sim = build_simulator(params.sim)
    reference = build_reference(params.trajectory)
    joints = tuple(JOINT_NAMES)
    columns = [reference.joint_index(j) for j in joints]

    def fresh(i: int):
        loop = joint_loop_from_parameters(params.controllers[joints[i]], mode=mode)
        loop.set_reference(reference, columns[i])
        return loop

    loops = [fresh(i) for i in range(len(joints))]
    v = joints.index(victim)
    dt = sim.dt_s
    n_steps = int(round(END_S / dt))
    kill_k, restart_k = int(round(KILL_S / dt)), int(round(RESTART_S / dt))
    stepper = SimStepper(sim, joint_names=joints, controlled=joints, total_steps=n_steps, lockstep=True,
                         command_timeout_s=COMMAND_TIMEOUT_S, hold_steps=20)
    now = 0.0
    stepper.begin(now)
    q = np.zeros((n_steps, len(joints)))
    u_cmd = np.full((n_steps, len(joints)), np.nan)
    catch = None
    for k in range(n_steps):
        stamp = sim.t_ns
        q_m, qd_m = sim.measured()
        q[k] = q_m
        for i, j in enumerate(joints):
            if i == v and kill_k <= k < restart_k and not lost:
                continue
            if i == v and k == restart_k and not lost:
                loops[i] = fresh(i)
            answer = loops[i].step(stamp, float(q_m[i]), float(qd_m[i]), float(sim.last_tau_applied_nm[i]))
            if i == v and answer.catch_up is not None and (k == restart_k or lost):
                catch = answer.catch_up
            if i == v and kill_k <= k < restart_k:
                continue  # lost: computed, never applied
            u_cmd[k, i] = answer.u_nm
            assert stepper.offer([j], [answer.u_nm], stamp, now).kind is None
        if not stepper.ready():  # the silent joint: the wall clock runs until its timeout starts
            now += COMMAND_TIMEOUT_S + 0.1
            stepper.check_timeouts(now)
        assert stepper.ready()
        now += 1e-4
        stepper.advance(now)
    t_s = np.arange(n_steps) * dt
    q_ref = np.column_stack([reference.sample(t_s, c)[0] for c in columns])
    tau_max = np.asarray(sim.dynamics.robot.tau_max_nm, dtype=float)
    u_lim = np.array([min(loops[i].config.u_max, -loops[i].config.u_min, tau_max[i]) for i in range(len(joints))])
    return OutageRun(t_s, q, q_ref, u_cmd, u_lim, restart_k, catch, sim.saturation_counts.copy(), stepper.safety.trip)


def overshoot(run: OutageRun, i: int) -> tuple[float, float]:
    """``(gap, overshoot)``: the reference minus the position at the restart, and how far past the
    reference the joint went after it (in the gap's direction, >= 0)."""
    k0 = run.restart_k
    gap = float(run.q_ref[k0, i] - run.q[k0, i])
    past = -(run.q_ref[k0:, i] - run.q[k0:, i]) * np.sign(gap)
    return gap, max(0.0, float(past.max()))


@pytest.mark.parametrize("victim, mode", [("joint3", "nr"), ("joint2", "nr"), ("joint3", "rls")])
def test_restarted_controller_catches_up_without_overshoot_or_saturation(victim: str, mode: str) -> None:
    run = run_outage(victim, mode)
    i = JOINT_NAMES.index(victim)
    gap, over = overshoot(run, i)
    assert abs(gap) > 0.05, f"the outage left a gap of only {gap} rad: the test shows nothing"
    assert run.catch_up is not None and run.catch_up.gap_rad == pytest.approx(-gap, abs=1e-12)
    assert over <= OVERSHOOT_MAX_FRACTION * abs(gap), f"overshoot {over:.3g} rad on a gap of {gap:.3g} rad"
    assert over <= OVERSHOOT_MAX_RAD, f"overshoot {over:.3g} rad on a gap of {gap:.3g} rad"
    after = run.u_cmd[run.restart_k:]
    peak = np.nanmax(np.abs(after), axis=0)
    assert np.all(peak < 0.9 * run.u_limit), f"commanded |u| peaks {peak} N m vs limits {run.u_limit}"
    assert np.all(run.saturation_counts == 0)
    assert run.safety_trip is None
    # back on the reference within the catch-up's duration plus 1 s, to the lockstep run's accuracy
    end = run.restart_k + run.catch_up.duration_ns // 1_000_000 + 1000
    assert end < len(run.t_s)
    np.testing.assert_allclose(run.q[end:, i], run.q_ref[end:, i], atol=1e-6)


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_a_controller_whose_commands_are_lost_does_not_wind_up(mode: str) -> None:
    """Joint 3's controller runs on through the outage while the simulator holds, then brakes the joint:
    it takes the applied torque as its input, so when its commands arrive again it rejoins the reference
    as a restarted controller does (no saturation, the same overshoot bound). Integrating its own
    unapplied commands instead, it had wound up to its torque limit (21.3 N m on the light joint 6 in a
    flood run), and the first command applied again was that."""
    run = run_outage("joint3", mode, lost=True)
    i = JOINT_NAMES.index("joint3")
    gap, over = overshoot(run, i)
    assert abs(gap) > 0.05, f"the outage left a gap of only {gap} rad: the test shows nothing"
    assert run.catch_up is not None
    assert over <= OVERSHOOT_MAX_FRACTION * abs(gap), f"overshoot {over:.3g} rad on a gap of {gap:.3g} rad"
    peak = np.nanmax(np.abs(run.u_cmd[run.restart_k:]), axis=0)
    assert np.all(peak < 0.9 * run.u_limit), f"commanded |u| peaks {peak} N m vs limits {run.u_limit}"
    assert np.all(run.saturation_counts == 0)
    assert run.safety_trip is None
    end = run.restart_k + 3000
    np.testing.assert_allclose(run.q[end:, i], run.q_ref[end:, i], atol=1e-6)


def test_without_catch_up_the_restart_is_bang_bang() -> None:
    """The fault is real: with the catch-up disabled (threshold 10 rad) the same restart drives joint 3 to
    its torque limit and beyond its velocity limit, and the simulator's safety layer stops the arm (before
    the safety layer existed it overshot by 0.086 rad on the 0.126 rad gap). Joint 2 reached its limit
    too while the controllers wound up against the safety layer's brake; they no longer do (they take
    the applied torque as their input), and it peaks at about 0.93 of it."""
    run = run_outage("joint3", overrides={"catchup.threshold": 10.0})
    assert run.catch_up is None
    peak = np.nanmax(np.abs(run.u_cmd[run.restart_k:]), axis=0)
    assert peak[2] >= 0.9999 * run.u_limit[2], f"peaks {peak} N m, limits {run.u_limit}"  # on the barrier
    assert run.safety_trip is not None and "joint3 velocity" in run.safety_trip.reason


def test_catch_up_segment_meets_its_bounds_and_the_reference() -> None:
    lim = CatchUpLimits(velocity_rad_s=0.5, acceleration_rad_s2=1.0, threshold_rad=1e-3)
    dt_ns = 1_000_000
    seg = CatchUp.plan(3_000_000, -0.12, 0.05, 0.0, lim, dt_ns)
    t = seg.t0_ns + np.arange(0, seg.duration_ns + dt_ns, dt_ns // 10, dtype=np.int64)
    e = seg.offsets(t)
    de = np.diff(e) / 1e-4
    dde = np.diff(de) / 1e-4
    assert e[0] == pytest.approx(-0.12, abs=1e-15) and abs(e[-1]) < 1e-15
    assert np.abs(de).max() <= 0.5 + 0.05 + 1e-3 and np.abs(dde).max() <= 1.0 * (1 + 1e-2)
    assert de[0] == pytest.approx(0.05, abs=1e-3)
    assert seg.offsets(np.array([seg.t0_ns - 1, seg.end_ns + 1])).tolist() == [0.0, 0.0]
    assert seg.duration_ns % dt_ns == 0
