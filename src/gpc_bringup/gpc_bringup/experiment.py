"""``gpc_experiment``: the paper's experiment on the live ROS 2 stack in one command.

Per mode (``--mode nr|rls|both``; both = two full runs one after the other) it

1. writes the run's parameter file ``OUT/<mode>/params.yaml``, derived from ``--config``: only
   ``mode`` (every controller block), the recorder's ``output``, and the simulator's ``stepping``,
   ``duration`` (``--duration``) and start gate ``wait_for_subscribers`` change (a parameter-file key
   naming the node beats ``-p`` on the command line, so per-run values go in the file);
2. starts the recorder, the trajectory publisher and the six controllers, each as its own process
   exactly as ``ros2 run`` would (``--ros-args --params-file … -r __node:=…``), logs in
   ``OUT/<mode>/logs/<node>.log``;
3. once the graph shows every controller and the recorder connected, starts the simulator with a
   start gate computed from the graph (:mod:`gpc_bringup.composed`), so that state 0 reaches all;
4. shows simulated time, real-time factor, ETA and the simulator's non-zero fault counters from
   its 1 Hz ``/diagnostics`` (:mod:`gpc_bringup.monitor`), and supervises the run
   (:mod:`gpc_bringup.supervise`: respawns, intruders in the domain, joints without control);
5. when the simulator exits (after ``duration``) stops the rest with SIGINT, recorder last, so the
   bag ``OUT/<mode>/bag/`` is closed.

Then it builds ``OUT/report.md`` and ``OUT/report.json`` from the bags (run timing under
``extra.timing``) and prints the summary table.

A dead controller or trajectory publisher is respawned (``--respawn-max``, ``--respawn-delay``).
Any other node that dies before the simulator finishes, or one dying beyond its respawns, stops the
run: the launcher names it, prints its exit status and the tail of its log, stops the others (the
bag is closed) and exits 1. A run the simulator marks invalid, a joint without control beyond
``--max-uncontrolled``, or an intruder in the ROS domain stops the same way with exit 3 and a
one-line reason. Ctrl-C stops everything the same way and exits 130. Usage or configuration errors
exit 2.

A node that dies before the simulator finishes stops the run: the launcher names it, prints its exit
status and the tail of its log, stops the others (the bag is closed) and exits 1; a bag left
unclosed (e.g. the recorder found the disk full) is named with the exact ``bag_reindex`` command
that recovers it. Ctrl-C stops everything the same way and exits 130.

Before anything starts, usage and configuration errors exit 2 with one line: a path that cannot be
used (``--config``/``--sweep`` a directory or not UTF-8 text, ``--out`` a file or not writable), a
key no node of the stack declares, a value of the wrong type or out of range, ``dt`` differing
between the simulator and a controller, torque limits beyond the actuator's, a ``--duration``
under one step or beyond the simulator's limit (:mod:`gpc_bringup.config_check`).

A run that completes but is invalid (:mod:`gpc_bringup.validity`: it ended before the motion
ended, its bag was recovered, the simulator marked it invalid, the safety layer tripped, commands
were saturated) gets its report, marked INVALID with the reasons, and exits 3. ``--allow-short``
permits a run shorter than the motion (and nothing else); with ``--no-report`` the runs are still
judged.

``--out`` is locked (:class:`gpc_bringup.outdir.OutputLock`) for the whole run, live or offline:
a second run on it exits 2 naming the first one's pid. An earlier run's ``OUT/<mode>`` directories,
reports, sweep table and timing are moved aside to ``OUT/previous-<YYYYmmdd-HHMMSS>/`` (printed),
never overwritten or deleted.

``--offline`` runs the same experiment without ROS (:func:`gpc_bringup.offline.run_offline`);
with ``--sweep FILE`` it runs a parameter sweep into ``OUT/sweep.csv``. ``--composed`` runs all
nodes in one process on one EventsExecutor (``python -m gpc_bringup.composed``).

Domains: by default a free ROS domain id is reserved by lock file for the run, with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; ``--domain-id N`` uses N and leaves the discovery
range as the environment has it (nodes on other machines can join).
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import json
import math
import os
import shlex
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Sequence

import yaml

from gpc_bringup.params_file import key_matches, name_segments
from gpc_bringup.composed import (
    sim_topics,
    CONTROLLER_NODES,
    RECORDER_NODE,
    SIM_NODE,
    STATE_PUBLISHER_NODE,
    TRAJECTORY_NODE,
    StackStartError,
    check_ready,
    label_of,
    compute_gate,
    node_cli_args,
    wait_for,
)
from gpc_bringup.config_check import check_duration, check_stack_config, check_sweep
from gpc_bringup.errors import ExperimentConfigError
from gpc_bringup.outdir import OutputLock, prepare_out, replace_text
from gpc_bringup.supervisor import ManagedProcess, reserve_domain, stop_all
from gpc_bringup.user_paths import check_output_dir, read_input_file
from gpc_msgs_py.contract import (
    EXIT_CONFIG_ERROR, EXIT_INTERRUPTED, EXIT_OK, EXIT_RUN_FAILED, EXIT_RUN_INVALID,
)
from gpc_bringup.monitor import (  # noqa: F401  (re-exported)
    ProgressMonitor, SimProgress, diag_timing, parse_sim_diagnostics, sim_log_timing,
)
from gpc_bringup.supervise import (
    GraphWatch, Interrupted, RunContext, RunFailed, RunInvalid, RunResult, StopFlag, failure_text, note_death,
    summary, supervise,
)
from gpc_bringup import supervise as _supervision
from gpc_bringup.topology import NODE_EXECUTABLES, STACK_NODES

EXIT_USAGE = EXIT_CONFIG_ERROR
MODES: tuple[str, ...] = ("nr", "rls")


# --------------------------------------------------------------------------------------------
# parameter files


def _load_layer(path: Path) -> dict[str, Any]:
    text = read_input_file(path, "config file")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ExperimentConfigError(f"config file {path} is not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(doc, dict):
        raise ExperimentConfigError(f"config file {path} must map node names to 'ros__parameters' blocks")
    for key, block in doc.items():
        if not isinstance(block, dict) or not isinstance(block.get("ros__parameters"), dict):
            raise ExperimentConfigError(f"config file {path}: block {key!r} has no 'ros__parameters' mapping")
    return doc


def load_config(path: Path | Sequence[Path]) -> dict[str, Any]:
    """Read the experiment's parameter file(s); raise :class:`ExperimentConfigError` naming the file.

    Several files are layered in order (``--config paper.yaml --config noisy.yaml``): a later
    file's value for a node block's parameter replaces the earlier one, as a later
    ``--params-file`` does; blocks keep the position of their first appearance.
    """
    paths = [path] if isinstance(path, Path) else list(path)
    doc: dict[str, Any] = {}
    for layer in paths:
        for key, block in _load_layer(layer).items():
            target = doc.setdefault(key, {"ros__parameters": {}})["ros__parameters"]
            target.update(copy.deepcopy(block["ros__parameters"]))
    if not any(name_segments(k) == name_segments(SIM_NODE) for k in doc):
        raise ExperimentConfigError(
            f"config file {', '.join(map(str, paths))} has no {SIM_NODE!r} block (keys: {sorted(doc)})")
    return doc


def _params(doc: dict[str, Any], node: str) -> dict[str, Any]:
    key = next((k for k in doc if name_segments(k) == name_segments(node)), node)
    block = doc.setdefault(key, {"ros__parameters": {}})
    return block.setdefault("ros__parameters", {})




def derive_params(doc: dict[str, Any], mode: str, *, bag_dir: Path, duration_s: float | None = None,
                  realtime: bool = False, gate: Sequence[str] | None = None) -> dict[str, Any]:
    """Return the run's parameter file content: ``doc`` with only the per-run keys changed.

    ``mode`` goes into every block that applies to a controller only (e.g. ``/gpc/*``) and into each
    controller's own block (``/gpc/jointN``, created if absent), so no block of the file can
    override it; ``output`` into the recorder's block; ``stepping``/``duration``/
    ``wait_for_subscribers`` into the simulator's.
    """
    if mode not in MODES:
        raise ExperimentConfigError(f"mode {mode!r} is not one of {list(MODES)}")
    out = copy.deepcopy(doc)
    others = (SIM_NODE, TRAJECTORY_NODE, RECORDER_NODE)
    for key in list(out):
        if any(key_matches(key, c) for c in CONTROLLER_NODES) and not any(key_matches(key, o) for o in others):
            _params(out, key)["mode"] = mode
    for name in CONTROLLER_NODES:
        _params(out, name)["mode"] = mode
    _params(out, RECORDER_NODE)["output"] = str(bag_dir)
    sim = _params(out, SIM_NODE)
    sim["stepping"] = "realtime" if realtime else "lockstep"
    if duration_s is not None:
        sim["duration"] = float(duration_s)
    if gate is not None:
        sim["wait_for_subscribers"] = list(gate)
    return out


def write_params(doc: dict[str, Any], path: Path) -> None:
    """Write a parameter file (no YAML anchors, keys in their original order), replacing it whole.

    The launcher rewrites the file (the simulator's start gate) while the other nodes of the run may
    still be reading it: a reader sees the old file or the new one, never a part.
    """

    class _NoAliases(yaml.SafeDumper):
        def ignore_aliases(self, data: Any) -> bool:
            return True

    path.parent.mkdir(parents=True, exist_ok=True)
    replace_text(path, "# Written by gpc_experiment: the parameters this run's nodes started with.\n"
                 + yaml.dump(doc, Dumper=_NoAliases, sort_keys=False, default_flow_style=None))


def _lookup(doc: dict[str, Any], fqn: str, name: str) -> Any:
    value = None
    for key, block in doc.items():
        if key_matches(key, fqn) and name in block.get("ros__parameters", {}):
            value = block["ros__parameters"][name]
    return value


def recorded_topics(doc: dict[str, Any]) -> list[str] | None:
    """The recorder's ``topics`` (``None`` = every topic)."""
    return list(_lookup(doc, RECORDER_NODE, "topics") or []) or None


def sim_duration(doc: dict[str, Any]) -> float | None:
    """The simulator's ``duration`` in the parameter file, s."""
    value = _lookup(doc, SIM_NODE, "duration")
    return float(value) if isinstance(value, (int, float)) else None


# --------------------------------------------------------------------------------------------
# one run (the monitor, the supervision loop and the graph guard are in gpc_bringup.monitor,
# gpc_bringup.supervise and gpc_bringup.graph_guard; re-exported here)


def _max_uncontrolled(doc: dict[str, Any]) -> float:
    """The simulator's ``max_uncontrolled_time`` in ``doc`` (its parameter table's default if unset)."""
    from puma_sim.parameters import PARAMETERS

    value = _lookup(doc, SIM_NODE, "max_uncontrolled_time")
    return float(PARAMETERS["max_uncontrolled_time"].default if value is None else value)


def _foxglove_node() -> str:
    from gpc_bringup.foxglove_bridge import BRIDGE_NODE

    return BRIDGE_NODE


def _foxglove_process(log_dir: Path) -> ManagedProcess:
    """The live Foxglove bridge beside the run (``--foxglove``), on sim time, outside the run's parameter file."""
    from gpc_msgs_py.executables import resolve_executable

    exe = resolve_executable("gpc_bringup", "foxglove_bridge")
    from gpc_bringup.foxglove_bridge import BRIDGE_NODE

    return ManagedProcess(BRIDGE_NODE, [str(exe), "--ros-args", "-p", "use_sim_time:=true"],
                          log_dir / "foxglove_bridge.log", fqn=BRIDGE_NODE)


def _node_process(fqn: str, params: Path, log_dir: Path) -> ManagedProcess:
    from gpc_msgs_py.executables import resolve_executable

    pkg, exe = NODE_EXECUTABLES[fqn]
    argv = [str(resolve_executable(pkg, exe)), *node_cli_args(params, fqn)]
    return ManagedProcess(label_of(fqn), argv, log_dir / f"{label_of(fqn)}.log", fqn=fqn)


def run_one(ctx: RunContext, mode: str) -> RunResult:
    """Run the stack once in ``mode``.

    Raises :class:`RunFailed` (exit 1), :class:`RunInvalid` (exit 3) or :class:`Interrupted`; the
    nodes are stopped (recorder last, so the bag is closed) before any of them propagates.
    """
    run_dir = ctx.out / mode
    bag_dir, log_dir, params = run_dir / "bag", run_dir / "logs", run_dir / "params.yaml"
    if bag_dir.exists():
        raise RunFailed(f"bag directory {bag_dir} exists; the recorder refuses to overwrite it")
    duration = ctx.duration_s if ctx.duration_s is not None else sim_duration(ctx.config)
    doc = derive_params(ctx.config, mode, bag_dir=bag_dir, duration_s=ctx.duration_s, realtime=ctx.realtime)
    write_params(doc, params)
    topics = recorded_topics(doc)
    env = dict(ctx.env, ROS_LOG_DIR=str(log_dir / "ros"), ROS_HOME=str(log_dir / "ros"))
    ctx.monitor.reset(duration)
    watch = GraphWatch(ctx)
    t_start = time.monotonic()
    groups: list[list[ManagedProcess]] = []
    try:
        watch.before_start()
        if ctx.composed:
            cmd = [sys.executable, "-m", "gpc_bringup.composed", str(params), "--start-timeout",
                   str(ctx.start_timeout_s)]
            if topics:
                cmd += ["--topics", *topics]
            sim_proc = ManagedProcess("composed", cmd, log_dir / "composed.log", fqn="composed",
                                      hosts=tuple(n for n in STACK_NODES if n != RECORDER_NODE))
            # The recorder is its own process, as ros2 bag record is: the other core writes the bag.
            recorder = _node_process(RECORDER_NODE, params, log_dir)
            others: list[ManagedProcess] = [recorder]
            gate = ["(computed in the composed process)"]
            groups = [[sim_proc], [recorder]]
            recorder.start(env)
            sim_proc.start(env)
            _write_pids(run_dir, [recorder, sim_proc])
            print(f"[{mode}] composed stack started (pid {sim_proc.pid}, recorder pid {recorder.pid}), log "
                  f"{sim_proc.log_path}", file=sys.stderr)
        else:
            recorder = _node_process(RECORDER_NODE, params, log_dir)
            traj = _node_process(TRAJECTORY_NODE, params, log_dir)
            state_pub = _node_process(STATE_PUBLISHER_NODE, params, log_dir)
            ctrls = [_node_process(n, params, log_dir) for n in CONTROLLER_NODES]
            sim_proc = _node_process(SIM_NODE, params, log_dir)
            others = [recorder, traj, state_pub, *ctrls]
            # A visualiser is not part of the run: it is stopped with the others but not supervised.
            viewers = [_foxglove_process(log_dir)] if ctx.foxglove else []
            groups = [[sim_proc], [traj, state_pub, *ctrls, *viewers], [recorder]]
            for p in [*others, *viewers]:
                p.start(env)
            _write_pids(run_dir, others)
            print(f"[{mode}] started {len(others)} nodes; waiting for the graph", file=sys.stderr, flush=True)

            def dead() -> str | None:
                if ctx.stop.set:
                    raise Interrupted("interrupted while starting")
                for p in others:
                    if p.poll() is not None:
                        return failure_text(p, "exited during start-up")
                watch.poll()
                return None

            def missing() -> str:
                return ", ".join(check_ready(ctx.monitor.node, CONTROLLER_NODES, RECORDER_NODE, topics).missing)

            try:
                wait_for(lambda: check_ready(ctx.monitor.node, CONTROLLER_NODES, RECORDER_NODE, topics).ready,
                         ctx.start_timeout_s, lambda: ctx.monitor.spin(0.05), missing, dead)
            except StackStartError as exc:
                raise RunFailed(f"[{mode}] start failed: {exc}") from None
            gate = compute_gate(ctx.monitor.node, RECORDER_NODE, topics, sim_topics(ctx.config),
                                counted={*watch.own, ctx.monitor.name})
            write_params(derive_params(ctx.config, mode, bag_dir=bag_dir, duration_s=ctx.duration_s,
                                       realtime=ctx.realtime, gate=gate), params)
            sim_proc.start(env)
            _write_pids(run_dir, [*others, sim_proc])
            print(f"[{mode}] graph ready after {time.monotonic() - t_start:.1f} s; simulator started, gate {gate}",
                  file=sys.stderr, flush=True)
        final = supervise(ctx, mode, sim_proc, others, watch, env,
                          on_respawn=lambda _p: _write_pids(run_dir, [*others, sim_proc]))
    except BaseException as exc:
        ctx.monitor.end_line()
        _stop(ctx, groups)
        if isinstance(exc, RunInvalid) and not str(exc).startswith(f"[{mode}]"):
            raise RunInvalid(f"[{mode}] {exc}") from None
        raise
    ctx.monitor.end_line()
    t_sim_end = sim_proc.ended_at or time.monotonic()
    _stop(ctx, groups)
    wall = t_sim_end - t_start
    bad_close = [p for g in groups for p in g if p.fqn in (RECORDER_NODE, "composed") and p.poll() not in (0, None)]
    if bad_close:
        raise RunFailed(failure_text(bad_close[0], "did not close cleanly"))
    if not (bag_dir / "metadata.yaml").is_file():
        raise RunFailed(f"[{mode}] the recorder left no closed bag in {bag_dir} (no metadata.yaml)")
    prog = ctx.monitor.progress
    timing, source = diag_timing(final), "simulator /diagnostics"
    if timing is None:
        settle = _lookup(ctx.config, SIM_NODE, "start_settle")
        timing = sim_log_timing(sim_proc.log_path, float(settle) if settle is not None else 0.2)
        source = "simulator log: gate open + start_settle .. finished"
    if timing is not None:
        sim_s, step_wall = timing
    else:
        sim_s, step_wall = prog.sim_time_s, t_sim_end - (prog.first_step_wall or t_start)
        source = "launcher: first and last /diagnostics received"
    rtf = sim_s / step_wall if step_wall > 0 else float("nan")
    result = RunResult(mode=mode, layout="composed" if ctx.composed else "processes", run_dir=str(run_dir),
                       bag_dir=str(bag_dir), sim_time_s=sim_s, wall_s=wall, stepping_wall_s=step_wall, rtf=rtf,
                       rtf_source=source, gate=list(gate),
                       respawns={p.fqn: p.respawns for p in others if p.respawns},
                       sim_status=summary(final))
    print(f"[{mode}] done: {sim_s:.3f} s simulated in {step_wall:.2f} s of stepping (RTF {rtf:.2f}), "
          f"{wall:.1f} s wall in all; bag {bag_dir}", file=sys.stderr, flush=True)
    return result


def _stop(ctx: RunContext, groups: Sequence[Sequence[ManagedProcess]]) -> None:
    stop_all(groups, ctx.grace_s)
    for p in (p for g in groups for p in g):
        if p.poll() is not None:
            note_death(ctx, p)


def _write_pids(run_dir: Path, procs: Sequence[ManagedProcess]) -> None:
    replace_text(run_dir / "processes.json", json.dumps({p.fqn or p.name: {"pid": p.pid, "argv": p.argv, "log": str(p.log_path),
                                                                        "respawns": p.respawns} for p in procs}, indent=2) + "\n")

# --------------------------------------------------------------------------------------------
# command line


def build_parser() -> argparse.ArgumentParser:
    """The ``gpc_experiment`` command line."""
    p = argparse.ArgumentParser(prog="gpc_experiment", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mode", choices=("nr", "rls", "both"), default="both", help="controller mode (default both)")
    p.add_argument("--config", type=Path, action="append", default=None,
                   help="parameter file (default: share/gpc_bringup/config/paper.yaml); repeat to layer "
                        "scenario files, e.g. --config paper.yaml --config noisy.yaml")
    p.add_argument("--out", type=Path, default=Path("out/experiment"), help="output directory (default out/experiment)")
    p.add_argument("--realtime", action="store_true", help="simulator steps in real time instead of lockstep")
    p.add_argument("--offline", action="store_true", help="no ROS: the offline engine, then the report")
    p.add_argument("--sweep", type=Path, default=None, metavar="FILE", help="with --offline: parameter sweep")
    p.add_argument("--composed", action="store_true", help="all nodes in one process on one EventsExecutor")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="simulated seconds (default: config)")
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="ROS domain id with normal discovery range (default: a free one, localhost only)")
    p.add_argument("--start-timeout", type=float, default=90.0, metavar="S",
                   help="seconds for the nodes to connect before the run is declared failed (default 90)")
    p.add_argument("--stall-timeout", type=float, default=30.0, metavar="S",
                   help="seconds without simulator progress before the run is declared failed (default 30)")
    p.add_argument("--grace", type=float, default=10.0, metavar="S",
                   help="seconds a node has to stop after SIGINT before SIGKILL (default 10)")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the live graph to Foxglove on ws://127.0.0.1:8765 (foxglove_bridge) during the run")
    p.add_argument("--no-report", action="store_true", help="skip the report files (the runs are still judged)")
    p.add_argument("--allow-short", action="store_true",
                   help="a run that ends before the reference motion ends (e.g. a short --duration) is not invalid; "
                        "nothing else is permitted")
    from gpc_bringup.sweep import add_sweep_arguments
    add_sweep_arguments(p)
    _supervision.add_arguments(p)
    return p


def _validate(args: argparse.Namespace) -> None:
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ExperimentConfigError(f"--duration={args.duration} must be a positive number of seconds")
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise ExperimentConfigError(f"--domain-id={args.domain_id} must be in 0..232")
    if args.sweep is not None and not args.offline:
        raise ExperimentConfigError("--sweep needs --offline")
    if args.sweep is not None:
        check_sweep(read_input_file(args.sweep, "sweep file"), str(args.sweep))
    if args.offline and (args.composed or args.realtime or args.domain_id is not None):
        raise ExperimentConfigError("--offline runs no ROS nodes: --composed, --realtime and --domain-id do not apply")
    for name in ("start_timeout", "stall_timeout", "grace"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ExperimentConfigError(f"--{name.replace('_', '-')}={v} must be positive")
    for problem in _supervision.check_arguments(args):
        raise ExperimentConfigError(problem)


def _default_config() -> Path:
    from gpc_msgs_py.executables import share_file

    return share_file("gpc_bringup", "config/paper.yaml")


def _nominal_margins(config: Sequence[str] | None) -> list[Any]:
    """The controllers' nominal loop margins for the report (none if the configuration is not known)."""
    from gpc_bringup.nominal_models import config_margins

    return config_margins([Path(c) for c in config]) if config else []


def _report(runs: Sequence[Any], out: Path, extra: dict[str, Any], *, allow_short: bool, write: bool) -> int:
    """Judge the runs, write the report (unless ``write`` is false), print the summary; return the exit code."""
    from gpc_bringup.report import build_report, summary_table, verdict_lines
    from gpc_bringup.validity import judge_runs, overall_reasons

    if write:
        report = build_report(runs, out, extra=extra, allow_short=allow_short,
                              nominal_margins=_nominal_margins(extra.get("config")))
        print(summary_table(report))
        print(f"report: {out / 'report.md'}  {out / 'report.json'}")
    else:
        verdicts = judge_runs(runs, allow_short=allow_short)
        report = {"valid": all(v.valid for v in verdicts.values()), "invalid_reasons": overall_reasons(verdicts),
                  "meta": {"labels": list(verdicts)},
                  **{lab: {"allowed_reasons": v.allowed_reasons} for lab, v in verdicts.items()}}
        print("\n".join(verdict_lines(report)))
    if not report["valid"]:
        print("gpc_experiment: the run is INVALID: " + "; ".join(report["invalid_reasons"]), file=sys.stderr)
        return EXIT_RUN_INVALID
    return EXIT_OK


def run_offline_mode(args: argparse.Namespace, config: Sequence[Path], modes: Sequence[str]) -> int:
    """``--offline``: the offline engine per mode (or the sweep), then the report."""
    from gpc_bringup import offline

    try:
        if args.sweep is not None:
            from gpc_bringup.sweep import sweep_main
            return sweep_main(args, config)
        runs, timing = [], {}
        for mode in modes:
            t0 = time.monotonic()
            run = offline.run_offline(config, mode, duration_s=args.duration)
            wall = time.monotonic() - t0
            sim_s = float(run.t_s[-1] - run.t_s[0])
            timing[mode] = {"layout": "offline", "wall_s": wall, "sim_time_s": sim_s, "rtf": sim_s / wall}
            print(f"[{mode}] offline: {sim_s:.3f} s simulated in {wall:.2f} s (RTF {sim_s / wall:.2f})", file=sys.stderr)
            runs.append(run)
    except ValueError as exc:  # the offline engine refuses what the nodes would refuse at start-up
        print(f"gpc_experiment: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    return _report(runs, args.out, {"layout": "offline", "config": [str(c) for c in config], "timing": timing},
                   allow_short=args.allow_short, write=not args.no_report)


FULL_DISK_BYTES = 1 << 20
"""Less free space than this under an unclosed bag is reported as a full disk (the recorder's own
"disk full" line cannot reach a log on that disk)."""


def _unclosed_bags(out: Path, modes: Sequence[str]) -> list[Path]:
    """Bag directories of ``modes`` in ``out`` that hold files but no ``metadata.yaml`` (not closed)."""
    return [out / m / "bag" for m in modes
            if (out / m / "bag").is_dir() and not (out / m / "bag" / "metadata.yaml").exists()
            and any((out / m / "bag").glob("*.mcap"))]


def _recovery_hint(out: Path, modes: Sequence[str]) -> None:
    """Print, for each unclosed bag, why (a full disk, from the recorder's log) and the command that recovers it."""
    for bag in _unclosed_bags(out, modes):
        log = bag.parent / "logs" / "mcap_recorder.log"
        try:
            full = "disk full" in log.read_text(errors="replace")
        except OSError:
            full = False
        try:
            st = os.statvfs(bag)
            full = full or st.f_bavail * st.f_frsize < FULL_DISK_BYTES
        except OSError:
            pass
        why = "the disk is full; free space, then" if full else "the recorder did not close it;"
        print(f"gpc_experiment: bag {bag} is unfinished ({why} recover it with: bag_reindex {shlex.quote(str(bag))})",
              file=sys.stderr, flush=True)


def _run_data(result: RunResult) -> Any:
    """The run's bag as :class:`~gpc_bringup.rundata.RunData`, with the final time the simulator reported live."""
    from gpc_bringup.rundata import run_data_from_bag

    run = run_data_from_bag(Path(result.bag_dir), label=result.mode)
    run.sim_final_t_s = result.sim_time_s
    return run


def _report_invalid(args: argparse.Namespace, config_path: Sequence[Path], domain: int,
                    results: Sequence[RunResult], mode: str, reason: str) -> None:
    """Report what a run stopped as invalid left: the finished runs and, if its bag was closed, the stopped one."""
    from gpc_bringup.rundata import run_data_from_bag

    runs = [_run_data(r) for r in results]
    bag = args.out / mode / "bag"
    if (bag / "metadata.yaml").is_file():
        try:
            run = run_data_from_bag(bag, label=mode)
        except (OSError, ValueError) as exc:
            print(f"gpc_experiment: no report of the stopped run: {exc}", file=sys.stderr)
        else:
            run.supervisor_reasons.append(reason)
            runs.append(run)
    if not runs or args.no_report:
        return
    try:
        _report(runs, args.out, {"layout": "composed" if args.composed else "processes",
                                 "config": [str(c) for c in config_path], "domain_id": domain,
                                 "stopped": {mode: reason}}, allow_short=args.allow_short, write=True)
    except (OSError, ValueError) as exc:
        print(f"gpc_experiment: the report of the stopped run failed: {exc}", file=sys.stderr)


def run_live(args: argparse.Namespace, config_path: Sequence[Path], doc: dict[str, Any], modes: Sequence[str]) -> int:
    """The live stack, per mode, then the report."""

    with contextlib.ExitStack() as stack:
        if args.domain_id is None:
            domain = stack.enter_context(reserve_domain())
            env_update = {"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        else:
            domain = args.domain_id
            env_update = {"ROS_DOMAIN_ID": str(domain)}
        os.environ.update(env_update)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
        stop = stack.enter_context(StopFlag().installed())
        monitor = ProgressMonitor(domain, None)
        stack.callback(monitor.close)
        print(f"gpc_experiment: ROS_DOMAIN_ID={domain}"
              f"{' (localhost only)' if args.domain_id is None else ''}, config {' + '.join(map(str, config_path))}, out {args.out}",
              file=sys.stderr, flush=True)
        foxglove = (_foxglove_node(),) if args.foxglove else ()
        if args.max_uncontrolled is not None:
            _params(doc, SIM_NODE)["max_uncontrolled_time"] = float(args.max_uncontrolled)
        max_uncontrolled = _max_uncontrolled(doc)
        ctx = RunContext(config=doc, out=args.out, env=env, domain_id=domain, monitor=monitor, stop=stop,
                         duration_s=args.duration, realtime=args.realtime, composed=args.composed,
                         start_timeout_s=args.start_timeout, stall_timeout_s=args.stall_timeout, grace_s=args.grace,
                         respawn_max=args.respawn_max, respawn_delay_s=args.respawn_delay,
                         max_uncontrolled_s=max_uncontrolled, allowed_nodes=tuple(args.allow_node) + foxglove,
                         foxglove=bool(foxglove))
        results: list[RunResult] = []
        invalid: tuple[str, str] | None = None
        try:
            for i, mode in enumerate(modes):
                if i:
                    # A new participant for each mode. A long-lived one can keep an exited node in its
                    # graph cache (ros2/ros2#514), which the next mode would take for an intruder; a new
                    # one discovers only live participants.
                    ctx.monitor.close()
                    ctx.monitor = ProgressMonitor(domain, None)
                    stack.callback(ctx.monitor.close)
                results.append(run_one(ctx, mode))
        except RunFailed as exc:
            print(f"gpc_experiment: run failed: {exc}", file=sys.stderr, flush=True)
            _recovery_hint(args.out, modes)
            print(f"gpc_experiment: what was recorded is kept in {args.out}", file=sys.stderr)
            return EXIT_RUN_FAILED
        except RunInvalid as exc:
            print(f"gpc_experiment: {exc}", file=sys.stderr, flush=True)
            print(f"gpc_experiment: nodes stopped, bags closed; what was recorded is kept in {args.out}",
                  file=sys.stderr)
            invalid = (mode, str(exc))
        except Interrupted as exc:
            print(f"\ngpc_experiment: {exc}; nodes stopped, bags closed, outputs kept in {args.out}",
                  file=sys.stderr, flush=True)
            return EXIT_INTERRUPTED
    if invalid is not None:
        _report_invalid(args, config_path, domain, results, *invalid)
        return EXIT_RUN_INVALID
    timing = {r.mode: asdict(r) for r in results}
    try:
        (args.out / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
        runs = [_run_data(r) for r in results]
        return _report(runs, args.out, {"layout": "composed" if args.composed else "processes",
                                        "config": [str(c) for c in config_path],
                                        "stepping": "realtime" if args.realtime else "lockstep", "domain_id": domain,
                                        "timing": timing}, allow_short=args.allow_short, write=not args.no_report)
    except (OSError, ValueError) as exc:
        print(f"gpc_experiment: the runs finished but the report failed: {exc}; bags kept in {args.out} "
              f"(retry with gpc_report)", file=sys.stderr, flush=True)
        return EXIT_RUN_FAILED


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of ``gpc_experiment``; the exit codes of :mod:`gpc_msgs_py.contract`."""
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    modes = list(MODES) if args.mode == "both" else [args.mode]
    lock: OutputLock | None = None
    try:
        _validate(args)
        config = list(args.config) if args.config else [_default_config()]
        doc = load_config(config)
        cautions = check_stack_config(doc)
        check_duration(args.duration, doc)
        check_output_dir(args.out)
        lock = OutputLock(args.out)
        lock.acquire()
    except (ExperimentConfigError, FileNotFoundError) as exc:
        print(f"gpc_experiment: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    for warning in cautions:  # after every check passed: a refused start prints its one error line only
        print(f"gpc_experiment: warning: {warning}", file=sys.stderr, flush=True)
    try:
        # A sweep moves its own outputs aside, unless --resume keeps them.
        sweep = args.offline and args.sweep is not None
        moved = None if sweep else prepare_out(args.out, [] if args.offline else modes)
        if moved is not None:
            print(f"earlier outputs in {args.out} moved to {moved}", file=sys.stderr)
        if args.offline:
            return run_offline_mode(args, config, modes)
        return run_live(args, config, doc, modes)
    except OSError as exc:  # the launcher's own files (e.g. a full disk)
        print(f"gpc_experiment: error: {exc}", file=sys.stderr, flush=True)
        _recovery_hint(args.out, modes)
        return EXIT_RUN_FAILED
    finally:
        lock.release()


if __name__ == "__main__":
    sys.exit(main())
