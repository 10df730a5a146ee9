"""Every ROS parameter of the ``puma_sim`` node, defined once (no rclpy, no Pinocchio).

The node declares :data:`PARAMETERS` (:func:`gpc_msgs_py.node_runtime.declare_parameters`), the
launcher checks configuration keys against it, and :mod:`puma_sim.setup_from_parameters` takes the
arm's defaults from it (:data:`MODEL_PARAMETERS`).
"""
from __future__ import annotations

from gpc_msgs_py.contract import JOINT_NAMES, RECORDER_PROGRESS_TOPIC, STREAM_DEPTH, TABLE_II_INITIAL_RAD
from gpc_msgs_py.params import ParamSpec, ParamTable

INTEGRATORS = ("semi_implicit_euler", "rk4")
"""The fixed-step integrators of :class:`puma_sim.dynamics.ArmSimulator`."""

STEPPING_MODES = ("lockstep", "realtime")
"""Who paces the simulator: the controllers' answers, or the wall clock (:mod:`puma_sim.stepping`)."""

MODEL_PARAMETERS = (
    "dt", "initial_positions", "robot_description", "model_file", "payload_mass", "friction", "armature", "armature_scale",
    "integrator",
    "measurement.enabled", "measurement.counts_per_rev", "measurement.position_noise",
    "measurement.velocity_noise", "measurement.delay_steps", "measurement.seed",
)
"""The parameters that define the simulated arm (the offline engine reads these too)."""

PARAMETERS = ParamTable("/puma_sim", [
    ParamSpec("dt", 1e-3, "simulation step (s)", read_only=True, float_range=(1e-5, 0.1)),
    ParamSpec("duration", 10.0, "simulated time to run (s); 0 = until stopped", read_only=True,
              float_range=(0.0, 1e6)),
    ParamSpec("initial_positions", list(TABLE_II_INITIAL_RAD),
              "initial joint angles (rad), one per joint, within the joint limits; default: the initial angles of Table II (Durmus et al. 2008)",
              read_only=True),
    ParamSpec("robot_description", "",
              "the arm's URDF: its text, or the path of a .urdf file; '' = the arm of model_file. With a URDF, "
              "the joints (names and order), position/velocity/effort limits, kinematics and inertials are the "
              "URDF's. A URDF carries no gravity and no drive train: model_file, if also set, gives only its "
              "gravity_m_s2, payload com_m and drive section (armature, friction; its joints must be the URDF's); "
              "if model_file is '', g is puma560.yaml's 9.8062 m/s^2 and there is no armature or friction. "
              "The simulator publishes the URDF it runs on /robot_description (latched)", read_only=True),
    ParamSpec("model_file", "",
              "robot YAML ('' = share/puma_sim/config/puma560.yaml); with robot_description set, only its "
              "gravity, payload com_m and drive section are used ('' = none)", read_only=True),
    ParamSpec("payload_mass", 5.0, "point mass at the flange (kg)", read_only=True, float_range=(0.0, 50.0)),
    ParamSpec("friction", False, "viscous + smoothed Coulomb joint friction", read_only=True),
    ParamSpec("armature", True, "drive-train armature G^2 Jm on the mass-matrix diagonal", read_only=True),
    ParamSpec("armature_scale", 1.0, "factor on the robot file's armature in the simulated plant (a plant/model "
              "mismatch: gpc_nominal_models computes the controllers' models with the file's armature)",
              read_only=True, float_range=(0.0, 100.0)),
    ParamSpec("integrator", "semi_implicit_euler", "fixed-step integrator", read_only=True, choices=INTEGRATORS),
    ParamSpec("measurement.enabled", False, "pass the state through the sensor model", read_only=True),
    ParamSpec("measurement.counts_per_rev", [0.0] * len(JOINT_NAMES),
              "encoder counts per joint revolution (0 = ideal), one per joint", read_only=True),
    ParamSpec("measurement.position_noise", 0.0, "position noise std (rad)", read_only=True, float_range=(0.0, 1.0)),
    ParamSpec("measurement.velocity_noise", 0.0, "velocity noise std (rad/s)", read_only=True,
              float_range=(0.0, 10.0)),
    ParamSpec("measurement.delay_steps", 0, "measurement delay (steps)", read_only=True, int_range=(0, 1000)),
    ParamSpec("measurement.seed", 0, "noise seed", read_only=True, int_range=(0, 2**31 - 1)),
    ParamSpec("stepping", "lockstep", "lockstep | realtime", read_only=True, choices=STEPPING_MODES),
    ParamSpec("controlled_joints", list(JOINT_NAMES), "joints whose commands are waited for / watched",
              read_only=True),
    ParamSpec("command_timeout", 0.5, "wall time (s) after which a silent controlled joint is timed out",
              float_range=(0.01, 60.0)),
    ParamSpec("hold_steps", 20, "steps the last command is held after a timeout, before braking",
              int_range=(0, 1_000_000)),
    ParamSpec("republish_period", 0.05, "re-publish an unanswered state after this wall time (s)",
              float_range=(0.001, 10.0)),
    ParamSpec("wait_for_subscribers", [],
              "start gate: entries 'topic:count'; state 0 waits until each topic has count subscriptions",
              read_only=True, dynamic_typing=True, ros_type="string_array"),
    ParamSpec("start_settle", 0.2, "wall time (s) waited after the start gate opens", read_only=True,
              float_range=(0.0, 60.0)),
    ParamSpec("clock_every", 1, "publish /clock every N states (>= 1); every node with use_sim_time receives "
              "each one, so a larger N saves CPU in lockstep", int_range=(1, 1_000_000)),
    ParamSpec("flange_pose_every", 10, "publish /flange_pose every N states (0 = never)", int_range=(0, 1_000_000)),
    ParamSpec("recorder_lag_limit", 500,
              f"lockstep: the most states the loop runs ahead of the recorder's progress ({RECORDER_PROGRESS_TOPIC}); "
              f"a step is held, its commands in, while it would be further ahead, so that a starved recorder "
              f"paces the run instead of losing states from the bag (at most half the streams' history depth "
              f"{STREAM_DEPTH}); 0 = never wait for the recorder", int_range=(0, STREAM_DEPTH // 2)),
    ParamSpec("thread_priority", 50,
              "realtime, in-loop (composed): SCHED_FIFO priority of the control loop's thread, as ros2_control's "
              "controller manager sets for its update thread; 0 = normal scheduling. Without the right to it "
              "(CAP_SYS_NICE or an rtprio limit) the loop warns once and runs at normal priority",
              read_only=True, int_range=(0, 99)),
    ParamSpec("max_deadline_miss_ratio", 0.01,
              "realtime: the run is invalid when more than this share of its steps missed their deadline "
              "(a command set incomplete at the step's wall-clock deadline)",
              read_only=True, float_range=(0.0, 1.0)),
    ParamSpec("max_uncontrolled_time", 2.0,
              "the run is invalid when a controlled joint was without control (timed out, held or braked, "
              "or without any command in realtime) for longer than this simulated time (s); the default "
              "covers a controller respawned by gpc_experiment (its 1 s delay and a node's start-up)",
              read_only=True, float_range=(0.0, 1e6)),
])
"""The node's parameter table."""
