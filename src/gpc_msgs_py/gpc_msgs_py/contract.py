"""The stack's fixed names: joints, topics, services and the status-message layout.

Pure Python, no rclpy. Every node and tool imports its names from here, so that a renamed topic is
a one-line change and other tools (Foxglove, PlotJuggler, ``rosbags``) can rely on them.

Topic table (QoS profiles are in :mod:`gpc_msgs_py.qos`):

===========================  =================================  ===================  ==================
topic                        type                               QoS                  publisher
===========================  =================================  ===================  ==================
``/joint_states``            sensor_msgs/msg/JointState         ``STATE_QOS``        puma_sim
``/effort_commands``         sensor_msgs/msg/JointState         ``COMMAND_QOS``      gpc_node (each)
``/reference_trajectory``    trajectory_msgs/msg/JointTrajectory ``LATCHED_QOS``     trajectory_publisher
``/reference_states``        sensor_msgs/msg/JointState         ``STATE_QOS``        trajectory_publisher
``/gpc/<joint>/status``      sensor_msgs/msg/JointState         ``STATUS_QOS``       gpc_node
``/clock``                   rosgraph_msgs/msg/Clock            ``CLOCK_QOS``        puma_sim
``/flange_pose``             geometry_msgs/msg/PoseStamped      ``STATE_QOS``        puma_sim
``/sim/true_joint_states``   sensor_msgs/msg/JointState         ``STATE_QOS``        puma_sim
``/diagnostics``             diagnostic_msgs/msg/DiagnosticArray ``STATUS_QOS``      every node
``/robot_description``       std_msgs/msg/String                ``LATCHED_QOS``      puma_sim (only)
``/tf``                      tf2_msgs/msg/TFMessage             reliable, depth 100  robot_state_publisher
``/mcap_recorder/progress``  builtin_interfaces/msg/Time        ``STATUS_QOS``       mcap_recorder
===========================  =================================  ===================  ==================
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Final, Mapping

JOINT_NAMES: Final[tuple[str, ...]] = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
TABLE_II_INITIAL_RAD: Final[tuple[float, ...]] = (0.0, -0.0872, 0.3490, -0.3490, -0.0872, 0.0)
"""Table II of Durmus et al. (IMECS 2008): the initial joint angles of the experiment, rad (the simulator's
and the trajectory publisher's default start)."""
TABLE_II_DESIRED_RAD: Final[tuple[float, ...]] = (0.1745, 0.0, 0.5235, -0.1745, 0.3490, 0.6981)
"""Table II of Durmus et al. (IMECS 2008): the desired joint angles, rad (the trajectory publisher's default goal)."""

JOINT_STATES_TOPIC: Final = "/joint_states"
EFFORT_COMMANDS_TOPIC: Final = "/effort_commands"
REFERENCE_TRAJECTORY_TOPIC: Final = "/reference_trajectory"
REFERENCE_STATES_TOPIC: Final = "/reference_states"
CLOCK_TOPIC: Final = "/clock"
FLANGE_POSE_TOPIC: Final = "/flange_pose"
TRUE_JOINT_STATES_TOPIC: Final = "/sim/true_joint_states"
DIAGNOSTICS_TOPIC: Final = "/diagnostics"
SIM_RESET_SERVICE: Final = "/puma_sim/reset"
ROBOT_DESCRIPTION_TOPIC: Final = "/robot_description"
"""The URDF the simulator runs (std_msgs/String, latched), published by the simulator alone."""
TF_TOPIC: Final = "/tf"
"""The arm's link transforms (tf2_msgs/TFMessage), published by robot_state_publisher."""
RECORDER_PROGRESS_TOPIC: Final = "/mcap_recorder/progress"
"""The stamp of the last ``/joint_states`` message the recorder took (builtin_interfaces/Time); a lockstep
simulator does not run more than ``recorder_lag_limit`` states ahead of it (:mod:`puma_sim.recorder_pacing`)."""
RECORDER_PROGRESS_EVERY: Final = 50
"""The recorder reports its progress every this many ``/joint_states`` messages taken."""

RECORDER_PROGRESS_PERIOD_S: Final = 0.2
"""... and on the first ``/joint_states`` message it takes this long (wall time) after its last report, so
that a recorder taking states slowly (behind a flood) still shows that it moves."""

STREAM_DEPTH: Final = 2000
"""History depth of the streams' QoS (:mod:`gpc_msgs_py.qos`): 2 s of 1 kHz samples (a few hundred kB per writer)."""

JOINT_STATE_TYPE: Final = "sensor_msgs/msg/JointState"

BASE_FRAME: Final = "base_link"
FLANGE_FRAME: Final = "flange"


def status_topic(joint: str) -> str:
    """Return the status topic of the controller of ``joint``, ``/gpc/<joint>/status``."""
    return f"{controller_node(joint)}/status"


def check_joint_name(joint: str) -> str:
    """Return ``joint`` if it is one of :data:`JOINT_NAMES`, else raise :class:`ValueError`."""
    if joint not in JOINT_NAMES:
        raise ValueError(f"joint {joint!r} is not one of {list(JOINT_NAMES)}")
    return joint


# ----------------------------------------------------------------------------------------------
# Node names of the stack (fully qualified).

SIM_NODE: Final = "/puma_sim"
TRAJECTORY_NODE: Final = "/trajectory_publisher"
RECORDER_NODE: Final = "/mcap_recorder"
STATE_PUBLISHER_NODE: Final = "/robot_state_publisher"
CONTROLLER_NAMESPACE: Final = "/gpc"


def node_fqn(namespace: str, name: str) -> str:
    """The fully qualified name of node ``name`` in ``namespace`` (``/`` or ``/gpc``, as the graph reports it)."""
    return f"{namespace.rstrip('/')}/{name}"


def controller_node(joint: str) -> str:
    """Return the fully qualified name of the controller of ``joint``, ``/gpc/<joint>``."""
    check_joint_name(joint)
    return f"{CONTROLLER_NAMESPACE}/{joint}"


TOPIC_TYPES: Final[Mapping[str, str]] = MappingProxyType({
    JOINT_STATES_TOPIC: JOINT_STATE_TYPE,
    EFFORT_COMMANDS_TOPIC: JOINT_STATE_TYPE,
    REFERENCE_TRAJECTORY_TOPIC: "trajectory_msgs/msg/JointTrajectory",
    REFERENCE_STATES_TOPIC: JOINT_STATE_TYPE,
    **{status_topic(j): JOINT_STATE_TYPE for j in JOINT_NAMES},
    CLOCK_TOPIC: "rosgraph_msgs/msg/Clock",
    FLANGE_POSE_TOPIC: "geometry_msgs/msg/PoseStamped",
    TRUE_JOINT_STATES_TOPIC: JOINT_STATE_TYPE,
    DIAGNOSTICS_TOPIC: "diagnostic_msgs/msg/DiagnosticArray",
    ROBOT_DESCRIPTION_TOPIC: "std_msgs/msg/String",
    TF_TOPIC: "tf2_msgs/msg/TFMessage",
    RECORDER_PROGRESS_TOPIC: "builtin_interfaces/msg/Time",
})
"""Message type (``package/msg/Name``) of every topic of the stack: the topic table above, as data."""


@dataclass(frozen=True)
class StackNode:
    """One node that ``gpc_experiment`` starts: where it lives, how it runs, where its parameters are.

    ``node_class`` and ``parameters`` are ``"module:attribute"`` references, resolved only by the
    tools that need them (the composed layout, the configuration check), so the contract imports
    nothing.
    """

    fqn: str
    package: str
    executable: str
    node_class: str
    parameters: str
    respawn: bool = False


STACK: Final[tuple[StackNode, ...]] = (
    StackNode(SIM_NODE, "puma_sim", "puma_sim", "puma_sim.sim_node:PumaSimNode", "puma_sim.parameters:PARAMETERS"),
    StackNode(TRAJECTORY_NODE, "trajectory_publisher", "trajectory_publisher",
              "trajectory_publisher.publisher_node:TrajectoryPublisherNode", "trajectory_publisher.parameters:PARAMETERS",
              respawn=True),
    StackNode(RECORDER_NODE, "gpc_bringup", "mcap_recorder", "gpc_bringup.recorder_node:McapRecorderNode",
              "gpc_bringup.recorder_parameters:PARAMETERS"),
    StackNode(STATE_PUBLISHER_NODE, "puma_sim", "robot_state_publisher",
              "puma_sim.state_publisher_node:StatePublisherNode", "puma_sim.state_publisher_parameters:PARAMETERS",
              respawn=True),
    *(StackNode(controller_node(j), "gpc_controller", "gpc_node", "gpc_controller.gpc_node:GPCNode",
                "gpc_controller.parameters:PARAMETERS", respawn=True) for j in JOINT_NAMES),
)
"""The stack's topology: every node ``gpc_experiment`` starts, the simulator first."""


# ----------------------------------------------------------------------------------------------
# Exit codes, the same for every executable of the stack (documented in docs/failure_behaviour.md).

EXIT_OK: Final = 0
EXIT_RUN_FAILED: Final = 1
"""A node died, a disk filled, a bag needs recovery, or the report could not be built."""
EXIT_CONFIG_ERROR: Final = 2
"""Usage or configuration error, found before anything ran (also a node's bad parameters)."""
EXIT_RUN_INVALID: Final = 3
"""The run completed but broke its contract: deadline misses beyond the limit, the safety layer
stopped the arm, a joint was without control too long, an intruder in the ROS graph, or the run is
otherwise marked invalid in ``report.json``."""
EXIT_INTERRUPTED: Final = 130


# ----------------------------------------------------------------------------------------------
# The simulator's main /diagnostics status (name SIM_STATUS_NAME): the keys other tools read.

SIM_STATUS_NAME: Final = "puma_sim"


class SimDiag:
    """Keys of the simulator's main ``DiagnosticStatus``; values are strings, as KeyValue requires.

    Per-joint counters are ``<key>.<joint>`` (e.g. ``saturation.joint3``).
    """

    STEPS: Final = "steps"
    TOTAL_STEPS: Final = "total_steps"
    STATE_STAMP_NS: Final = "state_stamp_ns"
    STEPPING: Final = "stepping"
    STARTED: Final = "started"
    FINISHED: Final = "finished"
    # wall seconds from the publication of state 0 to the last step: RTF = steps * dt / stepping_wall_s
    STEPPING_WALL_S: Final = "stepping_wall_s"
    # states re-published in lockstep because they were not answered within republish_period
    REPUBLISHED: Final = "republished"
    # rejected commands: the total, and per kind "rejected.<kind>" (unknown_joint, non_finite, ...)
    REJECTED_TOTAL: Final = "rejected.total"
    REJECTED: Final = "rejected"
    # real time: a step whose command set was incomplete at its wall-clock deadline
    DEADLINE_MISSES: Final = "deadline_misses"
    # commands applied later than the state they answer (any stepping)
    LATE_COMMANDS: Final = "late_commands"
    # wall time from publishing a state to receiving the last command that answers it, microseconds
    LATENCY_P50_US: Final = "latency_us.p50"
    LATENCY_P99_US: Final = "latency_us.p99"
    LATENCY_MAX_US: Final = "latency_us.max"
    # states whose latency was measured (every controlled joint answered it)
    LATENCY_SAMPLES: Final = "latency_us.samples"
    # steps of the stepping loop that ran later than one dt after their wall-clock deadline
    OVERRUNS: Final = "overruns"
    # the safety layer: 1 once it has stopped the arm, with the reason and the simulated time
    SAFETY_TRIPPED: Final = "safety.tripped"
    SAFETY_REASON: Final = "safety.reason"
    SAFETY_TIME_S: Final = "safety.t_s"
    # the run's verdict so far: 1 valid, 0 invalid; the reasons joined by "; "
    VALID: Final = "valid"
    INVALID_REASONS: Final = "invalid_reasons"
    # per joint: steps whose command was beyond the actuator limit and saturated at it
    SATURATION: Final = "saturation"
    # per joint: steps that ended above velocity_max (the first one trips the safety layer)
    VELOCITY_LIMIT: Final = "velocity_limit"
    TIMEOUTS: Final = "timeouts"
    LATE: Final = "late"
    MISSING: Final = "missing"
    # per joint: simulated seconds timed out (held or braked) or, in realtime, without any command
    UNCONTROLLED_S: Final = "uncontrolled_s"
    # comma-separated joints: timed out now, and of those the ones braked now
    TIMED_OUT: Final = "timed_out"
    BRAKING: Final = "braking"

    @staticmethod
    def per_joint(key: str, joint: str) -> str:
        """``saturation.joint3``."""
        return f"{key}.{check_joint_name(joint)}"
