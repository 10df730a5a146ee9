"""Reference trajectories: quintic Hermite sampler, profiles, planner, replanning (no ROS graph)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from trajectory_msgs.msg import JointTrajectory

from config_data import TableII
from gpc_msgs_py.trajectory import GRID_BLOCK, ReferenceTrajectory, TrajectoryError
from trajectory_publisher.profiles import (
    CubicProfile, PlanRequest, ProfileError, QuinticProfile, SinusoidProfile, SplineProfile, StepProfile,
    TrajectoryPlanner, TrapezoidProfile, load_joint_limits, load_waypoints, plan_request_from_parameters, profiles_to_msg,
    profiles_to_trajectory,
)

CONFIG = Path(__file__).resolve().parents[1] / "src" / "trajectory_publisher" / "config"
START_NS = 250_000_000


@pytest.fixture(scope="module")
def limits():
    return load_joint_limits()


@pytest.fixture(scope="module")
def planner(limits):
    return TrajectoryPlanner(limits.joint_names, limits)


def _poly(coef: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.polynomial.Polynomial(coef)
    return p(t), p.deriv(1)(t), p.deriv(2)(t)


@pytest.mark.parametrize("n_knots", [2, 3, 7, 40])
def test_hermite_reproduces_any_quintic(n_knots: int) -> None:
    rng = np.random.default_rng(n_knots)
    coef = rng.normal(size=(2, 6))
    times = np.round(np.sort(np.r_[0.0, rng.uniform(0.05, 2.0, n_knots - 2), 2.0]), 9)  # knots are whole ns
    p, v, a = (np.stack(x, axis=1) for x in zip(*(_poly(c, times) for c in coef)))
    tr = ReferenceTrajectory.from_knots(["a", "b"], START_NS, times, p, v, a)
    t = np.linspace(0.0, 2.0, 3001)[:-1]
    for j in range(2):
        got = tr.sample(t + START_NS / 1e9, j)
        for g, w in zip(got, _poly(coef[j], t)):
            np.testing.assert_allclose(g, w, atol=1e-9, rtol=1e-10)


def test_hold_before_first_and_after_last_knot() -> None:
    tr = ReferenceTrajectory.from_knots(["a"], 1_000_000_000, [0.5, 1.5], [[1.0], [2.0]], [[0.3], [0.0]], [[0.1], [0.0]])
    assert tr.end_time_ns == 2_500_000_000
    assert tr.sample(1.2, "a") == (1.0, 0.0, 0.0)
    assert tr.sample(2.5, "a") == (2.0, 0.0, 0.0)
    assert tr.sample(99.0, 0) == (2.0, 0.0, 0.0)
    np.testing.assert_array_equal(tr.sample_positions(0, 0, 1_000_000, 5), np.ones(5))
    np.testing.assert_array_equal(tr.sample_positions(0, 3_000_000_000, 1_000_000, 5), np.full(5, 2.0))
    single = ReferenceTrajectory.from_knots(["a"], 0, [0.0], [[0.7]], [[0.0]], [[0.0]])
    np.testing.assert_array_equal(single.sample_positions(0, 0, 1_000_000, 3), np.full(3, 0.7))


def test_sample_positions_matches_sample_across_segments_and_ends() -> None:
    times = np.linspace(0.0, 0.2, 21)
    p = np.sin(7 * times)[:, None]
    tr = ReferenceTrajectory.from_knots(["a"], START_NS, times, p, 7 * np.cos(7 * times)[:, None],
                                        -49 * p)
    for t0_ns in (0, START_NS - 30_000_000, START_NS + 12_345_678, START_NS + 150_000_000, START_NS + 400_000_000):
        got = tr.sample_positions(0, t0_ns, 1_000_000, 100)
        want = tr.sample((t0_ns + np.arange(1, 101) * 1_000_000) / 1e9, 0)[0]
        np.testing.assert_allclose(got, want, atol=1e-13, rtol=0)


@pytest.mark.parametrize("dt_ns, offset_ns", [(1_000_000, 0), (1_000_000, 250_000), (700_000, 123)])
@pytest.mark.parametrize("count", [21, GRID_BLOCK // 4 + 1])
def test_grid_cached_windows_equal_direct_sampling(dt_ns: int, offset_ns: int, count: int) -> None:
    """A lockstep sweep (t0 advancing by dt across cache blocks, then time going back) gives what sample gives."""
    rng = np.random.default_rng(5)
    times = np.round(np.r_[0.0, np.cumsum(rng.uniform(0.05, 0.8, 8))], 9)
    p, v, a = rng.normal(size=(3, times.size, 2))
    tr = ReferenceTrajectory.from_knots(["a", "b"], START_NS, times, p, v, a)
    n_steps = int((times[-1] * 1e9 + START_NS) // dt_ns) + 50
    ks = list(range(0, n_steps, 7)) + list(range(n_steps // 3, n_steps // 3 + 2 * GRID_BLOCK)) + [5, 0]
    for k in ks:
        t0_ns = k * dt_ns + offset_ns
        for j in (0, 1):
            got = tr.sample_positions(j, t0_ns, dt_ns, count)
            want = tr.sample((t0_ns + np.arange(1, count + 1) * dt_ns) / 1e9, j)[0]
            np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
            np.testing.assert_array_equal(tr.sample_positions_shared(j, t0_ns, dt_ns, count), got)
            got[:] = np.nan  # the caller owns the array: the cache must be unaffected


@pytest.mark.parametrize("dt_ns, offset_ns", [(1_000_000, 0), (700_000, 123)])
def test_positions_grid_rows_are_the_sampled_windows(dt_ns: int, offset_ns: int) -> None:
    """Every joint's row, before the start, across segments and into the final hold, bitwise."""
    rng = np.random.default_rng(11)
    times = np.round(np.r_[0.0, np.cumsum(rng.uniform(0.05, 0.8, 6))], 9)
    p, v, a = rng.normal(size=(3, times.size, 3))
    tr = ReferenceTrajectory.from_knots(["a", "b", "c"], START_NS, times, p, v, a)
    count = int(times[-1] * 1e9 // dt_ns) + 400
    t_first = START_NS - 100 * dt_ns + offset_ns
    grid = tr.positions_grid(t_first, dt_ns, count)
    assert grid.shape == (3, count) and grid.flags.c_contiguous
    for j in range(3):
        for m in (0, 1, 99, 100, 101, count // 2, count - 30):
            np.testing.assert_array_equal(grid[j, m:m + 21], tr.sample_positions(j, t_first + (m - 1) * dt_ns, dt_ns, 21))
    single = ReferenceTrajectory.from_knots(["a"], 0, [0.0], [[0.7]], [[0.0]], [[0.0]])
    np.testing.assert_array_equal(single.positions_grid(0, dt_ns, 5), np.full((1, 5), 0.7))


@pytest.mark.parametrize("dt_ns, count, match", [(0, 5, "dt_ns=0 must be > 0"), (1_000_000, 0, "count=0")])
def test_positions_grid_refuses_a_bad_grid(dt_ns: int, count: int, match: str) -> None:
    single = ReferenceTrajectory.from_knots(["a"], 0, [0.0], [[0.7]], [[0.0]], [[0.0]])
    with pytest.raises(ValueError, match=match):
        single.positions_grid(0, dt_ns, count)


def test_message_round_trip_is_exact() -> None:
    rng = np.random.default_rng(3)
    times = np.round(np.cumsum(rng.uniform(0.01, 0.5, 9)), 9)
    p, v, a = rng.normal(size=(3, 9, 6))
    tr = ReferenceTrajectory.from_knots([f"joint{i + 1}" for i in range(6)], 12_000_000_001, times, p, v, a)
    msg = tr.to_msg()
    assert isinstance(msg, JointTrajectory)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 1)
    back = ReferenceTrajectory.from_msg(msg)
    assert back.joint_names == tr.joint_names and back.start_time_ns == tr.start_time_ns
    np.testing.assert_array_equal(back.knot_times_ns, tr.knot_times_ns)
    for x, y in zip(back.knots, tr.knots):
        np.testing.assert_array_equal(x, y)
    assert back.joint_index("joint4") == 3


GOOD = dict(joint_names=["a", "b"], start_time_ns=0, times_s=[0.0, 1.0],
            positions=[[0, 0], [1, 1]], velocities=[[0, 0], [0, 0]], accelerations=[[0, 0], [0, 0]])


@pytest.mark.parametrize("change, match", [
    ({"times_s": []}, "at least one knot"),
    ({"times_s": [1.0, 0.5]}, r"strictly increasing.*\[1\]=0.5"),
    ({"times_s": [0.0, 0.0]}, "strictly increasing"),
    ({"times_s": [0.0, 1e-10]}, "strictly increasing"),
    ({"times_s": [-1.0, 1.0]}, r"\[0\]=-1.0 s must be >= 0"),
    ({"times_s": [0.0, float("nan")]}, r"\[1\]=nan is not finite"),
    ({"positions": [[0, 0], [1, float("inf")]]}, r"positions\[1\] of joint 'b' = inf is not finite"),
    ({"velocities": [[0, 0, 0], [0, 0, 0]]}, r"velocities has shape \(2, 3\), expected \(2, 2\)"),
    ({"joint_names": ["a", "a"]}, "duplicates"),
    ({"joint_names": []}, "joint_names is empty"),
    ({"joint_names": ["a", ""]}, r"joint_names\[1\]"),
    ({"start_time_ns": -5}, "start_time_ns=-5 must be >= 0"),
    ({"start_time_ns": 0.5}, "must be an integer"),
])
def test_bad_knots_are_refused(change: dict, match: str) -> None:
    with pytest.raises(TrajectoryError, match=match):
        ReferenceTrajectory.from_knots(**{**GOOD, **change})


def _msg() -> JointTrajectory:
    return ReferenceTrajectory.from_knots(**GOOD).to_msg()


def _drop_velocities(m: JointTrajectory) -> None:
    m.points[1].velocities = []


def _short_accel(m: JointTrajectory) -> None:
    m.points[0].accelerations = [0.0]


def _same_time(m: JointTrajectory) -> None:
    m.points[1].time_from_start = m.points[0].time_from_start


def _nan_position(m: JointTrajectory) -> None:
    m.points[0].positions = [0.0, float("nan")]


def _no_points(m: JointTrajectory) -> None:
    m.points = []


def _no_names(m: JointTrajectory) -> None:
    m.joint_names = []


@pytest.mark.parametrize("corrupt, match", [
    (_drop_velocities, r"points\[1\].velocities is empty but required"),
    (_short_accel, r"points\[0\].accelerations has 1 values"),
    (_same_time, "strictly increasing"),
    (_nan_position, r"positions\[0\] of joint 'b' = nan"),
    (_no_points, "no points"),
    (_no_names, "joint_names is empty"),
])
def test_bad_messages_are_refused(corrupt, match: str) -> None:
    msg = _msg()
    corrupt(msg)
    with pytest.raises(TrajectoryError, match=match):
        ReferenceTrajectory.from_msg(msg)


def test_unknown_joint_is_refused() -> None:
    tr = ReferenceTrajectory.from_knots(**GOOD)
    with pytest.raises(TrajectoryError, match="joint 'zz' is not in the trajectory"):
        tr.sample(0.5, "zz")
    with pytest.raises(TrajectoryError, match="out of range"):
        tr.sample(0.5, 5)


# ---------------------------------------------------------------------------- profiles
def _profiles() -> dict[str, object]:
    return {
        "quintic": QuinticProfile("j", 0.2, -0.4, 1.3),
        "quintic_from_state": QuinticProfile("j", 0.2, -0.4, 1.3, v0=0.7, a0=-2.0),
        "cubic": CubicProfile("j", 0.2, 0.9, 2.0 / 3.0),
        "trapezoid": TrapezoidProfile("j", 0.3, -0.5, 1.7, max_velocity=1.0, max_acceleration=2.5),
        "trapezoid_triangle": TrapezoidProfile("j", 0.0, 1.0, 2.0, max_velocity=2.0, max_acceleration=1.0),
        "spline": SplineProfile("j", [0.0, 0.4, 1.1, 2.0], [0.1, 0.5, -0.2, 0.3]),
        "sinusoid": SinusoidProfile("j", 0.1, 0.2, 1.5, 1.7, phase_rad=0.3),
        "step": StepProfile("j", 0.1, 0.6, 0.35),
    }


PROFILE_KEYS = list(_profiles())


def _away_from_jumps(prof, t: np.ndarray, margin: float) -> np.ndarray:
    bps = np.asarray(prof.breakpoints_ns + prof.jumps_ns) / 1e9
    return t[np.min(np.abs(t[:, None] - bps[None, :]), axis=1) > margin]


@pytest.mark.parametrize("key", PROFILE_KEYS)
def test_profile_derivatives_match_finite_differences(key: str) -> None:
    prof = _profiles()[key]
    h = 1e-6
    t = _away_from_jumps(prof, np.linspace(-0.2, prof.duration_s + 0.3, 997), 3 * h)
    p_m, v_m, _ = prof.evaluate(t - h)
    p_p, v_p, _ = prof.evaluate(t + h)
    _, v, a = prof.evaluate(t)
    np.testing.assert_allclose((p_p - p_m) / (2 * h), v, atol=1e-6)
    np.testing.assert_allclose((v_p - v_m) / (2 * h), a, atol=1e-5)


@pytest.mark.parametrize("key, smooth_upto", [
    ("quintic", 2), ("quintic_from_state", 0), ("cubic", 1), ("trapezoid", 1), ("trapezoid_triangle", 1),
    ("spline", 1), ("sinusoid", 0),
])
def test_profile_continuity_at_breakpoints(key: str, smooth_upto: int) -> None:
    """Position (and velocity, acceleration up to ``smooth_upto``) continuous at every breakpoint."""
    prof = _profiles()[key]
    eps = 1e-9
    bps = np.asarray(prof.breakpoints_ns, dtype=float) / 1e9
    inner = bps[bps > 0] if smooth_upto < 2 and key != "quintic" else bps
    left, right = prof.evaluate(inner - eps), prof.evaluate(inner + eps)
    for order in range(smooth_upto + 1):
        np.testing.assert_allclose(left[order], right[order], atol=1e-6, err_msg=f"derivative {order}")


def test_profile_endpoints_and_hold() -> None:
    for key, prof in _profiles().items():
        if key == "sinusoid":
            continue
        end = prof.evaluate([prof.duration_s, prof.duration_s + 5.0])
        goal = {"spline": 0.3, "step": 0.6, "cubic": 0.9}.get(key, -0.4 if key.startswith("quintic") else
                                                               (-0.5 if key == "trapezoid" else 1.0))
        np.testing.assert_allclose(end[0], goal, atol=1e-12, err_msg=key)
        np.testing.assert_array_equal(end[1], 0.0)
        np.testing.assert_array_equal(end[2], 0.0)
    q = QuinticProfile("j", 1.0, 2.0, 2.0)
    p, v, a = q.evaluate([1.0])
    assert p[0] == pytest.approx(1.5) and v[0] == pytest.approx(0.9375) and a[0] == pytest.approx(0.0, abs=1e-12)


def test_trapezoid_respects_limits_and_shape() -> None:
    tp = TrapezoidProfile("j", 0.0, 1.0, 2.0, max_velocity=0.8, max_acceleration=2.0)
    assert tp.cruise_velocity <= 0.8 and tp.acceleration == pytest.approx(2.0, rel=1e-8)
    _, v, a = tp.evaluate(np.linspace(0, 2, 2001))
    assert np.max(np.abs(v)) <= 0.8 and np.max(np.abs(a)) <= 2.0 * (1 + 1e-8)


@pytest.mark.parametrize("args, match", [
    (dict(max_velocity=1.0, max_acceleration=0.5), r"needs max_acceleration >= 1 rad/s\^2, got 0.5"),
    (dict(max_velocity=0.51, max_acceleration=10.0), r"cruise velocity 0.513\d* rad/s > max_velocity 0.51"),
    (dict(max_velocity=-1.0, max_acceleration=1.0), "max_velocity of jx=-1.0"),
    (dict(max_velocity=1.0, max_acceleration=float("nan")), "max_acceleration of jx=nan is not finite"),
])
def test_infeasible_trapezoid_is_refused(args: dict, match: str) -> None:
    with pytest.raises(ProfileError, match=match):
        TrapezoidProfile("jx", 0.0, 1.0, 2.0, **args)


@pytest.mark.parametrize("make, match", [
    (lambda: QuinticProfile("j2", 0.0, 1.0, 0.0), "move_time of j2=0.0 s must be > 0"),
    (lambda: QuinticProfile("j2", 0.0, float("inf"), 1.0), "goal position of j2=inf is not finite"),
    (lambda: CubicProfile("j2", 0.0, 1.0, -1.0), "must be > 0"),
    (lambda: SplineProfile("j2", [0.0, 1.0, 1.0], [0, 1, 2]), r"strictly increasing: time \[2\]=1.0"),
    (lambda: SplineProfile("j2", [0.5, 1.0], [0, 1]), "first waypoint time must be 0"),
    (lambda: SinusoidProfile("j2", 0.0, 0.1, -1.0, 1.0), "frequency of j2=-1.0 Hz must be > 0"),
    (lambda: SinusoidProfile("j2", 0.0, 0.1, 1e4, 1e3), "exceed the limit"),
    (lambda: StepProfile("j2", 0.0, 1.0, -0.1), "step.delay of j2=-0.1 s must be >= 0"),
])
def test_bad_profiles_are_refused(make, match: str) -> None:
    with pytest.raises(ProfileError, match=match):
        make()


# ---------------------------------------------------------------------------- publisher/sampler agreement
@pytest.mark.parametrize("key", PROFILE_KEYS)
def test_published_trajectory_reproduces_profile_exactly(key: str) -> None:
    """Closed form vs ReferenceTrajectory.from_msg(profiles_to_msg(...)).sample, everywhere but jump nanoseconds."""
    prof = _profiles()[key]
    tr = ReferenceTrajectory.from_msg(profiles_to_msg([prof], START_NS))
    rng = np.random.default_rng(11)
    t_rel = np.sort(np.r_[rng.uniform(-0.5, prof.duration_s + 0.5, 20000),
                          np.asarray(prof.breakpoints_ns) / 1e9, np.arange(0, prof.duration_s, 1e-3)])
    jumps = np.asarray(prof.jumps_ns, dtype=float) / 1e9
    if jumps.size:
        t_rel = t_rel[np.min(np.abs(t_rel[:, None] - (jumps[None, :] - 0.5e-9)), axis=1) > 2e-9]
    want = prof.evaluate(t_rel)
    got = tr.sample(t_rel + START_NS / 1e9, 0)
    if key == "sinusoid":
        tol = (prof.position_error_bound() + 1e-14, 1e-8, 1e-5)
    else:
        tol = (1e-12, 1e-11, 1e-9)
    for order in range(3):
        np.testing.assert_allclose(got[order], want[order], atol=tol[order], rtol=0, err_msg=f"{key} derivative {order}")
    grid = tr.sample_positions(0, START_NS - 100_000_000, 1_000_000, int((prof.duration_s + 0.3) * 1000))
    grid_t = (np.arange(1, grid.size + 1) * 1_000_000 - 100_000_000) / 1e9
    keep = np.min(np.abs(grid_t[:, None] - (jumps[None, :] - 0.5e-9)), axis=1) > 2e-9 if jumps.size else slice(None)
    np.testing.assert_allclose(grid[keep], prof.evaluate(grid_t)[0][keep], atol=tol[0], rtol=0)


def test_multi_joint_grid_keeps_every_joint_exact() -> None:
    profs = [TrapezoidProfile("a", 0.0, 1.0, 2.0, 1.0, 2.0), CubicProfile("b", 0.5, -0.5, 1.3),
             StepProfile("c", 0.0, 0.2, 0.7)]
    tr = profiles_to_trajectory(profs, 0)
    t = np.linspace(-0.1, 2.5, 7919)
    for j, prof in enumerate(profs):
        np.testing.assert_allclose(tr.sample(t, j)[0], prof.evaluate(t)[0], atol=1e-12, rtol=0)


# ---------------------------------------------------------------------------- planner
def test_paper_configuration_plans_table_ii(table_ii: TableII, planner) -> None:
    tr = planner.plan(PlanRequest(profile="quintic", start_positions=table_ii.initial_rad, goal_positions=table_ii.desired_rad,
                                  move_time_s=2.0, start_time_s=0.0))
    p0, v0, a0 = tr.state_at_ns(0)
    np.testing.assert_allclose(p0, table_ii.initial_rad, atol=1e-15)
    np.testing.assert_array_equal(v0, 0.0)
    for t_ns in (2_000_000_000, 10_000_000_000):
        p, v, a = tr.state_at_ns(t_ns)
        np.testing.assert_allclose(p, table_ii.desired_rad, atol=1e-15)
        np.testing.assert_array_equal(v, 0.0)
    assert tr.end_time_ns == 2_000_000_000


@pytest.mark.parametrize("kind", ["cubic", "trapezoid", "sinusoid", "step"])
def test_planner_builds_every_profile(table_ii: TableII, planner, kind: str) -> None:
    req = PlanRequest(profile=kind, start_positions=table_ii.initial_rad, goal_positions=table_ii.desired_rad, move_time_s=3.0,
                      start_time_s=1.0, max_velocity=1.0, max_acceleration=2.0, step_delay_s=0.5)
    tr = planner.plan(req)
    assert tr.start_time_ns == 1_000_000_000
    if kind != "sinusoid":
        np.testing.assert_allclose(tr.state_at_ns(20_000_000_000)[0], table_ii.desired_rad, atol=1e-12)


def test_the_node_defaults_are_table_ii(table_ii: TableII) -> None:
    """The publisher's default start and goal are the paper's, as ``config/paper.yaml`` states them."""
    req = plan_request_from_parameters({})
    assert tuple(req.start_positions) == table_ii.initial_rad
    assert tuple(req.goal_positions) == table_ii.desired_rad


def test_planner_spline_from_example_file(planner) -> None:
    path = CONFIG / "waypoints_example.yaml"
    times, pos = load_waypoints(path, planner.joint_names)
    tr = planner.plan(PlanRequest(profile="spline", waypoints_file=str(path)))
    for t, row in zip(times, pos):
        np.testing.assert_allclose(tr.state_at_ns(int(round(t * 1e9)))[0], row, atol=1e-12)
    np.testing.assert_array_equal(tr.state_at_ns(0)[1], 0.0)


@pytest.mark.parametrize("change, match", [
    (dict(profile="zigzag"), "profile='zigzag' is not one of"),
    (dict(goal_positions=[0.0] * 5), "goal_positions has 5 values but joints has 6"),
    (dict(start_positions=[0.0, float("nan"), 0, 0, 0, 0]), "start_positions for joint2=nan is not finite"),
    (dict(goal_positions=[0.0, 1.0, 0, 0, 0, 0]), r"joint2 reaches 1 rad at t=2 s, above its limit 0.785398"),
    (dict(goal_positions=[-3.0, 0, 0, 0, 0, 0]), "joint1 reaches -3 rad .* below its limit -2.79253"),
    (dict(move_time_s=0.05), r"joint1 needs \|velocity\| 6.54\d* rad/s at t=0.025 s, above its limit 2 rad/s"),
    (dict(start_time_s=-1.0), "start_time=-1.0 s must be >= 0"),
    (dict(profile="spline"), "needs waypoints_file"),
    (dict(profile="spline", waypoints_file="/nonexistent/w.yaml"), "cannot be read"),
])
def test_planner_refuses_bad_requests(table_ii: TableII, planner, change: dict, match: str) -> None:
    base = dict(profile="quintic", start_positions=table_ii.initial_rad, goal_positions=table_ii.desired_rad, move_time_s=2.0)
    with pytest.raises(ProfileError, match=match):
        planner.plan(PlanRequest(**{**base, **change}))


@pytest.mark.parametrize("text, match", [
    ("[1, 2]", "no top-level 'waypoints'"),
    ("waypoints: [{time: 0.0, positions: [0, 0, 0, 0, 0, 0]}]", "at least 2 entries"),
    ("waypoints: [{time: 0.0, positions: [0, 0, 0, 0, 0, 0]}, {time: 1.0, positions: [0, 0]}]",
     r"waypoint \[1\] positions has 2 values, expected 6"),
    ("waypoints: [{time: 0.0, positions: [0, 0, 0, 0, 0, 0]}, {positions: [0, 0, 0, 0, 0, 0]}]",
     r"waypoint \[1\] needs 'time'"),
    ("joints: [joint1]\nwaypoints: []", r"joints \['joint2'"),
    ("waypoints: [{time: 0.0, positions: [0, 0, 0, 0, 0, 0]}, {time: x, positions: [0, 0, 0, 0, 0, 0]}]",
     "non-numeric"),
    ("waypoints: [ {", "not valid YAML"),
])
def test_bad_waypoint_files_are_refused(tmp_path: Path, planner, text: str, match: str) -> None:
    f = tmp_path / "w.yaml"
    f.write_text(text)
    with pytest.raises(ProfileError, match=match):
        planner.plan(PlanRequest(profile="spline", waypoints_file=str(f)))


@pytest.mark.parametrize("kind, t_ns", [
    ("quintic", 700_000_000), ("trapezoid", 400_000_000), ("trapezoid", 1_200_000_000),
    ("cubic", 1_500_000_000), ("sinusoid", 2_345_678_901), ("quintic", 5_000_000_000), ("quintic", 100_000_000),
])
def test_replan_is_continuous_in_position_velocity_acceleration(table_ii: TableII, planner, kind: str, t_ns: int) -> None:
    old = planner.plan(PlanRequest(profile=kind, start_positions=table_ii.initial_rad, goal_positions=table_ii.desired_rad, move_time_s=3.0,
                                   start_time_s=0.2, max_velocity=1.0, max_acceleration=2.0,
                                   sinusoid_amplitude=0.05))
    new = planner.replan(old, t_ns, table_ii.initial_rad, 2.5)
    assert new.start_time_ns == t_ns and new.end_time_ns == t_ns + 2_500_000_000
    for x_old, x_new in zip(old.state_at_ns(t_ns), new.state_at_ns(t_ns)):
        np.testing.assert_allclose(x_new, x_old, atol=1e-12, rtol=0)
    # A sampled horizon straddling the switch sees no jump: old just before, new from the switch on.
    j = 1
    before = old.sample_positions(j, t_ns - 3_000_000, 1_000_000, 3)
    after = new.sample_positions(j, t_ns, 1_000_000, 3)
    seq = np.r_[before, after]
    assert np.max(np.abs(np.diff(seq, 2))) < 1e-5
    np.testing.assert_allclose(new.state_at_ns(new.end_time_ns)[0], table_ii.initial_rad, atol=1e-12)


def test_replan_refuses_wrong_goal_length(table_ii: TableII, planner) -> None:
    old = planner.plan(PlanRequest(start_positions=table_ii.initial_rad, goal_positions=table_ii.desired_rad))
    with pytest.raises(ProfileError, match="goal_positions has 2 values"):
        planner.replan(old, 0, [0.0, 1.0], 2.0)


def test_limits_come_from_the_robot_file(table_ii: TableII, limits) -> None:
    assert limits.joint_names == ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
    assert np.all(limits.position_min_rad < table_ii.initial_rad) and np.all(np.asarray(table_ii.desired_rad) < limits.position_max_rad)
    from puma_sim.robot import load_robot

    robot = load_robot()
    np.testing.assert_array_equal(limits.position_min_rad, robot.q_min_rad)
    np.testing.assert_array_equal(limits.position_max_rad, robot.q_max_rad)
    np.testing.assert_array_equal(limits.velocity_max_rad_s, robot.qd_max_rad_s)
    assert np.all(limits.velocity_max_rad_s >= 1.0), "PUMA 560 joint rates are of the order of rad/s"
    with pytest.raises(ProfileError, match="joint 'elbow' is not a joint of the robot"):
        TrajectoryPlanner(["joint1", "elbow"], limits)
