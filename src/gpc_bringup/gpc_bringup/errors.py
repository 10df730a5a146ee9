"""Exceptions of the launcher and its tools: one base per kind of failure, each message one line.

::

    ExperimentConfigError (ValueError)   the configuration file or the command line cannot describe a run
    ├── UserPathError                    a path the user gave cannot be used as asked
    └── OutputLockedError                another run holds the output directory
    ParamClientError (RuntimeError)      gpc_param: the node did not answer, or answered something unusable
    └── NodeNotAnswering                 no parameter service of the node within the timeout

Every message names the thing (file, option, parameter, node) and the value or limit it breaks, so
that the console tools can print it as it is and exit with the documented code
(:mod:`gpc_msgs_py.contract`: configuration errors exit ``EXIT_CONFIG_ERROR``).
"""
from __future__ import annotations

__all__ = ["ExperimentConfigError", "UserPathError", "OutputLockedError", "ParamClientError", "NodeNotAnswering"]


class ExperimentConfigError(ValueError):
    """The configuration file or the command line cannot describe a run."""


class UserPathError(ExperimentConfigError):
    """A path the user gave (``--config``, ``--sweep``, ``--out``) cannot be used as asked."""


class OutputLockedError(ExperimentConfigError):
    """Another run holds the lock of the output directory."""


class ParamClientError(RuntimeError):
    """The target node did not answer, or answered something unusable."""


class NodeNotAnswering(ParamClientError):
    """No parameter service of the node became available within the timeout."""
