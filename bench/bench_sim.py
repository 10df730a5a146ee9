"""Benchmark of the simulator core (no ROS): cost of one step and real-time factor of the paper's run.

Prints one JSON object, for each implementation of the step (``compiled``: the numba kernel,
``reference``: Pinocchio and numpy; :class:`ArmSimulator`'s ``compiled`` flag):
- ``step_us`` per integrator: median (p90, p99) wall time of one step through the safety layer,
  :meth:`SafetyLayer.step` -> :meth:`ArmSimulator.step` (5 kg payload, armature on, friction off
  unless stated), over ``--steps`` steps;
- ``paper_run``: the seed paper's 10 s run (10,000 steps of 1 ms) driven by the gravity torque at the
  initial pose, its wall time and real-time factor (simulated time / wall time), per integrator;
- ``speedup``: reference / compiled of the medians and of the paper run's wall time.

Usage: ``python bench/bench_sim.py [--steps 20000]``
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from gpc_msgs_py.contract import TABLE_II_INITIAL_RAD

from puma_sim.dynamics import INTEGRATORS, ArmDynamics, ArmSimulator
from puma_sim.robot import load_robot
from puma_sim.safety import SafetyLayer

Q_INITIAL = np.array(TABLE_II_INITIAL_RAD)


def step_cost_us(dyn: ArmDynamics, integrator: str, steps: int, compiled: bool) -> dict[str, float]:
    sim = ArmSimulator(dyn, dt_s=1e-3, q0_rad=Q_INITIAL, integrator=integrator, compiled=compiled)
    safety = SafetyLayer(sim)
    tau = dyn.gravity_torque(Q_INITIAL)
    clock = time.perf_counter_ns
    samples = np.empty(steps)
    for k in range(steps):
        if k % 10_000 == 0:
            sim.reset()
        t0 = clock()
        safety.step(sim, tau)
        samples[k] = clock() - t0
    samples *= 1e-3
    return {"median": float(np.median(samples)), "p90": float(np.percentile(samples, 90)), "p99": float(np.percentile(samples, 99))}


def paper_run(dyn: ArmDynamics, integrator: str, compiled: bool) -> dict[str, float]:
    sim = ArmSimulator(dyn, dt_s=1e-3, q0_rad=Q_INITIAL, integrator=integrator, compiled=compiled)
    safety = SafetyLayer(sim)
    tau = dyn.gravity_torque(Q_INITIAL)
    t0 = time.perf_counter()
    for _ in range(10_000):
        safety.step(sim, tau)
    wall = time.perf_counter() - t0
    return {"steps": 10_000, "sim_time_s": sim.t_ns * 1e-9, "wall_s": wall, "real_time_factor": sim.t_ns * 1e-9 / wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    args = parser.parse_args()
    robot = load_robot(payload_mass_kg=5.0)
    dyn = ArmDynamics(robot, armature=True, friction=False)
    dyn_f = ArmDynamics(robot, armature=True, friction=True)
    result: dict = {
        "benchmark": "puma_sim core step",
        "python": platform.python_version(),
        "payload_kg": 5.0, "armature": True, "dt_s": 1e-3,
    }
    for name, compiled in (("compiled", True), ("reference", False)):
        result[name] = {
            "step_us": {integ: step_cost_us(dyn, integ, args.steps, compiled) for integ in INTEGRATORS},
            "step_us_friction_on": {"semi_implicit_euler": step_cost_us(dyn_f, "semi_implicit_euler", args.steps, compiled)},
            "paper_run": {integ: paper_run(dyn, integ, compiled) for integ in INTEGRATORS},
        }
    fast, ref = result["compiled"], result["reference"]
    result["speedup"] = {
        "step_median": {integ: ref["step_us"][integ]["median"] / fast["step_us"][integ]["median"] for integ in INTEGRATORS},
        "step_median_friction_on": (ref["step_us_friction_on"]["semi_implicit_euler"]["median"]
                                    / fast["step_us_friction_on"]["semi_implicit_euler"]["median"]),
        "paper_run_wall": {integ: ref["paper_run"][integ]["wall_s"] / fast["paper_run"][integ]["wall_s"] for integ in INTEGRATORS},
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
