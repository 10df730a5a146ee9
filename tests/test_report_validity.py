"""Valid or invalid: the verdict on a run, its reasons in report.json/report.md/summary, and the exit codes.

Bags are written with the project's bag writer and carry synthetic simulator ``/diagnostics``
(:class:`gpc_msgs_py.contract.SimDiag` keys), so the tests hold for a simulator that reports every
key and for one that reports none (absent = unknown, never a failure).
"""
from __future__ import annotations

import dataclasses
import re
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message

from config_data import load_table_ii
from gpc_bringup.report import build_report, summary_table
from gpc_bringup.rundata import RunData, run_data_from_bag
from gpc_bringup.validity import judge_run, realtime_summary
from gpc_msgs_py.bag import BagWriter
from gpc_msgs_py.contract import (
    DIAGNOSTICS_TOPIC, EFFORT_COMMANDS_TOPIC, EXIT_OK, EXIT_RUN_INVALID, JOINT_NAMES, JOINT_STATES_TOPIC,
    REFERENCE_TRAJECTORY_TOPIC, SIM_STATUS_NAME, TOPIC_TYPES, SimDiag,
)
from gpc_msgs_py.executables import resolve_executable
from gpc_msgs_py.messages import make_effort_command, make_joint_state
from gpc_msgs_py.trajectory import ReferenceTrajectory
from test_report_build import synthetic_run

N = 40
DT_NS = 10_000_000
Q0 = np.array(load_table_ii().initial_rad)
QF = np.array(load_table_ii().desired_rad)
FULL_DIAG = {
    SimDiag.STEPPING: "realtime", SimDiag.STEPS: "3000", SimDiag.FINISHED: "1", SimDiag.DEADLINE_MISSES: "412",
    SimDiag.LATE_COMMANDS: "515", SimDiag.LATENCY_P50_US: "850", SimDiag.LATENCY_P99_US: "4200",
    SimDiag.LATENCY_MAX_US: "9100", SimDiag.OVERRUNS: "37", SimDiag.SAFETY_TRIPPED: "1",
    SimDiag.SAFETY_REASON: "joint3 velocity 4.1 rad/s > 2", SimDiag.SAFETY_TIME_S: "1.27", SimDiag.VALID: "0",
    SimDiag.INVALID_REASONS: "controllers missed 412 of 3000 deadlines",
    **{SimDiag.per_joint(SimDiag.SATURATION, j): "0" for j in JOINT_NAMES},
}


def status_msg(values: dict[str, str], name: str = SIM_STATUS_NAME) -> DiagnosticArray:
    return DiagnosticArray(status=[DiagnosticStatus(name=name, values=[KeyValue(key=k, value=v) for k, v in values.items()])])


def write_bag(path: Path, diagnostics: list[dict[str, str]], *, move_s: float = 0.2) -> Path:
    """A 0.39 s run whose reference (a move of ``move_s``) ends inside it, with these simulator statuses."""
    zeros = np.zeros((2, 6))
    traj = ReferenceTrajectory.from_knots(JOINT_NAMES, 0, [0.0, move_s], np.vstack([Q0, QF]), zeros, zeros)
    with BagWriter(path) as bag:
        for topic in (JOINT_STATES_TOPIC, EFFORT_COMMANDS_TOPIC, REFERENCE_TRAJECTORY_TOPIC, DIAGNOSTICS_TOPIC):
            bag.add_topic(topic, TOPIC_TYPES[topic])
        bag.write(REFERENCE_TRAJECTORY_TOPIC, serialize_message(traj.to_msg()), 1)
        for k in range(N):
            t = k * DT_NS
            q = Q0 + min(1.0, k / 20) * (QF - Q0)
            bag.write(JOINT_STATES_TOPIC, serialize_message(make_joint_state(JOINT_NAMES, t, q, np.zeros(6), np.zeros(6))), t + 2)
            for joint in JOINT_NAMES:
                bag.write(EFFORT_COMMANDS_TOPIC,
                          serialize_message(make_effort_command([joint], [1.0], answers_stamp_ns=t)), t + 3)
        for i, values in enumerate(diagnostics):
            bag.write(DIAGNOSTICS_TOPIC, serialize_message(status_msg(values)), N * DT_NS + i)
        # another node's status with a 'valid' key must not count
        bag.write(DIAGNOSTICS_TOPIC, serialize_message(status_msg({SimDiag.VALID: "0"}, name="/gpc/joint1")),
                  N * DT_NS + 99)
    return path


@pytest.fixture(scope="module")
def base() -> RunData:
    return synthetic_run("nr", "nr", 0.01)  # 2 s, motion ends at 1.5 s, no simulator status


@pytest.mark.parametrize(("change", "reason"), [
    (dict(move_end_s=3.0), r"^ended before the motion ended: the last state is at t = 1\.995 s, the reference moves "
                           r"until 3\.000 s \(its final errors are taken mid-move\)$"),
    (dict(bag_recovered="bag_reindex rebuilt metadata.yaml"), r"^its bag was recovered, not closed by the recorder "
                                                              r"\(bag_reindex rebuilt metadata\.yaml\)"),
    (dict(sim_diagnostics={SimDiag.VALID: "0", SimDiag.INVALID_REASONS: "controllers missed 412 of 3000 deadlines"}),
     r"^the simulator marked the run invalid: controllers missed 412 of 3000 deadlines$"),
    (dict(sim_diagnostics={SimDiag.SAFETY_TRIPPED: "1", SimDiag.SAFETY_REASON: "joint3 velocity 4.1 rad/s > 2",
                           SimDiag.SAFETY_TIME_S: "1.27"}),
     r"^the safety layer stopped the arm at t = 1\.270 s: joint3 velocity 4\.1 rad/s > 2$"),
    (dict(sim_diagnostics={SimDiag.per_joint(SimDiag.SATURATION, "joint3"): "5"}),
     r"^joint3: 5 torque commands beyond the actuator limit 89\.4 N m were saturated$"),
    (dict(commands_beyond_limit=[0, 0, 0, 0, 2, 0]),
     r"^joint5: 2 torque commands beyond the actuator limit 20\.1 N m were saturated$"),
    ("drop states 5, 6 and 90", r"^3 of its 400 states \(t = 0\.000 to 1\.995 s every 0\.005 s\) are missing from "
                                r"/joint_states: the recorder did not take them$"),
    # the launcher saw the simulator reach t = 2.495 s, the bag ends at 1.995 s: its tail was lost
    (dict(sim_final_t_s=2.495), r"^100 of its 500 states \(t = 0\.000 to 2\.495 s every 0\.005 s\) are missing from "
                                r"/joint_states: the recorder did not take them$"),
])
def test_each_rule_makes_a_run_invalid_with_its_reason(base: RunData, change: dict | str, reason: str) -> None:
    if isinstance(change, str):  # states lost between the simulator and the bag: every per-state row
        n = len(base.t_s)
        run = dataclasses.replace(base, **{f.name: np.delete(v, [5, 6, 90], axis=0) for f in dataclasses.fields(base)
                                           if isinstance(v := getattr(base, f.name), np.ndarray) and v.shape[:1] == (n,)})
    else:
        run = dataclasses.replace(base, **change)
    v = judge_run(run)
    assert not v.valid and len(v.invalid_reasons) == 1
    assert __import__("re").match(reason, v.invalid_reasons[0]), v.invalid_reasons
    short = judge_run(run, allow_short=True)
    assert short.valid is ("move_end_s" in change)  # --allow-short permits the short run and nothing else


def test_a_bag_that_lost_the_tail_of_a_full_run_is_missing_states_not_short(base: RunData) -> None:
    """The simulator ran past the motion (the launcher saw t = 3.495 s), the bag ends at 1.995 s, before the
    motion's end at 3 s: the run did not end early, its recorder lost states; --allow-short permits nothing."""
    run = dataclasses.replace(base, sim_final_t_s=3.495, move_end_s=3.0)
    for allow_short in (False, True):
        v = judge_run(run, allow_short=allow_short)
        assert not v.valid and not v.allowed_reasons and len(v.invalid_reasons) == 1, v
        assert re.match(r"^300 of its 700 states \(t = 0\.000 to 3\.495 s every 0\.005 s\) are missing from "
                        r"/joint_states: the recorder did not take them$", v.invalid_reasons[0]), v.invalid_reasons


def test_a_clean_run_and_an_older_simulator_are_valid(base: RunData) -> None:
    assert judge_run(base).valid
    old = dataclasses.replace(base, sim_diagnostics={SimDiag.STEPS: "400", "state_stamp_ns": "1995000000"})
    assert judge_run(old).valid
    rt = realtime_summary(old)
    assert rt["steps"] == 400 and rt["deadline_misses"] is None and rt["latency_us"]["p99"] is None
    assert rt["safety"]["tripped"] is None and rt["sim_valid"] is None


def test_safety_reason_already_in_the_simulators_reasons_is_not_repeated(base: RunData) -> None:
    run = dataclasses.replace(base, sim_diagnostics=FULL_DIAG)
    assert judge_run(run).invalid_reasons == ["the simulator marked the run invalid: controllers missed 412 of 3000 deadlines",
                                              "the safety layer stopped the arm at t = 1.270 s: joint3 velocity 4.1 rad/s > 2"]


def test_bag_with_invalid_diagnostics_gives_an_invalid_report(tmp_path: Path) -> None:
    early = dict(FULL_DIAG, **{SimDiag.FINISHED: "0", SimDiag.DEADLINE_MISSES: "3"})
    bag = write_bag(tmp_path / "bag", [early, FULL_DIAG, dict(early)])  # the finished status wins over a later one
    run = run_data_from_bag(bag)
    assert run.sim_diagnostics == FULL_DIAG and run.bag_recovered == ""
    report = build_report([run], tmp_path / "out", figures=False, fk=lambda q: q[:3])
    assert report["valid"] is False
    assert report["nr"]["realtime"]["deadline_misses"] == 412
    assert report["nr"]["realtime"]["latency_us"] == {"p50": 850.0, "p99": 4200.0, "max": 9100.0}
    assert report["invalid_reasons"] == ["nr: the simulator marked the run invalid: controllers missed 412 of 3000 deadlines",
                                         "nr: the safety layer stopped the arm at t = 1.270 s: joint3 velocity 4.1 rad/s > 2"]
    assert json.loads((tmp_path / "out" / "report.json").read_text())["valid"] is False
    md = (tmp_path / "out" / "report.md").read_text().splitlines()
    assert md[2].startswith("**INVALID**") and md[3] == "- " + report["invalid_reasons"][0]
    row = next(line for line in md if line.startswith("| nr | realtime |"))
    assert "| 412 | 515 | 850 | 4200 | 9100 | 37 | 0 | stopped at 1.270 s: joint3 velocity 4.1 rad/s > 2 | INVALID |" in row
    text = summary_table(report)
    assert text.splitlines()[0] == "INVALID: the results below do not meet the run's contract:"
    assert "412" in text and "4200" in text


@pytest.mark.parametrize(("diagnostics", "extra", "code", "first"), [
    ([], [], EXIT_OK, "every run is valid"),
    ([{SimDiag.STEPS: "40", SimDiag.FINISHED: "1"}], [], EXIT_OK, "every run is valid"),
    ([FULL_DIAG], [], EXIT_RUN_INVALID, "INVALID: "),
    ([FULL_DIAG], ["--allow-short"], EXIT_RUN_INVALID, "INVALID: "),
])
def test_gpc_report_exit_codes(tmp_path: Path, diagnostics: list, extra: list[str], code: int, first: str) -> None:
    bag = write_bag(tmp_path / "bag", diagnostics)
    exe = resolve_executable("gpc_bringup", "gpc_report")
    proc = subprocess.run([str(exe), str(bag), "-o", str(tmp_path / "out"), "--no-figures", *extra],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == code, proc.stdout + proc.stderr
    assert proc.stdout.startswith(first) and "Traceback" not in proc.stderr


def test_gpc_report_short_and_recovered_runs(tmp_path: Path) -> None:
    from gpc_msgs_py.bag import reindex

    exe = resolve_executable("gpc_bringup", "gpc_report")
    short = write_bag(tmp_path / "short", [], move_s=1.0)
    run = [str(exe), str(short), "-o", str(tmp_path / "o1"), "--no-figures"]
    assert subprocess.run(run, capture_output=True, timeout=120).returncode == EXIT_RUN_INVALID
    allowed = subprocess.run(run + ["--allow-short"], capture_output=True, text=True, timeout=120)
    assert allowed.returncode == EXIT_OK, allowed.stdout + allowed.stderr
    assert "permitted by --allow-short:" in allowed.stdout
    recovered = write_bag(tmp_path / "recovered", [])
    (recovered / "metadata.yaml").unlink()
    reindex(recovered)
    proc = subprocess.run([str(exe), str(recovered), "-o", str(tmp_path / "o2"), "--no-figures", "--allow-short"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == EXIT_RUN_INVALID
    report = json.loads((tmp_path / "o2" / "report.json").read_text())
    assert report["nr"]["invalid_reasons"] == [
        "its bag was recovered, not closed by the recorder (bag_reindex rebuilt metadata.yaml (the writer did not "
        "close the bag)); data may be missing"]


def test_gpc_report_output_directory_that_is_a_file_exits_2(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "bag", [])
    (tmp_path / "out").write_text("x")
    exe = resolve_executable("gpc_bringup", "gpc_report")
    proc = subprocess.run([str(exe), str(bag), "-o", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == f"gpc_report: -o {tmp_path / 'out'} is a file, not a directory"
