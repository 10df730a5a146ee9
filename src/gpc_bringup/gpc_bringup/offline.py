"""The offline engine: the stack's cores stepped in one process, exactly as lockstep steps them.

No ROS transport: the simulator core (:class:`puma_sim.dynamics.ArmSimulator`), the reference
(:class:`gpc_msgs_py.trajectory.ReferenceTrajectory`, built by the trajectory publisher's planner)
and six :class:`gpc_controller.joint_loop.JointLoop` (the per-state core ``gpc_node`` runs: reset
detection, reference window with catch-up, status fields) run in the order the lockstep loop runs them:

1. the simulator's state ``k`` is measured (``ArmSimulator.measured``) — what ``/joint_states`` carries;
2. each controller samples ``y_r(t_k + j dt)``, ``j = 0..N2``, at its own ``dt``, and computes ``u_k``;
3. the simulator applies (saturates) the six commands and steps once, through the same safety layer
   as the node (:class:`puma_sim.safety.SafetyLayer`: beyond a joint limit the arm is braked).

The parameters come from the same ROS parameter file the nodes read, resolved as rcl resolves it
(:mod:`gpc_bringup.params_file`). Uses: tests, sweeps (``gpc_experiment --offline --sweep FILE``),
and fast iteration. Lockstep ROS runs and offline runs of the same file are bitwise equal over the
whole 10 s experiment (``tests/test_offline_equivalence.py``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from gpc_bringup.params_file import load_param_file, node_parameters
from gpc_bringup.rundata import RunData
from gpc_controller.controller import GPCConfig
from gpc_msgs_py.contract import JOINT_NAMES, SIM_NODE, TRAJECTORY_NODE, controller_node
from gpc_msgs_py.status import STATUS_FIELDS
from gpc_msgs_py.trajectory import ReferenceTrajectory


class OfflineError(ValueError):
    """The experiment cannot be set up offline (bad parameters, bad sweep file)."""


@dataclass
class ExperimentParameters:
    """The parameters each node of the experiment receives from the parameter file."""

    sim: dict[str, Any]
    trajectory: dict[str, Any]
    controllers: dict[str, dict[str, Any]]


def _config_list(config: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(config, (str, Path)):
        return [Path(config)]
    paths = [Path(c) for c in config]
    if not paths:
        raise OfflineError("no parameter file given")
    return paths


def load_experiment(config: str | Path | Sequence[str | Path],
                    overrides: Mapping[str, Mapping[str, Any]] | None = None) -> ExperimentParameters:
    """Resolve every node's parameters from one or more parameter files, then apply ``overrides``.

    Several files are layered in order, as several ``--params-file`` arguments are (a scenario file
    such as ``config/noisy.yaml`` holds only what differs from ``config/paper.yaml``).
    ``overrides`` maps a node name (``puma_sim``, ``trajectory_publisher``, ``/gpc/joint2``, or
    ``/gpc/*`` for all controllers) to ``{parameter: value}``.
    """
    params = ExperimentParameters(sim={}, trajectory={}, controllers={j: {} for j in JOINT_NAMES})
    for path in _config_list(config):
        doc = load_param_file(path)
        params.sim.update(node_parameters(doc, SIM_NODE))
        params.trajectory.update(node_parameters(doc, TRAJECTORY_NODE))
        for j in JOINT_NAMES:
            params.controllers[j].update(node_parameters(doc, controller_node(j)))
    for node, values in (overrides or {}).items():
        name = "/" + node.strip("/")
        if name == SIM_NODE:
            params.sim.update(values)
        elif name == TRAJECTORY_NODE:
            params.trajectory.update(values)
        elif name == "/gpc/*":
            for p in params.controllers.values():
                p.update(values)
        elif name.startswith("/gpc/") and name[5:] in params.controllers:
            params.controllers[name[5:]].update(values)
        else:
            raise OfflineError(f"override for unknown node {node!r}")
    return params


def gpc_config_from_parameters(params: Mapping[str, Any], *, mode: str | None = None) -> GPCConfig:
    """The :class:`GPCConfig` a ``gpc_node`` builds from its ROS parameters (defaults as the node's).

    A thin wrapper over :func:`gpc_controller.parameters.config_from_parameters`, the mapping the node
    itself uses; ``mode`` (if given) replaces the ``mode`` parameter.
    """
    from gpc_controller.parameters import config_from_parameters

    values = dict(params)
    if mode is not None:
        values["mode"] = mode
    return config_from_parameters(values)


def build_simulator(params: Mapping[str, Any]):
    """The :class:`~puma_sim.dynamics.ArmSimulator` the ``puma_sim`` node builds from these parameters."""
    from puma_sim.setup_from_parameters import simulator_from_parameters

    return simulator_from_parameters(params)


def build_reference(params: Mapping[str, Any]) -> ReferenceTrajectory:
    """The trajectory the ``trajectory_publisher`` node publishes for these parameters."""
    from trajectory_publisher.profiles import TrajectoryPlanner, load_joint_limits, plan_request_from_parameters

    joints = tuple(params.get("joints", JOINT_NAMES))
    limits = load_joint_limits(params.get("robot_file") or None)
    return TrajectoryPlanner(joints, limits).plan(plan_request_from_parameters(params))


def run_offline(
    config_path: str | Path | Sequence[str | Path],
    mode: str,
    *,
    duration_s: float | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    label: str | None = None,
    reset_at_step: int | None = None,
    reset_estimator: bool = False,
    fused: bool = True,
) -> RunData:
    """Run the experiment of ``config_path`` in ``mode`` offline and return its :class:`RunData`.

    The loop records states ``0..N`` (``N = round(duration / dt)``) and the ``N`` commands that
    answer states ``0..N-1``, exactly what a lockstep run publishes on ``/joint_states`` and
    ``/effort_commands``. The last state's torque holds the previous command.

    ``reset_at_step`` injects the ``/puma_sim/reset`` fault before state ``k`` is read: the arm goes
    back to its initial pose at rest while simulated time (and the reference) runs on, and every
    controller is told of the reset (:meth:`~gpc_controller.joint_loop.JointLoop.announce_reset`): it
    restarts its histories from the new state and catches up with its reference, keeping its estimate
    unless ``reset_estimator`` (what a stamp going back, i.e. a restarted simulator, does).

    The controllers step through one :class:`~gpc_controller.arm_loop.ArmLoop`: ``fused`` (default)
    takes its compiled six-joint path where a state allows it, bitwise the per-joint path's results
    (``fused=False``) but for the solve times, which are then the kernel's own.
    """
    from gpc_controller.arm_loop import STATUS_COLUMNS, ArmLoop
    from gpc_controller.parameters import joint_loop_from_parameters
    from puma_sim.safety import SafetyLayer

    params = load_experiment(config_path, overrides)
    sim = build_simulator(params.sim)
    safety = SafetyLayer(sim)
    reference = build_reference(params.trajectory)
    duration = float(params.sim.get("duration", 10.0) if duration_s is None else duration_s)
    n_steps = int(round(duration / sim.dt_s))
    joints = tuple(JOINT_NAMES)
    # as gpc_node: torque limits beyond the actuator's are refused (EffortLimitError), not clipped
    controllers = [joint_loop_from_parameters({"joint": j, **params.controllers[j]}, mode=mode, robot=sim.dynamics.robot)
                   for j in joints]
    columns = [reference.joint_index(j) for j in joints]
    for ctrl, col in zip(controllers, columns):
        ctrl.set_reference(reference, col)
    n = len(joints)
    t_ns = np.zeros(n_steps + 1, dtype=np.int64)
    q = np.zeros((n_steps + 1, n))
    qd = np.zeros((n_steps + 1, n))
    tau = np.zeros((n_steps + 1, n))
    q_true = np.zeros((n_steps + 1, n)) if sim.measurement is not None else None
    # status[k, i] = STATUS_COLUMNS (J, iterations, converged, solve_time_us, u, du, fallback, reference,
    # error) of joint i at state k
    status = np.zeros((n_steps, n, len(STATUS_COLUMNS)))
    if reset_at_step is not None and not 0 <= reset_at_step <= n_steps:
        raise OfflineError(f"reset_at_step={reset_at_step} must be within the run's steps 0..{n_steps}")
    arm = ArmLoop(controllers, fused=fused)
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        if k == reset_at_step:
            sim.reset()
            safety.release()
        stamp = sim.t_ns
        q_m, qd_m = sim.measured()
        if k == reset_at_step:
            arm.announce_reset(estimator=reset_estimator)
        t_ns[k] = stamp
        q[k] = q_m
        qd[k] = qd_m
        if q_true is not None:
            q_true[k] = sim.q_rad
        if k == n_steps:
            tau[k] = tau[k - 1] if k else 0.0
            break
        cmd = arm.step(stamp, q_m, qd_m, sim.last_tau_applied_nm, status[k])
        tau[k] = safety.step(sim, cmd)
    wall_s = time.perf_counter() - wall0
    t_s = t_ns * 1e-9
    q_ref = np.zeros_like(q)
    qd_ref = np.zeros_like(q)
    for i, col in enumerate(columns):
        p, v, _a = reference.sample(t_s, col)
        q_ref[:, i] = p
        qd_ref[:, i] = v
    status_out: dict[str, dict[str, np.ndarray]] = {}
    mode_code = 0.0 if mode == "nr" else 1.0
    for i, j in enumerate(joints):
        s = status[:, i]
        fields = {name: np.full(n_steps, np.nan) for name in STATUS_FIELDS}
        fields.update(mode=np.full(n_steps, mode_code), J=s[:, 0].copy(), iterations=s[:, 1].copy(),
                      converged=s[:, 2].copy(), solve_time_us=s[:, 3].copy(), u=s[:, 4].copy(), du=s[:, 5].copy(),
                      fallback=s[:, 6].copy(), reference=s[:, 7].copy(), error=s[:, 8].copy())
        fields["t_s"] = t_s[:-1]
        status_out[j] = fields
    robot = sim.dynamics.robot
    run = RunData(
        label=label or mode, mode=mode, joint_names=joints, t_s=t_s, q_rad=q, qd_rad_s=qd, tau_nm=tau,
        q_ref_rad=q_ref, qd_ref_rad_s=qd_ref, q_initial_rad=q[0].copy(),
        q_desired_rad=np.array([reference.sample(reference.end_time_ns * 1e-9, c)[0] for c in columns], dtype=float).ravel(),
        tau_max_nm=np.asarray(robot.tau_max_nm, dtype=float), dt_s=sim.dt_s,
        move_end_s=reference.end_time_ns * 1e-9, status=status_out, q_true_rad=q_true,
    )
    run.wall_time_s = wall_s  # type: ignore[attr-defined]
    run.safety_trip = safety.trip  # type: ignore[attr-defined]
    return run


def run_sweep(config_path: str | Path | Sequence[str | Path], sweep_file: str | Path, out_csv: str | Path,
              **options: Any) -> list[dict[str, Any]]:
    """Run every point of a sweep grid and write one row per point to ``out_csv``; return the rows.

    A thin wrapper over :func:`gpc_bringup.sweep.run_sweep` (sweep file format, engines, columns,
    resume): the outputs go beside ``out_csv``; ``options`` are that function's keywords
    (``workers`` defaults to 1 here, the points in this process one after the other).
    """
    from gpc_bringup.sweep import run_sweep as sweep

    out = Path(out_csv)
    options.setdefault("workers", 1)
    return sweep(config_path, sweep_file, out.parent, csv_name=out.name, **options).rows
