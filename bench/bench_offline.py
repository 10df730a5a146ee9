"""Real-time factor of the offline engine, stepping and end to end, per controller mode (no ROS).

Prints one JSON object; per mode, over ``--duration`` simulated seconds (default 60):

- ``stepping_rtf``: simulated time over the wall time of the engine's loop (``RunData.wall_time_s``),
  measured in this process after a 0.1 s warm-up run (imports done, compiled kernels loaded);
- ``e2e_rtf``: simulated time over the wall time of the whole command
  ``gpc_experiment --offline --mode MODE --duration D --no-report --out TMP`` run as a subprocess
  (interpreter start-up, imports, numba cache load, parameter files, the run and its verdict).

``--baseline SRC`` also measures another source tree (``SRC/src/<package>`` first on ``PYTHONPATH``,
e.g. ``git archive main src | tar -x -C /tmp/base``) in child processes, mode by mode next to this
tree, and adds the ratios current / baseline. :func:`measure` is the function other benchmarks import.

Usage: ``python bench/bench_offline.py [--duration 60] [--modes nr rls] [--baseline SRC]``
"""
from __future__ import annotations

import argparse
import json
import os
import platform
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
    """Stepping RTF of :func:`gpc_bringup.offline.run_offline` in this process (after a warm-up run)."""
    from gpc_bringup.offline import run_offline

    cfg = _config(config)
    run_offline(cfg, mode, duration_s=0.1)
    run = run_offline(cfg, mode, duration_s=duration_s)
    sim_s = float(run.t_s[-1] - run.t_s[0])
    wall = float(run.wall_time_s)  # type: ignore[attr-defined]
    steps = run.t_s.size - 1
    return {"sim_time_s": sim_s, "stepping_wall_s": wall, "stepping_rtf": sim_s / wall,
            "stepping_us_per_step": wall / steps * 1e6}


def end_to_end(mode: str, duration_s: float, config: str | Path | None = None,
               env: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Wall time and RTF of the whole ``gpc_experiment --offline`` command, start-up included."""
    from gpc_msgs_py.executables import resolve_executable

    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    with tempfile.TemporaryDirectory(prefix="bench_offline_") as tmp:
        args = [str(exe), "--offline", "--mode", mode, "--duration", str(duration_s), "--no-report", "--allow-short",
                "--config", str(_config(config)), "--out", str(Path(tmp) / "out")]
        t0 = time.monotonic()
        proc = subprocess.run(args, capture_output=True, text=True, env=None if env is None else dict(env))
        wall = time.monotonic() - t0
    if proc.returncode != 0:
        return {"e2e_error": f"exit {proc.returncode}", "e2e_stderr_tail": proc.stderr[-2000:]}
    return {"e2e_wall_s": wall, "e2e_rtf": duration_s / wall}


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--modes", nargs="+", choices=("nr", "rls"), default=["nr", "rls"])
    parser.add_argument("--config", default=None, help="parameter file (default: config/paper.yaml)")
    parser.add_argument("--baseline", type=Path, default=None, metavar="SRC",
                        help="also measure this source tree (SRC/src/<package>) and print the ratios")
    args = parser.parse_args()
    result: dict[str, Any] = {"benchmark": "offline engine RTF", "python": platform.python_version(),
                              "cpus": os.cpu_count(), "load_avg_1min_at_start": os.getloadavg()[0], "modes": {}}
    for mode in args.modes:
        if args.baseline is not None:
            base = _baseline(args.baseline, mode, args.duration, args.config)
            cur = measure(mode, args.duration, args.config)
            ratios = {k: cur[k] / base[k] for k in ("stepping_rtf", "e2e_rtf") if k in cur and k in base}
            result["modes"][mode] = {"baseline": base, "current": cur, "ratio_current_over_baseline": ratios}
        else:
            result["modes"][mode] = measure(mode, args.duration, args.config)
    result["load_avg_1min_at_end"] = os.getloadavg()[0]
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
