"""StatusAggregator: one status message per `every` steps that carries every step it covers, and its totals."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from gpc_msgs_py.errors import MessageError
from gpc_msgs_py.messages import make_joint_state
from gpc_msgs_py.status import (
    AGGREGATE_FIELDS,
    STATUS_FIELDS,
    ControllerStatus,
    StatusAggregator,
    StatusEncoder,
    StatusTotals,
    decode_status,
    encode_status,
)


def random_steps(n: int, seed: int = 7) -> list[tuple]:
    """``n`` StatusEncoder.encode argument tuples with varied iterations, flags and solve times."""
    rng = np.random.default_rng(seed)
    steps = []
    for k in range(n):
        theta = tuple(rng.normal(size=4).tolist())
        steps.append((1_000_000 * (k + 1), "nr", float(rng.random()), int(rng.integers(0, 21)),
                      bool(rng.random() > 0.2), float(rng.uniform(5.0, 900.0)), float(rng.normal()),
                      float(rng.normal()), float(rng.normal()), float(rng.normal()), float(rng.random()),
                      bool(rng.random() > 0.9), theta))
    return steps


def test_every_one_is_the_per_step_message_plus_its_totals() -> None:
    agg, enc = StatusAggregator(1), StatusEncoder()
    for args in random_steps(30):
        msg = agg.add(*args)
        assert msg is not None and agg.pending == 0
        ref = enc.encode(*args)
        n = len(STATUS_FIELDS)
        assert list(msg.name) == [*STATUS_FIELDS, *AGGREGATE_FIELDS, *list(ref.name)[n:]]
        np.testing.assert_array_equal(msg.position[:n], ref.position[:n])
        np.testing.assert_array_equal(msg.position[n + len(AGGREGATE_FIELDS):], ref.position[n:])
        st = decode_status(msg)
        one = decode_status(ref)
        assert st.totals == one.covered
        assert st.totals.steps == 1 and st.totals.solve_time_us_sum == args[5] == st.totals.solve_time_us_max
        assert st == ControllerStatus(**{**one.__dict__, "totals": one.covered})
    assert agg.flush() is None


def decoded(msg: JointState | bytes) -> ControllerStatus:
    return decode_status(deserialize_message(msg, JointState) if isinstance(msg, bytes) else msg)


@pytest.mark.parametrize("serialized", [False, True], ids=["message", "serialized"])
@pytest.mark.parametrize("every", [1, 2, 10, 7])
def test_every_n_aggregates_exactly(every: int, serialized: bool) -> None:
    steps = random_steps(95)
    agg = StatusAggregator(every, serialized=serialized)
    out = []
    for args in steps:
        msg = agg.add(*args)
        assert msg is None or isinstance(msg, bytes) == serialized
        if msg is not None:
            out.append(decoded(msg))
    tail = agg.flush()
    if every == 1:
        assert tail is None
    else:
        assert tail is not None and agg.flush() is None
        out.append(decoded(tail))
    assert [s.totals.steps for s in out] == [every] * (95 // every) + ([95 % every] if 95 % every else [])
    start = 0
    for st in out:
        chunk = steps[start:start + st.totals.steps]
        start += st.totals.steps
        last = chunk[-1]
        assert st.stamp_ns == last[0] and st.J == last[2] and st.iterations == last[3] and st.u == last[6]
        assert st.theta == last[12] and st.solve_time_us == last[5] and st.fallback == last[11]
        assert st.totals.solve_time_us_max == max(c[5] for c in chunk)
        np.testing.assert_allclose(st.totals.solve_time_us_sum, sum(c[5] for c in chunk), rtol=1e-15)
        assert st.totals.iterations_sum == sum(c[3] for c in chunk)
        assert st.totals.iterations_max == max(c[3] for c in chunk)
        assert st.totals.not_converged == sum(not c[4] for c in chunk)
        assert st.totals.fallbacks == sum(c[11] for c in chunk)
        assert len(st.rows) == (st.totals.steps if st.totals.steps > 1 else 0)
    assert start == 95
    assert [replace(row, totals=None) for st in out for row in st.each_step] == [
        ControllerStatus(*c[:12], tuple(c[12])) for c in steps]
    total_steps = sum(s.totals.steps for s in out)
    np.testing.assert_allclose(sum(s.totals.solve_time_us_sum for s in out) / total_steps,
                               np.mean([c[5] for c in steps]), rtol=1e-12)


def test_round_trip_of_every_layout_and_old_layout_decodes() -> None:
    totals = StatusTotals(10, 1234.5, 400.0, 37, 9, 2, 1)
    st = ControllerStatus(3_000_000, "nr", 1.5, 2, True, 12.0, -3.0, 0.1, 0.2, 1e-4, 5.0, False, (0.5, -1.0), totals)
    assert decode_status(encode_status(st)) == st
    rows = tuple(ControllerStatus(*c[:12], tuple(c[12])) for c in random_steps(3))
    row_totals = StatusTotals(3, sum(r.solve_time_us for r in rows), max(r.solve_time_us for r in rows),
                              sum(r.iterations for r in rows), max(r.iterations for r in rows),
                              sum(not r.converged for r in rows), sum(r.fallback for r in rows))
    with_rows = replace(rows[-1], totals=row_totals, rows=rows)
    assert decode_status(encode_status(with_rows)) == with_rows
    old = ControllerStatus(3_000_000, "rls", 1.5, 0, False, 12.0, -3.0, 0.1, 0.2, 1e-4, 5.0, True, (0.5,))
    msg = encode_status(old)
    assert list(msg.name) == [*STATUS_FIELDS, "theta.0"]
    got = decode_status(msg)
    assert got == old and got.totals is None
    assert got.covered == StatusTotals(1, 12.0, 12.0, 0, 0, 1, 1)


@pytest.mark.parametrize(("every", "match"), [(0, "every=0 must be"), (1.5, "every=1.5"), (True, "every=True")])
def test_bad_every(every: object, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        StatusAggregator(every)  # type: ignore[arg-type]


def test_bad_mode_and_bad_steps() -> None:
    with pytest.raises(MessageError, match="mode 'fast'"):
        StatusAggregator(3).add(0, "fast", 0, 0, True, 0, 0, 0, 0, 0, 0, False, ())
    names = [*STATUS_FIELDS, *AGGREGATE_FIELDS]
    values = [0.0] * len(STATUS_FIELDS) + [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(MessageError, match="steps=0.0 must be a whole number >= 1"):
        decode_status(make_joint_state(names, 0, position=values))


def test_serialized_is_the_message_and_rows_follow_theta_and_mode_changes() -> None:
    steps = random_steps(9)
    steps[4] = (*steps[4][:12], (1.0, 2.0))  # a reconfiguration mid-message: θ̂ of 2
    steps[6] = (steps[6][0], "rls", *steps[6][2:])
    plain, serialized = StatusAggregator(9), StatusAggregator(9, serialized=True)
    for args in steps[:-1]:
        assert plain.add(*args) is None and serialized.add(*args) is None
    msg, data = plain.add(*steps[-1]), serialized.add(*steps[-1])
    assert isinstance(data, bytes)
    back = deserialize_message(data, JointState)
    assert list(back.name) == list(msg.name) and list(back.position) == list(msg.position)
    assert back.header.stamp == msg.header.stamp and not back.velocity and not back.effort
    st = decode_status(msg)
    assert st.rows == tuple(ControllerStatus(*c[:12], tuple(c[12])) for c in steps)
    assert [r.mode for r in st.rows].count("rls") == 1 and len(st.rows[4].theta) == 2


def _message_with_rows() -> JointState:
    agg = StatusAggregator(3)
    for args in random_steps(2):
        agg.add(*args)
    out = agg.add(*random_steps(3)[2])
    assert isinstance(out, JointState)
    return out


def _altered(name: str | None = None, value: float | None = None, drop_last_row: bool = False) -> JointState:
    msg = _message_with_rows()
    names, values = list(msg.name), list(msg.position)
    if drop_last_row:
        k = names.index("step.2.stamp_offset_ns")
        names, values = names[:k], values[:k]
    if name is not None:
        values[names.index(name)] = value
    return make_joint_state(names, 3_000_000, position=values)


@pytest.mark.parametrize(("msg", "match"), [
    (lambda: _altered(drop_last_row=True), "2 step rows for steps=3"),
    (lambda: _altered("step.1.stamp_offset_ns", -1.0), r"step.1.stamp_offset_ns=-1.0 must be a whole number of ns"),
    (lambda: _altered("step.0.stamp_offset_ns", 0.5), r"step.0.stamp_offset_ns=0.5 must be"),
    (lambda: _altered("step.2.mode", 7.0), "status row 2 mode code 7.0 is not one of"),
    (lambda: make_joint_state([*_message_with_rows().name[:-1], "step.2.extra"], 0,
                              position=list(_message_with_rows().position)), "not the start of step row"),
], ids=["missing row", "negative offset", "fractional offset", "bad mode", "foreign name"])
def test_bad_step_rows_are_refused(msg: object, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode_status(msg())  # type: ignore[operator]


def test_rows_without_totals_are_not_encoded() -> None:
    row = ControllerStatus(1, "nr", 0, 0, True, 1, 0, 0, 0, 0, 0, False, ())
    with pytest.raises(MessageError, match="1 step rows needs their totals"):
        encode_status(replace(row, rows=(row,)))


@pytest.mark.parametrize("every", [1, 10])
def test_prepare_changes_no_byte(every: int) -> None:
    steps = random_steps(2 * every + 3)
    plain, prepared = StatusAggregator(every, serialized=True), StatusAggregator(every, serialized=True)
    prepared.prepare(4)
    prepared.prepare(4)  # idempotent
    out_plain = [plain.add(*a) for a in steps] + [plain.flush()]
    out_prepared = [prepared.add(*a) for a in steps] + [prepared.flush()]
    assert out_prepared == out_plain and any(m is not None for m in out_plain)
