"""Test data read from the product's configuration files, never typed out in a test.

The session fixtures ``table_ii`` and ``effort_limits_nm`` (``conftest.py``) return these; a module
that needs the values at import time (in a ``parametrize`` list) calls the loaders directly. Both
are cached: the files are read once per session.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass


@dataclass(frozen=True)
class TableII:
    """Seed paper Table II: the initial and desired joint angles (rad), joint1 ... joint6."""

    initial_rad: tuple[float, ...]
    desired_rad: tuple[float, ...]


@functools.cache
def load_table_ii() -> TableII:
    """Table II as the main configuration states it (``share/gpc_bringup/config/paper.yaml``).

    The initial angles are the simulator's ``initial_positions`` (also the trajectory's
    ``start_positions``), the desired ones the trajectory publisher's ``goal_positions``.
    """
    from gpc_bringup.params_file import load_param_file, node_parameters
    from gpc_msgs_py.contract import SIM_NODE, TRAJECTORY_NODE
    from gpc_msgs_py.executables import share_file

    doc = load_param_file(share_file("gpc_bringup", "config/paper.yaml"))
    sim, traj = node_parameters(doc, SIM_NODE), node_parameters(doc, TRAJECTORY_NODE)
    initial = tuple(float(v) for v in sim["initial_positions"])
    start = tuple(float(v) for v in traj["start_positions"])
    if start != initial:
        raise AssertionError(f"paper.yaml: start_positions {start} differ from initial_positions {initial}")
    return TableII(initial, tuple(float(v) for v in traj["goal_positions"]))


@functools.cache
def load_effort_limits_nm() -> tuple[float, ...]:
    """The actuator torque limits (N m), joint1 ... joint6, of the default robot file (``puma560.yaml``)."""
    from puma_sim.robot import load_robot

    return tuple(float(v) for v in load_robot().tau_max_nm)
