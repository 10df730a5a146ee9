"""Real-time factor of the lockstep stack: separate processes vs composed (one process) vs offline.

Runs ``gpc_experiment --mode MODE --no-report`` twice (processes, then ``--composed``) and the offline
engine once, over the experiment's duration (10 s; ``--duration`` shortens it), and prints JSON::

    python bench/bench_stack.py [--duration 10] [--mode nr] [--config FILE] [--out DIR]

The RTF of a live run is simulated time over the wall time of stepping, from the simulator's log
(start gate open + start_settle .. finished), as ``gpc_experiment`` reports it in ``timing.json``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gpc_msgs_py.executables import resolve_executable, share_file


def live(exe: Path, out: Path, mode: str, duration: float, config: Path, composed: bool) -> dict:
    args = [str(exe), "--mode", mode, "--duration", str(duration), "--allow-short", "--config", str(config), "--out", str(out),
            "--no-report"] + (["--composed"] if composed else [])
    t0 = time.monotonic()
    r = subprocess.run(args, capture_output=True, text=True)
    total = time.monotonic() - t0
    if r.returncode != 0:
        return {"error": f"exit {r.returncode}", "stderr_tail": r.stderr[-2000:]}
    timing = json.loads((out / "timing.json").read_text())[mode]
    return {"rtf": timing["rtf"], "sim_time_s": timing["sim_time_s"], "stepping_wall_s": timing["stepping_wall_s"],
            "launcher_wall_s": total, "rtf_source": timing["rtf_source"]}


def offline(config: Path, mode: str, duration: float) -> dict:
    from gpc_bringup.offline import run_offline

    t0 = time.monotonic()
    run = run_offline(config, mode, duration_s=duration)
    wall = time.monotonic() - t0
    sim_s = float(run.t_s[-1] - run.t_s[0])
    return {"rtf": sim_s / wall, "sim_time_s": sim_s, "wall_s": wall}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--mode", choices=("nr", "rls"), default="nr")
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--out", type=Path, default=None, help="work directory (default: a temporary one)")
    args = p.parse_args()
    config = args.config or share_file("gpc_bringup", "config/paper.yaml")
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    with tempfile.TemporaryDirectory(prefix="bench_stack_") as tmp:
        work = args.out or Path(tmp)
        result = {
            "mode": args.mode, "duration_s": args.duration, "config": str(config),
            "processes": live(exe, work / "processes", args.mode, args.duration, config, composed=False),
            "composed": live(exe, work / "composed", args.mode, args.duration, config, composed=True),
            "offline": offline(config, args.mode, args.duration),
        }
    rp, rc = result["processes"].get("rtf"), result["composed"].get("rtf")
    result["composed_speedup"] = rc / rp if rp and rc else None
    print(json.dumps(result, indent=2))
    return 0 if "error" not in result["processes"] and "error" not in result["composed"] else 1


if __name__ == "__main__":
    sys.exit(main())
