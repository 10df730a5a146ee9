"""The launcher's verdict on a simulator's exit: :func:`gpc_bringup.supervise.supervise` against a stand-in simulator.

The stand-in is a small rclpy process on the test's domain that publishes the simulator's main
``/diagnostics`` status (the contract's :class:`SimDiag` keys) with chosen values, may write a log
line, and exits with a chosen code: the simulator's side of the contract, without its physics.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Iterator

import pytest

from gpc_bringup.monitor import ProgressMonitor
from gpc_bringup.supervise import GraphWatch, RunContext, RunFailed, RunInvalid, StopFlag, supervise
from gpc_bringup.supervisor import ManagedProcess, stop_all
from gpc_msgs_py.contract import EXIT_OK, EXIT_RUN_INVALID, SIM_STATUS_NAME, SimDiag
from rostest_utils import ros_env

pytestmark = pytest.mark.ros

FAKE_SIM = r'''
import json, sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from gpc_msgs_py.contract import DIAGNOSTICS_TOPIC
from gpc_msgs_py.qos import STATUS_QOS

name, values, repeats, log_line, code = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3]), sys.argv[4], int(sys.argv[5])
rclpy.init()
node = rclpy.create_node("fake_sim")
pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, STATUS_QOS)
deadline = time.monotonic() + 60
while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
    time.sleep(0.02)
for _ in range(repeats):
    msg = DiagnosticArray()
    msg.status = [DiagnosticStatus(name=name, values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
    pub.publish(msg)
    time.sleep(0.1)
if log_line:
    print(log_line, flush=True)
node.destroy_node()
rclpy.shutdown()
sys.exit(code)
'''


@pytest.fixture
def ctx(ros_domain: int, tmp_path: Path) -> Iterator[RunContext]:
    monitor = ProgressMonitor(ros_domain, 1.0, stream=sys.stderr)
    try:
        yield RunContext(config={}, out=tmp_path, env=ros_env(ros_domain, tmp_path / "ros_log"), domain_id=ros_domain,
                         monitor=monitor, stop=StopFlag(), duration_s=1.0, realtime=True, composed=False,
                         start_timeout_s=60.0, stall_timeout_s=60.0, grace_s=5.0, max_uncontrolled_s=3.0)
    finally:
        monitor.close()


def fake_sim(ctx: RunContext, tmp_path: Path, values: dict[str, object], code: int, log_line: str = "",
             repeats: int = 5) -> ManagedProcess:
    script = tmp_path / "fake_sim.py"
    script.write_text(FAKE_SIM)
    argv = [sys.executable, str(script), SIM_STATUS_NAME, json.dumps(values), str(repeats), log_line, str(code)]
    proc = ManagedProcess("puma_sim", argv, tmp_path / "puma_sim.log", fqn="/puma_sim")
    proc.start(ctx.env)
    return proc


def run_supervised(ctx: RunContext, sim: ManagedProcess) -> dict[str, str]:
    try:
        return supervise(ctx, "nr", sim, [], GraphWatch(ctx), ctx.env)
    finally:
        stop_all([[sim]], 5.0)


STEPPED = {SimDiag.STARTED: 1, SimDiag.STEPS: 3000, SimDiag.STATE_STAMP_NS: 3_000_000_000}
REASONS = "controllers missed 412 of 3000 deadlines; the arm was stopped at t = 1.27 s: joint3 velocity 4.1 rad/s > 2.0"


def test_exit_3_with_the_reasons_of_the_final_status(ctx: RunContext, tmp_path: Path) -> None:
    sim = fake_sim(ctx, tmp_path, {**STEPPED, SimDiag.VALID: 0, SimDiag.INVALID_REASONS: REASONS}, EXIT_RUN_INVALID)
    with pytest.raises(RunInvalid, match=f"^\\[nr\\] run invalid: {REASONS}$"):
        run_supervised(ctx, sim)


def test_exit_3_with_the_reason_of_the_log_line(ctx: RunContext, tmp_path: Path) -> None:
    line = "[ERROR] [1.5] [puma_sim]: run invalid: joint3 was without control for 4.0 s"
    sim = fake_sim(ctx, tmp_path, STEPPED, EXIT_RUN_INVALID, log_line=line)
    with pytest.raises(RunInvalid, match=r"^\[nr\] run invalid: joint3 was without control for 4.0 s$"):
        run_supervised(ctx, sim)


def test_exit_0_with_an_invalid_final_status_is_invalid(ctx: RunContext, tmp_path: Path) -> None:
    sim = fake_sim(ctx, tmp_path, {**STEPPED, SimDiag.VALID: 0, SimDiag.INVALID_REASONS: REASONS}, EXIT_OK)
    with pytest.raises(RunInvalid, match="run invalid: controllers missed 412 of 3000 deadlines"):
        run_supervised(ctx, sim)


def test_exit_0_with_a_valid_final_status(ctx: RunContext, tmp_path: Path) -> None:
    sim = fake_sim(ctx, tmp_path, {**STEPPED, SimDiag.VALID: 1}, EXIT_OK)
    final = run_supervised(ctx, sim)
    assert final[SimDiag.STEPS] == "3000" and final[SimDiag.VALID] == "1"


def test_a_joint_without_control_too_long(ctx: RunContext, tmp_path: Path) -> None:
    values = {**STEPPED, SimDiag.per_joint(SimDiag.UNCONTROLLED_S, "joint3"): 3.5}
    sim = fake_sim(ctx, tmp_path, values, EXIT_OK, repeats=600)
    with pytest.raises(RunInvalid, match=r"run invalid: joint3 has been without control for 3.50 s "
                                         r"\(limit max_uncontrolled_time 3 s\) at sim t = 3.000 s"):
        run_supervised(ctx, sim)


def test_another_exit_code_fails_the_run(ctx: RunContext, tmp_path: Path) -> None:
    sim = fake_sim(ctx, tmp_path, STEPPED, 7)
    with pytest.raises(RunFailed, match=r"node /puma_sim failed \(exit code 7\)"):
        run_supervised(ctx, sim)


def test_no_first_step_within_the_start_timeout(ctx: RunContext, tmp_path: Path) -> None:
    ctx.start_timeout_s = 1.0
    sim = fake_sim(ctx, tmp_path, {SimDiag.STARTED: 0, SimDiag.STEPS: 0, SimDiag.STATE_STAMP_NS: 0}, EXIT_OK, repeats=600)
    with pytest.raises(RunFailed, match=r"the simulator did not start stepping within 1 s \(start gate not met\?\)"):
        run_supervised(ctx, sim)


def test_no_progress_within_the_stall_timeout(ctx: RunContext, tmp_path: Path) -> None:
    ctx.stall_timeout_s = 1.0
    sim = fake_sim(ctx, tmp_path, STEPPED, EXIT_OK, repeats=600)
    with pytest.raises(RunFailed, match=r"the simulation stalled: no progress for 1 s at sim t = 3.000 s \(step 3000\)"):
        run_supervised(ctx, sim)


COMPOSED_WITH_VERDICT = r'''
import sys, types
from gpc_bringup import composed
from puma_sim.sim_node import PumaSimNode


class InvalidSim(PumaSimNode):
    """The simulator with a given verdict, set where the simulator sets ``exit_code``: when it finishes."""

    def _finish(self, now_s):
        super()._finish(now_s)
        self.exit_code = int(sys.argv[2])


module = types.ModuleType("verdict_sim")
module.InvalidSim = InvalidSim
sys.modules["verdict_sim"] = module
composed.NODE_CLASSES[composed.SIM_NODE] = "verdict_sim:InvalidSim"
sys.exit(composed.main([sys.argv[1], "--start-timeout", "60", "--no-recorder"]))
'''


@pytest.mark.parametrize("verdict", [EXIT_OK, EXIT_RUN_INVALID])
def test_composed_process_exits_with_the_simulators_code(ros_domain: int, tmp_path: Path, verdict: int) -> None:
    import subprocess

    from gpc_bringup.experiment import derive_params, load_config, write_params
    from gpc_msgs_py.executables import share_file

    bag = tmp_path / "bag"
    params = tmp_path / "params.yaml"
    write_params(derive_params(load_config(share_file("gpc_bringup", "config/paper.yaml")), "nr", bag_dir=bag,
                               duration_s=0.05), params)
    script = tmp_path / "composed_verdict.py"
    script.write_text(COMPOSED_WITH_VERDICT)
    done = subprocess.run([sys.executable, str(script), str(params), str(verdict)], env=ros_env(ros_domain, tmp_path),
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == verdict, done.stdout + done.stderr
    assert "sim done=True" in done.stdout, done.stdout
