"""CPU per message of the recorder: ``mcap_recorder`` (MCAP writing) against a raw subscriber that drops the bytes.

A synthetic publisher sends ``sensor_msgs/JointState`` of six joints (as ``/joint_states``) on
``/joint_states`` at ``--rate`` Hz for ``--seconds`` s (reliable, ``STATE_QOS``); the recorder under
test runs in its own process, and its CPU time (user + system, ``/proc/<pid>/stat``) from the first
to the last message, over the messages it took, is its cost per message. Prints JSON::

    python bench/bench_recorder.py [--rate 2000] [--seconds 5]

Variants: ``drop`` (the stand-in recorder of ``bench/stand_in_nodes.py``: raw subscription, no
work), ``mcap_none`` and ``mcap_zstd`` (``mcap_recorder`` with compression none / zstd), run in
turn ``--rounds`` times (medians reported: the machine is shared). The bag's message count is
checked against what was published. ``writer_only`` is :class:`gpc_msgs_py.bag.BagWriter`'s
``write`` alone, in this process, on the same message's CDR bytes.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from proc_sampler import thread_cpu

from gpc_msgs_py.executables import resolve_executable

PUBLISHER = r'''
import sys, time, rclpy
from sensor_msgs.msg import JointState
from gpc_msgs_py.qos import STATE_QOS
rate, seconds, wait_subs = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
rclpy.init()
node = rclpy.create_node("synthetic_publisher")
pub = node.create_publisher(JointState, "/joint_states", STATE_QOS)
while pub.get_subscription_count() < wait_subs:
    time.sleep(0.05)
time.sleep(1.0)
msg = JointState(name=[f"joint{i}" for i in range(1, 7)])
n = round(rate * seconds)
t0 = time.monotonic()
for k in range(n):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    x = 1e-6 * k
    msg.position = [x] * 6
    msg.velocity = [x] * 6
    msg.effort = [x] * 6
    pub.publish(msg)
    delay = t0 + (k + 1) / rate - time.monotonic()
    if delay > 0:
        time.sleep(delay)
print(n, time.monotonic() - t0, flush=True)
time.sleep(2.0)
'''


def _cpu_s(pid: int) -> float:
    return sum(thread_cpu(pid).values())


def one(variant: str, rate: float, seconds: float, env: dict[str, str], tmp: Path) -> dict[str, Any]:
    tmp.mkdir(parents=True, exist_ok=True)
    bag = tmp / f"bag_{variant}"
    if variant == "drop":
        cmd = [sys.executable, str(Path(__file__).resolve().parent / "stand_in_nodes.py"), "recorder"]
    else:
        cmd = [str(resolve_executable("gpc_bringup", "mcap_recorder")), "--ros-args", "-p", f"output:={bag}",
               "-p", "compression:=" + variant.removeprefix("mcap_"), "-p", "topics:=['/joint_states']"]
    log = open(tmp / f"{variant}.log", "w+")
    rec = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        time.sleep(1.0)
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(rate), str(seconds), "1"], env=env,
                               stdout=subprocess.PIPE, text=True, start_new_session=True)
        time.sleep(1.5)  # subscription match and the publisher's 1 s settle
        c0, t0 = _cpu_s(rec.pid), time.monotonic()
        line = pub.stdout.readline()
        c1, t1 = _cpu_s(rec.pid), time.monotonic()
        pub.wait(timeout=30)
        sent, pub_wall = int(line.split()[0]), float(line.split()[1])
    finally:
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=30)
    log.seek(0)
    text = log.read()
    log.close()
    out: dict[str, Any] = {"sent": sent, "publish_rate_hz": round(sent / pub_wall), "window_s": round(t1 - t0, 2),
                           "cpu_s": round(c1 - c0, 3), "cpu_us_per_msg": round(1e6 * (c1 - c0) / sent, 1),
                           "cpu_share_of_a_core": round((c1 - c0) / (t1 - t0), 3)}
    if variant == "drop":
        rec_counts = next((json.loads(x) for x in text.splitlines() if x.startswith("{")), {}).get("recorded", {})
        out["received"] = rec_counts.get("/joint_states")
    else:
        from gpc_msgs_py.bag.reader import BagReader

        with BagReader(bag) as reader:
            out["received"] = reader.topics["/joint_states"].count
    return out


def writer_only(compression: str, path: Path, n: int = 20_000) -> float:
    """µs of CPU per :meth:`BagWriter.write` of one six-joint JointState's CDR, ``n`` messages."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from gpc_msgs_py.bag import BagWriter

    msg = JointState(name=[f"joint{i}" for i in range(1, 7)], position=[1e-3] * 6, velocity=[2e-3] * 6,
                     effort=[3.0] * 6)
    cdr = serialize_message(msg)
    writer = BagWriter(str(path), compression=None if compression == "none" else compression)
    writer.add_topic("/joint_states", "sensor_msgs/msg/JointState", [])
    write = writer.write
    t0 = time.process_time()
    for k in range(n):
        write("/joint_states", cdr, 1_000_000 * k, 1_000_000 * k)
    cpu = time.process_time() - t0
    writer.close()
    return round(1e6 * cpu / n, 2)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rate", type=float, default=2000.0)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--variants", nargs="+", default=["drop", "mcap_none", "mcap_zstd"])
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    from gpc_bringup.supervisor import reserve_domain

    with reserve_domain() as domain, tempfile.TemporaryDirectory(prefix="bench_recorder_") as tmp:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1", ROS_LOG_DIR=tmp, ROS_HOME=tmp)
        runs: dict[str, list[dict[str, Any]]] = {v: [] for v in args.variants}
        for k in range(args.rounds):
            for v in args.variants:
                runs[v].append(one(v, args.rate, args.seconds, env, Path(tmp) / f"r{k}"))
        writer = {c: writer_only(c, Path(tmp) / f"writer_{c}") for c in ("none", "zstd")}
    result: dict[str, Any] = {"rate_hz": args.rate, "seconds": args.seconds, "rounds": args.rounds}
    for v, rs in runs.items():
        result[v] = {"cpu_us_per_msg_median": statistics.median(r["cpu_us_per_msg"] for r in rs),
                     "cpu_us_per_msg": [r["cpu_us_per_msg"] for r in rs],
                     "sent": [r["sent"] for r in rs], "received": [r["received"] for r in rs],
                     "publish_rate_hz": [r["publish_rate_hz"] for r in rs]}
    drop = result.get("drop", {}).get("cpu_us_per_msg_median")
    for v in args.variants:
        if v != "drop" and drop:
            result[v]["over_drop"] = round(result[v]["cpu_us_per_msg_median"] / drop, 2)
    result["writer_only_us_per_msg"] = writer
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
