"""Invalid parameter files and ``-p`` values: every executable exits non-zero with one clear line.

Each node executable (``puma_sim``, ``gpc_node``, ``trajectory_publisher``, ``mcap_recorder``) is given
a params file with a YAML syntax error, a value of the wrong type, a value out of range and an unknown
mode/profile, and a bad ``-p``. It must exit with code 2 (``gpc_msgs_py.node_runtime.EXIT_CONFIG_ERROR``),
print exactly one ``configuration error`` line naming the key (and value), print no traceback, and
never half-start: no publisher of any of the stack's topics ever matches the test's subscriptions
(see :class:`PublisherWatcher`). ``gpc_experiment`` given a config whose node block is bad refuses it in one line that
names the node, the key and the value, and exits 2 before any node starts (the launcher checks it itself).
"""
from __future__ import annotations

import functools
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

from gpc_msgs_py.contract import CLOCK_TOPIC, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC, TOPIC_TYPES
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.node_runtime import EXIT_CONFIG_ERROR
from rostest_utils import ros_env

EXECUTABLES = {
    "puma_sim": ("puma_sim", "puma_sim"),
    "gpc_node": ("gpc_controller", "gpc_node"),
    "trajectory_publisher": ("trajectory_publisher", "trajectory_publisher"),
    "mcap_recorder": ("gpc_bringup", "mcap_recorder"),
}
# A subscription only matches a publisher of its own type, so each topic of the contract's table
# is watched with the type the stack publishes on it.
STACK_TOPICS = {topic: (f"{pkg}.{sub}", name) for topic, (pkg, sub, name) in
                ((t, ty.split("/")) for t, ty in TOPIC_TYPES.items())}
LATE_DISCOVERY_S = 0.5
"""How long the watcher keeps spinning after the process exited, for match events still in flight."""
PARAMETER_EVENTS_TOPIC = "/parameter_events"
"""rclpy's ``Node`` creates this publisher itself, in its constructor: the record hook sees every node."""

SYNTAX_ERROR = "/**:\n  ros__parameters:\n    dt: [0.001\n    duration: 1.0\n"
SYNTAX_MATCH = r"Couldn't parse params file.*bad\.yaml.*line \d+"

# (executable, params-file body under ros__parameters or None, extra -p args, regex the one line must match)
CASES = [
    ("puma_sim", SYNTAX_ERROR, [], SYNTAX_MATCH),
    ("puma_sim", "dt: fast", [], r"parameter 'dt' to 'fast' of type 'STRING', expecting type 'DOUBLE'"),
    ("puma_sim", "dt: 5.0", [], r"Parameter dt out of range.*value: 5\.0"),
    ("puma_sim", "stepping: warp", [], r"stepping='warp' must be one of \['lockstep', 'realtime'\]"),
    ("puma_sim", "payload_mass: -2.0", [], r"payload_mass.*-2"),
    ("puma_sim", None, ["-p", "command_timeout:=-1.0"], r"command_timeout out of range.*-1\.0"),
    ("puma_sim", None, ["-p", "controlled_joints:=['joint2', 'joint2']"], r"controlled_joints=\['joint2', 'joint2'\]"),
    ("gpc_node", SYNTAX_ERROR, [], SYNTAX_MATCH),
    ("gpc_node", "joint: joint2\n    N2: twenty", [], r"parameter 'N2' to 'twenty' of type 'STRING', expecting type 'INTEGER'"),
    ("gpc_node", "joint: joint2\n    N2: -3", [], r"N2=-3 must be >= N1=1"),
    ("gpc_node", "joint: joint2\n    mode: pid", [], r"mode='pid' must be one of \['nr', 'rls'\]"),
    ("gpc_node", "joint: joint2\n    rls.forgetting: 1.5", [], r"rls_forgetting=1\.5 must be in \(0, 1\]"),
    ("gpc_node", None, ["-p", "joint:=elbow"], r"joint='elbow' must be one of"),
    ("gpc_node", None, ["-p", "joint:=joint2", "-p", "u_min:=10.0", "-p", "u_max:=5.0"], r"u_min=10 must be < u_max=5"),
    ("trajectory_publisher", SYNTAX_ERROR, [], SYNTAX_MATCH),
    ("trajectory_publisher", "move_time: slow", [], r"parameter 'move_time' to 'slow' of type 'STRING', expecting type 'DOUBLE'"),
    ("trajectory_publisher", "move_time: -1.0", [], r"move_time out of range.*-1\.0"),
    ("trajectory_publisher", "profile: zigzag", [], r"profile.*'zigzag'"),
    ("trajectory_publisher", None, ["-p", "goal_positions:=[0.1, 0.2]"], r"goal_positions.*2"),
    ("mcap_recorder", SYNTAX_ERROR, [], SYNTAX_MATCH),
    ("mcap_recorder", "output: {out}\n    split_size: big", [], r"parameter 'split_size' to 'big' of type 'STRING', expecting type 'INTEGER'"),
    ("mcap_recorder", "output: {out}\n    discovery_period: 0.0", [], r"discovery_period out of range.*0\.0"),
    ("mcap_recorder", "output: {out}\n    compression: brotli", [], r"compression='brotli'"),
    ("mcap_recorder", None, ["-p", "output:={out}", "-p", "topics:=['joint_states']"], r"topics=\['joint_states'\]"),
]


def _case_id(case: tuple) -> str:
    exe, body, extra, _ = case
    what = "syntax" if body == SYNTAX_ERROR else (body.splitlines()[-1].strip().split(":")[0] if body else "-p " + extra[-1])
    return f"{exe}:{what}"


class PublisherWatcher:
    """Count every publisher that ever matched a watched topic, however briefly it existed.

    One subscription per topic, with the topic's type and a best-effort, volatile QoS (which every
    publisher's QoS is compatible with), counts ``total_count`` of its matched events: a match is
    counted even when the publisher is gone by the time anyone looks, unlike a poll of
    ``count_publishers``. It can only count publishers of the watched type (one of another type
    raised no incompatible-type event with rmw_fastrtps_cpp) that DDS announces to it, i.e. of a process whose participant it has
    discovered before the publisher was destroyed. A refused node often exits before that (its
    process lives tens of ms), so the test also has every child record its own publishers
    (:data:`PUBLISHER_RECORD_HOOK`).
    """

    def __init__(self, context: Any, topics: dict[str, tuple[str, str]]) -> None:
        import importlib

        import rclpy
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
        self.node = rclpy.create_node("config_error_watcher", context=context, enable_rosout=False,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.matched = dict.fromkeys(topics, 0)
        """Publishers that ever matched, per topic (``total_count`` of the matched events)."""
        for topic, (module, name) in topics.items():
            events = SubscriptionEventCallbacks(matched=functools.partial(self._on_matched, topic))
            self.node.create_subscription(getattr(importlib.import_module(module), name), topic, lambda _msg: None,
                                          qos, event_callbacks=events)

    def _on_matched(self, topic: str, info: Any) -> None:
        self.matched[topic] = max(self.matched[topic], int(info.total_count))

    def publishers_seen(self) -> dict[str, int]:
        """The watched topics that any publisher matched, with how many."""
        return {t: n for t, n in self.matched.items() if n}

    def watch(self, proc: subprocess.Popen, timeout_s: float) -> None:
        """Spin until ``proc`` exits (at most ``timeout_s``), then :data:`LATE_DISCOVERY_S` more."""
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        grace = time.monotonic() + LATE_DISCOVERY_S
        while time.monotonic() < grace:
            self.executor.spin_once(timeout_sec=0.01)

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


PUBLISHER_RECORD_HOOK = textwrap.dedent(
    """
    # sitecustomize for a child process: append every publisher's topic to $GPC_TEST_PUBLISHER_RECORD
    # the moment rclpy creates it, so that even a publisher that exists for a microsecond is recorded.
    import os
    from rclpy.node import Node

    _RECORD = os.environ["GPC_TEST_PUBLISHER_RECORD"]
    _create_publisher = Node.create_publisher

    def _recorded(path, line):
        with open(path, "a") as fh:
            fh.write(line + "\\n")

    def create_publisher(self, *args, **kwargs):
        pub = _create_publisher(self, *args, **kwargs)
        _recorded(_RECORD, "publisher " + pub.topic_name)
        return pub

    Node.create_publisher = create_publisher
    _recorded(_RECORD, f"hook loaded in pid {os.getpid()}")
    """
)
"""Loaded by the child's interpreter before the executable runs (a ``sitecustomize`` on PYTHONPATH)."""


def recording_env(domain: int, tmp_path: Path) -> tuple[dict[str, str], Path]:
    """``ros_env`` for a child whose every rclpy publisher is recorded; the record file's path."""
    hook_dir = tmp_path / "hook"
    hook_dir.mkdir(exist_ok=True)
    (hook_dir / "sitecustomize.py").write_text(PUBLISHER_RECORD_HOOK)
    record = tmp_path / "publishers.txt"
    env = ros_env(domain, tmp_path / "log")
    env["PYTHONPATH"] = str(hook_dir) + (":" + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["GPC_TEST_PUBLISHER_RECORD"] = str(record)
    return env, record


def recorded_publishers(record: Path) -> list[str]:
    """The topics the child created publishers on, in order; fails if the hook never ran."""
    lines = record.read_text().splitlines() if record.exists() else []
    assert lines and lines[0].startswith("hook loaded"), f"the publisher record hook did not run: {lines}"
    return [ln.removeprefix("publisher ") for ln in lines[1:] if ln.startswith("publisher ")]


@pytest.fixture
def watcher(rclpy_context: Any) -> PublisherWatcher:
    w = PublisherWatcher(rclpy_context, STACK_TOPICS)
    yield w
    w.destroy()


FLASH_PUBLISHERS = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from gpc_msgs_py.qos import LATCHED_QOS, STATE_QOS
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    rclpy.init()
    node = rclpy.create_node("flash_publishers")
    deadline = time.monotonic() + 30.0
    while node.count_subscribers("/joint_states") == 0:  # the watcher is discovered
        if time.monotonic() > deadline:
            sys.exit("the watcher's subscription never appeared")
        rclpy.spin_once(node, timeout_sec=0.01)
    best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    for msg_type, topic, qos in [(JointState, "/joint_states", STATE_QOS),
                                 (JointTrajectory, "/reference_trajectory", LATCHED_QOS),
                                 (Clock, "/clock", best_effort)]:
        t0 = time.monotonic()
        pub = node.create_publisher(msg_type, topic, qos)
        time.sleep(0.005)
        node.destroy_publisher(pub)
        print(f"{topic}: the publisher existed {1e3 * (time.monotonic() - t0):.1f} ms")
    node.destroy_node()
    rclpy.shutdown()
    """
)


@pytest.mark.ros
def test_watcher_counts_a_publisher_that_existed_for_5_ms(watcher: PublisherWatcher, ros_domain: int,
                                                           tmp_path: Path) -> None:
    """Neither check below passes by luck: a publisher alive for ~5 ms, of any QoS, is seen by both.

    The watcher sees it because the child's participant was discovered first (the child waits for
    the watcher's subscription), the record hook because it runs inside the child.
    """
    script = tmp_path / "flash_publishers.py"
    script.write_text(FLASH_PUBLISHERS)
    env, record = recording_env(ros_domain, tmp_path)
    proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    watcher.watch(proc, 60.0)
    out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
    assert watcher.publishers_seen() == {JOINT_STATES_TOPIC: 1, REFERENCE_TRAJECTORY_TOPIC: 1, CLOCK_TOPIC: 1}, out
    assert recorded_publishers(record) == [PARAMETER_EVENTS_TOPIC, JOINT_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
                                           CLOCK_TOPIC]


@pytest.mark.ros
@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_bad_node_config_exits_2_with_one_clear_line(case: tuple, watcher: PublisherWatcher, ros_domain: int,
                                                     tmp_path: Path) -> None:
    exe, body, extra, match = case
    out = tmp_path / "bag"
    argv = [str(resolve_executable(*EXECUTABLES[exe])), "--ros-args", *(a.format(out=out) for a in extra)]
    if body is not None:
        params = tmp_path / "bad.yaml"
        params.write_text(body if body == SYNTAX_ERROR else f"/**:\n  ros__parameters:\n    {body.format(out=out)}\n")
        argv += ["--params-file", str(params)]
    env, record = recording_env(ros_domain, tmp_path)
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watcher.watch(proc, 60.0)
    stdout, stderr = proc.communicate(timeout=30)
    text = stdout + stderr
    assert proc.returncode == EXIT_CONFIG_ERROR, text
    lines = [ln for ln in text.splitlines() if "configuration error" in ln]
    assert len(lines) == 1, text
    assert re.search(match, lines[0]), lines[0]
    assert "Traceback" not in text, text
    assert watcher.publishers_seen() == {}, f"{exe} half-started: publishers on {watcher.publishers_seen()}\n{text}"
    created = recorded_publishers(record)
    assert [t for t in created if t != PARAMETER_EVENTS_TOPIC] == [], f"{exe} half-started: publishers {created}\n{text}"
    if body != SYNTAX_ERROR:  # an unparsable params file stops rclpy.init, before any node exists
        assert created == [PARAMETER_EVENTS_TOPIC], f"the record hook never saw the {exe} node: {created}"
    assert not out.exists(), "the recorder created its bag before failing"


def _experiment_config(tmp_path: Path, block: str, line: str) -> Path:
    """paper.yaml with the one-key YAML mapping ``line`` merged into the ``ros__parameters`` of ``block``."""
    import yaml

    from gpc_msgs_py.executables import share_file

    doc = yaml.safe_load(share_file("gpc_bringup", "config/paper.yaml").read_text())
    doc[block]["ros__parameters"].update(yaml.safe_load(line))
    # An explicit topic list keeps this test about the bad block, whatever the recorder's default does.
    doc["mcap_recorder"]["ros__parameters"].update(topics=["/reference_trajectory"], expected_topics=["/reference_trajectory"])
    path = tmp_path / "bad_experiment.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.ros
@pytest.mark.parametrize(
    ("block", "line", "match"),
    [
        ("puma_sim", "dt: fast", r"/puma_sim: dt='fast' must be a double"),
        ("puma_sim", "payload_mass: -2.0", r"/puma_sim: payload_mass=-2\.0 must be in \[0, 50\]"),
        ("/gpc/joint3", "u_init: 500.0", r"/gpc/joint3.*u_init=500 must be in \[u_min=-89\.4, u_max=89\.4\]"),
        ("trajectory_publisher", "move_time: -1.0", r"/trajectory_publisher: move_time=-1\.0 must be in \[0\.001, 1e\+06\]"),
    ],
)
def test_experiment_with_bad_node_block_fails_naming_node_and_key(tmp_path: Path, block: str, line: str, match: str) -> None:
    config = _experiment_config(tmp_path, block, line)
    out = tmp_path / "out"
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    res = subprocess.run([str(exe), "--config", str(config), "--mode", "nr", "--duration", "0.1", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    text = res.stdout + res.stderr
    assert res.returncode == EXIT_CONFIG_ERROR, text  # refused by the launcher itself, before any node starts
    assert re.search(match, text, re.DOTALL), text
    assert "Traceback" not in text, text
    assert not (out / "nr").exists() and not (out / "report.json").exists()
