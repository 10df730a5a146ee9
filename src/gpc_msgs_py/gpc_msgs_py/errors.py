"""Exceptions of the message contract: one base, one subclass per kind of bad input.

::

    ContractError (ValueError)
    ├── MessageError            an incoming message breaks the contract      kind = "malformed"
    │   ├── UnknownJointError   a name the receiver does not know            kind = "unknown_joint"
    │   ├── LengthMismatchError an array whose length differs from ``name``  kind = "length_mismatch"
    │   └── NonFiniteError      a NaN or infinite value                      kind = "non_finite"
    ├── TrajectoryError         a trajectory (knots or message) is invalid
    ├── ParameterError          a parameter name or value is not acceptable
    │   └── UnknownParameterError
    ├── ParamFileError          a parameter file is unreadable or has the wrong layout
    └── ConfigError             a node's parameters or files are invalid at start-up

:attr:`MessageError.kind` is the rejection kind the receiving node counts (``/diagnostics``
``rejections.<kind>``). Every message names the field or key and the offending value.
The classes are re-exported by the modules that raise them (``gpc_msgs_py.params.ParameterError``
and so on), so either import path works.
"""
from __future__ import annotations

from typing import ClassVar

__all__ = [
    "ContractError",
    "MessageError",
    "UnknownJointError",
    "LengthMismatchError",
    "NonFiniteError",
    "TrajectoryError",
    "ParameterError",
    "UnknownParameterError",
    "ParamFileError",
    "ConfigError",
]


class ContractError(ValueError):
    """Base of the exceptions of :mod:`gpc_msgs_py`: input that the contract refuses."""


class MessageError(ContractError):
    """An incoming message breaks the contract (names, lengths, finiteness, stamps)."""

    kind: ClassVar[str] = "malformed"
    """Rejection kind a node counts this error under."""


class UnknownJointError(MessageError):
    """A message names a joint the receiver does not know."""

    kind: ClassVar[str] = "unknown_joint"


class LengthMismatchError(MessageError):
    """A message field has a different number of values than ``name`` (or is empty but required)."""

    kind: ClassVar[str] = "length_mismatch"


class NonFiniteError(MessageError):
    """A message field holds a NaN or an infinite value."""

    kind: ClassVar[str] = "non_finite"


class TrajectoryError(ContractError):
    """A trajectory (knots or message) is invalid; the message names the joint, index and value."""


class ParameterError(ContractError):
    """A parameter name or value is not acceptable; the message names it and the limit."""


class UnknownParameterError(ParameterError):
    """A configuration sets a parameter that the node does not declare."""


class ParamFileError(ContractError):
    """The parameter file is unreadable, lacks a key, or has the wrong layout."""


class ConfigError(ContractError):
    """A node's parameters or files are invalid at start-up; the message names the key and value."""
