"""Benchmark sweeps: throughput of 2 local workers against 1, then a 100-point grid with its maps; prints JSON.

Scaling: the same 8-point grid (both modes x 4 payloads, 2 s simulated each, a 1 s move) with
``--workers 1`` (in process) and ``--workers 2`` (local process pool, its start-up included);
throughput = points / wall time. The rows of both runs must be the same, bit for bit (checked).
The 100-point grid (2 modes x 5 payloads x 10 values of lambda over four decades) runs on
``--workers 2`` and writes ``OUT/grid100/figures/`` and ``OUT/grid100/sweep.md``.

The load average is printed: on a shared machine the ratio says as much about the other tenants
as about the pool. Run it as ``nice -n 15 python bench/bench_sweep.py [--out DIR]``.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from gpc_bringup.sweep import NON_DETERMINISTIC_COLUMNS, read_rows, run_sweep

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "src" / "gpc_bringup" / "config" / "paper.yaml"

SCALING_GRID = """\
grid:
  mode: [nr, rls]
  puma_sim:payload_mass: [0.0, 3.0, 6.0, 10.0]
  puma_sim:duration: [{duration}]
  trajectory_publisher:move_time: [1.0]
"""
GRID_100 = """\
grid:
  mode: [nr, rls]
  puma_sim:payload_mass: [0.0, 2.5, 5.0, 7.5, 10.0]
  /gpc/*:lambda: [1.0e-10, 2.8e-10, 7.7e-10, 2.2e-9, 6.0e-9, 1.7e-8, 4.6e-8, 1.3e-7, 3.6e-7, 1.0e-6]
  puma_sim:duration: [{duration}]
  trajectory_publisher:move_time: [1.0]
maps:
  - [puma_sim:payload_mass, /gpc/*:lambda]
"""


def _timed(grid: Path, out: Path, workers: int, figures: bool) -> tuple[float, list[dict[str, str]]]:
    t0 = time.perf_counter()
    result = run_sweep([PAPER], grid, out, workers=workers, figures=figures, progress=False)
    wall = time.perf_counter() - t0
    if result.failed:
        raise SystemExit(f"bench_sweep: {result.failed} points failed in {out}")
    return wall, read_rows(result.csv_path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("out/bench_sweep"))
    p.add_argument("--duration", type=float, default=2.0, help="simulated s per point (default 2)")
    p.add_argument("--skip-100", action="store_true", help="only the scaling measurement")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    scaling = args.out / "scaling.yaml"
    scaling.write_text(SCALING_GRID.format(duration=args.duration))
    load_before = os.getloadavg()
    wall1, rows1 = _timed(scaling, args.out / "workers1", 1, False)
    wall2, rows2 = _timed(scaling, args.out / "workers2", 2, False)
    same = [{k: v for k, v in r.items() if k not in NON_DETERMINISTIC_COLUMNS} for r in rows1] == \
           [{k: v for k, v in r.items() if k not in NON_DETERMINISTIC_COLUMNS} for r in rows2]
    n = len(rows1)
    report: dict[str, object] = {
        "bench": "sweep", "cores": len(os.sched_getaffinity(0)), "points": n, "sim_s_per_point": args.duration,
        "workers1_points_per_s": round(n / wall1, 3), "workers2_points_per_s": round(n / wall2, 3),
        "speedup_2_vs_1": round(wall1 / wall2, 3),
        "point_wall_s_mean_workers1": round(sum(float(r["wall_s"]) for r in rows1) / n, 3),
        "point_wall_s_mean_workers2": round(sum(float(r["wall_s"]) for r in rows2) / n, 3),
        "rows_bit_identical": same, "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after_scaling": [round(x, 2) for x in os.getloadavg()],
    }
    if not args.skip_100:
        grid = args.out / "grid100.yaml"
        grid.write_text(GRID_100.format(duration=args.duration))
        wall, rows = _timed(grid, args.out / "grid100", 2, True)
        report.update(grid100_points=len(rows), grid100_wall_s=round(wall, 1),
                      grid100_points_per_s=round(len(rows) / wall, 3),
                      grid100_invalid=sum(1 for r in rows if r["valid"] == "0"),
                      grid100_figures=str(args.out / "grid100" / "figures"),
                      loadavg_after_grid100=[round(x, 2) for x in os.getloadavg()])
    print(json.dumps(report))


if __name__ == "__main__":
    main()
