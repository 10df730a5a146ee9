"""Benchmark ReferenceTrajectory.sample_positions (the GPC horizon sampler, called every 1 ms step); prints JSON."""
from __future__ import annotations

import json
import time

from gpc_msgs_py.trajectory import ReferenceTrajectory
from trajectory_publisher.profiles import PlanRequest, TrajectoryPlanner, load_joint_limits


def _per_call_us(tr: ReferenceTrajectory, t0_ns: int, count: int, calls: int = 20000) -> float:
    start = time.perf_counter()
    for i in range(calls):
        tr.sample_positions(1, t0_ns + i * 50_000, 1_000_000, count)
    return (time.perf_counter() - start) / calls * 1e6


def main() -> None:
    limits = load_joint_limits()
    planner = TrajectoryPlanner(limits.joint_names, limits)
    cases = {
        "quintic_moving": (planner.plan(PlanRequest("quintic", move_time_s=2.0)), 0),
        "quintic_hold": (planner.plan(PlanRequest("quintic", move_time_s=2.0)), 5_000_000_000),
        "trapezoid_across_knots": (planner.plan(PlanRequest("trapezoid", move_time_s=2.0, max_velocity=1.0,
                                                            max_acceleration=2.0)), 1_500_000_000),
        "sinusoid_dense_knots": (planner.plan(PlanRequest("sinusoid", move_time_s=10.0, sinusoid_frequency_hz=2.0)), 3_000_000_000),
    }
    out = {f"{name}_count{count}_us": round(_per_call_us(tr, t0, count), 2)
           for name, (tr, t0) in cases.items() for count in (10, 100)}
    print(json.dumps({"bench": "trajectory_sample_positions", **out}))


if __name__ == "__main__":
    main()
