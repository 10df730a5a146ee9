"""Typed builders and validators for the standard messages the stack exchanges.

No rclpy: only the generated message classes, so that cores and tests use them without a node.
Validators raise :class:`~gpc_msgs_py.errors.MessageError` (a ``ValueError``) with a message that
names the field and the offending value; nodes catch it, count it and log it throttled.
"""
from __future__ import annotations

import array
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from gpc_msgs_py.cdr import JointStateCdr
from gpc_msgs_py.errors import LengthMismatchError, MessageError, NonFiniteError, UnknownJointError

MAX_JOINTS_PER_MESSAGE = 64
"""Upper bound on names in one JointState; larger arrays are refused before any work is done."""


def ns_to_stamp(t_ns: int) -> Time:
    """Build a ``builtin_interfaces/Time`` from integer nanoseconds (must be >= 0)."""
    if t_ns < 0:
        raise MessageError(f"stamp {t_ns} ns must be >= 0")
    return Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def stamp_to_ns(stamp: Time) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass(frozen=True)
class JointSample:
    """A validated joint-space sample (one ``sensor_msgs/JointState``).

    Attributes
    ----------
    stamp_ns : int
        ``header.stamp`` in nanoseconds (simulation time).
    names : tuple of str
        Joint names, in message order.
    position_rad, velocity_rad_s, effort_nm : numpy.ndarray or None
        Arrays aligned with ``names``; ``None`` when the message left the field empty.
    """

    stamp_ns: int
    names: tuple[str, ...]
    position_rad: np.ndarray | None
    velocity_rad_s: np.ndarray | None
    effort_nm: np.ndarray | None

    def index(self, joint: str) -> int:
        """Index of ``joint`` in :attr:`names`; raises :class:`MessageError` if absent."""
        try:
            return self.names.index(joint)
        except ValueError:
            raise MessageError(f"joint {joint!r} is not in the message (names={list(self.names)})") from None


def make_joint_state(
    names: Sequence[str],
    stamp_ns: int,
    position: Iterable[float] | None = None,
    velocity: Iterable[float] | None = None,
    effort: Iterable[float] | None = None,
    frame_id: str = "",
) -> JointState:
    """Build a ``sensor_msgs/JointState``; empty fields stay empty, as the message allows."""
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    if position is not None:
        msg.position = [float(v) for v in position]
    if velocity is not None:
        msg.velocity = [float(v) for v in velocity]
    if effort is not None:
        msg.effort = [float(v) for v in effort]
    return msg


def _field(values: Sequence[float], field: str, n: int, required: bool) -> np.ndarray | None:
    if len(values) == 0:
        if required:
            raise LengthMismatchError(f"{field} is empty but required (expected {n} values)")
        return None
    if len(values) != n:
        raise LengthMismatchError(f"{field} has {len(values)} values but name has {n}")
    # rclpy hands float64 sequences over as array.array('d'): read its buffer instead of iterating.
    if isinstance(values, array.array) and values.typecode == "d":
        arr = np.frombuffer(values, dtype=float).copy()
    else:
        arr = np.asarray(values, dtype=float)
    finite = np.isfinite(arr)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise NonFiniteError(f"{field}[{bad}]={float(arr[bad])!r} is not finite")
    return arr


def parse_joint_state(
    msg: JointState,
    *,
    known_joints: Sequence[str] | None = None,
    require: Sequence[str] = (),
) -> JointSample:
    """Validate a JointState and return it as a :class:`JointSample`.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        The incoming message.
    known_joints : sequence of str, optional
        If given, every name must be one of these.
    require : sequence of {"position", "velocity", "effort"}
        Fields that must be present (non-empty).

    Raises
    ------
    MessageError
        Empty or oversized ``name``, duplicate or unknown names, a length mismatch, a
        non-finite value, or a stamp whose ``nanosec`` is not in [0, 1e9) (builtin_interfaces/Time).
    """
    if msg.header.stamp.nanosec >= 1_000_000_000:
        raise MessageError(f"stamp nanosec={msg.header.stamp.nanosec} must be < 1000000000")
    names = tuple(msg.name)
    n = len(names)
    if n == 0:
        raise MessageError("name is empty")
    if n > MAX_JOINTS_PER_MESSAGE:
        raise MessageError(f"name has {n} entries, more than the limit {MAX_JOINTS_PER_MESSAGE}")
    if len(set(names)) != n:
        raise MessageError(f"name has duplicates: {list(names)}")
    if known_joints is not None:
        unknown = [j for j in names if j not in known_joints]
        if unknown:
            raise UnknownJointError(f"unknown joint names {unknown}; known are {list(known_joints)}")
    return JointSample(
        stamp_ns=stamp_to_ns(msg.header.stamp),
        names=names,
        position_rad=_field(msg.position, "position", n, "position" in require),
        velocity_rad_s=_field(msg.velocity, "velocity", n, "velocity" in require),
        effort_nm=_field(msg.effort, "effort", n, "effort" in require),
    )


def make_effort_command(names: Sequence[str], effort_nm: Iterable[float], answers_stamp_ns: int) -> JointState:
    """Build an effort command by the contract.

    A ``sensor_msgs/JointState`` on ``/effort_commands`` with ``name`` and ``effort`` only, stamped
    with the stamp of the state it answers; that stamp is what lets the simulator run lockstep.
    """
    return make_joint_state(names, answers_stamp_ns, effort=effort_nm)


class EffortCommandCdr:
    """:func:`make_effort_command` serialized (``bytes`` for ``Publisher.publish``), for fixed ``names``."""

    def __init__(self, names: Sequence[str]) -> None:
        self.names = tuple(names)
        self._cdr = JointStateCdr(self.names)

    def encode(self, answers_stamp_ns: int, effort_nm: Sequence[float]) -> bytes:
        """The command answering the state stamped ``answers_stamp_ns``, one effort (N m) per name."""
        return self._cdr.encode(answers_stamp_ns, (), (), effort_nm)


def parse_effort_command(
    msg: JointState,
    *,
    known_joints: Sequence[str],
    effort_limits_nm: Sequence[float] | None = None,
) -> JointSample:
    """Validate an effort command; ``effort`` is required and, if limits are given, bounded.

    Raises
    ------
    MessageError
        As :func:`parse_joint_state`, or an effort whose magnitude exceeds its joint's limit.
    """
    sample = parse_joint_state(msg, known_joints=known_joints, require=("effort",))
    if effort_limits_nm is not None:
        assert sample.effort_nm is not None
        for name, tau in zip(sample.names, sample.effort_nm):
            limit = float(effort_limits_nm[list(known_joints).index(name)])
            if not math.fabs(tau) <= limit:
                raise MessageError(f"effort for {name}={tau:.6g} N m exceeds the limit {limit:.6g} N m")
    return sample
