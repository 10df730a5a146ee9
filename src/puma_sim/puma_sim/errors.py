"""The exceptions of ``puma_sim``: one base, one class per kind of bad input (no rclpy).

::

    PumaSimError (ValueError)
    ├── RobotModelError       the robot description (YAML or URDF) is invalid
    │   └── UrdfError         a URDF text or file is unusable
    ├── KinematicTreeError    a URDF is not a tree of revolute and fixed joints (robot_state_publisher)
    ├── SimParameterError     a simulator parameter is invalid
    └── UnsupportedModelError the compiled step cannot run this model (the reference step can)

Each message names the key, element or parameter and the offending value. The modules that raise them
re-export them, so ``from puma_sim.robot import RobotModelError`` keeps working.
"""
from __future__ import annotations


class PumaSimError(ValueError):
    """Base of every puma_sim error."""


class RobotModelError(PumaSimError):
    """The robot description is invalid; the message names the key and the offending value."""


class UrdfError(RobotModelError):
    """A URDF text or file is unusable; the message names the file, element and value."""


class KinematicTreeError(PumaSimError):
    """The URDF cannot be turned into a tree of revolute and fixed joints; the message names the joint."""


class SimParameterError(PumaSimError):
    """A simulator parameter is invalid; the message names the parameter and its value."""


class UnsupportedModelError(PumaSimError):
    """The Pinocchio model has a joint the compiled kernels do not handle (only 1-DOF revolute joints)."""
