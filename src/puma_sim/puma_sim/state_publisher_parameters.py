"""Parameters of ``robot_state_publisher`` (the stack's own, in the manner of ROS 2's), without rclpy.

Names follow ROS 2 robot_state_publisher's where they mean the same: ``robot_description`` and
``publish_frequency``.
"""
from __future__ import annotations

from gpc_msgs_py.contract import ROBOT_DESCRIPTION_TOPIC, STATE_PUBLISHER_NODE, TF_TOPIC  # noqa: F401 (re-export)
from gpc_msgs_py.params import ParamSpec, ParamTable

PARAMETERS = ParamTable(STATE_PUBLISHER_NODE, [
    ParamSpec("robot_description", "",
              "URDF text, or the path of a URDF file; empty: the URDF the simulator publishes on "
              "/robot_description (latched). This node never publishes /robot_description: the simulator does",
              read_only=True),
    ParamSpec("publish_frequency", 100.0,
              "/tf rate in Hz of the joint states' stamps (simulated time): a state is sent when its stamp "
              "enters a new 1/publish_frequency interval, so at 1 kHz states 100 Hz sends every 10th",
              read_only=True, float_range=(0.1, 100000.0)),
])
