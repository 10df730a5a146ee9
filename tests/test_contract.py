"""The interface contract: names, message builders and validators, status layout."""
from __future__ import annotations

import math

import numpy as np
import pytest

import gpc_msgs_py.contract as contract
from gpc_msgs_py.contract import JOINT_NAMES, TOPIC_TYPES, status_topic
from gpc_msgs_py.errors import ContractError, MessageError
from gpc_msgs_py.messages import (
    MAX_JOINTS_PER_MESSAGE, make_effort_command, make_joint_state, ns_to_stamp, parse_effort_command,
    parse_joint_state, stamp_to_ns,
)
from gpc_msgs_py.status import ControllerStatus, decode_status, encode_status


def test_fixed_names() -> None:
    assert JOINT_NAMES == tuple(f"joint{i}" for i in range(1, 7))
    assert status_topic("joint3") == "/gpc/joint3/status"
    with pytest.raises(ValueError, match="joint7"):
        status_topic("joint7")


def test_topic_types_are_the_documented_table() -> None:
    rows = [line.split() for line in contract.__doc__.splitlines() if line.startswith("``/")]
    documented = {row[0].strip("`"): row[1] for row in rows}
    expected = {("/gpc/<joint>/status" if t.startswith("/gpc/") else t): ty for t, ty in TOPIC_TYPES.items()}
    assert documented == expected
    assert {status_topic(j) for j in JOINT_NAMES} <= TOPIC_TYPES.keys()


@pytest.mark.parametrize("t_ns", [0, 1, 999_999_999, 1_000_000_000, 12_345_678_901_234])
def test_stamp_round_trip(t_ns: int) -> None:
    assert stamp_to_ns(ns_to_stamp(t_ns)) == t_ns


def test_joint_state_round_trip() -> None:
    msg = make_joint_state(JOINT_NAMES, 7_000_000, position=range(6), velocity=np.ones(6))
    s = parse_joint_state(msg, known_joints=JOINT_NAMES, require=("position", "velocity"))
    assert s.stamp_ns == 7_000_000 and s.effort_nm is None
    np.testing.assert_allclose(s.position_rad, np.arange(6.0))
    assert s.index("joint4") == 3


@pytest.mark.parametrize(
    ("kwargs", "match", "kind"),
    [
        (dict(names=[], position=[]), "name is empty", "malformed"),
        (dict(names=["joint1", "joint1"], position=[0, 0]), "duplicates", "malformed"),
        (dict(names=["jointX"], position=[0.0]), r"unknown joint names \['jointX'\]", "unknown_joint"),
        (dict(names=["joint1", "joint2"], position=[0.0]), "position has 1 values but name has 2", "length_mismatch"),
        (dict(names=["joint1"], position=[math.nan]), r"position\[0\]=nan is not finite", "non_finite"),
        (dict(names=["joint1"], position=[0.0], velocity=[math.inf]), r"velocity\[0\]=inf", "non_finite"),
        (dict(names=["joint1"], velocity=[0.0]), "position is empty but required", "length_mismatch"),
        (dict(names=[f"j{i}" for i in range(MAX_JOINTS_PER_MESSAGE + 1)]), "more than the limit", "malformed"),
        (dict(names=["joint1"], position=[0.0], nanosec=1_000_000_000), "stamp nanosec=1000000000 must be < 1000000000",
         "malformed"),
    ],
)
def test_joint_state_rejects(kwargs: dict, match: str, kind: str) -> None:
    names = kwargs.pop("names")
    nanosec = kwargs.pop("nanosec", None)
    msg = make_joint_state(names, 0, **kwargs)
    if nanosec is not None:
        msg.header.stamp.nanosec = nanosec
    known = None if "more than" in match else JOINT_NAMES
    with pytest.raises(MessageError, match=match) as info:
        parse_joint_state(msg, known_joints=known, require=("position",))
    assert info.value.kind == kind
    assert isinstance(info.value, ContractError) and isinstance(info.value, ValueError)


def test_effort_command_limits(effort_limits_nm: tuple[float, ...]) -> None:
    limit = effort_limits_nm[1]
    msg = make_effort_command(["joint2"], [limit + 10.0], 5)
    with pytest.raises(MessageError, match=rf"effort for joint2={limit + 10.0:g} N m exceeds the limit {limit:g} N m"):
        parse_effort_command(msg, known_joints=JOINT_NAMES, effort_limits_nm=effort_limits_nm)
    with pytest.raises(MessageError, match="effort is empty"):
        parse_effort_command(make_joint_state(["joint2"], 5, position=[0.0]), known_joints=JOINT_NAMES)


def test_status_round_trip_and_foreign_layout() -> None:
    st = ControllerStatus(3_000_000, "rls", 1.5, 0, True, 12.0, -3.0, 0.1, 0.2, 1e-4, 5.0, False, (0.5, -1.0, 2e-7))
    assert decode_status(encode_status(st)) == st
    with pytest.raises(MessageError, match="do not follow the layout"):
        decode_status(make_joint_state(["a"], 0, position=[1.0]))


def test_status_encoder_matches_encode_status() -> None:
    from gpc_msgs_py.status import StatusEncoder

    enc = StatusEncoder()
    for theta in ((0.5, -1.0, 2e-7), (0.5, -1.0, 2e-7), (1.0,)):
        st = ControllerStatus(3_000_000_123, "nr", 1.5, 2, False, 12.0, -3.0, 0.1, 0.2, 1e-4, 5.0, True, theta)
        msg = enc.encode(st.stamp_ns, st.mode, st.J, st.iterations, st.converged, st.solve_time_us, st.u, st.du,
                         st.reference, st.error, st.trace_P, st.fallback, st.theta)
        ref = encode_status(st)
        assert list(msg.name) == list(ref.name)
        np.testing.assert_array_equal(msg.position, ref.position)
        assert decode_status(msg) == st
    with pytest.raises(MessageError, match="mode 'fast'"):
        enc.encode(0, "fast", 0, 0, True, 0, 0, 0, 0, 0, 0, False, ())
