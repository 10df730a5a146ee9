"""run_data_from_bag round trip and the gpc_report CLI end to end, on a small synthetic bag.

The bag is written with the independent ``rosbags`` rosbag2 writer (MCAP storage, as ``ros2 bag
record -s mcap`` lays it out); messages are serialised by rclpy, as the live nodes send them.
"""
from __future__ import annotations

import json
from dataclasses import replace
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from config_data import load_effort_limits_nm, load_table_ii
from gpc_bringup.report import main
from gpc_bringup.rundata import RunDataError, run_data_from_bag
from gpc_msgs_py.contract import (
    EXIT_RUN_INVALID,
    EFFORT_COMMANDS_TOPIC,
    JOINT_NAMES,
    JOINT_STATES_TOPIC,
    REFERENCE_TRAJECTORY_TOPIC,
    TOPIC_TYPES,
    TRUE_JOINT_STATES_TOPIC,
    status_topic,
)
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_effort_command, make_joint_state
from gpc_msgs_py.status import ControllerStatus, StatusAggregator, decode_status, encode_status
from gpc_msgs_py.trajectory import ReferenceTrajectory

N = 60
DT_NS = 10_000_000
T0_NS = 2_000_000_000
TAU_MAX = np.array(load_effort_limits_nm())
Q0 = np.array(load_table_ii().initial_rad)
QF = np.array(load_table_ii().desired_rad)
REPLAN_NS = T0_NS + 25 * DT_NS
MISSING_CMD = (7, 2)        # (state, joint) whose command is not in the bag: tau from /joint_states k+1
SATURATED_CMD = (3, 0)      # a command above the limit: clipped as the simulator clips it


def _trajectories() -> tuple[ReferenceTrajectory, ReferenceTrajectory]:
    zeros = np.zeros((2, 6))
    first = ReferenceTrajectory.from_knots(JOINT_NAMES, T0_NS, [0.0, 0.5], np.vstack([Q0, QF]),
                                           zeros, zeros)
    mid = Q0 + 0.3 * (QF - Q0)
    second = ReferenceTrajectory.from_knots(JOINT_NAMES, REPLAN_NS, [0.0, 0.4], np.vstack([mid, QF + 0.01]),
                                            zeros, zeros)
    return first, second


def expected_arrays() -> dict[str, np.ndarray]:
    k = np.arange(N)
    t_ns = T0_NS + k * DT_NS
    q = Q0 + np.outer(k / N, QF - Q0)
    qd = np.outer(np.cos(k), np.ones(6)) * 0.01
    cmd = np.outer(np.sin(0.3 * k) * 10.0, np.arange(1, 7) / 6.0)
    cmd[SATURATED_CMD] = 250.0
    applied = np.clip(cmd, -TAU_MAX, TAU_MAX)
    return {"t_ns": t_ns, "q": q, "qd": qd, "cmd": cmd, "applied": applied}


def write_bag(path: Path, mode: str = "nr", status_every: int | None = None, step_rows: bool = True) -> Path:
    """The synthetic run's bag; ``status_every`` set: the status aggregated as StatusAggregator(status_every)
    sends it, without its step rows if not ``step_rows`` (the layout that carried only the totals)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    ex = expected_arrays()
    msgs: list[tuple[str, int, object]] = []
    first, second = _trajectories()
    aggregators = {joint: StatusAggregator(status_every) for joint in JOINT_NAMES} if status_every else None
    msgs.append((REFERENCE_TRAJECTORY_TOPIC, T0_NS - 1, first.to_msg()))
    msgs.append((REFERENCE_TRAJECTORY_TOPIC, REPLAN_NS - DT_NS, second.to_msg()))
    for k in range(N):
        t = int(ex["t_ns"][k])
        # the simulator reports in state k the torque it applied over step k-1
        effort = ex["applied"][k - 1] if k > 0 else np.zeros(6)
        msgs.append((JOINT_STATES_TOPIC, t, make_joint_state(JOINT_NAMES, t, ex["q"][k], ex["qd"][k], effort)))
        msgs.append((TRUE_JOINT_STATES_TOPIC, t, make_joint_state(JOINT_NAMES, t, ex["q"][k] + 1e-3, ex["qd"][k])))
        if k == N - 1:
            continue  # the run ends before a command answers the last state
        for j, joint in enumerate(JOINT_NAMES):
            if (k, j) != MISSING_CMD:
                msgs.append((EFFORT_COMMANDS_TOPIC, t + 1000,
                             make_effort_command([joint], [ex["cmd"][k, j]], answers_stamp_ns=t)))
            st = ControllerStatus(
                stamp_ns=t, mode=mode, J=0.5 + k, iterations=(k % 3) + 1 if mode == "nr" else 0,
                converged=k != 5, solve_time_us=100.0 + j, u=float(ex["cmd"][k, j]), du=0.0, reference=0.0,
                error=0.0, trace_P=1.0, fallback=False, theta=(0.1, 0.2))
            if aggregators is None:
                msgs.append((status_topic(joint), t + 2000, encode_status(st)))
                continue
            agg = aggregators[joint]
            out = agg.add(st.stamp_ns, st.mode, st.J, st.iterations, st.converged, st.solve_time_us, st.u, st.du,
                          st.reference, st.error, st.trace_P, st.fallback, st.theta)
            if out is None and k == N - 2:
                out = agg.flush()
            if out is not None:
                # a copy: the aggregator reuses its message
                sent = decode_status(out)
                msgs.append((status_topic(joint), t + 2000, encode_status(sent if step_rows else replace(sent, rows=()))))
    types = {t: TOPIC_TYPES[t] for t in (JOINT_STATES_TOPIC, TRUE_JOINT_STATES_TOPIC, EFFORT_COMMANDS_TOPIC,
                                         REFERENCE_TRAJECTORY_TOPIC, *(status_topic(j) for j in JOINT_NAMES))}
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {topic: writer.add_connection(topic, msgtype, typestore=store) for topic, msgtype in types.items()}
        for topic, log_ns, msg in sorted(msgs, key=lambda m: m[1]):
            writer.write(conns[topic], log_ns, serialize_message(msg))
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp("bags") / "run_nr")


def test_round_trip_states_and_true_states(bag: Path) -> None:
    ex = expected_arrays()
    run = run_data_from_bag(bag)
    assert run.label == "nr" and run.mode == "nr" and run.joint_names == JOINT_NAMES
    np.testing.assert_allclose(run.t_s, ex["t_ns"] * 1e-9, rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.q_rad, ex["q"])
    np.testing.assert_allclose(run.qd_rad_s, ex["qd"])
    np.testing.assert_allclose(run.q_true_rad, ex["q"] + 1e-3)
    np.testing.assert_allclose(run.q_initial_rad, Q0)
    np.testing.assert_allclose(run.tau_max_nm, TAU_MAX)
    assert run.dt_s == pytest.approx(0.01)


def test_round_trip_torques(bag: Path) -> None:
    ex = expected_arrays()
    run = run_data_from_bag(bag)
    expected = ex["applied"].copy()
    expected[-1] = expected[-2]  # no command answered the last state: held
    np.testing.assert_allclose(run.tau_nm, expected)
    assert run.tau_nm[SATURATED_CMD] == pytest.approx(TAU_MAX[SATURATED_CMD[1]])
    assert run.tau_nm[MISSING_CMD] == pytest.approx(ex["applied"][MISSING_CMD])


def test_round_trip_reference_uses_newest_active_trajectory(bag: Path) -> None:
    first, second = _trajectories()
    run = run_data_from_bag(bag)
    t = run.t_s
    before = t < REPLAN_NS * 1e-9
    for j, joint in enumerate(JOINT_NAMES):
        pos1, vel1, _ = first.sample(t, joint)
        pos2, vel2, _ = second.sample(t, joint)
        np.testing.assert_allclose(run.q_ref_rad[:, j], np.where(before, pos1, pos2), atol=1e-12)
        np.testing.assert_allclose(run.qd_ref_rad_s[:, j], np.where(before, vel1, vel2), atol=1e-12)
    assert before.sum() == 25
    np.testing.assert_allclose(run.q_desired_rad, QF + 0.01)
    assert run.move_end_s == pytest.approx(REPLAN_NS * 1e-9 + 0.4)


def test_round_trip_status(bag: Path) -> None:
    run = run_data_from_bag(bag)
    for j, joint in enumerate(JOINT_NAMES):
        st = run.status[joint]
        assert st["t_s"].size == N - 1
        np.testing.assert_allclose(st["solve_time_us"], 100.0 + j)
        np.testing.assert_allclose(st["iterations"], np.arange(N - 1) % 3 + 1)
        np.testing.assert_allclose(st["J"], 0.5 + np.arange(N - 1))
        assert st["converged"].sum() == N - 2 and np.all(st["mode"] == 0.0)


@pytest.mark.parametrize("every", [2, 10, 7])
def test_status_every_n_loses_no_step(bag: Path, tmp_path: Path, every: int) -> None:
    from gpc_bringup.metrics import processing_time_ms, solver_statistics

    per_step = run_data_from_bag(bag)
    batched = run_data_from_bag(write_bag(tmp_path / f"run_every{every}", status_every=every))
    for joint in JOINT_NAMES:
        assert batched.status[joint].keys() == per_step.status[joint].keys()
        for field, values in per_step.status[joint].items():
            np.testing.assert_array_equal(batched.status[joint][field], values, err_msg=f"{joint} {field}")
    assert solver_statistics(batched) == solver_statistics(per_step)
    assert processing_time_ms(batched) == processing_time_ms(per_step)


@pytest.mark.parametrize("every", [1, 10])
def test_totals_without_step_rows_give_the_per_step_statistics(bag: Path, tmp_path: Path, every: int) -> None:
    from gpc_bringup.metrics import processing_time_ms, solver_statistics

    per_step = run_data_from_bag(bag)
    agg = run_data_from_bag(write_bag(tmp_path / f"run_every{every}", status_every=every, step_rows=False))
    for joint in JOINT_NAMES:
        st = agg.status[joint]
        assert st["t_s"].size == -(-(N - 1) // every) and st["steps"].sum() == N - 1
        assert st["t_s"][-1] == per_step.status[joint]["t_s"][-1]
    s0, s1 = solver_statistics(per_step), solver_statistics(agg)
    for key in (*JOINT_NAMES, "overall"):
        for name in ("iterations_max", "fallback_count", "status_count", "solve_time_max_us"):
            assert s1[key][name] == s0[key][name], (key, name)
        for name in ("iterations_mean", "converged_pct", "solve_time_mean_us", "solve_time_total_ms"):
            np.testing.assert_allclose(s1[key][name], s0[key][name], rtol=1e-13)
        assert np.isnan(s1[key]["solve_time_p99_us"]) == (every > 1)
    np.testing.assert_allclose(processing_time_ms(agg), processing_time_ms(per_step), rtol=1e-13)


def test_missing_and_corrupt_bags_are_refused(tmp_path: Path) -> None:
    with pytest.raises(RunDataError, match="does not exist"):
        run_data_from_bag(tmp_path / "nope")
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file at all")
    with pytest.raises(RunDataError, match="cannot be opened"):
        run_data_from_bag(broken)


def test_cli_end_to_end(bag: Path, tmp_path: Path) -> None:
    rls = write_bag(tmp_path / "run_rls", mode="rls")
    out = tmp_path / "report"
    exe = resolve_executable("gpc_bringup", "gpc_report")
    proc = subprocess.run([str(exe), str(bag), str(rls), "-o", str(out)], capture_output=True, text=True,
                          timeout=120)
    # Both runs end (2.59 s) before their reference (2.65 s), and one command of joint1 was beyond its limit.
    assert proc.returncode == EXIT_RUN_INVALID, proc.stderr
    assert "nr (nr)" in proc.stdout and "rls (rls)" in proc.stdout and "paper nr" in proc.stdout
    assert proc.stdout.startswith("INVALID: ")
    report = json.loads((out / "report.json").read_text())
    assert report["valid"] is False
    for label in ("nr", "rls"):
        assert report[label]["invalid_reasons"] == [
            "ended before the motion ended: the last state is at t = 2.590 s, the reference moves until 2.650 s "
            "(its final errors are taken mid-move)",
            "joint1: 1 torque commands beyond the actuator limit 97.6 N m were saturated"]
    assert report["invalid_reasons"][0].startswith("nr: ended before the motion ended")
    assert report["meta"]["labels"] == ["nr", "rls"]
    ex = expected_arrays()
    np.testing.assert_allclose([report["nr"]["joints"][j]["final_rad"] for j in JOINT_NAMES], ex["q"][-1])
    assert report["nr"]["overall"]["processing_time_ms"] == pytest.approx((N - 1) * sum(100.0 + j for j in range(6)) / 1000)
    assert report["rls"]["overall"]["iterations_max"] == 0.0
    assert report["nr"]["overall"]["converged_pct"] == pytest.approx(100.0 * (6 * (N - 2)) / (6 * (N - 1)))
    assert (out / "report.md").is_file() and (out / "figures" / "angular_paths.png").is_file()


@pytest.mark.parametrize("bad", ["missing", "garbage"])
def test_cli_bad_bag_exits_2(bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bag.mcap"
    if bad == "garbage":
        path.write_bytes(b"\x00" * 64)
    assert main([str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "cannot load bag" in err and str(path) in err
    assert not (tmp_path / "out" / "report.json").exists()


def test_cli_usage_errors_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "gpc_bringup.report", "-o", str(tmp_path)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "BAG" in proc.stderr
