"""The per-state core shared by gpc_node and the offline engine (no ROS): repeats, the reset detectors,
the reference window at the controller's dt, catch-up triggers, adapt: true."""
from __future__ import annotations

import numpy as np
import pytest

from gpc_controller.controller import GPCConfig
from gpc_controller.joint_loop import MAX_MISSED_STEPS, CatchUpError, CatchUpLimits, JointLoop
from gpc_controller.limits import EffortLimitError, check_effort_limits, load_robot_limits
from gpc_controller.parameters import joint_loop_from_parameters
from gpc_msgs_py.trajectory import ReferenceTrajectory

INERTIA = 2.0
DT_NS = 1_000_000
DT = DT_NS * 1e-9
B = DT * DT / (2 * INERTIA)  # ZOH double integrator 1/(J s^2): b0 = b1 = dt^2 / (2 J)


def _config(**kw: object) -> GPCConfig:
    base = dict(b=(B, B), lam=1e-8, N2=20, Nu=2, u_min=-50.0, u_max=50.0, nr_s=1e-12)
    base.update(kw)
    return GPCConfig(**base)  # type: ignore[arg-type]


def _loop(traj: ReferenceTrajectory, **kw: object) -> JointLoop:
    loop = JointLoop(_config(**kw), dt_ns=DT_NS, reset_jump_rad=2e-3)
    loop.set_reference(traj, 0)
    return loop


def _hold(q: float) -> ReferenceTrajectory:
    return ReferenceTrajectory.from_knots(["joint2"], 0, [0.0], [[q]], [[0.0]], [[0.0]])


def _move(q0: float, q1: float, t1: float) -> ReferenceTrajectory:
    return ReferenceTrajectory.from_knots(["joint2"], 0, [0.0, t1], [[q0], [q1]], [[0.0], [0.0]], [[0.0], [0.0]])


def _plant(loop: JointLoop, steps: int, inertia: float = INERTIA, q: float = 0.0, k0: int = 0) -> np.ndarray:
    v = 0.0
    out = np.zeros(steps)
    for k in range(steps):
        u = loop.step((k0 + k) * DT_NS, q, v).u_nm
        out[k] = q
        v += u / inertia * DT
        q += v * DT
    return out


def test_a_repeated_stamp_gets_the_held_command_and_nothing_runs() -> None:
    loop = _loop(_hold(0.0))
    first = loop.step(0, 0.0)
    again = loop.step(0, 0.5)
    assert again.repeat and again.result is None and again.u_nm == first.u_nm
    assert (loop.steps, loop.repeats, loop.resets) == (1, 1, 0)


def test_reference_window_uses_the_controllers_dt_and_reports_y_r_at_n1() -> None:
    traj = _move(0.0, 1.0, 1.0)
    loop = JointLoop(_config(N1=3), dt_ns=2 * DT_NS, reset_jump_rad=2e-3)
    loop.set_reference(traj, 0)
    t_ns = 400 * DT_NS
    ans = loop.step(t_ns, float(traj.sample(t_ns * 1e-9, 0)[0]))
    assert ans.reference_rad == traj.sample_positions(0, t_ns, 2 * DT_NS, 3)[-1]
    assert ans.reference_rad == pytest.approx(traj.sample((t_ns + 6 * DT_NS) * 1e-9, 0)[0], abs=1e-15)
    assert ans.error_rad == 0.0 and ans.catch_up is None


@pytest.mark.parametrize("jump, resets", [(2.5e-3, 1), (1.5e-3, 0)])
def test_reset_jump_detector(jump: float, resets: int) -> None:
    loop = _loop(_hold(0.0))
    y = 0.0
    for k in range(50):  # a steady ramp: the increment is constant, never a reset
        loop.step(k * DT_NS, y)
        y += 1e-4
    assert loop.resets == 0
    ans = loop.step(50 * DT_NS, y + jump)
    assert loop.resets == resets
    assert (ans.reset is not None) == bool(resets)
    if resets:
        assert "reset_jump=0.002 rad" in ans.reset
        assert ans.catch_up is not None and ans.catch_up.gap_rad == pytest.approx(y + jump)


@pytest.mark.parametrize("missed, resets", [(MAX_MISSED_STEPS, 0), (MAX_MISSED_STEPS + 1, 1), (500, 1)])
def test_missed_states_restart_the_histories(missed: int, resets: int) -> None:
    """A controller that comes back after missing states (a restarted or stalled one) does not take
    the jump across them for one sample's increment."""
    loop = _loop(_hold(0.0))
    _plant(loop, 50)
    k = 49 + missed + 1
    ans = loop.step(k * DT_NS, 1e-3, 0.0)  # an increment below reset_jump: only the gap can reset
    assert loop.resets == resets
    assert (ans.reset is not None) == bool(resets)
    if resets:
        assert f"{missed} states missed" in ans.reset


def test_stamp_going_back_restarts_core_and_estimate() -> None:
    loop = _loop(_hold(0.01), mode="rls")
    prior = loop.gpc.estimator.theta.copy()
    _plant(loop, 300)
    assert not np.array_equal(loop.gpc.estimator.theta, prior)
    ans = loop.step(5 * DT_NS, 0.0)
    assert ans.reset is not None and "stamp went back" in ans.reset and loop.resets == 1
    np.testing.assert_array_equal(loop.gpc.estimator.theta, prior)


def test_start_far_from_the_reference_catches_up_and_close_does_not() -> None:
    far = _loop(_hold(0.1))
    ans = far.step(0, 0.0)
    assert ans.catch_up is not None and ans.catching_up and ans.reference_rad < 1e-3
    q = _plant(far, 3000, q=0.0, k0=1)
    assert q.max() <= 0.1 + 1.5e-4  # overshoot achieved: 1.5e-5 rad on the 0.1 rad gap
    assert abs(q[-1] - 0.1) < 1e-9
    near = _loop(_hold(1e-4))
    assert near.step(0, 0.0).catch_up is None


@pytest.mark.parametrize("limits, match", [
    (CatchUpLimits(velocity_rad_s=0.0), r"catchup.velocity=0.0 must be finite and > 0"),
    (CatchUpLimits(acceleration_rad_s2=float("inf")), r"catchup.acceleration=inf must be finite and > 0"),
    (CatchUpLimits(threshold_rad=-1.0), r"catchup.threshold=-1.0 must be finite and >= 0"),
])
def test_bad_catch_up_limits_are_refused(limits: CatchUpLimits, match: str) -> None:
    with pytest.raises(CatchUpError, match=match):
        JointLoop(_config(), dt_ns=DT_NS, reset_jump_rad=2e-3, catchup=limits)


def test_adapt_true_learns_the_plant_and_tracks() -> None:
    """N-R with the RLS estimate (adapt: true) on a plant twice as heavy as its prior says."""
    traj = _move(0.0, 0.2, 1.0)
    loop = _loop(traj, mode="nr", adapt=True, rls_trace_max=100.0)
    q = _plant(loop, 1500, inertia=2 * INERTIA)
    t = np.arange(1500) * DT
    err = np.abs(q - traj.sample(t, 0)[0])
    theta = loop.gpc.estimator.theta  # [a1, a2, b0, b1]
    # the gain b0 + b1 of the true plant (B), not the prior's (2 B): achieved 0.94 B
    assert theta[2] + theta[3] == pytest.approx(B, rel=0.1)
    assert err.max() < 5e-5 and err[-1] < 1e-12  # achieved 5.2e-6 and 5.6e-14 rad


@pytest.mark.parametrize("u_min, u_max, match", [
    (-89.4, 500.0, r"u_max=500 of /gpc/joint3 exceeds joint3's actuator limit 89.4 N m"),
    (-90.0, 89.4, r"u_min=-90 of /gpc/joint3 exceeds joint3's actuator limit -89.4 N m"),
])
def test_torque_limits_beyond_the_actuators_are_refused(u_min: float, u_max: float, match: str) -> None:
    robot = load_robot_limits()
    check_effort_limits(-89.4, 89.4, "joint3", robot)
    with pytest.raises(EffortLimitError, match=match):
        check_effort_limits(u_min, u_max, "joint3", robot)


def test_scalar_and_array_lambda_build_the_same_loop() -> None:
    base = {"joint": "joint2", "model.b": [B, B], "Nu": 3}
    cfgs = [joint_loop_from_parameters({**base, "lambda": lam}).config.lam_vector().tolist()
            for lam in (0.8, 1, [0.8], [0.8, 0.8, 0.8])]
    assert cfgs == [[0.8] * 3, [1.0] * 3, [0.8] * 3, [0.8] * 3]
