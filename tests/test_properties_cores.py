"""Property-based tests (hypothesis) on the ROS-free cores that guard the loop against bad input.

- ``parse_joint_state`` / ``parse_effort_command``: on any message they raise nothing but
  :class:`MessageError`, and accept exactly the messages an independent oracle calls valid.
- ``GPCConfig.validate``: on any field values it raises nothing but ``ValueError``; an accepted config
  builds a :class:`JointGPC` whose steps give finite inputs within ``[u_min, u_max]``.
- ``ReferenceTrajectory.from_knots``: raises nothing but :class:`TrajectoryError`; an accepted
  trajectory passes through its knots and samples finitely.
- ``BagReader`` on truncated or byte-corrupted copies of a real bag: raises nothing but
  :class:`BagError`, never hangs (a 10 s alarm per read), and never returns different data silently.
"""
from __future__ import annotations

import math
import shutil
from dataclasses import replace
import signal
from pathlib import Path
from collections import Counter
from typing import Any, Callable, Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, example, given, settings
from hypothesis import strategies as st

from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import MAX_JOINTS_PER_MESSAGE, parse_effort_command, parse_joint_state
from gpc_msgs_py.trajectory import ReferenceTrajectory, TrajectoryError

PROFILE = settings(deadline=None, max_examples=150, suppress_health_check=[HealthCheck.too_slow])

# ------------------------------------------------------------------------------------------------ messages
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
names_st = st.lists(st.one_of(st.sampled_from(JOINT_NAMES), st.sampled_from(["", "wrist9", "JOINT1"]), st.text(max_size=6)),
                    max_size=8) | st.builds(lambda n: [f"j{i}" for i in range(n)], st.integers(60, 70))


@st.composite
def joint_states(draw: Any):
    from sensor_msgs.msg import JointState

    names = draw(names_st)
    n = len(names)
    lengths = st.sampled_from(sorted({0, n, max(n - 1, 0), n + 1}))
    finite_mostly = st.one_of(st.floats(-1e3, 1e3), any_float) if draw(st.booleans()) else st.floats(-1e3, 1e3)
    msg = JointState()
    msg.name = names
    for field in ("position", "velocity", "effort"):
        size = draw(lengths)
        setattr(msg, field, draw(st.lists(finite_mostly, min_size=size, max_size=size)))
    msg.header.stamp.sec = draw(st.integers(-2**31, 2**31 - 1))
    msg.header.stamp.nanosec = draw(st.integers(0, 999_999_999))
    return msg


def _oracle_state(msg: Any, known: tuple[str, ...] | None, require: tuple[str, ...]) -> bool:
    names = list(msg.name)
    n = len(names)
    if n == 0 or n > MAX_JOINTS_PER_MESSAGE or len(set(names)) != n:
        return False
    if known is not None and any(j not in known for j in names):
        return False
    for field in ("position", "velocity", "effort"):
        values = list(getattr(msg, field))
        if not values:
            if field in require:
                return False
            continue
        if len(values) != n or not all(math.isfinite(v) for v in values):
            return False
    return True


FIELDS = ("position", "velocity", "effort")
LIMITS = (97.6, 186.4, 89.4, 24.2, 20.1, 21.3)
MIN_SHARE = 0.10  # each property must run on at least this share of valid (and of invalid) cases (~15-25 % achieved)


@st.composite
def valid_joint_states(draw: Any, known: tuple[str, ...] | None, require: tuple[str, ...],
                       limits: Sequence[float] | None = None):
    """A message the parser must accept, by construction (unique known names, finite full fields)."""
    from sensor_msgs.msg import JointState

    if known is not None:
        names = draw(st.lists(st.sampled_from(known), min_size=1, max_size=len(known), unique=True))
    else:
        names = draw(st.lists(st.text(min_size=1, max_size=6), min_size=1, max_size=MAX_JOINTS_PER_MESSAGE, unique=True))
    msg = JointState()
    msg.name = names
    for field in FIELDS:
        if field not in require and draw(st.booleans()):
            continue
        if field == "effort" and limits is not None:
            values = [draw(st.floats(-LIMITS[JOINT_NAMES.index(j)], LIMITS[JOINT_NAMES.index(j)])) for j in names]
        else:
            values = draw(st.lists(st.floats(-1e3, 1e3), min_size=len(names), max_size=len(names)))
        setattr(msg, field, values)
    msg.header.stamp.sec = draw(st.integers(-2**31, 2**31 - 1))
    msg.header.stamp.nanosec = draw(st.integers(0, 999_999_999))
    return msg


DEFECTS = ("no_names", "duplicate", "unknown", "too_many", "length", "non_finite", "missing_required", "over_limit")


@st.composite
def invalid_joint_states(draw: Any, known: tuple[str, ...] | None, require: tuple[str, ...],
                         limits: Sequence[float] | None = None):
    """A valid message with exactly one defect the parser must refuse; returns ``(msg, defect)``."""
    msg = draw(valid_joint_states(known, require, limits))
    defects = [d for d in DEFECTS if (d != "unknown" or known is not None) and (d != "missing_required" or require)
               and (d != "over_limit" or limits is not None)]
    defect = draw(st.sampled_from(defects))
    names = list(msg.name)
    present = [f for f in FIELDS if len(getattr(msg, f))] or ["position"]
    if defect == "no_names":
        msg.name = []
    elif defect == "duplicate":
        msg.name = names + [draw(st.sampled_from(names))]
    elif defect == "unknown":
        msg.name = names[:-1] + [draw(st.sampled_from(["", "wrist9", "JOINT1", "joint7"]))]
    elif defect == "too_many":
        msg.name = [f"j{i}" for i in range(MAX_JOINTS_PER_MESSAGE + 1)]
    elif defect == "length":
        field = draw(st.sampled_from(present))
        values = list(getattr(msg, field)) or [0.0] * len(names)
        setattr(msg, field, values + [0.0] if draw(st.booleans()) or len(values) == 1 else values[:-1])
    elif defect == "non_finite":
        field = draw(st.sampled_from(present))
        values = list(getattr(msg, field)) or [0.0] * len(names)
        values[draw(st.integers(0, len(values) - 1))] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        setattr(msg, field, values)
    elif defect == "missing_required":
        setattr(msg, draw(st.sampled_from(require)), [])
    elif defect == "over_limit":
        i = draw(st.integers(0, len(names) - 1))
        effort = list(msg.effort)
        effort[i] = LIMITS[JOINT_NAMES.index(names[i])] * draw(st.floats(1.0 + 1e-9, 1e3)) * draw(st.sampled_from([1, -1]))
        msg.effort = effort
    return msg, defect


def _run_and_count(prop: Callable[[], None], counts: Counter) -> None:
    prop()
    total = sum(counts.values())
    assert total >= 100, counts
    assert counts["valid"] >= MIN_SHARE * total and counts["invalid"] >= MIN_SHARE * total, counts


REQUIRES = [(), ("position",), ("position", "velocity")]


@pytest.mark.parametrize("require", REQUIRES)
@pytest.mark.parametrize("known", [JOINT_NAMES, None], ids=["known", "any-names"])
def test_parse_joint_state_accepts_exactly_the_valid(known: tuple[str, ...] | None, require: tuple[str, ...]) -> None:
    counts: Counter = Counter()

    @PROFILE
    @given(case=st.one_of(valid_joint_states(known, require).map(lambda m: (m, None)),
                          invalid_joint_states(known, require), joint_states().map(lambda m: (m, "random"))))
    def prop(case: tuple[Any, str | None]) -> None:
        msg, defect = case
        valid = _oracle_state(msg, known, require)
        if defect is not None and defect != "random":
            assert not valid, f"oracle misses the {defect} defect: {msg}"
        elif defect is None:
            assert valid, f"oracle refuses a valid message: {msg}"
        counts["valid" if valid else "invalid"] += 1
        event(f"defect={defect}")
        try:
            sample = parse_joint_state(msg, known_joints=known, require=require)
        except MessageError:
            assert not valid, f"valid message rejected: {msg}"
            return
        assert valid, f"invalid message ({defect}) accepted: {msg}"
        assert sample.names == tuple(msg.name)
        assert sample.stamp_ns == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for field, arr in (("position", sample.position_rad), ("velocity", sample.velocity_rad_s), ("effort", sample.effort_nm)):
            values = list(getattr(msg, field))
            if values:
                np.testing.assert_array_equal(arr, values)
            else:
                assert arr is None

    _run_and_count(prop, counts)


def test_parse_effort_command_accepts_exactly_the_valid() -> None:
    counts: Counter = Counter()
    require = ("effort",)

    def oracle(msg: Any) -> bool:
        return _oracle_state(msg, JOINT_NAMES, require) and all(
            abs(tau) <= LIMITS[JOINT_NAMES.index(j)] for j, tau in zip(msg.name, msg.effort))

    @PROFILE
    @given(case=st.one_of(valid_joint_states(JOINT_NAMES, require, LIMITS).map(lambda m: (m, None)),
                          invalid_joint_states(JOINT_NAMES, require, LIMITS),
                          joint_states().map(lambda m: (m, "random"))))
    def prop(case: tuple[Any, str | None]) -> None:
        msg, defect = case
        valid = oracle(msg)
        if defect is None:
            assert valid, f"oracle refuses a valid command: {msg}"
        elif defect != "random":
            assert not valid, f"oracle misses the {defect} defect: {msg}"
        counts["valid" if valid else "invalid"] += 1
        event(f"defect={defect}")
        try:
            sample = parse_effort_command(msg, known_joints=JOINT_NAMES, effort_limits_nm=LIMITS)
        except MessageError:
            assert not valid, f"valid command rejected: {msg}"
            return
        assert valid, f"invalid command ({defect}) accepted: {msg}"
        np.testing.assert_array_equal(sample.effort_nm, list(msg.effort))

    _run_and_count(prop, counts)


def test_huge_arrays_are_refused_cheaply() -> None:
    from sensor_msgs.msg import JointState

    msg = JointState()
    msg.name = [f"j{i}" for i in range(100_000)]
    msg.position = [0.0] * 100_000
    with pytest.raises(MessageError, match="name has 100000 entries, more than the limit 64"):
        parse_joint_state(msg, known_joints=JOINT_NAMES)
    msg.name = ["joint1"]
    with pytest.raises(MessageError, match="position has 100000 values but name has 1"):
        parse_joint_state(msg, known_joints=JOINT_NAMES)


# ------------------------------------------------------------------------------------------------ GPCConfig
weird = st.one_of(st.none(), st.text(max_size=3), st.booleans(), any_float, st.integers(-10, 10))
small_int = st.one_of(st.integers(-3, 40), weird)
pos_float = st.one_of(st.floats(1e-12, 1e3), any_float, weird)


@st.composite
def gpc_configs(draw: Any):
    from gpc_controller.controller import GPCConfig

    lim = draw(st.floats(1.0, 200.0))
    fields: dict[str, Any] = dict(
        mode=draw(st.one_of(st.sampled_from(["nr", "rls"]), weird)),
        N1=draw(small_int), N2=draw(small_int), Nu=draw(small_int),
        lam=draw(st.one_of(pos_float, st.lists(st.floats(1e-10, 1.0), min_size=0, max_size=4).map(tuple))),
        a=draw(st.one_of(st.just((-2.0, 1.0)), st.lists(st.floats(-3.0, 3.0), max_size=3).map(tuple))),
        b=draw(st.one_of(st.just((1e-7, 1e-7)), st.lists(st.one_of(st.floats(-1e-5, 1e-5), any_float), max_size=3).map(tuple))),
        delay=draw(st.one_of(st.integers(-1, 3), weird)),
        adapt=draw(st.one_of(st.booleans(), weird)),
        u_min=draw(st.one_of(st.just(-lim), any_float)), u_max=draw(st.one_of(st.just(lim), any_float)),
        u_init=draw(st.one_of(st.floats(-lim, lim), any_float)),
        rls_forgetting=draw(st.one_of(st.floats(0.5, 1.0), any_float)),
        rls_delta=draw(pos_float), nr_s=draw(st.one_of(st.floats(0.0, 1e-6), any_float)),
        nr_max_iter=draw(st.one_of(st.integers(-1, 30), weird)),
    )
    if draw(st.booleans()):
        fields["t"] = draw(st.lists(st.floats(-2.0, 2.0), max_size=2).map(tuple))
    return GPCConfig(**fields)


@settings(deadline=None, max_examples=200, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=gpc_configs())
@example(cfg={"Nu": None})
@example(cfg={"N2": "20"})
@example(cfg={"lam": "big"})
def test_gpc_config_validate_raises_only_value_errors(cfg: Any) -> None:
    from gpc_controller.controller import GPCConfig

    if isinstance(cfg, dict):
        cfg = GPCConfig(**cfg)
    try:
        cfg.validate()
    except ValueError:
        pass


# A(q^-1) of the plant model: the shipped double integrator, or a polynomial with roots in |z| <= 1
# (integrators and stable poles), the models a plant identification gives; unstable ones only in
# test_nr_step_at_an_input_bound.
plant_a = st.one_of(st.just((-2.0, 1.0)), st.lists(st.floats(-1.0, 1.0), max_size=3).map(
    lambda roots: tuple(np.poly(roots)[1:].tolist()) if roots else ()))


@st.composite
def valid_gpc_configs(draw: Any):
    """A configuration ``validate()`` must accept, by construction (random but consistent fields)."""
    from gpc_controller.controller import GPCConfig
    from gpc_controller.errors import SolverError

    delay = draw(st.integers(0, 2))
    N1 = draw(st.integers(1, 3))
    N2 = draw(st.integers(max(N1, delay + 1), 30))
    Nu = draw(st.integers(1, min(N2, 5)))
    lam = draw(st.one_of(st.floats(1e-10, 1.0), st.lists(st.floats(1e-10, 1.0), min_size=1, max_size=1).map(tuple),
                         st.lists(st.floats(1e-10, 1.0), min_size=Nu, max_size=Nu).map(tuple)))
    b0 = draw(st.floats(1e-8, 1e-5)) * draw(st.sampled_from([1.0, -1.0]))
    b = (b0, *draw(st.lists(st.floats(-1e-5, 1e-5), max_size=2)))
    roots = draw(st.lists(st.floats(-0.95, 0.95), max_size=2))
    t = tuple(np.poly(roots)[1:].tolist()) if roots else ()
    lim = draw(st.floats(1.0, 200.0))
    u_min = -lim * draw(st.floats(0.1, 1.0))
    a = draw(plant_a)
    terminal = draw(st.sampled_from(["lq", "none"]))
    if terminal == "lq":  # its horizon conditions: N2 - na >= N1, N2 >= Nu + nb + delay
        N2 = max(N2, N1 + len(a), Nu + len(b) - 1 + delay)
    cfg = GPCConfig(
        mode=draw(st.sampled_from(["nr", "rls"])), N1=N1, N2=N2, Nu=Nu, lam=lam,
        lam_relative=draw(st.booleans()), terminal=terminal, a=a, b=b, t=t,
        delay=delay, adapt=draw(st.booleans()), u_min=u_min, u_max=lim, u_init=draw(st.floats(u_min, lim)),
        rls_forgetting=draw(st.floats(0.5, 1.0, exclude_min=True)), rls_delta=draw(st.floats(1e-8, 1e3)),
        rls_scaled_prior=draw(st.booleans()), nr_s=draw(st.floats(1e-15, 1e-6)), nr_max_iter=draw(st.integers(1, 30)),
    )
    if cfg.lam_relative and cfg.lam_scale() == 0.0:
        cfg = replace(cfg, lam_relative=False)  # b summing to 0 has no relative scale (refused with a reason)
    if terminal == "lq":
        try:
            cfg.terminal_factor()
        except SolverError:  # a model whose Riccati equation has no solution is refused (with the reason)
            cfg = replace(cfg, terminal="none")
    return cfg


# field -> values that make an otherwise valid configuration invalid
INVALID_FIELDS: dict[str, list[Any]] = {
    "mode": ["NR", "", None, 1],
    "N1": [0, -1, 1.5, None, True, math.nan],
    "N2": [0, 1001, "20", math.inf],
    "Nu": [0, 1000, None],
    "lam": [0.0, -1e-8, math.nan, math.inf, (1e-8, 1e-8, 1e-8, 1e-8, 1e-8, 1e-8, 1e-8)],
    "b": [(), (0.0, 1e-7), (math.nan,), (1e-7, math.inf)],
    "a": [(math.nan,), (-2.0, math.inf)],
    "t": [(-2.0, 1.0), (1.5,), (math.nan,), ("x",)],
    "delay": [-1, 0.5, 1000],
    "u_min": [math.nan, -math.inf, 1e6],
    "u_max": [math.inf, -1e6],
    "u_init": [math.nan, 1e6, -1e6],
    "rls_forgetting": [0.0, 1.0 + 1e-9, -0.5, math.nan],
    "rls_delta": [0.0, -1.0, math.inf],
    "nr_s": [0.0, -1e-12, math.nan, math.inf],
    "nr_max_iter": [0, -1, 2.5],
    "terminal": ["LQ", "", None],
}


def test_nr_without_barrier_is_refused_or_steps_within_limits() -> None:
    from gpc_controller.controller import GPCConfig, GPCConfigError, JointGPC

    cfg = GPCConfig(mode="nr", N1=1, N2=20, Nu=3, lam=1e-8, a=(-2.0, 1.0), b=(1e-7, 1e-7),
                    u_min=-10.0, u_max=10.0, u_init=0.0, nr_s=0.0)
    try:
        cfg.validate()
    except GPCConfigError:
        return
    ctrl = JointGPC(cfg)
    for _ in range(15):
        res = ctrl.step(0.0, np.full(cfg.N2, 0.5))  # far target: the input limit is active
        assert cfg.u_min <= res.u_nm <= cfg.u_max


def test_valid_gpc_configs_are_accepted_and_step_finitely_within_limits() -> None:
    from gpc_controller.controller import JointGPC

    counts: Counter = Counter()

    @settings(deadline=None, max_examples=200, suppress_health_check=[HealthCheck.too_slow])
    @given(cfg=valid_gpc_configs(), target=st.floats(-0.5, 0.5))
    def prop(cfg: Any, target: float) -> None:
        cfg.validate()
        event(f"mode={cfg.mode} adapt={bool(cfg.adapt)} T={'1' if not cfg.t else len(cfg.t)}")
        ctrl = JointGPC(cfg)
        y = 0.0
        at_limit = False
        for _ in range(15):
            res = ctrl.step(y, np.full(cfg.N2, target))
            assert math.isfinite(res.u_nm), (cfg, res)
            assert cfg.u_min <= res.u_nm <= cfg.u_max, (cfg, res)
            at_limit |= res.u_nm in (cfg.u_min, cfg.u_max) or abs(res.u_nm) > 0.99 * min(-cfg.u_min, cfg.u_max)
            y += 1e-7 * res.u_nm
        counts["stepped"] += 1
        counts["near_a_limit"] += at_limit

    prop()
    assert counts["stepped"] >= 150, counts
    assert counts["near_a_limit"] >= 20, f"the input limits must be exercised: {counts}"


# Two valid configurations on which N-R used to raise ZeroDivisionError from step() (found by the
# property above): the step test divided by the distance to a bound the iterate had rounded onto.
NR_BOUND_DEFECTS = {
    "double-integrator-tiny-barrier": dict(N1=1, N2=24, Nu=2, lam=0.125, a=(-2.0, 1.0), b=(6.257010862701111e-06,),
                                           u_min=-1.0, u_max=1.0, u_init=0.0, nr_s=1e-15, nr_max_iter=3),
    "unstable-model": dict(N1=1, N2=18, Nu=1, lam=1.0, a=(3.0,), b=(1e-8, 9.5e-6), u_min=-1.0, u_max=1.0,
                           u_init=0.999, nr_s=1.6e-7, nr_max_iter=3),
}


@pytest.mark.parametrize("fields", list(NR_BOUND_DEFECTS.values()), ids=list(NR_BOUND_DEFECTS))
def test_nr_step_at_an_input_bound(fields: dict[str, Any]) -> None:
    from gpc_controller.controller import GPCConfig, JointGPC

    cfg = GPCConfig(mode="nr", **fields)
    cfg.validate()
    ctrl = JointGPC(cfg)
    y = 0.0
    for _ in range(15):
        res = ctrl.step(y, np.full(cfg.N2, 0.5))
        assert cfg.u_min <= res.u_nm <= cfg.u_max
        y += 1e-7 * res.u_nm


@pytest.mark.parametrize("field", sorted(INVALID_FIELDS))
def test_one_bad_field_makes_a_valid_config_invalid(field: str) -> None:
    from dataclasses import replace

    from gpc_controller.controller import GPCConfigError

    @settings(deadline=None, max_examples=25, suppress_health_check=[HealthCheck.too_slow])
    @given(cfg=valid_gpc_configs(), value=st.sampled_from(INVALID_FIELDS[field]))
    def prop(cfg: Any, value: Any) -> None:
        cfg.validate()
        with pytest.raises(GPCConfigError):
            replace(cfg, **{field: value}).validate()

    prop()


# ------------------------------------------------------------------------------------------------ trajectory
@st.composite
def knots(draw: Any):
    names = draw(st.one_of(st.lists(st.sampled_from(JOINT_NAMES), min_size=0, max_size=4), st.just(["joint1", ""])))
    k = draw(st.integers(0, 5))
    n = len(names)
    shape_ok = draw(st.booleans())
    t = draw(st.lists(st.one_of(st.floats(0.0, 20.0), any_float), min_size=k, max_size=k))
    if draw(st.booleans()):
        t = sorted(t)

    def arr() -> list:
        rows = k if shape_ok or draw(st.booleans()) else k + 1
        return draw(st.lists(st.lists(st.one_of(st.floats(-3.0, 3.0), any_float) if draw(st.booleans()) else st.floats(-3.0, 3.0),
                                      min_size=n, max_size=n), min_size=rows, max_size=rows))

    start = draw(st.one_of(st.integers(0, 10**10), st.integers(-5, -1)))
    return names, start, t, arr(), arr(), arr()


@st.composite
def valid_knots(draw: Any):
    """Knots ``from_knots`` must accept, by construction: distinct names, increasing times, finite values."""
    names = draw(st.lists(st.sampled_from(JOINT_NAMES), min_size=1, max_size=len(JOINT_NAMES), unique=True))
    k = draw(st.integers(1, 5))
    t0 = draw(st.floats(0.0, 5.0))
    gaps = draw(st.lists(st.floats(1e-3, 5.0), min_size=k - 1, max_size=k - 1))
    t = np.cumsum([t0, *gaps]).tolist()
    values = st.lists(st.lists(st.floats(-3.0, 3.0), min_size=len(names), max_size=len(names)), min_size=k, max_size=k)
    start = draw(st.integers(0, 10**10))
    return names, start, t, draw(values), draw(values), draw(values)


def _check_trajectory(traj: ReferenceTrajectory, names: list, start: int, p: list, bound: float = math.inf) -> None:
    pos = np.asarray(p, dtype=float)
    assert len(traj.knot_times_ns) == len(p)
    for k, t_k in enumerate(traj.knot_times_ns):
        q, _qd, _qdd = traj.state_at_ns(int(start + t_k))
        np.testing.assert_allclose(q, pos[k], rtol=1e-9, atol=1e-9)
    dt_ns = 1_000_000
    for j in range(len(names)):
        ys = traj.sample_positions(j, max(start - 5 * dt_ns, 0), dt_ns, 50)
        assert ys.shape == (50,) and np.all(np.isfinite(ys))
        assert np.max(np.abs(ys)) <= bound


@PROFILE
@given(args=valid_knots())
def test_valid_knots_are_accepted_and_pass_through_their_knots(args: tuple) -> None:
    names, start, t, p, v, a = args
    traj = ReferenceTrajectory.from_knots(names, start, t, p, v, a)
    event(f"knots={len(t)}")
    # quintic segments of <= 5 s between knot values, rates and accelerations within 3: bounded
    _check_trajectory(traj, names, start, p, bound=3.0 + 3.0 * 5.0 + 3.0 * 25.0)


def test_from_knots_raises_only_trajectory_error_and_accepted_ones_sample_finitely() -> None:
    counts: Counter = Counter()

    @PROFILE
    @given(args=st.one_of(valid_knots(), knots()))
    def prop(args: tuple) -> None:
        names, start, t, p, v, a = args
        try:
            traj = ReferenceTrajectory.from_knots(names, start, t, p, v, a)
        except TrajectoryError:
            counts["invalid"] += 1
            return
        counts["valid"] += 1
        _check_trajectory(traj, names, start, p)

    _run_and_count(prop, counts)


# ------------------------------------------------------------------------------------------------ bag reader
class _Hang(Exception):
    pass


def _alarm(_signum: int, _frame: Any) -> None:
    raise _Hang()


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    from test_bag_roundtrip import write_bag

    path = tmp_path_factory.mktemp("prop") / "small"
    write_bag(path, 12, compression="zstd", chunk_size=800)
    return path, _read_all(path)


def _read_all(path: Path) -> list:
    from gpc_msgs_py.bag import BagReader

    with BagReader(path) as reader:
        out = [(t, bytes(m), lg, pb) for t, m, lg, pb in reader.messages(raw=True)]
        list(reader.messages())  # deserialisation too
        return out


def _guarded_read(path: Path) -> list | None:
    """Read all messages within 10 s; ``None`` for a BagError; any other exception propagates."""
    from gpc_msgs_py.bag import BagError

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, 10.0)
    try:
        return _read_all(path)
    except BagError:
        return None
    except _Hang:
        pytest.fail(f"reading {path} hung for more than 10 s")
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


@settings(deadline=None, max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(cut=st.floats(0.0, 1.0, exclude_max=True), flips=st.lists(st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.integers(1, 255)), max_size=3))
def test_bag_reader_on_damaged_copies_gives_bag_error_or_the_same_data(small_bag: tuple[Path, list], tmp_path_factory, cut: float, flips: list) -> None:
    src, expected = small_bag
    bag = tmp_path_factory.mktemp("damaged") / "small"
    shutil.copytree(src, bag)
    f = bag / "small_0.mcap"
    data = bytearray(f.read_bytes())
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    truncate = bool(flips) is False or cut > 0.5
    if truncate:
        data = data[: int(cut * len(data))]
    assume(bytes(data) != f.read_bytes())
    f.write_bytes(bytes(data))
    got = _guarded_read(bag)
    if got is not None:
        assert got == expected, "a damaged bag was read as different data without a BagError"
    shutil.rmtree(bag.parent)
