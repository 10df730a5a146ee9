"""Shared fixtures: isolated ROS domains, an rclpy context for the test process, node launching."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from config_data import TableII, load_effort_limits_nm, load_table_ii
from rostest_utils import NodeProcess, reserve_domain, ros_env

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def table_ii() -> TableII:
    """Seed paper Table II (initial and desired angles, rad) as ``config/paper.yaml`` states it."""
    return load_table_ii()


@pytest.fixture(scope="session")
def effort_limits_nm() -> tuple[float, ...]:
    """The actuator torque limits (N m), joint1 ... joint6, of the default robot file (``puma560.yaml``)."""
    return load_effort_limits_nm()


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS_DOMAIN_ID no other test on this machine is using, with localhost-only discovery."""
    with reserve_domain() as domain:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield domain


@pytest.fixture
def rclpy_context(ros_domain: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """An initialised rclpy Context on the test's domain, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        # A node left alive keeps its DDS participant in the domain after the test: the next test that
        # reserves this domain would see it as a foreign node. Destroy every node of this context first.
        import gc
        import weakref

        from rclpy.node import Node

        for obj in gc.get_objects():
            try:
                if type(obj) is not weakref.ProxyType and isinstance(obj, Node) and obj.context is ctx:
                    obj.destroy_node()
            except Exception:  # a dead weak proxy, or a node already destroyed
                pass
        ctx.try_shutdown()
        ctx.destroy()


@pytest.fixture
def start_node(ros_domain: int, tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """Start ``argv`` as a node process on the test's domain; every process is stopped at teardown."""
    procs: list[NodeProcess] = []
    env = ros_env(ros_domain, tmp_path / "ros_log")

    def _start(argv: Sequence[str], name: str | None = None, extra_env: dict[str, str] | None = None) -> NodeProcess:
        label = name or Path(argv[0]).name
        proc = NodeProcess(argv, {**env, **(extra_env or {})}, tmp_path / f"{label}-{len(procs)}.log")
        procs.append(proc)
        return proc

    yield _start
    for p in procs:
        p.stop()


OfflineRun = Callable[..., "tuple[Any, dict[str, Any]]"]


@pytest.fixture(scope="session")
def offline_run() -> OfflineRun:
    """Run the offline engine once per (config files, mode, overrides, duration) in the session.

    Call it as ``offline_run(("config/paper.yaml",), "nr", overrides=None, duration_s=None)`` with
    paths relative to ``share/gpc_bringup`` (found through the ament index, as the launcher finds
    them); it returns ``(RunData, compute_metrics(...))`` with the end-effector measures included.
    Runs are cached, so the headline and the scenario tests share e.g. the 5 kg paper runs.
    """
    from gpc_bringup.metrics import compute_metrics, robot_forward_kinematics
    from gpc_bringup.offline import run_offline
    from gpc_msgs_py.executables import share_file

    fk = robot_forward_kinematics()
    cache: dict[tuple, tuple[Any, dict[str, Any]]] = {}

    def _run(configs: Sequence[str], mode: str, overrides: Mapping[str, Mapping[str, Any]] | None = None,
             duration_s: float | None = None) -> tuple[Any, dict[str, Any]]:
        key = (tuple(configs), mode, repr(sorted((k, sorted(v.items())) for k, v in (overrides or {}).items())),
               duration_s)
        if key not in cache:
            paths = [share_file("gpc_bringup", c) for c in configs]
            run = run_offline(paths, mode, overrides=overrides, duration_s=duration_s)
            cache[key] = (run, compute_metrics(run, fk))
        return cache[key]

    return _run
