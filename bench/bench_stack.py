"""Real-time factor of the lockstep stack, per layout, against its ceiling, in one run.

For each mode (``--mode both`` runs nr then rls) it runs ``gpc_experiment --mode MODE --no-report``
as separate processes and ``--composed`` (one process), and the offline engine
(``bench/bench_offline.py``'s ``measure(mode, duration_s)`` when that file exists); and once the
ceiling: the stand-in nodes of ``bench/stand_in_nodes.py`` (the same topology, topics, QoS and
messages per step, no work) in separate processes. It prints JSON::

    python bench/bench_stack.py [--duration 10] [--mode both] [--config FILE] [--out DIR]
                                [--ceiling-status-every N] [--no-cold]

- ``rtf``: simulated time over the wall time of stepping (the simulator's own figure, as
  ``gpc_experiment`` writes it in ``timing.json``; the stand-in sim's for the ceiling);
  ``processes_over_ceiling`` = processes RTF / ceiling RTF.
- ``startup_s``: wall time from the launcher's start to the publication of state 0 (the simulator
  log's "finished" stamp minus the stepping wall time). ``cold``: a first short run of the
  processes layout after deleting the numba caches (``src/**/__pycache__/*.nbi, *.nbc``, and
  ``NUMBA_CACHE_DIR`` if set); ``warm``: the measured runs. It includes the launcher's fixed waits
  (graph guard, start settle).
- ``peak_rss_mb``: ``VmHWM`` of each node's process, polled from ``/proc`` while it runs (pids from
  the launcher's ``processes.json``).
- ``recorded``: messages per topic in the run's bag (the stand-in recorder's count for the ceiling).
- ``cpu_us_per_step``: CPU time (user + system) of each thread, per simulated step, over the
  steady middle of stepping (the first and last 15 % of the stepping window left out), from
  ``/proc/<pid>/task/*/stat``; threads of one name summed.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from proc_sampler import ProcSampler

from gpc_controller.parameters import PARAMETERS as GPC_PARAMETERS
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.executables import resolve_executable, share_file

ROOT = Path(__file__).resolve().parents[1]
DT_S = 0.001
STATUS_EVERY: int = GPC_PARAMETERS["status_every"].default
"""The controllers' default status_every, which the ceiling's stand-ins use."""
STEADY_MARGIN = 0.15
_FINISHED = re.compile(r"\[(?:INFO|WARN|WARNING)\] \[(\d+\.\d+)\] \[(?:[\w.]*\.)?puma_sim\]: finished (\d+) steps")


def clear_numba_cache() -> int:
    """Delete the numba caches of the workspace (and of ``NUMBA_CACHE_DIR``); return how many files."""
    roots = [ROOT / "src"] + ([Path(os.environ["NUMBA_CACHE_DIR"])] if os.environ.get("NUMBA_CACHE_DIR") else [])
    n = 0
    for root in roots:
        for pattern in ("*.nbi", "*.nbc"):
            for f in root.rglob(pattern):
                if root != ROOT / "src" or f.parent.name == "__pycache__":
                    f.unlink(missing_ok=True)
                    n += 1
    return n


def _pids_from(run_dir: Path) -> dict[str, int]:
    try:
        return {name: int(v["pid"]) for name, v in json.loads((run_dir / "processes.json").read_text()).items()}
    except (OSError, ValueError, KeyError):
        return {}


def _finished_epoch(log: Path) -> float | None:
    try:
        found = _FINISHED.findall(log.read_text(errors="replace"))
    except OSError:
        return None
    return float(found[-1][0]) if found else None


def cpu_table(sampler: ProcSampler, t0: float, t1: float, rtf: float) -> dict[str, Any]:
    """µs of CPU per simulated step per thread over the steady middle of ``[t0, t1]`` (epoch s)."""
    margin = STEADY_MARGIN * (t1 - t0)
    span, cpu = sampler.thread_cpu_s(t0 + margin, t1 - margin)
    if span <= 0:
        return {"error": "too few samples in the steady window"}
    steps = span * rtf / DT_S
    per = {proc: {th: round(1e6 * s / steps, 1) for th, s in sorted(threads.items(), key=lambda kv: -kv[1]) if s > 0}
           for proc, threads in sorted(cpu.items())}
    totals = {proc: round(sum(v.values()), 1) for proc, v in per.items()}
    return {"window_wall_s": round(span, 2), "window_steps": round(steps), "per_process_us": totals,
            "all_processes_us": round(sum(totals.values()), 1), "per_thread_us": per}


def live(exe: Path, out: Path, mode: str, duration: float, config: Path, composed: bool) -> dict[str, Any]:
    """One ``gpc_experiment`` run, with its start-up time, peak RSS and CPU per thread."""
    args = [str(exe), "--mode", mode, "--duration", str(duration), "--allow-short", "--config", str(config),
            "--out", str(out), "--no-report"] + (["--composed"] if composed else [])
    run_dir = out / mode
    sampler = ProcSampler(lambda: _pids_from(run_dir)).start()
    t_launch = time.time()
    t0 = time.monotonic()
    r = subprocess.run(args, capture_output=True, text=True)
    total = time.monotonic() - t0
    sampler.stop()
    if r.returncode != 0:
        return {"error": f"exit {r.returncode}", "stderr_tail": r.stderr[-2000:]}
    timing = json.loads((out / "timing.json").read_text())[mode]
    result: dict[str, Any] = {
        "rtf": timing["rtf"], "sim_time_s": timing["sim_time_s"], "stepping_wall_s": timing["stepping_wall_s"],
        "launcher_wall_s": round(total, 2), "launcher_minus_stepping_s": round(total - timing["stepping_wall_s"], 2),
        "rtf_source": timing["rtf_source"],
    }
    try:
        from gpc_msgs_py.bag.reader import BagReader

        with BagReader(run_dir / "bag") as reader:
            result["recorded"] = {t: info.count for t, info in sorted(reader.topics.items())}
    except (OSError, ValueError) as exc:
        result["recorded"] = {"error": str(exc)}
    log = run_dir / "logs" / ("composed.log" if composed else "puma_sim.log")
    end = _finished_epoch(log)
    if end is not None:
        first = end - timing["stepping_wall_s"]
        result["startup_s"] = round(first - t_launch, 2)
        result["peak_rss_mb"] = {k: round(v, 1) for k, v in sampler.peak_rss_mb().items()}
        result["cpu_us_per_step"] = cpu_table(sampler, first, end, timing["rtf"])
    else:
        result["startup_s"] = None
        result["peak_rss_mb"] = {k: round(v, 1) for k, v in sampler.peak_rss_mb().items()}
    return result


def realtime_composed(exe: Path, out: Path, mode: str, duration: float, config: Path) -> dict[str, Any]:
    """``gpc_experiment --realtime --composed`` at the config's rate: wall pace, misses, latency, tracking."""
    args = [str(exe), "--mode", mode, "--duration", str(duration), "--allow-short", "--config", str(config),
            "--out", str(out), "--realtime", "--composed"]
    r = subprocess.run(args, capture_output=True, text=True)
    report_file = out / "report.json"
    if not report_file.is_file():
        return {"exit_code": r.returncode, "error": "no report.json", "stderr_tail": r.stderr[-2000:]}
    report = json.loads(report_file.read_text())
    timing = report.get("extra", {}).get("timing", {}).get(mode, {})  # absent when the run was invalid
    run = report.get(mode, {})
    status = timing.get("sim_status", {})
    sim_s, wall_s = timing.get("sim_time_s"), timing.get("stepping_wall_s")
    return {
        "exit_code": r.returncode, "valid": run.get("valid"), "invalid_reasons": run.get("invalid_reasons"),
        "realtime": run.get("realtime"), "sim_time_s": sim_s, "stepping_wall_s": wall_s,
        "wall_over_sim": wall_s / sim_s if sim_s and wall_s else None,
        "deadline_misses": status.get("deadline_misses"), "overruns": status.get("overruns"),
        "latency_us": {k: status.get(f"latency_us.{k}") for k in ("p50", "p99", "max")},
        "track_max_rad": max((j["track_max_run_rad"] for j in run.get("joints", {}).values()), default=None),
        "stderr_tail": r.stderr[-600:] if r.returncode else "",
    }


def ceiling(duration: float, status_every: int = STATUS_EVERY) -> dict[str, Any]:
    """The stand-in nodes (no work) in separate processes: their RTF, RSS and CPU per thread."""
    from gpc_bringup.supervisor import reserve_domain

    script = str(Path(__file__).resolve().parent / "stand_in_nodes.py")
    steps = round(duration / DT_S)
    roles = [("recorder", []), ("trajectory", []), ("state_publisher", [])]
    roles += [(f"gpc_{j}", ["controller", j, "--status-every", str(status_every)]) for j in JOINT_NAMES]
    with reserve_domain() as domain, tempfile.TemporaryDirectory(prefix="stand_in_") as tmp:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1", ROS_LOG_DIR=tmp, ROS_HOME=tmp)
        procs: dict[str, subprocess.Popen] = {}
        logs = {}
        try:
            for name, extra in roles:
                logs[name] = open(Path(tmp) / f"{name}.out", "w+")
                procs[name] = subprocess.Popen([sys.executable, script, *(extra or [name])], env=env, stdout=logs[name],
                                               stderr=subprocess.STDOUT, start_new_session=True)
            sampler = ProcSampler(lambda: {n: p.pid for n, p in procs.items() if p.poll() is None}).start()
            logs["sim"] = open(Path(tmp) / "sim.out", "w+")
            procs["sim"] = subprocess.Popen([sys.executable, script, "sim", "--steps", str(steps)], env=env,
                                            stdout=logs["sim"], stderr=subprocess.STDOUT, start_new_session=True)
            code = procs["sim"].wait(timeout=60 + 30 * duration)
            t_end = time.time()
            sampler.stop()
        finally:
            for name, p in procs.items():
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for name, p in procs.items():
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        text = {name: (f.seek(0), f.read())[1] for name, f in logs.items()}
        for f in logs.values():
            f.close()
    if code != 0:
        return {"error": f"stand-in sim exit {code}", "tail": text["sim"][-2000:]}
    sim = next(json.loads(line) for line in text["sim"].splitlines() if line.startswith("{"))
    rec = next((json.loads(line) for line in text["recorder"].splitlines() if line.startswith("{")), {})
    t0 = t_end - sim["stepping_wall_s"]  # the sim exits about 0.25 s after its last step
    return {"rtf": sim["rtf"], "sim_time_s": sim["sim_time_s"], "stepping_wall_s": sim["stepping_wall_s"],
            "status_every": status_every, "recorded": rec.get("recorded"),
            "peak_rss_mb": {k: round(v, 1) for k, v in sampler.peak_rss_mb().items()},
            "cpu_us_per_step": cpu_table(sampler, t0 - 0.3, t_end - 0.3, sim["rtf"])}


def offline(config: Path, mode: str, duration: float) -> dict[str, Any]:
    """``bench/bench_offline.py``'s ``measure(mode, duration_s)`` if it exists, else one timed run_offline."""
    other = Path(__file__).resolve().parent / "bench_offline.py"
    if other.is_file():
        spec = importlib.util.spec_from_file_location("bench_offline", other)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)  # type: ignore[union-attr]
        out = module.measure(mode, duration)
        return {"source": "bench/bench_offline.py measure()", **(out if isinstance(out, dict) else {"value": out})}
    from gpc_bringup.offline import run_offline

    t0 = time.monotonic()
    run = run_offline(config, mode, duration_s=duration)
    wall = time.monotonic() - t0
    sim_s = float(run.t_s[-1] - run.t_s[0])
    return {"source": "gpc_bringup.offline.run_offline, one run", "rtf": sim_s / wall, "sim_time_s": sim_s,
            "wall_s": wall}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--mode", choices=("nr", "rls", "both"), default="both")
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--out", type=Path, default=None, help="work directory (default: a temporary one)")
    p.add_argument("--ceiling-status-every", type=int, default=0,
                   help="also run the ceiling with one status per N states (0 = not), for an A/B against one per state")
    p.add_argument("--ceiling-rounds", type=int, default=1,
                   help="with --ceiling-status-every: A/B rounds (per-step status, then every N), in turn")
    p.add_argument("--no-cold", action="store_true", help="skip the cold start-up run")
    p.add_argument("--no-realtime", action="store_true", help="skip the --realtime --composed run")
    args = p.parse_args()
    config = args.config or share_file("gpc_bringup", "config/paper.yaml")
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    modes = ("nr", "rls") if args.mode == "both" else (args.mode,)
    result: dict[str, Any] = {"duration_s": args.duration, "config": str(config), "modes": list(modes)}
    with tempfile.TemporaryDirectory(prefix="bench_stack_") as tmp:
        work = args.out or Path(tmp)
        if not args.no_cold:
            removed = clear_numba_cache()
            cold = live(exe, work / "cold", modes[0], 1.0, config, composed=False)
            result["startup_cold"] = {"mode": modes[0], "layout": "processes", "numba_cache_files_removed": removed,
                                      "startup_s": cold.get("startup_s"), "error": cold.get("error")}
        result["ceiling"] = ceiling(args.duration)
        if args.ceiling_status_every:
            result["ceiling_status_every"] = ceiling(args.duration, args.ceiling_status_every)
            rounds = [{"status_every_1": ceiling(args.duration, 1), f"status_every_{args.ceiling_status_every}":
                       result["ceiling_status_every"]}]
            for _ in range(args.ceiling_rounds - 1):
                rounds.append({"status_every_1": ceiling(args.duration, 1),
                               f"status_every_{args.ceiling_status_every}": ceiling(args.duration, args.ceiling_status_every)})
            result["ceiling_status_ab"] = [
                {k: {"rtf": round(v["rtf"], 4), "cpu_us_per_step": v["cpu_us_per_step"].get("all_processes_us"),
                     "recorder_us_per_step": v["cpu_us_per_step"].get("per_process_us", {}).get("recorder")}
                 for k, v in r.items() if "rtf" in v} for r in rounds]
        for mode in modes:
            proc = live(exe, work / f"processes_{mode}", mode, args.duration, config, composed=False)
            comp = live(exe, work / f"composed_{mode}", mode, args.duration, config, composed=True)
            off = offline(config, mode, args.duration)
            rt = None if args.no_realtime else realtime_composed(exe, work / f"realtime_composed_{mode}", mode,
                                                                 args.duration, config)
            rp, rc, rceil = proc.get("rtf"), comp.get("rtf"), result["ceiling"].get("rtf")
            result[mode] = {
                "processes": proc, "composed": comp, "offline": off, "realtime_composed": rt,
                "composed_over_processes": rc / rp if rp and rc else None,
                "processes_over_ceiling": rp / rceil if rp and rceil else None,
                "startup_warm_s": {"processes": proc.get("startup_s"), "composed": comp.get("startup_s")},
            }
    print(json.dumps(result, indent=2))
    bad = [m for m in modes if "error" in result[m]["processes"] or "error" in result[m]["composed"]]
    return 1 if bad or "error" in result["ceiling"] else 0


if __name__ == "__main__":
    sys.exit(main())
