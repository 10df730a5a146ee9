"""Two ``gpc_experiment`` runs at the same time on one host do not cross-talk.

Each launcher reserves its own free ROS domain (lock file) with localhost-only discovery. Were they
to share a domain, each bag would hold both simulators' states (duplicate stamps, twice the count),
and each simulator would receive both sets of controllers' answers (and the launchers' graph guard
would stop both with exit 3). Started at once, they overlap on 2 cores; whether they do is not
asserted (wall-clock timing is not the test's business). So: both complete, each bag has
exactly N+1 simulator ``/joint_states`` with increasing stamps ``k * dt`` (plus the re-publishes
the simulator itself counts on a loaded machine), only the stack's
own topics and senders, and each run equals the offline engine on its own parameter file.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gpc_bringup.offline import run_offline
from gpc_msgs_py.contract import JOINT_NAMES, TOPIC_TYPES
from gpc_msgs_py.executables import resolve_executable

pytestmark = pytest.mark.ros

DURATION_S = 1.0
DT_NS = 1_000_000
N_STEPS = 1000
TOLERANCE_RAD = 1e-12
"""Lockstep is deterministic: each run equals the offline engine (0 difference measured)."""
EXPECTED_TOPICS = {*TOPIC_TYPES, "/rosout", "/parameter_events"}
"""Every topic the stack's nodes create: the contract's topic table and ROS's own log and parameter events."""


def bag_content(bag: Path) -> tuple[set[str], np.ndarray, np.ndarray, list[str], int]:
    """(topics, /joint_states stamps ns, positions, name lists, states re-published) via ``rosbags``.

    ``republished`` is the simulator's own count (its last ``/diagnostics``): on a loaded machine it
    re-publishes a state whose answers take longer than ``republish_period`` (50 ms).
    """
    from rosbags.highlevel import AnyReader

    stamps, q, names = [], [], set()
    republished = 0
    with AnyReader([bag]) as reader:
        topics = {c.topic for c in reader.connections}
        for conn, _t, raw in reader.messages(connections=[c for c in reader.connections if c.topic == "/diagnostics"]):
            for st in reader.deserialize(raw, conn.msgtype).status:
                if st.name == "puma_sim":
                    republished = int({kv.key: kv.value for kv in st.values}["republished"])
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            q.append(np.asarray(msg.position, dtype=float))
            names.add(tuple(msg.name))
    return topics, np.asarray(stamps), np.asarray(q), sorted(names), republished


def test_two_launchers_at_once_do_not_cross_talk(tmp_path: Path) -> None:
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        log = tmp_path / f"{name}.log"
        with open(log, "wb") as fh:
            proc = subprocess.Popen([str(exe), "--mode", "nr", "--duration", str(DURATION_S), "--allow-short", "--out", str(out),
                                     "--no-report"], stdout=fh, stderr=subprocess.STDOUT)
        runs.append((out, log, proc))
    try:
        codes = [p.wait(300) for _o, _l, p in runs]
    finally:
        for _o, _l, p in runs:
            if p.poll() is None:
                p.kill()
                p.wait()
    texts = [log.read_text(errors="replace") for _o, log, _p in runs]
    assert codes == [0, 0], "\n----\n".join(t[-3000:] for t in texts)

    domains = [int(re.search(r"ROS_DOMAIN_ID=(\d+) \(localhost only\)", t).group(1)) for t in texts]
    assert domains[0] != domains[1], domains
    for out, _log, _p in runs:
        topics, stamps, q, names, republished = bag_content(out / "nr" / "bag")
        assert names == [tuple(JOINT_NAMES)], f"foreign /joint_states senders in {out}: {names}"
        assert topics <= EXPECTED_TOPICS, f"foreign topics in {out}: {sorted(topics - EXPECTED_TOPICS)}"
        # N+1 states from this simulator only (a second one on the domain would double them).
        assert len(stamps) == N_STEPS + 1 + republished, (len(stamps), republished)
        assert np.all(np.diff(stamps) >= 0), "states out of order"
        unique, first = np.unique(stamps, return_index=True)
        np.testing.assert_array_equal(unique, np.arange(N_STEPS + 1) * DT_NS)
        offline = run_offline(out / "nr" / "params.yaml", "nr", duration_s=DURATION_S)
        np.testing.assert_allclose(q[first], offline.q_rad, rtol=0, atol=TOLERANCE_RAD)
        # A re-published state carries the same content as the first publication.
        np.testing.assert_array_equal(q, q[first][np.searchsorted(unique, stamps)])
