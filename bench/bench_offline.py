"""Real-time factor of the offline engine, stepping and end to end, per controller mode (no ROS).

Prints one JSON object; per mode, over ``--duration`` simulated seconds (default 60):

- ``stepping_rtf``: simulated time over the wall time of the engine's loop (``RunData.wall_time_s``),
  measured in this process after a 0.1 s warm-up run (imports done, compiled kernels loaded);
  ``per_joint_stepping_rtf``: the same run with the six controllers stepped one by one
  (``run_offline(fused=False)``, the reference path of :class:`gpc_controller.arm_loop.ArmLoop`),
  measured right after it, and ``fused_over_per_joint`` their ratio;
- ``run_cpu_rtf``: the same over the CPU time of that :func:`run_offline` call (set-up included), less
  disturbed than wall time by other load on a shared machine;
- ``e2e_rtf``: simulated time over the wall time of the whole command
  ``gpc_experiment --offline --mode MODE --duration D --no-report --out TMP`` run as a subprocess
  (interpreter start-up, imports, numba cache load, parameter files, the run and its verdict);
  ``e2e_cpu_rtf`` over its CPU time (user + system).

``--baseline SRC`` also measures another source tree (``SRC/src/<package>`` first on ``PYTHONPATH``,
e.g. ``git archive main src | tar -x -C /tmp/base``) in child processes, in turns with this tree, and
adds the ratios current / baseline. ``--repeat R`` measures each R times (in turns with the baseline)
and reports the best (highest RTF) with all values: on a shared machine the best is the least
disturbed. :func:`measure` is the function other benchmarks import.

Usage: ``python bench/bench_offline.py [--duration 60] [--modes nr rls] [--repeat 1] [--baseline SRC]``
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

PACKAGES = ("gpc_msgs_py", "puma_sim", "gpc_controller", "trajectory_publisher", "gpc_bringup")


def _config(config: str | Path | None) -> Path:
    from gpc_msgs_py.executables import share_file

    return Path(config) if config is not None else share_file("gpc_bringup", "config/paper.yaml")


def stepping(mode: str, duration_s: float, config: str | Path | None = None) -> dict[str, float]:
    """Stepping RTF of :func:`gpc_bringup.offline.run_offline` in this process (after a warm-up run),
    fused and then per joint."""
    import inspect

    from gpc_bringup.offline import run_offline

    cfg = _config(config)
    run_offline(cfg, mode, duration_s=0.1)
    cpu0 = time.process_time()
    run = run_offline(cfg, mode, duration_s=duration_s)
    cpu = time.process_time() - cpu0
    sim_s = float(run.t_s[-1] - run.t_s[0])
    wall = float(run.wall_time_s)  # type: ignore[attr-defined]
    steps = run.t_s.size - 1
    out = {"sim_time_s": sim_s, "steps": steps, "stepping_wall_s": wall, "stepping_rtf": sim_s / wall,
           "stepping_us_per_step": wall / steps * 1e6, "run_cpu_s": cpu, "run_cpu_rtf": sim_s / cpu}
    if "fused" in inspect.signature(run_offline).parameters:  # a baseline tree may predate the fused path
        ref = run_offline(cfg, mode, duration_s=duration_s, fused=False)
        ref_wall = float(ref.wall_time_s)  # type: ignore[attr-defined]
        out.update(per_joint_stepping_rtf=sim_s / ref_wall, per_joint_us_per_step=ref_wall / steps * 1e6,
                   fused_over_per_joint=ref_wall / wall)
    return out


def end_to_end(mode: str, duration_s: float, config: str | Path | None = None,
               env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Wall time and RTF of the whole ``gpc_experiment --offline`` command, start-up included."""
    from gpc_msgs_py.executables import resolve_executable

    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    with tempfile.TemporaryDirectory(prefix="bench_offline_") as tmp:
        args = [str(exe), "--offline", "--mode", mode, "--duration", str(duration_s), "--no-report", "--allow-short",
                "--config", str(_config(config)), "--out", str(Path(tmp) / "out")]
        t0, cpu0 = time.monotonic(), _children_cpu_s()
        proc = subprocess.run(args, capture_output=True, text=True, env=None if env is None else dict(env))
        wall, cpu = time.monotonic() - t0, _children_cpu_s() - cpu0
    if proc.returncode != 0:
        return {"e2e_error": f"exit {proc.returncode}", "e2e_stderr_tail": proc.stderr[-2000:]}
    return {"e2e_wall_s": wall, "e2e_rtf": duration_s / wall, "e2e_cpu_s": cpu, "e2e_cpu_rtf": duration_s / cpu}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(mode: str, duration_s: float, config: str | Path | None = None) -> dict[str, Any]:
    """Stepping and end-to-end figures of one mode (the keys of :func:`stepping` and :func:`end_to_end`)."""
    return {"mode": mode, "duration_s": duration_s, **stepping(mode, duration_s, config),
            **end_to_end(mode, duration_s, config)}


def _baseline(src: Path, mode: str, duration_s: float, config: str | None) -> dict[str, Any]:
    """:func:`measure` of the tree ``src`` in a child process (its packages first on ``PYTHONPATH``)."""
    paths = [str(src / "src" / p) for p in PACKAGES]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths + [os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    args = [sys.executable, str(Path(__file__).resolve()), "--duration", str(duration_s), "--modes", mode]
    if config is not None:
        args += ["--config", config]
    proc = subprocess.run(args, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        return {"error": f"exit {proc.returncode}", "stderr_tail": proc.stderr[-2000:]}
    return json.loads(proc.stdout)["modes"][mode]


def _best(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The first run with, per RTF key, the best value of all runs and the list of all values."""
    best = dict(runs[0])
    for key in ("stepping_rtf", "e2e_rtf", "run_cpu_rtf", "e2e_cpu_rtf"):
        values = [r[key] for r in runs if key in r]
        if values:
            best[key] = max(values)
            best[f"{key}_all"] = values
    for key, rtf in (("stepping_wall_s", "stepping_rtf"), ("e2e_wall_s", "e2e_rtf"), ("run_cpu_s", "run_cpu_rtf"),
                     ("e2e_cpu_s", "e2e_cpu_rtf")):
        if rtf in best:
            best[key] = best["duration_s"] / best[rtf]
    if "stepping_rtf" in best:
        best["stepping_us_per_step"] = best["stepping_wall_s"] / best["steps"] * 1e6
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--modes", nargs="+", choices=("nr", "rls"), default=["nr", "rls"])
    parser.add_argument("--repeat", type=int, default=1, help="measurements per mode and tree; the best is reported")
    parser.add_argument("--config", default=None, help="parameter file (default: config/paper.yaml)")
    parser.add_argument("--baseline", type=Path, default=None, metavar="SRC",
                        help="also measure this source tree (SRC/src/<package>) and print the ratios")
    args = parser.parse_args()
    result: dict[str, Any] = {"benchmark": "offline engine RTF", "python": platform.python_version(),
                              "cpus": os.cpu_count(), "load_avg_1min_at_start": os.getloadavg()[0], "modes": {}}
    parser_keys = ("stepping_rtf", "e2e_rtf", "run_cpu_rtf", "e2e_cpu_rtf")
    for mode in args.modes:
        base_runs: list[dict[str, Any]] = []
        cur_runs: list[dict[str, Any]] = []
        for _ in range(args.repeat):
            if args.baseline is not None:
                base_runs.append(_baseline(args.baseline, mode, args.duration, args.config))
            cur_runs.append(measure(mode, args.duration, args.config))
        cur = _best(cur_runs)
        if args.baseline is not None:
            base = _best(base_runs)
            ratios = {k: cur[k] / base[k] for k in parser_keys if k in cur and k in base}
            result["modes"][mode] = {"baseline": base, "current": cur, "ratio_current_over_baseline": ratios}
        else:
            result["modes"][mode] = cur
    result["load_avg_1min_at_end"] = os.getloadavg()[0]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
