"""The launcher's monitor and graph guard without a stack: the progress text, the simulator's verdict, intruders.

ROS-free: statuses are plain key/value mappings (the contract's :class:`SimDiag` keys) and the graph is a
stand-in object answering the three rclpy graph queries the guard uses.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from gpc_bringup.graph_guard import GUARDED_TOPICS, find_intrusions, intrusion_message
from gpc_bringup.monitor import (
    SimProgress,
    counters_text,
    invalid_reason,
    invalid_reason_from_log,
    progress_line,
    sim_log_timing,
    uncontrolled_s,
)
from gpc_bringup.supervise import (
    DISCOVERY_S,
    OWN_NODES,
    GraphWatch,
    RunContext,
    RunInvalid,
    StopFlag,
    add_arguments,
    check_arguments,
    note_death,
)
from gpc_bringup.supervisor import ManagedProcess
from gpc_msgs_py.contract import (
    CONTROLLER_NAMESPACE,
    DIAGNOSTICS_TOPIC,
    EFFORT_COMMANDS_TOPIC,
    JOINT_STATES_TOPIC,
    SimDiag,
    controller_node,
)


def test_progress_line_has_time_rtf_and_eta() -> None:
    p = SimProgress(sim_time_s=2.0, steps=2000, wall=14.0, first_step_wall=10.0, first_step_sim_s=1.0)
    line = progress_line(p, 10.0, 0.5)
    # mean RTF (2.0 - 1.0) / (14 - 10) = 0.25; ETA (10 - 2) / 0.25 = 32 s
    assert "sim t =   2.000/10 s" in line
    assert "steps   2000" in line
    assert "RTF  0.50 (mean  0.25)" in line
    assert "ETA  32.0 s" in line
    assert "misses" not in line and "sat" not in line


def test_progress_line_before_the_first_step() -> None:
    assert "waiting for the start gate" in progress_line(SimProgress(), 1.0, float("nan"))


def test_counters_shown_only_while_non_zero() -> None:
    values = {SimDiag.DEADLINE_MISSES: "0", SimDiag.LATE_COMMANDS: "0",
              **{SimDiag.per_joint(SimDiag.SATURATION, f"joint{k}"): "0" for k in range(1, 7)}}
    assert counters_text(values) == ""
    values.update({SimDiag.DEADLINE_MISSES: "412", SimDiag.per_joint(SimDiag.SATURATION, "joint3"): "40",
                   SimDiag.TIMED_OUT: "joint5"})
    assert counters_text(values) == "misses 412  sat joint3:40  TIMED OUT joint5"
    p = SimProgress(sim_time_s=1.0, steps=1000, wall=2.0, first_step_wall=1.0, values=values)
    assert progress_line(p, 3.0, 1.0).endswith("misses 412  sat joint3:40  TIMED OUT joint5")


def test_invalid_reason_is_the_simulators() -> None:
    assert invalid_reason({SimDiag.VALID: "1"}) is None
    assert invalid_reason({}) is None  # a simulator without a verdict
    reasons = "controllers missed 412 of 3000 deadlines; the arm was stopped at t = 1.27 s: joint3 velocity 4.1 rad/s > 2.0"
    assert invalid_reason({SimDiag.VALID: "0", SimDiag.INVALID_REASONS: reasons}) == reasons


def test_invalid_reason_built_from_counters_when_the_reasons_are_empty() -> None:
    values = {SimDiag.VALID: "0", SimDiag.STEPS: "3000", SimDiag.DEADLINE_MISSES: "412",
              SimDiag.SAFETY_TRIPPED: "1", SimDiag.SAFETY_TIME_S: "1.27",
              SimDiag.SAFETY_REASON: "joint3 velocity 4.1 rad/s > 2.0"}
    assert invalid_reason(values) == ("controllers missed 412 of 3000 deadlines; "
                                      "the arm was stopped at t = 1.27 s: joint3 velocity 4.1 rad/s > 2.0")


def test_invalid_reason_from_the_simulators_log(tmp_path: Path) -> None:
    log = tmp_path / "puma_sim.log"
    log.write_text("[INFO] [1.000000] [puma_sim]: start gate open: []\n"
                   "[ERROR] [3.500000] [puma_sim]: run invalid: joint3 without control for 4.0 s\n")
    assert invalid_reason_from_log(log) == "joint3 without control for 4.0 s"
    assert invalid_reason_from_log(tmp_path / "missing.log") is None


def test_sim_log_timing(tmp_path: Path) -> None:
    log = tmp_path / "puma_sim.log"
    log.write_text("[INFO] [100.000000] [puma_sim]: start gate open: ['/joint_states:7']\n"
                   "[INFO] [104.200000] [puma_sim]: finished 1000 steps (1 s simulated)\n")
    sim_s, wall_s = sim_log_timing(log, 0.2)
    assert sim_s == 1.0
    assert wall_s == pytest.approx(4.0, abs=1e-6)


def test_uncontrolled_seconds_per_joint() -> None:
    values = {SimDiag.per_joint(SimDiag.UNCONTROLLED_S, "joint3"): "1.5", SimDiag.STEPS: "10"}
    assert uncontrolled_s(values) == {"joint3": 1.5}


@pytest.mark.parametrize(("argv", "problem"), [
    (["--respawn-max", "-1"], "--respawn-max=-1 must be >= 0"),
    (["--respawn-delay", "nan"], "--respawn-delay=nan must be a number of seconds >= 0"),
    (["--max-uncontrolled", "-2"], "--max-uncontrolled=-2.0 must be a number of seconds >= 0"),
    (["--allow-node", "foxglove_bridge"], "--allow-node=foxglove_bridge must be a fully qualified node name outside"),
    (["--allow-node", "/gpc/joint3"], "--allow-node=/gpc/joint3 must be a fully qualified node name outside"),
])
def test_bad_supervision_options(argv: list[str], problem: str) -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    problems = check_arguments(parser.parse_args(argv))
    assert len(problems) == 1 and problems[0].startswith(problem), problems


def test_default_supervision_options_are_fine() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args([])
    assert check_arguments(args) == []
    assert (args.respawn_max, args.respawn_delay, args.max_uncontrolled, args.allow_node) == (3, 1.0, None, [])
    assert check_arguments(parser.parse_args(["--allow-node", "/foxglove_bridge"])) == []


# ------------------------------------------------------------------------------------ graph guard


@dataclass
class Endpoint:
    node_name: str
    node_namespace: str


class Graph:
    """A stand-in for an rclpy node's graph queries: endpoints per topic by (namespace, name)."""

    def __init__(self) -> None:
        self.nodes: list[tuple[str, str]] = []
        self.pubs: dict[str, list[Endpoint]] = {}
        self.subs: dict[str, list[Endpoint]] = {}

    def add(self, fqn: str, pubs: tuple[str, ...] = (), subs: tuple[str, ...] = ()) -> None:
        ns, _, name = fqn.rpartition("/")
        self.nodes.append((name, ns or "/"))
        for t in pubs:
            self.pubs.setdefault(t, []).append(Endpoint(name, ns or "/"))
        for t in subs:
            self.subs.setdefault(t, []).append(Endpoint(name, ns or "/"))

    def get_node_names_and_namespaces(self) -> list[tuple[str, str]]:
        return list(self.nodes)

    def get_publishers_info_by_topic(self, topic: str) -> list[Endpoint]:
        return self.pubs.get(topic, [])

    def get_subscriptions_info_by_topic(self, topic: str) -> list[Endpoint]:
        return self.subs.get(topic, [])


@pytest.fixture
def stack_graph() -> Graph:
    g = Graph()
    g.add("/puma_sim", pubs=(JOINT_STATES_TOPIC, DIAGNOSTICS_TOPIC), subs=(EFFORT_COMMANDS_TOPIC,))
    for k in range(1, 7):
        g.add(controller_node(f"joint{k}"), pubs=(EFFORT_COMMANDS_TOPIC,), subs=(JOINT_STATES_TOPIC,))
    g.add("/mcap_recorder", subs=(JOINT_STATES_TOPIC, EFFORT_COMMANDS_TOPIC, DIAGNOSTICS_TOPIC))
    g.add("/trajectory_publisher")
    g.add("/gpc_experiment_1", subs=(DIAGNOSTICS_TOPIC,))
    return g


def test_the_stack_alone_is_no_intrusion(stack_graph: Graph) -> None:
    assert find_intrusions(stack_graph, OWN_NODES, ignore=("/gpc_experiment_1",)) == []


def test_a_second_node_with_a_run_name(stack_graph: Graph) -> None:
    stack_graph.add(f"{CONTROLLER_NAMESPACE}/joint3", pubs=(EFFORT_COMMANDS_TOPIC,), subs=(JOINT_STATES_TOPIC,))
    found = find_intrusions(stack_graph, OWN_NODES, ignore=("/gpc_experiment_1",))
    assert [str(f) for f in found] == ["2 nodes are named /gpc/joint3, only 1 of them the run's"]
    assert "ROS domain 7: 2 nodes are named /gpc/joint3" in intrusion_message(7, found)
    # the ghost of a respawned /gpc/joint3 is tolerated
    assert find_intrusions(stack_graph, OWN_NODES, ignore=("/gpc_experiment_1",), tolerated={"/gpc/joint3": 1}) == []


def test_a_foreign_publisher_and_subscriber_are_named_with_counts(stack_graph: Graph) -> None:
    stack_graph.add("/stray", pubs=(EFFORT_COMMANDS_TOPIC,), subs=(JOINT_STATES_TOPIC,))
    found = {str(f) for f in find_intrusions(stack_graph, OWN_NODES, ignore=("/gpc_experiment_1",))}
    assert found == {"node /stray publishes /effort_commands (7 publishers, the run's nodes make 6)",
                     "node /stray subscribes to /joint_states (8 subscribers, the run's nodes make 7)"}


def test_diagnostics_are_open_to_any_node(stack_graph: Graph) -> None:
    assert DIAGNOSTICS_TOPIC not in GUARDED_TOPICS
    stack_graph.add("/some_driver", pubs=(DIAGNOSTICS_TOPIC,), subs=(DIAGNOSTICS_TOPIC,))
    assert find_intrusions(stack_graph, OWN_NODES, ignore=("/gpc_experiment_1",)) == []


def test_before_the_start_any_run_name_is_an_intruder() -> None:
    g = Graph()
    g.add("/gpc/joint3")
    found = find_intrusions(g, OWN_NODES, own_running=0)
    assert [str(f) for f in found] == ["node /gpc/joint3 is already running (1 on the graph, none of them the run's)"]


def test_progress_line_at_the_first_report_has_no_rtf_yet() -> None:
    p = SimProgress(sim_time_s=0.1, steps=100, wall=5.0, first_step_wall=5.0, first_step_sim_s=0.1)
    line = progress_line(p, 1.0, float("nan"))
    assert line == "sim t =   0.100/1 s  steps    100  RTF     - (mean     -)"


def test_timing_from_the_final_status(monkeypatch: pytest.MonkeyPatch) -> None:
    from gpc_bringup.monitor import diag_timing

    values = {SimDiag.STATE_STAMP_NS: "1000000000", "stepping_wall_s": "3.5"}
    monkeypatch.delattr(SimDiag, "STEPPING_WALL_S", raising=False)
    assert diag_timing(values) is None  # a contract without the key: the log is the fallback
    monkeypatch.setattr(SimDiag, "STEPPING_WALL_S", "stepping_wall_s", raising=False)
    assert diag_timing(values) == (1.0, 3.5)
    assert diag_timing({SimDiag.STATE_STAMP_NS: "1000000000"}) is None


def test_start_gate_counts_only_the_runs_subscribers(stack_graph: Graph) -> None:
    # A second launcher's monitor that joined and left again must not hold the simulator's gate shut.
    from gpc_bringup.composed import compute_gate

    stack_graph.add("/gpc_experiment_2", subs=(DIAGNOSTICS_TOPIC,))
    assert f"{DIAGNOSTICS_TOPIC}:3" in compute_gate(stack_graph, "/mcap_recorder", None)
    gate = compute_gate(stack_graph, "/mcap_recorder", None, counted={*OWN_NODES, "/gpc_experiment_1"})
    assert gate == [f"{JOINT_STATES_TOPIC}:7", "/clock:1", "/flange_pose:1", "/sim/true_joint_states:1",
                    "/robot_description:1", f"{DIAGNOSTICS_TOPIC}:2"]


class LeavingGraphMonitor:
    """A monitor whose graph holds ``fqn`` until ``leaves_after_s`` of spinning have passed."""

    name = "/gpc_experiment_1"

    def __init__(self, fqn: str, leaves_after_s: float) -> None:
        self.node = Graph()
        self.node.add(fqn, subs=(JOINT_STATES_TOPIC,))
        self._leaves_at = time.monotonic() + leaves_after_s

    def spin(self, timeout_s: float) -> None:
        time.sleep(timeout_s)
        if time.monotonic() >= self._leaves_at:
            self.node = Graph()


def watch_on(monitor: LeavingGraphMonitor, ghosts: dict[str, float]) -> GraphWatch:
    ctx = RunContext(config={}, out=Path("."), env={}, domain_id=7, monitor=monitor, stop=StopFlag(),  # type: ignore[arg-type]
                     duration_s=None, realtime=False, composed=False, start_timeout_s=1.0, stall_timeout_s=1.0,
                     grace_s=1.0, ghosts=ghosts)
    return GraphWatch(ctx)


def test_the_next_mode_waits_for_the_ghost_of_a_stopped_node() -> None:
    # The earlier mode's /gpc/joint1 stays discovered past the intruder deadline (its goodbye was lost):
    # the start waits for it to leave, then the name is no longer tolerated.
    watch = watch_on(LeavingGraphMonitor("/gpc/joint1", DISCOVERY_S + 1.0), {"/gpc/joint1": time.monotonic() + 30.0})
    watch.before_start(vanish_s=0.2)
    assert watch.ctx.ghosts == {}


def test_a_stopped_composed_process_leaves_ghosts_of_every_node_it_ran() -> None:
    watch = watch_on(LeavingGraphMonitor("/gpc/joint1", 0.0), {})
    composed = ManagedProcess("composed", ["true"], Path("composed.log"), fqn="composed", hosts=("/puma_sim", "/gpc/joint1"))
    note_death(watch.ctx, composed)
    assert set(watch.ctx.ghosts) == {"/puma_sim", "/gpc/joint1"}


@pytest.mark.parametrize("ghosts", [{}, {"/gpc/joint1": 0.0}], ids=["not the launcher's", "tolerance over"])
def test_a_run_name_that_stays_is_an_intruder_at_the_start(ghosts: dict[str, float]) -> None:
    watch = watch_on(LeavingGraphMonitor("/gpc/joint1", 60.0), ghosts)
    with pytest.raises(RunInvalid, match="domain 7: node /gpc/joint1 is already running"):
        watch.before_start(vanish_s=0.2)
