"""Exceptions of the launcher and its tools: one base per kind of failure, each message one line.

Every message names the thing (file, option, parameter, node) and the value or limit it breaks, so
that the console tools can print it as it is and exit with the documented code
(:mod:`gpc_msgs_py.contract`: configuration errors exit ``EXIT_CONFIG_ERROR``).
"""
from __future__ import annotations


class ExperimentConfigError(ValueError):
    """The configuration file or the command line cannot describe a run."""


class UserPathError(ExperimentConfigError):
    """A path the user gave (``--config``, ``--sweep``, ``--out``) cannot be used as asked."""


class OutputLockedError(ExperimentConfigError):
    """Another run holds the lock of the output directory."""
