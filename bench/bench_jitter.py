"""Wake-up latency of a periodic thread on this machine: what a 1 kHz loop can expect before doing any work.

A thread sleeps until each deadline ``t0 + k * period`` (as the simulator's realtime loop does,
``time.sleep`` on the monotonic clock) and records how late it woke, for ``--seconds`` s, first under
normal scheduling (SCHED_OTHER), then under SCHED_FIFO at ``--priority`` (as ``thread_priority``
puts the composed control loop), like ``cyclictest`` does for C. Prints JSON::

    python bench/bench_jitter.py [--seconds 10] [--period-us 1000] [--priority 50]

A wake-up later than the period minus the loop's own work is a deadline the loop cannot meet,
whatever the stack does; the counts above 0.5 and 1 ms say how often that happens here.
"""
from __future__ import annotations

import argparse
import json
import os
import threading
import time

import numpy as np


def wake_latencies_us(seconds: float, period_s: float, priority: int) -> tuple[np.ndarray, str]:
    """Lateness of each wake-up, µs, on a new thread; ``priority`` 0: normal scheduling."""
    out: dict[str, object] = {}

    def run() -> None:
        policy = "SCHED_OTHER"
        if priority > 0:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                policy = f"SCHED_FIFO {priority}"
            except OSError as exc:
                policy = f"SCHED_OTHER (SCHED_FIFO refused: {exc})"
        n = int(round(seconds / period_s))
        late = np.empty(n)
        t0 = time.monotonic()
        for k in range(n):
            deadline = t0 + (k + 1) * period_s
            wait = deadline - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            late[k] = (time.monotonic() - deadline) * 1e6
        out["late"], out["policy"] = late, policy

    thread = threading.Thread(target=run, name="jitter")
    thread.start()
    thread.join()
    return out["late"], str(out["policy"])  # type: ignore[return-value]


def summary(late_us: np.ndarray, period_us: float) -> dict[str, float | int]:
    """Percentiles and the counts of wake-ups later than half a period and a whole one."""
    return {
        "wakeups": int(late_us.size),
        "p50_us": round(float(np.percentile(late_us, 50)), 1),
        "p99_us": round(float(np.percentile(late_us, 99)), 1),
        "p99_9_us": round(float(np.percentile(late_us, 99.9)), 1),
        "max_us": round(float(late_us.max()), 1),
        "later_than_half_period": int(np.count_nonzero(late_us > 0.5 * period_us)),
        "later_than_period": int(np.count_nonzero(late_us > period_us)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--period-us", type=float, default=1000.0)
    parser.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the second run (1..99)")
    args = parser.parse_args()
    if not 1 <= args.priority <= 99:
        parser.error(f"--priority={args.priority} must be within 1..99")
    if not args.period_us > 0 or not args.seconds > 0:
        parser.error(f"--period-us={args.period_us:g} and --seconds={args.seconds:g} must be > 0")
    result: dict[str, object] = {"seconds": args.seconds, "period_us": args.period_us,
                                 "load_average_1min": os.getloadavg()[0]}
    for key, priority in (("normal", 0), ("fifo", args.priority)):
        late, policy = wake_latencies_us(args.seconds, args.period_us * 1e-6, priority)
        result[key] = {"policy": policy, **summary(late, args.period_us)}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
