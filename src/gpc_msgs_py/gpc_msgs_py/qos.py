"""QoS profiles of the stack's topics (see the topic table in :mod:`gpc_msgs_py.contract`).

Everything in the lockstep loop is reliable: a lost state or command would stall lockstep until the
re-publish, and the recorder must see every message. Depths are generous (:data:`STREAM_DEPTH`):
a reliable writer can only repair a lost sample that is still in its history, so under load (a
slow recorder, a flooded transport) a short history turns transport losses into lost messages.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from gpc_msgs_py.contract import STREAM_DEPTH

STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
"""State streams: the simulator's ``/joint_states``, ``/flange_pose`` and ``/sim/true_joint_states``, the
trajectory publisher's ``/reference_states``."""

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
"""Effort commands on ``/effort_commands``."""

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""``/reference_trajectory`` and ``/robot_description``: a late-joining or restarted node still receives them."""

STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
"""Controller status and ``/diagnostics``."""

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=STREAM_DEPTH,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
"""``/clock``. Reliable so that recorded bags hold every tick (rclpy's time source accepts it)."""
