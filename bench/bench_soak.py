"""Soak: does memory stay flat over a long run? (bench only, not in CI)

Offline part: the cores of :func:`gpc_bringup.offline.run_offline` (the simulator, six
:class:`~gpc_controller.controller.JointGPC`, the reference) stepped in the same lockstep order for
``--sim-minutes`` of simulated time (default 10), *without* the trajectory arrays ``run_offline``
preallocates (those are O(steps) by design). RSS is sampled every ``--sample-every`` simulated
seconds; the slope of a least-squares line through the samples after warm-up (the first simulated
minute, or a fifth of a shorter run) is
reported in kB per simulated minute, with the tracemalloc top growth over the last ``--trace-seconds`` simulated seconds (RSS samples
stop there: tracing itself allocates, and slows the loop about 30-fold).

Lockstep part (``--lockstep-seconds S``, default 0 = off): one ``gpc_experiment --mode MODE
--duration S --no-report`` run, every node's RSS sampled from ``/proc`` each 0.5 s; reports each
node's first, last and peak RSS and slope per simulated minute (simulated time estimated as wall
time x the run's RTF).

    python bench/bench_soak.py [--sim-minutes 10] [--mode nr] [--lockstep-seconds 60]

Prints one JSON document.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_flood import proc_memory_kb


def rss_kb() -> int:
    """This process's current RSS in kB."""
    mem = proc_memory_kb(os.getpid())
    assert mem is not None
    return mem["VmRSS"]


def slope_per_minute(t_min: Sequence[float], values: Sequence[float]) -> float:
    """Least-squares slope of ``values`` over ``t_min`` (units per minute); 0 for fewer than 2 points."""
    if len(t_min) < 2:
        return 0.0
    return float(np.polyfit(np.asarray(t_min, dtype=float), np.asarray(values, dtype=float), 1)[0])


def soak_offline(config: Path, mode: str, sim_minutes: float, sample_every_s: float, trace_s: float) -> dict[str, Any]:
    """Step the offline engine's cores for ``sim_minutes``; RSS samples, slope, tracemalloc growth.

    tracemalloc (1 frame) runs only over the last ``trace_s`` simulated seconds (0 = off): tracing
    slows these pure-Python loops by an order of magnitude.
    """
    from gpc_bringup.offline import build_reference, build_simulator, gpc_config_from_parameters, load_experiment
    from gpc_controller.controller import JointGPC
    from gpc_msgs_py.contract import JOINT_NAMES

    params = load_experiment(config)
    sim = build_simulator(params.sim)
    reference = build_reference(params.trajectory)
    joints = tuple(JOINT_NAMES)
    controllers = [JointGPC(gpc_config_from_parameters(params.controllers[j], mode=mode)) for j in joints]
    columns = [reference.joint_index(j) for j in joints]
    horizons = [c.config.N2 for c in controllers]
    dt_ns = sim.dt_ns
    n_steps = int(round(sim_minutes * 60.0 / sim.dt_s))
    every = max(1, int(round(sample_every_s / sim.dt_s)))
    warmup = min(int(round(60.0 / sim.dt_s)), n_steps // 5)
    trace_from = max(warmup, n_steps - int(round(trace_s / sim.dt_s))) if trace_s > 0 else n_steps + 1
    cmd = np.zeros(len(joints))
    samples_t, samples_kb = [], []
    snap0 = None
    fallbacks = 0
    t0 = time.perf_counter()
    for k in range(n_steps):
        if k % every == 0 and snap0 is None:
            samples_t.append(k * sim.dt_s / 60.0)
            samples_kb.append(rss_kb())
        if k == trace_from:
            tracemalloc.start(1)
            snap0 = tracemalloc.take_snapshot()
        stamp = sim.t_ns
        q_m, _qd = sim.measured()
        for i, ctrl in enumerate(controllers):
            yr = reference.sample_positions(columns[i], stamp, dt_ns, horizons[i])
            step = ctrl.step(float(q_m[i]), yr)
            cmd[i] = step.u_nm
            fallbacks += bool(step.fallback)
        sim.step(cmd)
    wall = time.perf_counter() - t0
    if snap0 is None:
        samples_t.append(n_steps * sim.dt_s / 60.0)
        samples_kb.append(rss_kb())
    top: list[dict[str, Any]] = []
    traced_growth_kb = None
    if snap0 is not None:
        snap1 = tracemalloc.take_snapshot()
        tracemalloc.stop()
        stats = snap1.compare_to(snap0, "lineno")
        traced_growth_kb = sum(s.size_diff for s in stats) / 1024
        for s in stats[:10]:
            frame = s.traceback[0]
            top.append({"where": f"{frame.filename}:{frame.lineno}", "size_diff_kb": round(s.size_diff / 1024, 2),
                        "count_diff": s.count_diff})
    warm_min = warmup * sim.dt_s / 60.0
    after = [i for i, t in enumerate(samples_t) if t >= warm_min] or list(range(len(samples_t)))
    return {
        "mode": mode, "sim_minutes": n_steps * sim.dt_s / 60.0, "steps": n_steps, "wall_s": wall,
        "rtf": n_steps * sim.dt_s / wall, "tracemalloc_window_sim_s": (n_steps - trace_from) * sim.dt_s if snap0 is not None else 0.0, "fallbacks": fallbacks,
        "rss_kb_first": samples_kb[0], "warmup_sim_min": warm_min, "rss_kb_after_warmup": samples_kb[after[0]], "rss_kb_last": samples_kb[-1],
        "rss_kb_max": max(samples_kb),
        "rss_slope_kb_per_sim_min_after_warmup": slope_per_minute([samples_t[i] for i in after],
                                                                [samples_kb[i] for i in after]),
        "tracemalloc_growth_kb_in_window": traced_growth_kb, "tracemalloc_top_growth": top,
        "final_q_rad": sim.q_rad.tolist(),
        "rss_samples": {"t_sim_min": [round(t, 4) for t in samples_t], "kb": samples_kb},
    }


def soak_lockstep(mode: str, seconds: float, out: Path) -> dict[str, Any]:
    """One ``gpc_experiment`` run of ``seconds`` simulated; every node's RSS over (estimated) simulated time."""
    from gpc_msgs_py.executables import resolve_executable

    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    log = out.parent / f"{out.name}-launcher.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen([str(exe), "--mode", mode, "--duration", str(seconds), "--allow-short", "--out", str(out), "--no-report"],
                                stdout=fh, stderr=subprocess.STDOUT)
    series: dict[str, list[tuple[float, int]]] = {}
    t0 = time.monotonic()
    try:
        while proc.poll() is None:
            try:
                pids = {k: int(v["pid"]) for k, v in json.loads((out / mode / "processes.json").read_text()).items()}
            except (FileNotFoundError, json.JSONDecodeError):
                pids = {}
            now = time.monotonic() - t0
            for label, pid in pids.items():
                mem = proc_memory_kb(pid)
                if mem is not None:
                    series.setdefault(label, []).append((now, mem["VmRSS"]))
            time.sleep(0.5)
    except KeyboardInterrupt:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
        raise
    result: dict[str, Any] = {"returncode": proc.returncode, "simulated_s": seconds}
    timing_path = out / "timing.json"
    if proc.returncode != 0 or not timing_path.is_file():
        result["launcher_tail"] = log.read_text(errors="replace")[-2000:]
        return result
    timing = json.loads(timing_path.read_text())[mode]
    rtf = timing["rtf"]
    result["rtf"] = rtf
    nodes = {}
    for label, pts in sorted(series.items()):
        # Samples taken while stepping only (the second half of the run: start-up allocations excluded).
        t = np.array([p[0] for p in pts])
        kb = np.array([p[1] for p in pts])
        keep = t >= t[0] + (t[-1] - t[0]) / 2
        nodes[label] = {"rss_kb_first": int(kb[0]), "rss_kb_last": int(kb[-1]), "rss_kb_max": int(kb.max()),
                        "samples": int(len(kb)),
                        "slope_kb_per_sim_min_second_half": slope_per_minute(t[keep] * rtf / 60.0, kb[keep])}
    result["nodes"] = nodes
    return result


def main(argv: Sequence[str] | None = None) -> int:
    from gpc_msgs_py.executables import share_file

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sim-minutes", type=float, default=10.0, help="simulated minutes of the offline soak")
    p.add_argument("--mode", choices=("nr", "rls"), default="nr")
    p.add_argument("--config", type=Path, default=None)
    p.add_argument("--sample-every", type=float, default=10.0, metavar="S", help="simulated seconds between RSS samples")
    p.add_argument("--trace-seconds", type=float, default=20.0, metavar="S",
                   help="tracemalloc over the last S simulated seconds (0 = off; default 20)")
    p.add_argument("--lockstep-seconds", type=float, default=0.0, help="also a lockstep run this long (0 = off)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if not (args.sim_minutes > 0):
        p.error(f"--sim-minutes={args.sim_minutes} must be > 0")
    config = args.config or share_file("gpc_bringup", "config/paper.yaml")
    result: dict[str, Any] = {"config": str(config),
                              "offline": soak_offline(config, args.mode, args.sim_minutes, args.sample_every,
                                                      args.trace_seconds)}
    if args.lockstep_seconds > 0:
        out = args.out or Path(tempfile.mkdtemp(prefix="bench_soak_")) / "exp"
        result["lockstep"] = soak_lockstep(args.mode, args.lockstep_seconds, out)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
