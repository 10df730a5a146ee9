"""mcap_recorder as its own process: nothing lost, latched topics captured, clean SIGINT/SIGTERM, SIGKILL + reindex."""
from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any, Callable

import pytest

from gpc_msgs_py.bag import BagReader, reindex
from gpc_msgs_py.contract import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_joint_state
from gpc_msgs_py.qos import CLOCK_QOS, LATCHED_QOS, STATE_QOS, STATUS_QOS
from rostest_utils import wait_until

pytestmark = pytest.mark.ros

K = 300
TOPICS = [JOINT_STATES_TOPIC, CLOCK_TOPIC, REFERENCE_TRAJECTORY_TOPIC]


class Harness:
    """The test process's node: publishers, a /diagnostics listener, spin helper."""

    def __init__(self, context: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        self.node = Node("recorder_test", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.js = self.node.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_QOS)
        self.clock = self.node.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)
        self.traj = self.node.create_publisher(JointTrajectory, REFERENCE_TRAJECTORY_TOPIC, LATCHED_QOS)
        self.Clock, self.JointTrajectory, self.Point = Clock, JointTrajectory, JointTrajectoryPoint
        self.diagnostics: list[dict[str, str]] = []
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, STATUS_QOS)

    def _on_diag(self, msg: Any) -> None:
        for st in msg.status:
            if st.name.endswith("mcap_recorder"):
                self.diagnostics.append({kv.key: kv.value for kv in st.values})

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.02)

    def publish_latched(self) -> None:
        msg = self.JointTrajectory(joint_names=["joint1"])
        msg.points = [self.Point(positions=[0.5])]
        self.traj.publish(msg)

    def publish_burst(self, k0: int, n: int, sim_s: int = 0) -> None:
        for k in range(k0, k0 + n):
            self.js.publish(make_joint_state(["joint1", "joint2"], 10**6 * k, [0.1 * k, 0.2], [0.0, 0.0], [1.0, 2.0]))
        assert self.js.wait_for_all_acked(), "recorder did not acknowledge /joint_states"

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def harness(rclpy_context: Any) -> Harness:
    h = Harness(rclpy_context)
    yield h
    h.destroy()


def start_recorder(start_node: Callable, out: Path, *params: str) -> Any:
    exe = str(resolve_executable("gpc_bringup", "mcap_recorder"))
    argv = [exe, "--ros-args", "-p", f"output:={out}", "-p", f"topics:=[{','.join(repr(t) for t in TOPICS)}]",
            "-p", "discovery_period:=0.1", "-p", f"expected_topics:=['{JOINT_STATES_TOPIC}']"]
    for p in params:
        argv += ["-p", p]
    return start_node(argv, name="mcap_recorder")


def wait_subscribed(h: Harness, rec: Any) -> None:
    wait_until(lambda: all(h.node.count_subscribers(t) >= 1 for t in TOPICS) or not rec.alive(), 30.0,
               "the recorder to subscribe to every topic", poll=h.spin)
    assert rec.alive(), rec.output
    wait_until(lambda: "recording 3 topics" in rec.output, 10.0, "the 'recording 3 topics' log line", poll=h.spin)


def publish_everything(h: Harness) -> None:
    for k in range(0, K, 50):
        h.publish_burst(k, 50)
    for s in range(K):
        h.clock.publish(h.Clock(clock=__import__("builtin_interfaces.msg", fromlist=["Time"]).Time(sec=s)))
    assert h.clock.wait_for_all_acked(), "recorder did not acknowledge /clock"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_nothing_lost_and_clean_close_on_signal(harness: Harness, start_node: Callable, tmp_path: Path, sig: int) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    harness.publish_latched()  # before the recorder exists: only transient_local QoS can capture it
    out = tmp_path / "bag"
    rec = start_recorder(start_node, out, "compression:=zstd")
    wait_subscribed(harness, rec)
    publish_everything(harness)
    wait_until(lambda: any(int(d["messages_written"]) >= 2 * K + 1 for d in harness.diagnostics), 20.0,
               "the recorder to report every message written", poll=harness.spin)
    assert any(d["topics_subscribed"] == "3" and d["missing_expected"] == "" for d in harness.diagnostics)
    assert rec.stop(sig) == 0, rec.output
    with BagReader(out) as bag:
        assert {t.name: t.count for t in bag.topics.values()} == {JOINT_STATES_TOPIC: K, CLOCK_TOPIC: K, REFERENCE_TRAJECTORY_TOPIC: 1}
        latched = bag.topics[REFERENCE_TRAJECTORY_TOPIC].offered_qos_profiles
        assert [q["durability"] for q in latched] == ["transient_local"]
        js = bag.joint_states(JOINT_STATES_TOPIC)
    assert list(js.t_ns) == [10**6 * k for k in range(K)]  # in order, none lost, none duplicated
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as reader:
        n = sum(1 for c, _t, raw in reader.messages() if store.deserialize_cdr(raw, c.msgtype) is not None)
    assert n == 2 * K + 1


def test_use_sim_time_stamps_log_time_with_the_ros_clock(harness: Harness, start_node: Callable, tmp_path: Path) -> None:
    from builtin_interfaces.msg import Time

    out = tmp_path / "bag"
    wall_before_ns = time.time_ns()
    rec = start_recorder(start_node, out, "use_sim_time:=true", "source_timestamps:=true")
    wait_subscribed(harness, rec)
    harness.clock.publish(harness.Clock(clock=Time(sec=42)))
    assert harness.clock.wait_for_all_acked()
    wait_until(lambda: any(int(d["messages_written"]) >= 1 for d in harness.diagnostics), 20.0,
               "the recorder to write the clock", poll=harness.spin)
    harness.publish_burst(0, 20)
    wait_until(lambda: any(int(d["messages_written"]) >= 21 for d in harness.diagnostics), 20.0,
               "the recorder to write the states", poll=harness.spin)
    assert rec.stop(signal.SIGINT) == 0, rec.output
    with BagReader(out) as bag:
        msgs = list(bag.messages([JOINT_STATES_TOPIC], raw=True))
    assert len(msgs) == 20
    assert all(log_ns == 42 * 10**9 for _t, _d, log_ns, _p in msgs)
    # publish_time is the publisher's source timestamp (wall clock), as rosbag2's send_timestamp.
    wall_after_ns = time.time_ns()
    assert all(wall_before_ns <= pub_ns <= wall_after_ns for _t, _d, _log, pub_ns in msgs)
    assert [p for *_x, p in msgs] == sorted(p for *_x, p in msgs)


def test_sigkill_then_reindex_recovers_what_was_flushed(harness: Harness, start_node: Callable, tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader

    out = tmp_path / "bag"
    rec = start_recorder(start_node, out, "compression:=lz4")
    wait_subscribed(harness, rec)
    for k in range(0, K, 50):
        harness.publish_burst(k, 50)
    wait_until(lambda: any(int(d["messages_flushed"]) >= K for d in harness.diagnostics), 20.0,
               "the recorder to report every message flushed to disk", poll=harness.spin)
    rec.proc.kill()
    rec.proc.wait(10)
    assert not (out / "metadata.yaml").exists()
    reindex(out)
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        n = sum(1 for c, _t, _raw in reader.messages() if c.topic == JOINT_STATES_TOPIC)
    assert counts[JOINT_STATES_TOPIC] == n == K


def test_missing_output_is_a_config_error(start_node: Callable) -> None:
    rec = start_node([str(resolve_executable("gpc_bringup", "mcap_recorder"))], name="mcap_recorder")
    rec.proc.wait(30)
    assert rec.proc.returncode == 2
    assert "output" in rec.output


def test_existing_output_is_refused(start_node: Callable, tmp_path: Path) -> None:
    (tmp_path / "bag").mkdir()
    rec = start_recorder(start_node, tmp_path / "bag")
    rec.proc.wait(30)
    assert rec.proc.returncode == 2
    assert "already exists" in rec.output


def test_full_disk_stops_writing_keeps_draining_and_exits_1(harness: Harness, start_node: Callable, tmp_path: Path) -> None:
    from gpc_msgs_py.contract import EXIT_RUN_FAILED
    from small_fs import resize, small_filesystem

    names = [f"j{i}" for i in range(100)]  # about 3 kB a message: 200 of them overfill the disk

    def burst(k0: int, n: int) -> None:
        for k in range(k0, k0 + n):
            harness.js.publish(make_joint_state(names, 10**6 * k, [0.1 * k] * 100, [0.0] * 100, [1.0] * 100))
        assert harness.js.wait_for_all_acked(), "recorder did not acknowledge /joint_states"

    with small_filesystem(tmp_path / "fs", 192 * 1024) as fs:
        out = fs / "bag"
        rec = start_recorder(start_node, out)
        wait_subscribed(harness, rec)
        burst(0, 20)  # flushed to disk (about 60 kB), so there is something to recover
        wait_until(lambda: any(int(d["messages_flushed"]) >= 20 for d in harness.diagnostics), 20.0,
                   "the recorder to flush the first messages to disk", poll=harness.spin)
        burst(20, 200)
        wait_until(lambda: any(d.get("write_error") for d in harness.diagnostics), 20.0,
                   "the recorder to report its write error", poll=harness.spin)
        status = next(d for d in harness.diagnostics if d.get("write_error"))
        assert status["write_error"] == f"no space left on device writing {out / 'bag_0.mcap'}"
        written = int(status["messages_written"])
        burst(220, 200)  # still taken (acknowledged) and dropped, no crash
        wait_until(lambda: any(int(d["messages_dropped"]) >= 200 for d in harness.diagnostics), 20.0,
                   "the recorder to report the dropped messages", poll=harness.spin)
        assert rec.alive(), rec.output
        rec.proc.send_signal(signal.SIGINT)
        rec.proc.wait(30)
        text = rec.output
        assert rec.proc.returncode == EXIT_RUN_FAILED, text
        assert "Traceback" not in text, text
        errors = [ln for ln in text.splitlines() if "disk full" in ln]
        assert len(errors) == 1 and "[ERROR]" in errors[0], text
        assert f"bag_reindex {out}" in errors[0]
        assert not (out / "metadata.yaml").exists()
        resize(fs, 4 << 20)
        reindex(out)
        with BagReader(out) as reader:
            n = reader.topics[JOINT_STATES_TOPIC].count
            assert reader.recovered
        assert 20 <= n <= written


def test_parameter_table_is_what_the_node_declares(rclpy_context: Any, tmp_path: Path) -> None:
    from rclpy.parameter import Parameter

    from gpc_bringup.recorder_node import McapRecorderNode
    from gpc_bringup.recorder_parameters import PARAMETERS

    node = McapRecorderNode(context=rclpy_context, parameter_overrides=[
        Parameter("output", Parameter.Type.STRING, str(tmp_path / "bag"))])
    try:
        declared = set(node.list_parameters([], 0).names) - {"use_sim_time", "start_type_description_service"}
        assert declared == set(PARAMETERS)
        for name, spec in PARAMETERS.items():
            if name != "output":
                assert node.get_parameter(name).value == spec.default, name
    finally:
        node.close()
        node.destroy_node()


def test_undeclared_override_is_refused_in_one_line(start_node: Callable, tmp_path: Path) -> None:
    rec = start_recorder(start_node, tmp_path / "bag", "compresion:=lz4")
    rec.proc.wait(30)
    assert rec.proc.returncode == 2, rec.output
    lines = [ln for ln in rec.output.splitlines() if "configuration error" in ln]
    assert len(lines) == 1 and lines[0].endswith(
        "compresion: no such parameter of /mcap_recorder; did you mean compression?"), rec.output
    assert not (tmp_path / "bag").exists()
