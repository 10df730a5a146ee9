"""Exceptions of the trajectory publisher: one base, one subclass per kind of failure.

::

    TrajectoryError (gpc_msgs_py.errors, a ValueError)
    └── ProfileError               a profile or plan request is invalid
        ├── InfeasibleProfileError the request is well formed but breaks a limit
        └── ProfileFileError       the robot or waypoints file cannot be read or is malformed

Every message names the joint, key or file and the offending value. ``ProfileError`` is
re-exported by :mod:`trajectory_publisher.profiles`, so that import path works too.
"""
from __future__ import annotations

from gpc_msgs_py.errors import TrajectoryError

__all__ = ["ProfileError", "InfeasibleProfileError", "ProfileFileError"]


class ProfileError(TrajectoryError):
    """A profile or plan request is invalid or infeasible; the message names the joint and value."""


class InfeasibleProfileError(ProfileError):
    """A well-formed request that breaks a limit: acceleration, velocity, position or knot count."""


class ProfileFileError(ProfileError):
    """The robot file or the waypoints file cannot be read, or lacks a key, or has a bad value."""
