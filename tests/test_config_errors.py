"""Invalid parameter files and ``-p`` values: every executable exits non-zero with one clear line.

Each node executable (``puma_sim``, ``gpc_node``, ``trajectory_publisher``, ``mcap_recorder``) is given
a params file with a YAML syntax error, a value of the wrong type, a value out of range and an unknown
mode/profile, and a bad ``-p``. It must exit with code 2 (``gpc_msgs_py.node_runtime.EXIT_CONFIG_ERROR``),
print exactly one ``configuration error`` line naming the key (and value), print no traceback, and
never half-start: while it runs, the test process watches the graph and no publisher of any of the
stack's topics appears. ``gpc_experiment`` given a config whose node block is bad refuses it in one line that
names the node, the key and the value, and exits 2 before any node starts (the launcher checks it itself).
"""
from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

import pytest

from gpc_msgs_py.contract import (
    CLOCK_TOPIC, DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, FLANGE_POSE_TOPIC, JOINT_STATES_TOPIC,
    REFERENCE_STATES_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
)
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.node_runtime import EXIT_CONFIG_ERROR
from rostest_utils import ros_env

EXECUTABLES = {
    "puma_sim": ("puma_sim", "puma_sim"),
    "gpc_node": ("gpc_controller", "gpc_node"),
    "trajectory_publisher": ("trajectory_publisher", "trajectory_publisher"),
    "mcap_recorder": ("gpc_bringup", "mcap_recorder"),
}
STACK_TOPICS = (JOINT_STATES_TOPIC, CLOCK_TOPIC, FLANGE_POSE_TOPIC, EFFORT_COMMANDS_TOPIC, REFERENCE_TRAJECTORY_TOPIC,
                REFERENCE_STATES_TOPIC, DIAGNOSTICS_TOPIC, "/gpc/joint2/status")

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


def _watch_graph(ctx, proc: subprocess.Popen, timeout_s: float) -> set[str]:
    """Spin a graph-watching node until ``proc`` exits; return the stack topics that had a publisher."""
    import rclpy

    node = rclpy.create_node("config_error_watcher", context=ctx)
    seen: set[str] = set()
    deadline = time.monotonic() + timeout_s
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            seen.update(t for t in STACK_TOPICS if node.count_publishers(t) > 0)
            time.sleep(0.01)
    finally:
        node.destroy_node()
    return seen


@pytest.mark.ros
@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_bad_node_config_exits_2_with_one_clear_line(case: tuple, rclpy_context, ros_domain: int, tmp_path: Path) -> None:
    exe, body, extra, match = case
    out = tmp_path / "bag"
    argv = [str(resolve_executable(*EXECUTABLES[exe])), "--ros-args", *(a.format(out=out) for a in extra)]
    if body is not None:
        params = tmp_path / "bad.yaml"
        params.write_text(body if body == SYNTAX_ERROR else f"/**:\n  ros__parameters:\n    {body.format(out=out)}\n")
        argv += ["--params-file", str(params)]
    proc = subprocess.Popen(argv, env=ros_env(ros_domain, tmp_path / "log"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    published = _watch_graph(rclpy_context, proc, 60.0)
    stdout, stderr = proc.communicate(timeout=30)
    text = stdout + stderr
    assert proc.returncode == EXIT_CONFIG_ERROR, text
    lines = [ln for ln in text.splitlines() if "configuration error" in ln]
    assert len(lines) == 1, text
    assert re.search(match, lines[0]), lines[0]
    assert "Traceback" not in text, text
    assert not published, f"{exe} half-started: publishers on {sorted(published)}\n{text}"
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
