"""The lockstep loop closed across a network link: simulator and controllers on two "hosts".

The test makes two network namespaces joined by a veth pair (10.200.X.1/24 and .2; the addresses
exist only inside these namespaces, no traffic leaves them), runs the simulator and the recorder in
one and the six controllers and the trajectory publisher in the other (``ip netns exec``), with one
ROS_DOMAIN_ID and ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (SPDP multicast over the veth, which
needs a multicast route as any real host has). Fast DDS is limited to UDPv4
(``FASTDDS_BUILTIN_TRANSPORTS``) because its shared-memory transport would otherwise carry the data
between namespaces of one machine and bypass the link; the veth byte counters prove it did not.
The recorded trajectory must equal the offline engine's on the same parameter file to 1e-9 rad.

Skipped, with the reason, where namespaces cannot be made (no ``ip``, not root / no CAP_NET_ADMIN).
The namespaces are deleted in a finalizer whatever happens.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
import yaml

from gpc_bringup.composed import CONTROLLER_NODES, RECORDER_NODE, SIM_NODE, TRAJECTORY_NODE, label_of, node_cli_args
from gpc_bringup.experiment import NODE_EXECUTABLES, derive_params, load_config, write_params
from gpc_bringup.offline import run_offline
from gpc_bringup.supervisor import reserve_domain
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.executables import resolve_executable, share_file
from rostest_utils import NodeProcess, wait_until

pytestmark = pytest.mark.ros

DURATION_S = 1.0
N_STEPS = 1000
DT_NS = 1_000_000
GATE = ["/joint_states:7", "/clock:8", "/effort_commands:2", "/flange_pose:1", "/diagnostics:1"]
"""State 0 waits for: 6 controllers + recorder on /joint_states; the same and the trajectory
publisher on /clock (use_sim_time); the recorder on the rest (seen from the simulator's side of the
link, so discovery has crossed it)."""


START_SETTLE_S = 0.0
"""No settle wait: the gate counts subscriptions as the simulator sees them, and a controller whose
answer to state 0 is lost while the reverse match (the simulator's reader to its writer) is still
crossing the link gets the state again after ``republish_period`` and answers it, well within
paper.yaml's 2 s command timeout. Lockstep waits, so the result is the same whatever the lag."""


def _paper_command_timeout_s() -> float:
    return float(load_config(share_file("gpc_bringup", "config/paper.yaml"))["puma_sim"]["ros__parameters"]["command_timeout"])


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@pytest.fixture
def two_hosts() -> Iterator[dict[str, str]]:
    """Two namespaces ``sim`` and ``ctl`` joined by a veth pair; deleted afterwards, always."""
    if shutil.which("ip") is None:
        pytest.skip("iproute2's `ip` is not installed (Debian package iproute2): cannot make network namespaces")
    if os.geteuid() != 0:
        pytest.skip(f"network namespaces need root / CAP_NET_ADMIN; running as uid {os.geteuid()}")
    tag = f"{os.getpid() % 100000}"
    subnet = 10 + os.getpid() % 240
    ns = {"sim": f"gpcsim{tag}", "ctl": f"gpcctl{tag}"}
    dev = {"sim": f"vgs{tag}", "ctl": f"vgc{tag}"}
    addr = {"sim": f"10.200.{subnet}.1", "ctl": f"10.200.{subnet}.2"}
    made: list[str] = []
    try:
        for side in ("sim", "ctl"):
            r = _ip("netns", "add", ns[side], check=False)
            if r.returncode != 0:
                pytest.skip(f"`ip netns add` failed (no CAP_NET_ADMIN?): {r.stderr.strip()}")
            made.append(ns[side])
        _ip("link", "add", dev["sim"], "type", "veth", "peer", "name", dev["ctl"])
        for side in ("sim", "ctl"):
            _ip("link", "set", dev[side], "netns", ns[side])
            _ip("-n", ns[side], "addr", "add", f"{addr[side]}/24", "dev", dev[side])
            _ip("-n", ns[side], "link", "set", "lo", "up")
            _ip("-n", ns[side], "link", "set", dev[side], "up")
            # SPDP discovery is multicast (239.255.0.1); a namespace has no route for it by default.
            _ip("-n", ns[side], "route", "add", "224.0.0.0/4", "dev", dev[side])
        yield {**{f"ns_{k}": v for k, v in ns.items()}, **{f"dev_{k}": v for k, v in dev.items()},
               **{f"addr_{k}": v for k, v in addr.items()}}
    finally:
        for name in made:  # deleting a namespace removes its end of the veth, and with it the pair
            _ip("netns", "delete", name, check=False)
        leftover = set(_ip("netns", "list", check=False).stdout.split()) & set(made)
        assert not leftover, f"network namespaces not removed: {leftover}"


def _link_bytes(ns: str, dev: str) -> tuple[int, int]:
    base = f"/sys/class/net/{dev}/statistics"
    out = subprocess.run(["ip", "netns", "exec", ns, "cat", f"{base}/rx_bytes", f"{base}/tx_bytes"],
                         capture_output=True, text=True, check=True).stdout.split()
    return int(out[0]), int(out[1])


def test_lockstep_across_a_veth_link_equals_offline(two_hosts: dict[str, str], tmp_path: Path) -> None:
    doc = load_config(share_file("gpc_bringup", "config/paper.yaml"))
    bag_dir = tmp_path / "bag"
    params = tmp_path / "params.yaml"
    assert _paper_command_timeout_s() >= 2.0, "a lagging reverse match needs a command timeout of seconds"
    doc["puma_sim"]["ros__parameters"].update(start_settle=START_SETTLE_S)
    write_params(derive_params(doc, "nr", bag_dir=bag_dir, duration_s=DURATION_S, gate=GATE), params)
    with open(params) as fh:
        assert yaml.safe_load(fh)["puma_sim"]["ros__parameters"]["wait_for_subscribers"] == GATE

    procs: list[NodeProcess] = []
    with reserve_domain() as domain:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
                   FASTDDS_BUILTIN_TRANSPORTS="UDPv4", ROS_LOG_DIR=str(tmp_path / "ros"),
                   ROS_HOME=str(tmp_path / "ros"), PYTHONUNBUFFERED="1")
        env.pop("ROS_STATIC_PEERS", None)
        env.setdefault("AMENT_PREFIX_PATH", sys.prefix)

        def start(fqn: str, side: str) -> NodeProcess:
            exe = resolve_executable(*NODE_EXECUTABLES[fqn])
            argv = ["ip", "netns", "exec", two_hosts[f"ns_{side}"], str(exe), *node_cli_args(params, fqn)]
            proc = NodeProcess(argv, env, tmp_path / f"{label_of(fqn)}.log")
            procs.append(proc)
            return proc

        try:
            recorder = start(RECORDER_NODE, "sim")
            others = [start(TRAJECTORY_NODE, "ctl"), *(start(c, "ctl") for c in CONTROLLER_NODES)]
            sim = start(SIM_NODE, "sim")
            everyone = [recorder, *others, sim]
            wait_until(lambda: sim.proc.poll() is not None or any(p.proc.poll() is not None for p in everyone),
                       240.0, "the simulator to finish across the link")
            dead = [p for p in everyone if p is not sim and not p.alive()]
            assert not dead, f"{Path(dead[0].argv[4]).name} died ({dead[0].proc.returncode}):\n{dead[0].output[-3000:]}"
            assert sim.proc.poll() == 0, sim.output[-3000:]
            for p in others:
                assert p.stop() == 0, p.output[-3000:]
            assert recorder.stop() == 0, recorder.output[-3000:]
        finally:
            for p in procs:
                p.stop()

    rx, tx = _link_bytes(two_hosts["ns_sim"], two_hosts["dev_sim"])
    # Per step: one 6-joint JointState (>= 200 B) out, six effort commands (>= 100 B each) back.
    assert tx > 200 * N_STEPS and rx > 600 * N_STEPS, f"the loop did not cross the veth: rx={rx} B, tx={tx} B"

    from rosbags.highlevel import AnyReader

    stamps, q = [], []
    with AnyReader([bag_dir]) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            assert list(msg.name) == list(JOINT_NAMES)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            q.append(np.asarray(msg.position, dtype=float))
    # A state whose answers are slow (> republish_period, 50 ms) is re-published: same stamp, same content.
    stamps_ns = np.asarray(stamps)
    assert np.all(np.diff(stamps_ns) >= 0), "states out of order"
    unique, first = np.unique(stamps_ns, return_index=True)
    np.testing.assert_array_equal(unique, np.arange(N_STEPS + 1) * DT_NS)
    assert len(stamps_ns) - len(unique) < 50, f"{len(stamps_ns) - len(unique)} re-publishes: the link loses answers"
    offline = run_offline(params, "nr", duration_s=DURATION_S)
    np.testing.assert_array_equal(np.asarray(q)[first], offline.q_rad)  # float64 on the wire: bitwise
    assert np.max(np.abs(offline.q_rad[-1] - offline.q_rad[0])) > 1e-3, "the arm did not move"
