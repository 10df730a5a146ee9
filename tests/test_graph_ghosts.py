"""An exited node's ghost: a long-lived participant keeps it, a new participant never sees it.

``gpc_experiment --mode both`` starts each mode with a new monitor participant for this reason: the
first mode's nodes can linger in the old monitor's graph after they exited, and the second mode's
start would take them for intruders (exit 3).
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Callable

import pytest

from rostest_utils import NodeProcess, wait_until

from gpc_bringup.monitor import ProgressMonitor
from gpc_bringup.supervise import DISCOVERY_S

NODE_SCRIPT = "import rclpy, time; rclpy.init(); n = rclpy.create_node({name!r}); time.sleep(600)"


def node_names(monitor: ProgressMonitor) -> set[str]:
    return {name for name, _ns in monitor.node.get_node_names_and_namespaces()}


def test_a_new_monitor_does_not_see_a_killed_node_the_old_one_still_lists(
        ros_domain: int, start_node: Callable[..., NodeProcess], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    ghost = start_node([sys.executable, "-c", NODE_SCRIPT.format(name="ghost_probe")], name="ghost")
    start_node([sys.executable, "-c", NODE_SCRIPT.format(name="live_probe")], name="live")
    old = ProgressMonitor(ros_domain, None)
    try:
        wait_until(lambda: {"ghost_probe", "live_probe"} <= node_names(old), 30.0, "both probes discovered",
                   lambda: old.spin(0.05))
        ghost.stop(signal.SIGKILL)
        old.drain(1.0)
        # The hazard: a SIGKILLed participant stays in the old graph until its lease (20 s) runs out.
        assert "ghost_probe" in node_names(old)
    finally:
        old.close()
    new = ProgressMonitor(ros_domain, None)
    try:
        wait_until(lambda: "live_probe" in node_names(new), 30.0, "the live probe discovered by the new monitor",
                   lambda: new.spin(0.05))
        new.drain(DISCOVERY_S)
        assert "ghost_probe" not in node_names(new)
    finally:
        new.close()
