"""Flood the lockstep stack from a rogue process and measure what it costs.

Runs ``gpc_experiment --mode MODE --duration S --no-report`` on a reserved ROS domain (localhost
discovery) three times: clean, with a rogue publisher flooding ``/effort_commands``, and with one
flooding ``/joint_states``. Prints JSON: messages per second the rogue offered, steps per second
held (and the ratio to the clean run of the same invocation), peak RSS (``VmHWM``) of every
process, and whether the final state equals the clean run's::

    python bench/bench_flood.py [--duration 1.0] [--mode nr] [--max-count 300000] [--max-seconds 60]

The rogue messages are *invalid* on purpose (the effort flood answers a stamp no state has; the
state flood names an unknown joint and has a negative stamp), so every one is rejected by the
receiving node's validation: a difference in the result can only come from load (CPU, queues,
memory), not from content. Content spoofing is not defended at all (DDS has no authentication
here), see ``docs/network.md``.

``python bench/bench_flood.py rogue --topic /effort_commands`` runs only the rogue publisher; the
tests (``tests/test_load_flood.py``) start it this way. It publishes as fast as it can, bounded by
``--max-count`` and ``--max-seconds``, stops on SIGINT/SIGTERM, and prints one JSON line.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

FLOOD_TOPICS = ("/effort_commands", "/joint_states")
ROGUE_FAR_FUTURE_SEC = 2**31 - 1
"""Stamp (s) of the rogue effort commands: valid names and efforts, answering no published state."""


# --------------------------------------------------------------------------------------------
# the rogue publisher


def rogue_message(topic: str) -> Any:
    """The rogue's message for ``topic``: well-formed CDR that the receiving node must reject."""
    from sensor_msgs.msg import JointState

    from gpc_msgs_py.contract import JOINT_NAMES

    msg = JointState()
    if topic == "/effort_commands":
        msg.header.stamp.sec = ROGUE_FAR_FUTURE_SEC
        msg.name = list(JOINT_NAMES)
        msg.effort = [0.0] * len(JOINT_NAMES)
    elif topic == "/joint_states":
        # Unknown joint and a stamp below any real one: a controller counts it and does not answer.
        msg.header.stamp.sec = -1
        msg.name = ["rogue_joint"]
        msg.position = [0.0]
        msg.velocity = [0.0]
    else:
        raise ValueError(f"flood topic {topic!r} is not one of {list(FLOOD_TOPICS)}")
    return msg


def run_rogue(topic: str, max_count: int, max_seconds: float, wait_subscribers: int, wait_timeout_s: float) -> dict:
    """Publish :func:`rogue_message` on ``topic`` as fast as possible; return what was offered."""
    import rclpy
    from rclpy.qos import QoSProfile
    from rclpy.signals import SignalHandlerOptions

    from gpc_msgs_py.qos import COMMAND_QOS, STATE_QOS

    stop = {"flag": False}

    def _on_signal(_s: int, _f: object) -> None:
        stop["flag"] = True

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    node = rclpy.create_node("rogue_flood", start_parameter_services=False, enable_rosout=False)
    qos: QoSProfile = COMMAND_QOS if topic == "/effort_commands" else STATE_QOS
    pub = node.create_publisher(type(rogue_message(topic)), topic, qos)
    msg = rogue_message(topic)
    deadline = time.monotonic() + wait_timeout_s
    while pub.get_subscription_count() < wait_subscribers and not stop["flag"]:
        if time.monotonic() > deadline:
            break
        time.sleep(0.01)
    matched = pub.get_subscription_count()
    # Flood a running loop: start once the simulator has stepped (a /clock past 0). A flood from before
    # state 0 can keep a controller from ever giving its first answer, which the simulator waits for.
    from rosgraph_msgs.msg import Clock

    from gpc_msgs_py.contract import CLOCK_TOPIC
    from gpc_msgs_py.qos import CLOCK_QOS

    stepped = {"flag": False}

    def _on_clock(m: Clock) -> None:
        stepped["flag"] = stepped["flag"] or m.clock.sec > 0 or m.clock.nanosec > 0

    node.create_subscription(Clock, CLOCK_TOPIC, _on_clock, CLOCK_QOS)
    while not stepped["flag"] and not stop["flag"] and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    count = 0
    t0 = time.monotonic()
    end = t0 + max_seconds
    while count < max_count and not stop["flag"]:
        pub.publish(msg)
        count += 1
        if count % 1000 == 0 and time.monotonic() > end:
            break
    elapsed = time.monotonic() - t0
    node.destroy_node()
    rclpy.try_shutdown()
    return {"topic": topic, "published": count, "seconds": elapsed, "rate_hz": count / elapsed if elapsed > 0 else 0.0,
            "matched_subscriptions_at_start": matched, "stopped_by_signal": stop["flag"]}


# --------------------------------------------------------------------------------------------
# memory of running processes


def proc_memory_kb(pid: int) -> dict[str, int] | None:
    """``VmRSS`` and ``VmHWM`` (peak RSS) of ``pid`` in kB from ``/proc/<pid>/status``; ``None`` if gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    out = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out if len(out) == 2 else None


@dataclass
class MemoryWatch:
    """Peak RSS per process label, sampled from ``/proc`` while the processes run."""

    peak_kb: dict[str, int] = field(default_factory=dict)
    samples: int = 0

    def sample(self, pids: dict[str, int]) -> None:
        self.samples += 1
        for label, pid in pids.items():
            mem = proc_memory_kb(pid)
            if mem is not None:
                self.peak_kb[label] = max(self.peak_kb.get(label, 0), mem["VmHWM"], mem["VmRSS"])


def _pids(run_dir: Path) -> dict[str, int]:
    try:
        return {k: int(v["pid"]) for k, v in json.loads((run_dir / "processes.json").read_text()).items()}
    except (FileNotFoundError, json.JSONDecodeError, KeyError, ValueError):
        return {}


@dataclass
class StackRun:
    """Outcome of one ``gpc_experiment`` run, optionally flooded."""

    returncode: int
    out: str
    launcher_log: str
    peak_rss_kb: dict[str, int]
    timing: dict[str, Any] | None
    rogue: dict[str, Any] | None

    @property
    def log_text(self) -> str:
        return Path(self.launcher_log).read_text(errors="replace")


def _bench_path() -> Path:
    return Path(__file__).resolve()


def run_stack(out: Path, domain: int, *, mode: str = "nr", duration_s: float = 1.0, flood_topic: str | None = None,
              max_count: int = 300_000, max_seconds: float = 60.0, extra_args: Sequence[str] = (),
              timeout_s: float = 300.0) -> StackRun:
    """Run ``gpc_experiment`` on ``domain`` (localhost discovery), a rogue flooding ``flood_topic`` meanwhile.

    The rogue starts with the launcher and floods once the topic's subscriptions are matched
    (the simulator for ``/effort_commands``: the recorder and the simulator; six controllers and
    the recorder for ``/joint_states``), until the launcher exits or its own bounds are reached.
    """
    from gpc_msgs_py.executables import resolve_executable

    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    log_dir = out.parent
    launcher_log = log_dir / f"{out.name}-launcher.log"
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    argv = [str(exe), "--mode", mode, "--duration", str(duration_s), "--allow-short", "--out", str(out), "--domain-id", str(domain),
            "--no-report", "--allow-node", "/rogue_flood", *extra_args]
    rogue_proc = None
    rogue_out = log_dir / f"{out.name}-rogue.json"
    watch = MemoryWatch()
    with open(launcher_log, "wb") as fh:
        launcher = subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT)
    try:
        if flood_topic is not None:
            wait_subs = 2 if flood_topic == "/effort_commands" else 8  # 6 controllers, recorder, state publisher
            rlog = open(rogue_out, "wb")
            rogue_proc = subprocess.Popen(
                [sys.executable, str(_bench_path()), "rogue", "--topic", flood_topic, "--max-count", str(max_count),
                 "--max-seconds", str(max_seconds), "--wait-subscribers", str(wait_subs)],
                env=env, stdout=rlog, stderr=subprocess.STDOUT)
            rlog.close()
        deadline = time.monotonic() + timeout_s
        run_dir = out / mode
        while launcher.poll() is None:
            pids = _pids(run_dir)
            if rogue_proc is not None and rogue_proc.poll() is None:
                pids["rogue"] = rogue_proc.pid
            watch.sample(pids)
            if time.monotonic() > deadline:
                launcher.send_signal(signal.SIGINT)
                launcher.wait(60)
                break
            time.sleep(0.1)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        rogue = None
        if rogue_proc is not None:
            if rogue_proc.poll() is None:
                rogue_proc.send_signal(signal.SIGINT)
                try:
                    rogue_proc.wait(20)
                except subprocess.TimeoutExpired:
                    rogue_proc.kill()
                    rogue_proc.wait()
            lines = [ln for ln in rogue_out.read_text(errors="replace").splitlines() if ln.startswith("{")]
            rogue = json.loads(lines[-1]) if lines else {"error": rogue_out.read_text(errors="replace")[-2000:]}
    timing_path = out / "timing.json"
    timing = json.loads(timing_path.read_text())[mode] if timing_path.is_file() else None
    return StackRun(returncode=launcher.returncode, out=str(out), launcher_log=str(launcher_log),
                    peak_rss_kb=watch.peak_kb, timing=timing, rogue=rogue)


@contextlib.contextmanager
def reserved_domain() -> Iterator[int]:
    """A ROS domain id reserved by the launcher's lock file (same locks as the tests and the launcher)."""
    from gpc_bringup.supervisor import reserve_domain

    with reserve_domain() as domain:
        yield domain


def final_state(bag: Path) -> tuple[int, Any]:
    """(number of the simulator's /joint_states, last position vector) read with ``rosbags``."""
    import numpy as np
    from rosbags.highlevel import AnyReader

    from gpc_msgs_py.contract import JOINT_NAMES

    n, last = 0, None
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if list(msg.name) == list(JOINT_NAMES):
                n += 1
                last = np.asarray(msg.position, dtype=float)
    return n, last


# --------------------------------------------------------------------------------------------
# command line


def _bench(args: argparse.Namespace) -> dict:
    import numpy as np

    root = Path(args.out or tempfile.mkdtemp(prefix="bench_flood_"))
    result: dict[str, Any] = {"mode": args.mode, "duration_s": args.duration, "out": str(root), "runs": {}}
    clean_rate = None
    clean_q = None
    with reserved_domain() as domain:
        result["domain_id"] = domain
        for name, topic in (("clean", None), ("flood_effort_commands", "/effort_commands"),
                            ("flood_joint_states", "/joint_states")):
            run = run_stack(root / name, domain, mode=args.mode, duration_s=args.duration, flood_topic=topic,
                            max_count=args.max_count, max_seconds=args.max_seconds)
            entry: dict[str, Any] = {"returncode": run.returncode, "peak_rss_mb": {k: round(v / 1024, 1) for k, v in
                                                                                  sorted(run.peak_rss_kb.items())}}
            if run.rogue is not None:
                entry["rogue"] = run.rogue
            if run.returncode != 0 or run.timing is None:
                entry["launcher_tail"] = run.log_text[-2000:]
                result["runs"][name] = entry
                continue
            dt = 1e-3
            steps_s = run.timing["sim_time_s"] / dt / run.timing["stepping_wall_s"]
            entry["steps_per_s"] = steps_s
            entry["rtf"] = run.timing["rtf"]
            try:
                n_states, q_last = final_state(Path(run.timing["bag_dir"]))
                entry["sim_joint_states_in_bag"] = n_states
            except Exception as exc:  # the bag is what is measured; report, do not hide
                entry["bag_error"] = f"{type(exc).__name__}: {exc}"
                q_last = None
            if topic is None:
                clean_rate, clean_q = steps_s, q_last
            else:
                if clean_rate:
                    entry["steps_per_s_ratio_to_clean"] = steps_s / clean_rate
                if clean_q is not None and q_last is not None:
                    entry["final_q_max_abs_diff_to_clean_rad"] = float(np.max(np.abs(q_last - clean_q)))
            result["runs"][name] = entry
    return result


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd")
    r = sub.add_parser("rogue", help="run only the rogue publisher")
    r.add_argument("--topic", choices=FLOOD_TOPICS, required=True)
    r.add_argument("--max-count", type=int, default=300_000)
    r.add_argument("--max-seconds", type=float, default=60.0)
    r.add_argument("--wait-subscribers", type=int, default=1, help="start once this many subscriptions match")
    r.add_argument("--wait-timeout", type=float, default=120.0)
    for q in (p,):
        q.add_argument("--duration", type=float, default=1.0, help="simulated seconds per run")
        q.add_argument("--mode", choices=("nr", "rls"), default="nr")
        q.add_argument("--max-count", type=int, default=300_000, help="rogue messages per run, at most")
        q.add_argument("--max-seconds", type=float, default=60.0, help="rogue flood seconds per run, at most")
        q.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.cmd == "rogue":
        print(json.dumps(run_rogue(args.topic, args.max_count, args.max_seconds, args.wait_subscribers,
                                   args.wait_timeout)), flush=True)
        return 0
    print(json.dumps(_bench(args), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
