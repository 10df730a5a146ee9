"""A rogue process floods ``/effort_commands`` or ``/joint_states`` during a lockstep run.

The rogue (``bench/bench_flood.py rogue``) publishes as fast as it can, from its own process, on the
launcher's domain, bounded in count and time. Its messages are well-formed CDR that the receiving
nodes must reject (effort commands answering a stamp no state has; joint states naming an unknown
joint with a negative stamp), so that only the *load* can change the result. The run must:

- complete all N steps (no stall);
- equal the offline engine on the same parameter file, bitwise, on every state up to the first
  command timeout the simulator announces (all of them when none is announced: lockstep is
  deterministic whatever the load). A flood beyond what a node can reject evicts real messages from
  its KEEP_LAST queue, and then the command-timeout policy (hold, brake) applies: from there on the
  arm must not run away (a joint within the clean run's range of it plus FLOOD_DEVIATION_MARGIN_RAD), and every
  timeout counted must have been announced on ``/diagnostics`` — the figures are printed;
- keep the simulator's peak RSS (``VmHWM``) below :data:`SIM_RSS_BOUND_MB`;
- leave a bag that ``rosbags`` reads, with the right counts on the topics not flooded, and the
  flood visibly received (the receivers' rejection counters in the recorded ``/diagnostics``). On the
  flooded topic itself the recorder is one more overrun KEEP_LAST reader: under the state flood it
  may lose up to :data:`RECORDER_LOSS_MAX_FRACTION` of the real states (printed), and a run whose bag
  lost one is invalid with that one reason (exit 3: the bag is not the whole run); under the effort
  flood every state must be in the bag.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from bench_flood import run_stack
from gpc_bringup.offline import load_experiment, run_offline
from gpc_bringup.supervisor import reserve_domain
from gpc_msgs_py.contract import EXIT_RUN_INVALID, JOINT_NAMES
from gpc_msgs_py.status import decode_status

# A rogue floods as fast as it can: what the receivers drain depends on the CPU they get, so the test runs
# alone (scripts/test), not beside another live stack on the suite's other worker.
pytestmark = [pytest.mark.ros, pytest.mark.exclusive]

DURATION_S = 1.0
DT_S = 0.001
N_STEPS = round(DURATION_S / DT_S)
SIM_RSS_BOUND_MB = 400.0
"""The simulator peaks near 150-200 MB in a clean run (rclpy, Fast DDS, Pinocchio, numpy); a flood
buffered without bound (300,000 messages of ~150 B serialized, more as Python objects) would push it
far past this."""
MAX_ROGUE_MESSAGES = 300_000
MAX_ROGUE_SECONDS = 60.0
FLOOD_DEVIATION_MARGIN_RAD = 0.005
"""When a flood does cost commands, a joint is held (``hold_steps``), braked where it was, re-adopted and
brought back to its reference by a catch-up: it stays where the clean run goes, so its departure from
the clean run is at most the clean run's own range of that joint plus this margin (the hold's travel
at the run's <= 0.18 rad/s, the brake's settling, a catch-up's overshoot). Measured: departures up to
the range itself (a joint braked for the whole run), never beyond it. Controllers that wound up while
braked went 0.010 .. 0.021 rad beyond it on every joint (0.09 rad on joint 6, whose range is 0.072)."""
MIN_REJECTED = 1000
"""The flood must visibly reach the receivers while they step, else the test proves nothing."""
RECORDER_LOSS_MAX_FRACTION = 0.01
"""Under the ``/joint_states`` flood, the share of the simulator's real states the recorder may lose
with the rogue ones when its queue is overrun (0 in most runs, 2 of 1064 once in CI); under the
effort flood none may be missing."""


def read_bag(bag: Path) -> dict:
    """Per-topic message counts, the simulator's states (stamps, positions), and diagnostics values."""
    from rosbags.highlevel import AnyReader

    counts: dict[str, int] = {}
    stamps, q, rogue_states = [], [], 0
    diag: dict[str, dict[str, str]] = {}
    timeout_events: list[dict[str, str]] = []
    status_stamps: dict[str, list[int]] = {}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == "/joint_states":
                msg = reader.deserialize(raw, conn.msgtype)
                if list(msg.name) == list(JOINT_NAMES):
                    stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
                    q.append(np.asarray(msg.position, dtype=float))
                else:
                    rogue_states += 1
            elif conn.topic == "/diagnostics":
                msg = reader.deserialize(raw, conn.msgtype)
                for st in msg.status:
                    diag[st.name] = {kv.key: kv.value for kv in st.values}  # the latest report wins
                    if st.name == "puma_sim/command_timeout":
                        timeout_events.append(diag[st.name])
            elif conn.topic.endswith("/status") and conn.topic.startswith("/gpc/"):
                msg = reader.deserialize(raw, conn.msgtype)
                status_stamps.setdefault(conn.topic, []).extend(row.stamp_ns for row in decode_status(msg).each_step)
    return {"counts": counts, "stamps_ns": np.asarray(stamps), "q": np.asarray(q), "rogue_states": rogue_states,
            "diag": diag, "status_stamps": status_stamps, "timeout_events": timeout_events}


@pytest.fixture
def domain() -> int:
    """A domain of its own for each flood run (no rogue of one run can reach the next)."""
    with reserve_domain() as d:
        yield d


@pytest.mark.parametrize("topic", ["/effort_commands", "/joint_states"])
def test_flood_does_not_stall_or_corrupt_lockstep(topic: str, domain: int, tmp_path: Path) -> None:
    run = run_stack(tmp_path / "exp", domain, mode="nr", duration_s=DURATION_S, flood_topic=topic,
                    max_count=MAX_ROGUE_MESSAGES, max_seconds=MAX_ROGUE_SECONDS)
    text = run.log_text
    # The launcher's INVALID lines (report.verdict_lines), not those --allow-short permits.
    invalid = text.partition("INVALID: the results below do not meet the run's contract:")[2]
    reasons = re.findall(r"^  - nr: (.*)$", invalid.partition("permitted by --allow-short:")[0], flags=re.MULTILINE)
    if topic == "/joint_states" and run.returncode == EXIT_RUN_INVALID:
        # A real state evicted with the rogue ones from the recorder's queue: the bag is not the whole
        # run, and the run says so (validity.missing_states); nothing else may be wrong with it.
        assert len(reasons) == 1 and re.match(
            r"^\d+ of its \d+ states .* are missing from /joint_states: the recorder did not take them$", reasons[0]), \
            text[-4000:]
    else:
        assert run.returncode == 0 and not reasons, text[-4000:]
    rogue = run.rogue
    assert rogue is not None and "published" in rogue, rogue
    assert rogue["published"] >= MIN_REJECTED, rogue

    # 1. all N steps, and the same final state as the offline engine (= a clean lockstep run).
    out = Path(run.out) / "nr"
    bag = read_bag(out / "bag")
    stamps = bag["stamps_ns"]
    sim = bag["diag"]["puma_sim"]
    republished = int(sim["republished"])
    assert int(sim["steps"]) == N_STEPS and sim["finished"] == "1", sim
    timeouts = sum(int(sim[f"timeouts.{j}"]) for j in JOINT_NAMES)
    dt_ns = round(DT_S * 1e9)
    published = N_STEPS + 1 + republished
    missing = published - len(stamps)
    if topic == "/joint_states":
        # The recorder subscribes to the flooded topic too: on a saturated machine its KEEP_LAST
        # queue is overrun like the controllers' (it took 199,071 of 301,064 messages in one CI run)
        # and a real state can be evicted with the rogue ones; bounded, and counted below.
        assert 0 <= missing <= RECORDER_LOSS_MAX_FRACTION * published, (missing, published)
    else:
        assert missing == 0, (len(stamps), republished)
    unique, first = np.unique(stamps, return_index=True)
    assert (run.returncode == 0) is (len(unique) == N_STEPS + 1), (run.returncode, len(unique))
    assert np.all(unique % dt_ns == 0) and unique[0] >= 0 and unique[-1] <= N_STEPS * dt_ns, unique
    assert len(unique) >= N_STEPS + 1 - missing, (len(unique), missing)
    assert np.all(np.diff(stamps) >= 0), "simulator states out of order in the bag"
    offline = run_offline(out / "params.yaml", "nr", duration_s=DURATION_S)
    q_clean = offline.q_rad[unique // dt_ns]
    deviation = float(np.max(np.abs(bag["q"][first] - q_clean)))
    assert run.timing is not None, f"no timing.json in {run.out}"
    print(f"MEASURED flood on {topic}: {rogue['published']} rogue messages "
          f"({rogue.get('rate_hz', float('nan')):.0f}/s offered), {timeouts} command timeouts, "
          f"max deviation from the clean run {deviation:.3g} rad (first timeout at step {min([int(e['step']) for e in bag['timeout_events'] if e.get('event') == 'start'], default=-1)}), {missing} of {published} states missing "
          f"from the bag, "
          f"{N_STEPS / run.timing['stepping_wall_s']:.0f} steps/s held, sim peak RSS "
          f"{run.peak_rss_kb['/puma_sim'] / 1024:.0f} MB")
    # Every state up to the first announced timeout (all of them without one) is the clean run's:
    # lockstep is deterministic whatever the load. From the first timeout on the hold-then-brake
    # policy applies and the run may depart from the clean one, by no more than the brake's bound.
    starts = [int(e["step"]) for e in bag["timeout_events"] if e.get("event") == "start"]
    assert len(starts) >= timeouts, f"{timeouts} timeouts counted, {len(starts)} announced: {bag['timeout_events']}"
    k_first = min(starts, default=N_STEPS)
    exact = unique // dt_ns <= k_first
    assert np.count_nonzero(exact) >= min(k_first + 1, N_STEPS + 1) - missing
    np.testing.assert_array_equal(bag["q"][first][exact], q_clean[exact],
                                  err_msg=f"states up to the first timeout (step {k_first})")
    per_joint = np.max(np.abs(bag["q"][first] - q_clean), axis=0)
    clean_range = np.ptp(offline.q_rad, axis=0)
    assert np.all(per_joint <= clean_range + FLOOD_DEVIATION_MARGIN_RAD), (per_joint, clean_range)

    # 2. memory: the simulator's peak RSS stays bounded.
    sim_mb = run.peak_rss_kb["/puma_sim"] / 1024
    assert sim_mb < SIM_RSS_BOUND_MB, run.peak_rss_kb

    # 3. the bag: counts on the topics that were not flooded, and the flood received and rejected.
    counts = bag["counts"]
    # /clock goes out with every clock_every-th state (and the last), re-published states included
    clock_every = int(load_experiment(out / "params.yaml").sim.get("clock_every", 1))
    ks = stamps // dt_ns
    clock_expected = int(np.count_nonzero((ks % clock_every == 0) | (ks == N_STEPS)))
    assert 0 <= counts["/clock"] - clock_expected <= missing, (counts, clock_expected, missing)  # /clock is not flooded
    for joint in JOINT_NAMES:
        st = np.asarray(bag["status_stamps"][f"/gpc/{joint}/status"])
        # One status row per state stepped through the core, in order: states 0..N-1 (and N if it arrived
        # before the stop). A controller whose reader queue the flood overran misses some states
        # (they are the ones the simulator timed out); before the first timeout none is missing.
        assert np.all(np.diff(st) > 0), joint
        assert set(st.tolist()) <= set(range(0, (N_STEPS + 1) * dt_ns, dt_ns)), joint
        # every state up to the first timeout was stepped through every controller's core
        before = np.arange(min(k_first, N_STEPS)) * dt_ns
        np.testing.assert_array_equal(st[:before.size], before, err_msg=f"{joint} status before step {k_first}")
    if topic == "/effort_commands":
        assert counts["/joint_states"] == N_STEPS + 1 + republished, counts
        assert int(sim.get("rejected.unknown_stamp", 0)) >= MIN_REJECTED, sim
        assert counts["/effort_commands"] >= 6 * N_STEPS
    else:
        assert bag["rogue_states"] >= MIN_REJECTED, bag["rogue_states"]
        rejected = [int(bag["diag"][f"gpc_node: {j}"]["rejected"]) for j in JOINT_NAMES]
        assert min(rejected) >= MIN_REJECTED, rejected
