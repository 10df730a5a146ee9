"""The errors of :mod:`gpc_controller`: one hierarchy under :class:`GPCError` (a ValueError).

Each is also importable from the module that raises it (``gpc_controller.controller.GPCConfigError``,
``gpc_controller.carima.ModelError``, ...). Messages name the setting and its value.
"""
from __future__ import annotations


class GPCError(ValueError):
    """Base of the errors of gpc_controller."""


class GPCConfigError(GPCError):
    """An invalid GPC configuration; the message names the settings and their values."""


class ModelError(GPCError):
    """A CARIMA polynomial or dead time is unusable (empty, non-finite, negative delay)."""


class RLSError(GPCError):
    """Invalid estimator settings or prior (e.g. the deadlocking zero prior)."""


class CatchUpError(GPCConfigError):
    """Catch-up bounds that cannot plan a segment (not finite, or not > 0)."""


class EffortLimitError(GPCConfigError):
    """A torque limit of a controller lies beyond its joint's actuator limit."""


class SolverError(GPCError, ArithmeticError):
    """A factorisation failed (singular or indefinite matrix); also an ArithmeticError."""
