"""Helpers for multi-process ROS 2 tests: isolated domains, node processes, deadlines.

Every test that starts nodes takes a domain from :func:`reserve_domain` (the launcher's: a file lock
per domain id, so concurrent pytest runs and experiments on one machine never share a domain) and localhost-only discovery.
Waiting is always ``wait_until(predicate, deadline)``: poll, never a bare sleep.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Sequence



# One reservation scheme for tests and the launcher: the same lock directory, so a test and an
# experiment running at once never share a domain.
from gpc_bringup.supervisor import reserve_domain  # noqa: F401


def ros_env(domain: int, log_dir: Path) -> dict[str, str]:
    """Environment for a node process: isolated domain, localhost discovery, a private log dir."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_LOG_DIR=str(log_dir),
        ROS_HOME=str(log_dir),
        PYTHONUNBUFFERED="1",
    )
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str, poll: Callable[[], None] | None = None) -> None:
    """Call ``poll`` (e.g. spin once) until ``predicate()`` is true, or fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        if poll is not None:
            poll()
        else:
            time.sleep(0.01)


class NodeProcess:
    """A node started as its own process, with output captured to a file.

    ``stop()`` sends SIGINT and waits, then SIGKILL after a grace period; the output is available
    from :attr:`output` for assertions and failure messages.
    """

    def __init__(self, argv: Sequence[str], env: dict[str, str], log_path: Path) -> None:
        self.argv = list(argv)
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(self.argv, env=env, stdout=self._log, stderr=subprocess.STDOUT)

    @property
    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGINT, grace_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode

    def __enter__(self) -> "NodeProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def launch_experiment(exe: Path, out: Path, *args: str) -> tuple[subprocess.Popen[bytes], Path]:
    """Start ``gpc_experiment --out OUT --allow-short ARGS``; its output goes to ``OUT-launcher.log``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    log = out.parent / f"{out.name}-launcher.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen([str(exe), "--out", str(out), "--allow-short", *args], stdout=fh, stderr=subprocess.STDOUT)
    return proc, log


def finish_experiment(proc: subprocess.Popen[bytes], timeout_s: float) -> int:
    """Wait for a launcher with a deadline; on expiry stop it with SIGINT (its nodes and bags are closed) and raise."""
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
        raise
