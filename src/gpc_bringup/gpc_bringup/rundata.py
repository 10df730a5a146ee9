"""One experiment run as plain arrays (:class:`RunData`), and its loader from a recorded bag.

No rclpy. The offline engine builds :class:`RunData` directly; :func:`run_data_from_bag` builds it
from an MCAP bag recorded from the live stack. Metrics, figures and the report consume only
:class:`RunData`, so both sources are measured the same way.

Sample convention (the one both producers follow)
-------------------------------------------------
Sample ``k`` is the state published at ``t_s[k]``. ``tau_nm[k]`` is the torque held over
``[t_s[k], t_s[k+1])``, i.e. the effort command that answers state ``k`` (the contract stamps a
command with the stamp of the state it answers). The bag loader takes it from ``/effort_commands``
matched by stamp and joint and clipped to ``±tau_max`` (the simulator saturates commands the same
way, so this is the applied torque); where no command answered a state it uses the ``effort`` field
of ``/joint_states`` at state ``k+1`` (the torque the simulator applied to get there) and, for the
last state, holds the previous value.
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC,
    EFFORT_COMMANDS_TOPIC,
    JOINT_STATES_TOPIC,
    REFERENCE_TRAJECTORY_TOPIC,
    SIM_STATUS_NAME,
    TRUE_JOINT_STATES_TOPIC,
    SimDiag,
    status_topic,
)
from gpc_msgs_py.status import AGGREGATE_FIELDS, STATUS_FIELDS

MODES: tuple[str, ...] = ("nr", "rls")


class RunDataError(ValueError):
    """A run's arrays are inconsistent, or a bag cannot be turned into a run."""


@dataclass
class RunData:
    """One closed-loop run: measured states, reference, torques and controller status.

    Attributes
    ----------
    label : str
        Name of the run in tables and figures, e.g. ``"nr"`` or ``"rls"``.
    mode : {"nr", "rls"}
        Controller mode of the run.
    joint_names : tuple of str
        Column order of every ``(N, n)`` array.
    t_s : numpy.ndarray, shape (N,)
        State stamps, s (simulation time), strictly increasing.
    q_rad, qd_rad_s : numpy.ndarray, shape (N, n)
        Joint positions and velocities as published on ``/joint_states`` (measured).
    tau_nm : numpy.ndarray, shape (N, n)
        Torque held over ``[t_s[k], t_s[k+1])`` (module docstring).
    q_ref_rad, qd_ref_rad_s : numpy.ndarray, shape (N, n)
        Reference position and velocity sampled at ``t_s``.
    q_initial_rad, q_desired_rad : numpy.ndarray, shape (n,)
        First measured state and final point of the reference.
    tau_max_nm : numpy.ndarray, shape (n,)
        Torque limits (symmetric, ``|tau| <= tau_max``).
    dt_s : float
        Control period, s.
    move_end_s : float
        End of the reference motion (time of its last knot), s.
    status : dict
        ``joint -> field -> (M,)`` arrays of the controller status, fields
        :data:`gpc_msgs_py.status.STATUS_FIELDS` plus ``"t_s"`` (the answered state's stamp, s); all
        float, ``mode`` as its code (0 = N-R, 1 = RLS), flags as 0/1. A joint may be absent.
        Optionally (all or none) the totals :data:`gpc_msgs_py.status.AGGREGATE_FIELDS` of the steps
        each row covers; without them each row is one step. The bag loader always fills them, with
        one row per step (``steps`` = 1) but for a status message that carries only the totals of
        several steps (a layout without step rows), whose row has the last step's fields.
    q_true_rad : numpy.ndarray, shape (N, n), optional
        True state, when the simulator's measurement model was on (the bag loader fills it only when
        ``/sim/true_joint_states`` has a message at every ``/joint_states`` stamp).
    sim_diagnostics : dict of str to str, optional
        The key/values (:class:`gpc_msgs_py.contract.SimDiag`) of the simulator's last main
        ``/diagnostics`` status in the bag (the one reporting ``finished`` if any); ``None`` when the
        bag holds none (or the run is offline).
    bag_recovered : str
        How the bag was recovered (``bag_reindex``'s note in ``metadata.yaml``), ``""`` for a bag
        its recorder closed, or for an offline run.
    commands_beyond_limit : numpy.ndarray, shape (n,), optional
        Number of effort commands per joint with ``|u| > tau_max`` (they were saturated); ``None``
        when unknown (offline).
    supervisor_reasons : list of str
        Why the launcher stopped the run as invalid (an intruder in the ROS graph, a joint without
        control too long); empty when it did not.
    sim_final_t_s : float, optional
        Time of the run's last state as the simulator reported it live to the launcher (``None``:
        not known, e.g. a bag read on its own); the bag must hold every state up to it.
    """

    label: str
    mode: str
    joint_names: tuple[str, ...]
    t_s: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    tau_nm: np.ndarray
    q_ref_rad: np.ndarray
    qd_ref_rad_s: np.ndarray
    q_initial_rad: np.ndarray
    q_desired_rad: np.ndarray
    tau_max_nm: np.ndarray
    dt_s: float
    move_end_s: float
    status: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    q_true_rad: np.ndarray | None = None
    sim_diagnostics: dict[str, str] | None = None
    bag_recovered: str = ""
    commands_beyond_limit: np.ndarray | None = None
    supervisor_reasons: list[str] = field(default_factory=list)
    sim_final_t_s: float | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def n_joints(self) -> int:
        """Number of joints ``n``."""
        return len(self.joint_names)

    def validate(self) -> None:
        """Check shapes, finiteness and monotonic stamps; raise :class:`RunDataError` naming the field."""
        if self.mode not in MODES:
            raise RunDataError(f"run {self.label!r}: mode {self.mode!r} is not one of {list(MODES)}")
        self.joint_names = tuple(self.joint_names)
        n = len(self.joint_names)
        if n == 0:
            raise RunDataError(f"run {self.label!r}: joint_names is empty")
        self.t_s = np.asarray(self.t_s, dtype=float)
        if self.t_s.ndim != 1 or self.t_s.size < 2:
            raise RunDataError(f"run {self.label!r}: t_s must be 1-D with >= 2 samples, shape {self.t_s.shape}")
        if not np.all(np.diff(self.t_s) > 0):
            k = int(np.flatnonzero(np.diff(self.t_s) <= 0)[0])
            raise RunDataError(
                f"run {self.label!r}: t_s not strictly increasing at {k}: {self.t_s[k]} -> {self.t_s[k + 1]}")
        N = self.t_s.size
        for name in ("q_rad", "qd_rad_s", "tau_nm", "q_ref_rad", "qd_ref_rad_s", "q_true_rad"):
            value = getattr(self, name)
            if value is None and name == "q_true_rad":
                continue
            arr = np.asarray(value, dtype=float)
            if arr.shape != (N, n):
                raise RunDataError(f"run {self.label!r}: {name} has shape {arr.shape}, expected {(N, n)}")
            if not np.all(np.isfinite(arr)):
                raise RunDataError(f"run {self.label!r}: {name} has {int(np.sum(~np.isfinite(arr)))} non-finite values")
            setattr(self, name, arr)
        for name in ("q_initial_rad", "q_desired_rad", "tau_max_nm"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise RunDataError(f"run {self.label!r}: {name} must be {n} finite values, got {arr!r}")
            setattr(self, name, arr)
        if np.any(self.tau_max_nm <= 0):
            raise RunDataError(f"run {self.label!r}: tau_max_nm={self.tau_max_nm.tolist()} must be > 0")
        if not (np.isfinite(self.dt_s) and self.dt_s > 0):
            raise RunDataError(f"run {self.label!r}: dt_s={self.dt_s} must be > 0")
        self.dt_s = float(self.dt_s)
        self.move_end_s = float(self.move_end_s)
        if self.commands_beyond_limit is not None:
            arr = np.asarray(self.commands_beyond_limit, dtype=np.int64)
            if arr.shape != (n,):
                raise RunDataError(f"run {self.label!r}: commands_beyond_limit must have {n} counts, got {arr!r}")
            self.commands_beyond_limit = arr
        for joint, fields in self.status.items():
            if joint not in self.joint_names:
                raise RunDataError(f"run {self.label!r}: status joint {joint!r} not in {list(self.joint_names)}")
            missing = [f for f in (*STATUS_FIELDS, "t_s") if f not in fields]
            if any(f in fields for f in AGGREGATE_FIELDS):
                missing += [f for f in AGGREGATE_FIELDS if f not in fields]
            if missing:
                raise RunDataError(f"run {self.label!r}: status of {joint} lacks fields {missing}")
            lengths = {f: np.asarray(v).shape for f, v in fields.items()}
            m = lengths["t_s"]
            if any(s != m or len(s) != 1 for s in lengths.values()):
                raise RunDataError(f"run {self.label!r}: status of {joint} has ragged fields {lengths}")
            self.status[joint] = {f: np.asarray(v, dtype=float) for f, v in fields.items()}


def empty_status() -> dict[str, np.ndarray]:
    """A status block with no samples (every field an empty array)."""
    return {f: np.zeros(0) for f in (*STATUS_FIELDS, "t_s")}


def _load_tau_max(robot_file: str | Path | None) -> np.ndarray:
    from puma_sim.robot import RobotModelError, load_robot

    try:
        return np.asarray(load_robot(robot_file).tau_max_nm, dtype=float)
    except RobotModelError as exc:
        raise RunDataError(str(exc)) from exc


def _index_by_stamp(t_ns: np.ndarray) -> dict[int, int]:
    return {int(t): k for k, t in enumerate(t_ns)}


def _reference_arrays(
    trajectories: list[Any], t_s: np.ndarray, joints: tuple[str, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Sample the newest trajectory active at each time; return (q_ref, qd_ref, q_desired, move_end_s).

    A trajectory is active from its start (``header.stamp``, as the controllers read it) on; a later
    start replaces an earlier one, and of equal starts the later-recorded one wins. Before the first
    start, the first trajectory is sampled (it holds its first knot there).
    """
    from gpc_msgs_py.trajectory import ReferenceTrajectory, TrajectoryError

    refs: list[Any] = []
    for msg in trajectories:
        try:
            ref = ReferenceTrajectory.from_msg(msg)
        except TrajectoryError:
            continue
        missing = [j for j in joints if j not in ref.joint_names]
        if missing:
            raise RunDataError(f"{REFERENCE_TRAJECTORY_TOPIC}: trajectory lacks joints {missing}")
        refs.append(ref)
    if not refs:
        raise RunDataError(f"{REFERENCE_TRAJECTORY_TOPIC}: no valid trajectory in the bag")
    order = np.argsort(np.asarray([r.start_time_ns for r in refs]), kind="stable")
    starts_s = np.asarray([refs[i].start_time_ns for i in order]) * 1e-9
    active = np.clip(np.searchsorted(starts_s, t_s, side="right") - 1, 0, len(refs) - 1)
    N, n = t_s.size, len(joints)
    q_ref = np.zeros((N, n))
    qd_ref = np.zeros((N, n))
    for slot in np.unique(active):
        ref = refs[int(order[slot])]
        rows = np.flatnonzero(active == slot)
        for j, joint in enumerate(joints):
            pos, vel, _acc = ref.sample(t_s[rows], joint)
            q_ref[rows, j] = pos
            qd_ref[rows, j] = vel
    newest = refs[int(order[-1])]
    p_knots = newest.knots[0]
    q_desired = np.array([p_knots[-1, newest.joint_index(j)] for j in joints], dtype=float)
    return q_ref, qd_ref, q_desired, newest.end_time_ns * 1e-9


def run_data_from_bag(
    bag_dir: str | Path, *, robot_file: str | Path | None = None, label: str | None = None,
) -> RunData:
    """Load one run from a recorded bag.

    Parameters
    ----------
    bag_dir : str or pathlib.Path
        The bag (an MCAP file or the directory holding it), as :class:`gpc_msgs_py.bag.reader.BagReader`
        opens it.
    robot_file : str or pathlib.Path, optional
        Robot YAML for the torque limits (``robot.limits.effort_max_nm``), read by
        :func:`puma_sim.robot.load_robot`; default is its default file.
    label : str, optional
        Label of the run; default is its mode.

    Returns
    -------
    RunData
        Sampled at the ``/joint_states`` stamps; the mode is read from the controllers' status.

    Raises
    ------
    RunDataError
        Missing bag, missing ``/joint_states`` or ``/reference_trajectory``, or inconsistent data.
    """
    from gpc_msgs_py.bag.reader import BagReader
    from gpc_msgs_py.contract import JOINT_NAMES
    from gpc_msgs_py.errors import MessageError
    from gpc_msgs_py.messages import parse_joint_state, stamp_to_ns
    from gpc_msgs_py.status import decode_status

    path = Path(bag_dir)
    if not path.exists():
        raise RunDataError(f"bag {str(path)!r} does not exist")
    try:
        reader_cm = BagReader(path)
    except (OSError, ValueError) as exc:
        raise RunDataError(f"bag {str(path)!r} cannot be opened: {exc}") from exc
    with reader_cm as reader:
        topics = reader.topics
        if JOINT_STATES_TOPIC not in topics:
            raise RunDataError(f"bag {str(path)!r} has no {JOINT_STATES_TOPIC} (topics: {sorted(topics)})")
        # The simulator's states: valid messages naming the contract's joints. Anything else on the
        # topic (a rogue publisher's malformed messages) is not part of the run; a re-published state
        # (same stamp) is kept once.
        joints = tuple(JOINT_NAMES)
        by_stamp: dict[int, tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]] = {}
        for _topic, msg, _log_ns, _pub_ns in reader.messages([JOINT_STATES_TOPIC], joint_state_views=True):
            if tuple(msg.name) != joints:
                continue
            try:
                sample = parse_joint_state(msg, known_joints=joints, require=("position", "velocity"))
            except MessageError:
                continue
            by_stamp.setdefault(sample.stamp_ns, (sample.position_rad, sample.velocity_rad_s, sample.effort_nm))
        t_ns = np.asarray(sorted(by_stamp), dtype=np.int64)
        rows = [by_stamp[int(t)] for t in t_ns]
        q = np.asarray([r[0] for r in rows], dtype=float).reshape(len(rows), len(joints))
        qd = np.asarray([r[1] for r in rows], dtype=float).reshape(len(rows), len(joints))
        effort = None
        if rows and all(r[2] is not None for r in rows):
            effort = np.asarray([r[2] for r in rows], dtype=float)
        t_s = t_ns * 1e-9
        N, n = t_s.size, len(joints)
        if N < 2:
            raise RunDataError(f"bag {str(path)!r}: {JOINT_STATES_TOPIC} has {N} samples, need >= 2")

        q_true = None
        if TRUE_JOINT_STATES_TOPIC in topics and topics[TRUE_JOINT_STATES_TOPIC].count > 0:
            tj = reader.joint_states(TRUE_JOINT_STATES_TOPIC)
            idx = _index_by_stamp(np.asarray(tj.t_ns, dtype=np.int64))
            cols = [list(tj.names).index(j) for j in joints]
            true_rows = [idx.get(int(t)) for t in t_ns]
            if all(r is not None for r in true_rows):
                q_true = np.asarray(tj.position, dtype=float)[np.asarray(true_rows)][:, cols]

        recovered = reader.recovered
        wanted = [REFERENCE_TRAJECTORY_TOPIC, EFFORT_COMMANDS_TOPIC, DIAGNOSTICS_TOPIC] + [status_topic(j) for j in joints]
        trajectories: list[Any] = []
        stamp_row = _index_by_stamp(t_ns)
        tau = np.full((N, n), np.nan)
        status_rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
        status_of = {status_topic(j): j for j in joints}
        modes: set[str] = set()
        sim_diag: dict[str, str] | None = None
        for topic, msg, _log_ns, _pub_ns in reader.messages(topics=[t for t in wanted if t in topics],
                                                            joint_state_views=True):
            if topic == REFERENCE_TRAJECTORY_TOPIC:
                trajectories.append(msg)
            elif topic == DIAGNOSTICS_TOPIC:
                values = sim_status_values(msg)
                if values is not None and (sim_diag is None or sim_diag.get(SimDiag.FINISHED) != "1"
                                           or values.get(SimDiag.FINISHED) == "1"):
                    sim_diag = values
            elif topic == EFFORT_COMMANDS_TOPIC:
                stamp = stamp_to_ns(msg.header.stamp)
                k = stamp_row.get(stamp)
                if k is None or len(msg.effort) != len(msg.name):
                    continue
                for name, value in zip(msg.name, msg.effort):
                    if name in joints and np.isfinite(value):
                        tau[k, joints.index(name)] = value
            elif topic in status_of:
                try:
                    st = decode_status(msg)
                except MessageError:
                    continue
                joint_rows = status_rows[status_of[topic]]
                for step in st.each_step:
                    modes.add(step.mode)
                    joint_rows.append((*step.values(), *step.covered.values(), step.stamp_ns * 1e-9))
    if not trajectories:
        raise RunDataError(f"bag {str(path)!r} has no {REFERENCE_TRAJECTORY_TOPIC} message")
    if len(modes) > 1:
        raise RunDataError(f"bag {str(path)!r}: controllers ran in several modes {sorted(modes)}")
    mode = modes.pop() if modes else "nr"

    tau_max = _load_tau_max(robot_file)
    if tau_max.shape != (n,):
        raise RunDataError(f"robot file gives {tau_max.size} torque limits for {n} joints {list(joints)}")
    missing = np.isnan(tau)
    if effort is not None:
        shifted = np.vstack([effort[1:], np.full((1, n), np.nan)])
        tau[missing] = shifted[missing]
    with np.errstate(invalid="ignore"):
        beyond = np.sum(np.abs(tau) > tau_max, axis=0).astype(np.int64)
    tau = np.clip(tau, -tau_max, tau_max)  # NaN stays NaN; the simulator saturates commands the same way
    for k in range(N):
        row = np.isnan(tau[k])
        if row.any():
            tau[k, row] = tau[k - 1, row] if k > 0 else 0.0

    q_ref, qd_ref, q_desired, move_end_s = _reference_arrays(trajectories, t_s, joints)
    status: dict[str, dict[str, np.ndarray]] = {}
    for joint in joints:
        rows_ = status_rows.get(joint, [])
        arr = np.asarray(rows_, dtype=float).reshape(len(rows_), len(STATUS_FIELDS) + len(AGGREGATE_FIELDS) + 1)
        block = {f: arr[:, i] for i, f in enumerate((*STATUS_FIELDS, *AGGREGATE_FIELDS))}
        block["t_s"] = arr[:, -1]
        status[joint] = block
    dt_s = float(np.median(np.diff(t_s)))
    return RunData(
        label=label or mode, mode=mode, joint_names=joints, t_s=t_s, q_rad=q, qd_rad_s=qd, tau_nm=tau,
        q_ref_rad=q_ref, qd_ref_rad_s=qd_ref, q_initial_rad=q[0].copy(), q_desired_rad=q_desired,
        tau_max_nm=tau_max, dt_s=dt_s, move_end_s=move_end_s, status=status,
        q_true_rad=q_true, sim_diagnostics=sim_diag, bag_recovered=recovered, commands_beyond_limit=beyond,
    )


def sim_status_values(msg: Any) -> dict[str, str] | None:
    """Key/values of the simulator's main status (:data:`SIM_STATUS_NAME`) in a DiagnosticArray, else ``None``."""
    for status in getattr(msg, "status", ()):
        if str(status.name).lstrip("/") == SIM_STATUS_NAME:
            return {str(kv.key): str(kv.value) for kv in status.values}
    return None
