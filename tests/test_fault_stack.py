"""Process faults in a real lockstep stack: a controller, the trajectory publisher, the simulator dies.

The stack is the installed executables on the paper's parameter file (``config/paper.yaml``), cut down
so that each test runs in seconds on 2 cores: ``puma_sim`` waits only for joints 2 and 3 (the other
four are held by its brake, stepping.py), one ``gpc_node`` per controlled joint
(``/gpc/joint2``, ``/gpc/joint3``), ``trajectory_publisher``, and this test process as observer
(``/joint_states``, ``/diagnostics``, the latched ``/reference_trajectory``). Faults are SIGKILLs and
restarts of single processes, and the ``/puma_sim/reset`` service.

Lockstep makes every run deterministic, so the bounds are about 10x what the runs achieve (the
figures are printed with ``-s``; docs/failure_behaviour.md):

- killed controller: its joint moves < ``RUNAWAY_BOUND_RAD`` from where the fault began until the
  controller is back (7.9e-7 rad achieved); the restarted controller takes the joint with a torque
  step < ``READOPT_TORQUE_JUMP_NM`` (8.2 N m) and 1000 steps later tracks to < ``SETTLED_TOL_RAD``
  (2.8e-12 rad);
- dead trajectory publisher: the run completes and tracks to < ``TRACK_MAX_RAD[mode]``
  (6.3e-6 / 1.7e-6 rad);
- restarted / reset simulator (nr and rls): the tracking error from 200 steps after the restart is
  < ``RECOVERY_TOL_RAD[how, mode]`` and the run ends (mid-move, 2 s) tracking to < ``MID_MOVE_TOL_RAD[how]``.

Everywhere the COMMANDED torques (``/effort_commands``) stay within the actuator limits, and the
simulator counts no command rejected for exceeding them (``rejected.out_of_limit``) and no saturated
step (``SimDiag.SATURATION``, where it reports them).
"""
from __future__ import annotations

import re
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from gpc_bringup.supervisor import RESPAWN_ENV
from gpc_msgs_py.contract import (DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, JOINT_NAMES, JOINT_STATES_TOPIC,
                                  REFERENCE_TRAJECTORY_TOPIC, SIM_STATUS_NAME, SimDiag)
from gpc_msgs_py.executables import resolve_executable, share_file
from gpc_msgs_py.messages import stamp_to_ns
from rostest_utils import wait_until

pytestmark = pytest.mark.ros

DT_NS = 1_000_000
CONTROLLED = ("joint2", "joint3")
RUNAWAY_BOUND_RAD = 1e-5
READOPT_TORQUE_JUMP_NM = 25.0
SETTLED_TOL_RAD = 3e-11
TRACK_MAX_RAD = {"nr": 6e-5, "rls": 2e-5}
# how -> tracking error at the end of the 2 s run (mid-move): 6.3e-6 achieved after a restart (a fresh
# run); 2e-6 .. 1.9e-5 after a reset at state 800
MID_MOVE_TOL_RAD = {"kill_and_start": 7e-5, "reset_service": 2e-4}
# (how, mode) -> max tracking error from 200 steps after the restart or the reset: achieved 6.3e-6, 2.1e-6
# (restart: a fresh run) and 3.3e-5, 5.9e-4 (reset: a set-point step back to the start while the move runs
# on, counted from the step the simulator reports it took the reset; with the client ready before the
# fault that is the fault step, 800). A later reset meets a faster reference: offline, resets at 860 /
# 950 give 3.1e-4 / 1.7e-3 (nr) and 1.4e-3 / 2.0e-3 (rls) rad, so the bounds cover a reset landing up
# to about 950 (nr) and 860 (rls)
RECOVERY_TOL_RAD = {("kill_and_start", "nr"): 6e-5, ("kill_and_start", "rls"): 2e-5,
                    ("reset_service", "nr"): 2e-3, ("reset_service", "rls"): 1.5e-3}


def _tau_max_nm() -> np.ndarray:
    from puma_sim.robot import load_robot

    return np.asarray(load_robot().tau_max_nm, dtype=float)


TAU_MAX_NM = _tau_max_nm()


def write_params(tmp_path: Path, mode: str, duration_s: float, move_time_s: float = 4.0, **sim: Any) -> Path:
    doc = yaml.safe_load(share_file("gpc_bringup", "config/paper.yaml").read_text())
    doc["/gpc/*"]["ros__parameters"]["mode"] = mode
    doc["trajectory_publisher"]["ros__parameters"]["move_time"] = move_time_s
    doc["puma_sim"]["ros__parameters"].update(
        duration=duration_s, controlled_joints=list(CONTROLLED), command_timeout=2.0, hold_steps=20,
        wait_for_subscribers=[f"/joint_states:{len(CONTROLLED) + 1}", "/diagnostics:1", "/reference_trajectory:2"],
        start_settle=0.0, **sim)
    # command_timeout: paper.yaml's 2 s, so that a stall of a loaded machine never times out a healthy
    # joint; start_settle 0: start_stack waits until every controller holds the reference, and
    # lockstep waits for (and re-sends the state to) a joint whose first command is late
    path = tmp_path / f"params_{mode}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def sim_argv(params: Path) -> list[str]:
    return [str(resolve_executable("puma_sim", "puma_sim")), "--ros-args", "--params-file", str(params)]


def gpc_argv(params: Path, joint: str) -> list[str]:
    return [str(resolve_executable("gpc_controller", "gpc_node")), "--ros-args", "-r", "__ns:=/gpc",
            "-r", f"__node:={joint}", "-p", f"joint:={joint}", "--params-file", str(params)]


def traj_argv(params: Path) -> list[str]:
    return [str(resolve_executable("trajectory_publisher", "trajectory_publisher")), "--ros-args", "--params-file", str(params)]


class Observer:
    """Records every state (per run of the simulator), puma_sim and controller diagnostics, the reference."""

    def __init__(self, ctx) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.experimental import EventsExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from gpc_msgs_py.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS

        self.node = Node("fault_observer", context=ctx)
        self.runs: list[dict[int, tuple[np.ndarray, np.ndarray]]] = [{}]
        self.last_stamp = -1
        self.sim_diag: dict[str, str] = {}
        self.ctrl_diag: dict[str, dict[str, str]] = {}
        self.events: list[dict[str, str]] = []
        self.traj = None
        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, STATE_QOS)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, STATUS_QOS)
        self.commanded_max: dict[str, float] = {}
        self.node.create_subscription(JointState, EFFORT_COMMANDS_TOPIC, self._on_command, COMMAND_QOS)
        self.node.create_subscription(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, self._on_traj, LATCHED_QOS)
        self.executor = EventsExecutor(context=ctx)
        self.executor.add_node(self.node)

    def _on_state(self, msg) -> None:
        t = stamp_to_ns(msg.header.stamp)
        if t < self.last_stamp:
            self.runs.append({})
        self.last_stamp = t
        self.runs[-1][t // DT_NS] = (np.array(msg.position), np.array(msg.effort))

    def _on_command(self, msg) -> None:
        for name, tau in zip(msg.name, msg.effort):
            self.commanded_max[name] = max(self.commanded_max.get(name, 0.0), abs(float(tau)))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == SIM_STATUS_NAME:
                self.sim_diag = values
            elif st.name == "puma_sim/command_timeout":
                self.events.append({**values, "message": st.message})
            elif st.name.startswith("gpc_node: "):
                self.ctrl_diag[st.name.split(": ")[1]] = values

    def _on_traj(self, msg) -> None:
        from gpc_msgs_py.trajectory import ReferenceTrajectory

        self.traj = ReferenceTrajectory.from_msg(msg)

    @property
    def step(self) -> int:
        return max(self.runs[-1], default=-1)

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.005)

    def wait_step(self, k: int, timeout_s: float = 60.0) -> None:
        wait_until(lambda: self.step >= k, timeout_s, f"state {k} (at {self.step})", self.spin)

    def arrays(self, run: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ks = np.array(sorted(self.runs[run]))
        q = np.array([self.runs[run][k][0] for k in ks])
        tau = np.array([self.runs[run][k][1] for k in ks])
        return ks, q, tau

    def tracking_error(self, k: int, run: int = -1) -> np.ndarray:
        q_ref, _, _ = self.traj.state_at_ns(int(k * DT_NS))
        q = self.runs[run][k][0]
        return np.array([q_ref[self.traj.joint_index(j)] - q[JOINT_NAMES.index(j)] for j in CONTROLLED])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def observer(rclpy_context):
    obs = Observer(rclpy_context)
    yield obs
    obs.close()


def start_stack(start_node, params: Path, observer: Observer) -> dict[str, Any]:
    procs = {"traj": start_node(traj_argv(params), "trajectory_publisher")}
    for j in CONTROLLED:
        procs[j] = start_node(gpc_argv(params, j), f"gpc_{j}")
    # The simulator's gate counts subscriptions, not deliveries: start it only once every controller
    # reports (1 Hz diagnostics) that it holds the latched trajectory, else it may time them out at step 0.
    wait_until(lambda: observer.traj is not None and all(observer.ctrl_diag.get(j, {}).get("trajectory") == "yes"
                                                         for j in CONTROLLED), 60.0, "controllers holding the reference",
               observer.spin)
    procs["sim"] = start_node(sim_argv(params), "puma_sim")
    return procs


def finish(proc, observer: Observer, end_k: int, timeout_s: float = 120.0) -> int:
    """Wait until the observer holds state ``end_k`` and the simulator has exited; its return code."""
    observer.wait_step(end_k, timeout_s)
    wait_until(lambda: not proc.alive(), timeout_s, f"puma_sim to finish\n{proc.output[-2000:]}", observer.spin)
    return proc.proc.returncode


def assert_commands_within_limits(observer: Observer) -> None:
    """The controllers' commands stayed within the actuator limits; the simulator clipped or refused none."""
    for j in CONTROLLED:
        limit = TAU_MAX_NM[JOINT_NAMES.index(j)]
        assert j in observer.commanded_max, f"no command of {j} was seen"
        assert observer.commanded_max[j] <= limit, f"{j} commanded {observer.commanded_max[j]} N m, limit {limit}"
        saturated = int(observer.sim_diag.get(SimDiag.per_joint(SimDiag.SATURATION, j), "0"))
        assert saturated == 0, f"{saturated} saturated steps of {j}: {observer.sim_diag}"
    assert int(observer.sim_diag.get("rejected.out_of_limit", "0")) == 0, observer.sim_diag


def test_killed_controller_is_braked_then_restarted_bumplessly(start_node, observer: Observer, tmp_path: Path) -> None:
    fault_k = 1200
    # No fixed end: a restarted node needs seconds to discover the graph while joint3 alone keeps the
    # loop going, so the run is long and the test ends it 1000 steps after the re-adoption. The move
    # lasts 1 s, so the outage falls in the hold: the reference does not run away from the braked joint
    # (during a move it does, and the controller catches up at its torque limit: see the docs).
    params = write_params(tmp_path, "nr", 30.0, move_time_s=1.0)
    procs = start_stack(start_node, params, observer)
    observer.wait_step(fault_k)
    procs["joint2"].proc.send_signal(signal.SIGKILL)
    procs["joint2"].proc.wait(10)
    wait_until(lambda: any(e["joint"] == "joint2" and e["event"] == "start" for e in observer.events), 30.0,
               "the joint2 timeout event", observer.spin)
    start_ev = next(e for e in observer.events if e["joint"] == "joint2" and e["event"] == "start")
    k_fault = int(start_ev["step"])
    observer.wait_step(k_fault + 300)  # held 20 steps, then braked while joint3 keeps the loop going
    restarted = start_node(gpc_argv(params, "joint2"), "gpc_joint2_restarted", extra_env=RESPAWN_ENV)
    try:
        wait_until(lambda: any(e["joint"] == "joint2" and e["event"] == "end" for e in observer.events), 60.0,
                   "joint2 re-adopted", observer.spin)
    except AssertionError as exc:  # the restarted node's log and the simulator's counters as they are now
        raise AssertionError(f"{exc}\nsimulator: {observer.sim_diag}\nrestarted joint2:\n{restarted.output[-2000:]}") from None
    k_back = int(next(e for e in observer.events if e["joint"] == "joint2" and e["event"] == "end")["step"])
    n = k_back + 1000
    observer.wait_step(n)
    assert procs["sim"].stop() == 0, procs["sim"].output[-2000:]

    ks, q, tau = observer.arrays()
    assert list(ks[:n + 1]) == list(range(n + 1)), "lockstep lost or duplicated states"
    j2 = JOINT_NAMES.index("joint2")
    q_fault = q[k_fault, j2]
    drift = np.max(np.abs(q[k_fault:k_back + 1, j2] - q_fault))
    assert drift < RUNAWAY_BOUND_RAD, f"joint2 ran {drift:.4f} rad after the fault"
    # torque step at re-adoption vs the brake torque just before (state k carries the torque of step k-1 -> k)
    jump = np.max(np.abs(np.diff(tau[k_back - 2:k_back + 5, j2])))
    assert jump < READOPT_TORQUE_JUMP_NM, f"torque jump {jump:.2f} N m at re-adoption (step {k_back})"
    assert_commands_within_limits(observer)
    # (gpc_node answers no state before it holds a trajectory: the re-adoption shows it got the latched one)
    err = np.abs(observer.tracking_error(n))
    assert np.all(err < SETTLED_TOL_RAD), f"final tracking error {err} rad"
    assert observer.sim_diag["timeouts.joint2"] == "1" and observer.sim_diag["timeouts.joint3"] == "0"
    print(f"MEASURED killed controller: fault step {k_fault}, back at {k_back}, drift {drift:.2e} rad, "
          f"re-adoption torque step {jump:.3f} N m, final error {err}")


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_dead_trajectory_publisher_does_not_stop_tracking(start_node, observer: Observer, tmp_path: Path, mode: str) -> None:
    n = 2000
    params = write_params(tmp_path, mode, n * 1e-3)
    procs = start_stack(start_node, params, observer)
    observer.wait_step(300)
    procs["traj"].proc.send_signal(signal.SIGKILL)
    assert finish(procs["sim"], observer, n) == 0
    ks, _q, _tau = observer.arrays()
    assert list(ks) == list(range(n + 1))
    err = np.max(np.abs([observer.tracking_error(k) for k in range(0, n + 1, 50)]))
    assert err < TRACK_MAX_RAD[mode], f"max tracking error {err} rad after the publisher died"
    assert all(procs[j].alive() for j in CONTROLLED)
    assert_commands_within_limits(observer)
    print(f"MEASURED dead trajectory publisher {mode}: max tracking error {err:.2e} rad")


# The reset lands at a wall-clock moment of the lockstep run (the step the simulator reports); beside
# another live stack the call can land later, on a faster reference, so the test runs alone.
@pytest.mark.exclusive
@pytest.mark.parametrize("mode", ["nr", "rls"])
@pytest.mark.parametrize("how", ["kill_and_start", "reset_service"])
def test_simulator_restart_reinitialises_controllers(start_node, observer: Observer, tmp_path: Path, mode: str, how: str) -> None:
    n, fault_k = 2000, 800
    params = write_params(tmp_path, mode, n * 1e-3)
    procs = start_stack(start_node, params, observer)
    if how == "reset_service":
        from std_srvs.srv import Trigger

        # ready before the fault step: discovering the service after it would let the lockstep run go on
        # by hundreds of steps, a later reset on a faster-moving reference (a larger recovery)
        cli = observer.node.create_client(Trigger, "/puma_sim/reset")
        wait_until(cli.service_is_ready, 20.0, "the reset service", observer.spin)
    observer.wait_step(fault_k)
    if how == "kill_and_start":
        procs["sim"].proc.send_signal(signal.SIGKILL)
        procs["sim"].proc.wait(10)
        sim = start_node(sim_argv(params), "puma_sim_restarted", extra_env=RESPAWN_ENV)
        end_k = n
        recovered_from_k = 0
    else:
        fut = cli.call_async(Trigger.Request())
        wait_until(fut.done, 20.0, "the reset answer", observer.spin)
        assert fut.result().success, fut.result().message
        reset_at = re.search(r"at step (\d+)", fut.result().message)
        assert reset_at, fut.result().message
        recovered_from_k = int(reset_at.group(1))
        sim, end_k = procs["sim"], n
    assert finish(sim, observer, end_k) == 0, sim.output[-2000:]
    ks, q, tau = observer.arrays()
    assert ks[-1] == end_k
    assert list(ks) == list(range(end_k + 1)), "lockstep lost or duplicated states"
    assert_commands_within_limits(observer)
    sat = {j: observer.sim_diag.get(SimDiag.per_joint(SimDiag.SATURATION, j)) for j in CONTROLLED}
    err_end = np.abs(observer.tracking_error(end_k))
    after = [k for k in ks if k > recovered_from_k + 200]
    err_after = np.max(np.abs([observer.tracking_error(k) for k in after[::20]]))
    # RLS mode re-estimates through the reset transient (the coupling torques of the other joints
    # included) without bursting because paper.yaml bounds trace(P) (rls.trace_max)
    assert np.all(err_end < MID_MOVE_TOL_RAD[how]), f"final tracking error {err_end} rad (saturation {sat})"
    assert err_after < RECOVERY_TOL_RAD[how, mode], f"tracking error {err_after} rad 200 steps after the restart"
    j_idx = [JOINT_NAMES.index(j) for j in CONTROLLED]
    tau_peak = np.max(np.abs(tau[:, j_idx]), axis=0)
    if how == "kill_and_start":
        wait_until(lambda: all(observer.ctrl_diag.get(j, {}).get("resets") == "1" for j in CONTROLLED), 5.0,
                   f"controllers to report the restart: {observer.ctrl_diag}", observer.spin)
    print(f"MEASURED sim {how} {mode}: fault at state {fault_k}, recovery counted from state {recovered_from_k}, final error {err_end}, max error 200+ steps after {err_after:.2e} rad, "
          f"peak |tau| {tau_peak} N m, saturated steps {sat}")
