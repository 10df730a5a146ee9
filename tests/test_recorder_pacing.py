"""The lockstep loop's flow control to the recorder (puma_sim.recorder_pacing), without ROS."""
from __future__ import annotations

import struct

import pytest

from gpc_msgs_py.cdr import header_stamp_ns
from gpc_msgs_py.contract import RECORDER_PROGRESS_EVERY, STREAM_DEPTH
from puma_sim.parameters import PARAMETERS
from puma_sim.recorder_pacing import RecorderPacer

DT_NS = 1_000_000


@pytest.fixture
def pacer() -> RecorderPacer:
    return RecorderPacer(limit_states=100, dt_ns=DT_NS, stall_timeout_s=2.0)


def test_never_holds_before_the_first_report(pacer: RecorderPacer) -> None:
    assert not pacer.hold(10_000 * DT_NS, 0.0)
    assert pacer.lag_states(10_000 * DT_NS) == 0
    assert "no progress report" in pacer.summary()


def test_a_recorder_known_to_report_holds_from_state_0(pacer: RecorderPacer) -> None:
    """A recorder starved from the start (behind a flood) has reported nothing: state k is k + 1 ahead of it."""
    pacer.expect_reports(0.0)
    assert pacer.lag_states(0) == 1
    assert not pacer.hold(99 * DT_NS, 0.1)
    assert pacer.hold(100 * DT_NS, 0.2)
    pacer.progress(0, 0.5)
    assert not pacer.hold(100 * DT_NS, 0.6)
    pacer.expect_reports(0.7)  # after a report, no effect
    assert pacer.recorded_ns == 0


def test_holds_beyond_the_limit_and_releases_on_progress(pacer: RecorderPacer) -> None:
    pacer.progress(0, 0.0)
    assert not pacer.hold(100 * DT_NS, 0.1)
    assert pacer.hold(101 * DT_NS, 0.2)
    assert pacer.hold(101 * DT_NS, 0.7)
    pacer.progress(50 * DT_NS, 1.0)
    assert not pacer.hold(101 * DT_NS, 1.2)
    assert pacer.holds == 1
    assert pacer.held_s == pytest.approx(1.0)
    assert pacer.max_lag_states == 101
    assert pacer.gave_up is None


def test_an_older_report_never_moves_the_progress_back(pacer: RecorderPacer) -> None:
    pacer.progress(500 * DT_NS, 0.0)
    pacer.progress(20 * DT_NS, 0.1)
    assert pacer.recorded_ns == 500 * DT_NS


def test_a_stalled_recorder_is_given_up_and_the_loop_goes_on(pacer: RecorderPacer) -> None:
    pacer.progress(0, 0.0)
    assert pacer.hold(300 * DT_NS, 1.0)
    assert pacer.hold(300 * DT_NS, 2.9)
    assert not pacer.hold(300 * DT_NS, 3.1)
    assert pacer.gave_up is not None and "no progress for 2 s" in pacer.gave_up and "300 states ahead" in pacer.gave_up
    assert not pacer.hold(10_000 * DT_NS, 3.2)


def test_progress_while_held_keeps_it_waiting_past_the_stall_timeout(pacer: RecorderPacer) -> None:
    pacer.progress(0, 0.0)
    for i in range(1, 10):
        pacer.progress(i * DT_NS, float(i))
        assert pacer.hold(1_000 * DT_NS, float(i) + 0.5)
    assert pacer.gave_up is None


def test_limit_zero_never_holds() -> None:
    pacer = RecorderPacer(limit_states=0, dt_ns=DT_NS, stall_timeout_s=1.0)
    pacer.progress(0, 0.0)
    assert not pacer.hold(10**6 * DT_NS, 1.0)
    assert pacer.summary() == "recorder pacing off"


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"limit_states": -1}, "limit_states=-1 must be >= 0"),
    ({"dt_ns": 0}, "dt_ns=0 must be > 0"),
    ({"stall_timeout_s": 0.0}, "stall_timeout_s=0.0 must be > 0"),
])
def test_bad_settings_are_refused(kwargs: dict[str, float], match: str) -> None:
    args = {"limit_states": 10, "dt_ns": DT_NS, "stall_timeout_s": 1.0, **kwargs}
    with pytest.raises(ValueError, match=match):
        RecorderPacer(**args)  # type: ignore[arg-type]


def test_the_limit_leaves_the_reliable_histories_room() -> None:
    spec = PARAMETERS["recorder_lag_limit"]
    # A held loop is at most limit + one report interval ahead of what the recorder took.
    assert spec.int_range is not None
    assert spec.int_range[1] + RECORDER_PROGRESS_EVERY < STREAM_DEPTH


@pytest.mark.parametrize("endianness", ["<", ">"])
def test_the_recorder_reads_the_stamp_from_the_cdr_header(endianness: str) -> None:
    encapsulation = b"\x00\x01\x00\x00" if endianness == "<" else b"\x00\x00\x00\x00"
    data = encapsulation + struct.pack(endianness + "iI", 12, 345_000_000) + b"\x00" * 16
    assert header_stamp_ns(data) == 12_345_000_000
