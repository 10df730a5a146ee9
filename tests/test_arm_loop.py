"""The fused six-joint step (:class:`gpc_controller.arm_loop.ArmLoop`) against the per-joint reference.

Two arm loops over identical controllers, one fused and one stepping every joint with
``JointLoop.step``, answer the same states: the simulator's, driven by the reference's commands, with
every state a controller treats specially injected on the way (a repeated stamp, missed states, a
position jump, an applied torque other than the command for more than ``MAX_OVERRIDDEN_STEPS``
states, a NaN effort, a reconfiguration, a new trajectory, an announced reset). Commands, status rows
(but for the solve time, the kernel's own in the fused path) and the loops' counters must be bitwise
equal, in both modes; the whole offline experiment too. ``NUMBA_DISABLE_JIT=1`` runs the same tests on
the kernels as Python (shorter runs).
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from gpc_bringup.offline import build_reference, build_simulator, load_experiment, run_offline
from gpc_controller.arm_loop import STATUS_COLUMNS, ArmLoop
from gpc_controller.errors import GPCError
from gpc_controller.joint_loop import MAX_OVERRIDDEN_STEPS
from gpc_controller.parameters import joint_loop_from_parameters
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.executables import share_file

INTERPRETED = os.environ.get("NUMBA_DISABLE_JIT") == "1"
PAPER = share_file("gpc_bringup", "config/paper.yaml")
NOISY = share_file("gpc_bringup", "config/noisy.yaml")  # a scenario on top of the paper file
SOLVE_TIME = STATUS_COLUMNS.index("solve_time_us")
COMPARED = [k for k in range(len(STATUS_COLUMNS)) if k != SOLVE_TIME]
STEPS = 300 if INTERPRETED else 6000
# state index -> what is done to it (the RLS mode's estimate is still from about 4.5 s: the quiet model)
REPEAT_K, GAP_K, JUMP_K, OVERRIDE_K, NAN_EFFORT_K, RECONFIGURE_K, TRAJECTORY_K, RESET_K = (
    (40, 60, 80, 100, 130, 150, 170, 200) if INTERPRETED else (400, 800, 1200, 1600, 2000, 2400, 3000, 5200))
GAP_STATES = 15
OVERRIDE_STATES = MAX_OVERRIDDEN_STEPS + 5


def _arm(mode: str, fused: bool, config=PAPER) -> tuple[ArmLoop, object, object]:
    params = load_experiment(config)
    sim = build_simulator(params.sim)
    reference = build_reference(params.trajectory)
    loops = []
    for j in JOINT_NAMES:
        loop = joint_loop_from_parameters({"joint": j, **params.controllers[j]}, mode=mode)
        loop.set_reference(reference, reference.joint_index(j))
        loops.append(loop)
    return ArmLoop(loops, fused=fused), sim, reference


def _counters(arm: ArmLoop) -> list[tuple]:
    out = []
    for loop in arm.loops:
        est = loop.gpc.estimator
        out.append((loop.steps, loop.repeats, loop.resets, loop.overridden, loop.catch_ups, loop.fallbacks,
                    loop.last_stamp_ns, loop.last_u_nm, est.updates, est.skipped, loop.gpc.U.tolist()))
    return out


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_fused_steps_equal_the_per_joint_steps_through_every_special_state(mode: str) -> None:
    fused, sim, reference = _arm(mode, True)
    plain, _sim, _ref = _arm(mode, False)
    n = len(JOINT_NAMES)
    status_f, status_p = np.zeros((n, len(STATUS_COLUMNS))), np.zeros((n, len(STATUS_COLUMNS)))
    last_stamp = sim.t_ns
    cmd = np.zeros(n)
    for k in range(STEPS):
        if GAP_K <= k < GAP_K + GAP_STATES:
            sim.step(cmd)
            continue
        stamp = last_stamp if k == REPEAT_K else sim.t_ns
        q, qd = sim.measured()
        q, qd, effort = q.copy(), qd.copy(), sim.last_tau_applied_nm.copy()
        if k == JUMP_K:
            q[2] += 0.05
        if OVERRIDE_K <= k < OVERRIDE_K + OVERRIDE_STATES:
            effort[1] += 0.25
        if k == NAN_EFFORT_K:
            effort[:] = np.nan
        if k == RECONFIGURE_K:
            for arm in (fused, plain):
                loop = arm.loops[3]
                loop.reconfigure(dataclasses.replace(loop.config, Nu=loop.config.Nu + 1))
        if k == TRAJECTORY_K:
            for arm in (fused, plain):
                arm.loops[4].set_reference(reference, reference.joint_index(JOINT_NAMES[4]))
        if k == RESET_K:
            for arm in (fused, plain):
                arm.announce_reset(estimator=False)
        u_f = fused.step(stamp, q, qd, effort, status_f)
        u_p = plain.step(stamp, q, qd, effort, status_p)
        np.testing.assert_array_equal(u_f, u_p, err_msg=f"commands at state {k}")
        np.testing.assert_array_equal(status_f[:, COMPARED], status_p[:, COMPARED], err_msg=f"status at state {k}")
        last_stamp = stamp
        cmd = u_p
        if k != REPEAT_K:
            sim.step(cmd)
    assert plain.fused_steps == 0
    # the special states and the catch-ups they start are answered per joint, the rest fused
    assert fused.fused_steps > 0.8 * n * STEPS, fused.fused_steps
    assert _counters(fused) == _counters(plain)
    resets = [loop.resets for loop in plain.loops]
    assert all(r >= 2 for r in resets), resets  # the gap, the announced reset (and joint 3's jump)
    assert plain.loops[1].overridden >= OVERRIDE_STATES


@pytest.mark.parametrize("config", [[PAPER], [PAPER, NOISY]], ids=["paper", "noisy"])
@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_fused_offline_run_is_the_per_joint_run(mode: str, config) -> None:
    duration = 0.3 if INTERPRETED else 10.0
    kwargs = dict(duration_s=duration, reset_at_step=int(duration * 600))
    fused = run_offline(config, mode, fused=True, **kwargs)
    plain = run_offline(config, mode, fused=False, **kwargs)
    np.testing.assert_array_equal(fused.q_rad, plain.q_rad)
    np.testing.assert_array_equal(fused.tau_nm, plain.tau_nm)
    for j in JOINT_NAMES:
        for name in STATUS_COLUMNS:
            if name != "solve_time_us":
                np.testing.assert_array_equal(fused.status[j][name], plain.status[j][name], err_msg=f"{j} {name}")
        assert np.all(fused.status[j]["solve_time_us"] > 0.0)


def test_a_loop_that_cannot_be_fused_steps_per_joint() -> None:
    params = load_experiment(PAPER)
    reference = build_reference(params.trajectory)
    sim = build_simulator(params.sim)
    loops = []
    for j in JOINT_NAMES:
        loop = joint_loop_from_parameters({"joint": j, **params.controllers[j], "adapt": True}, mode="nr")
        loop.set_reference(reference, reference.joint_index(j))
        loops.append(loop)
    arm = ArmLoop(loops)
    status = np.zeros((len(loops), len(STATUS_COLUMNS)))
    for _ in range(50):
        q, qd = sim.measured()
        sim.step(arm.step(sim.t_ns, q, qd, sim.last_tau_applied_nm, status))
    assert arm.fused_steps == 0
    assert all(loop.steps == 50 for loop in arm.loops)


@pytest.mark.parametrize("y, effort, status, match", [
    (np.zeros(5), np.zeros(6), np.zeros((6, 9)), r"y \(5,\).*must be \(6,\) each"),
    (np.zeros(6), np.zeros(7), np.zeros((6, 9)), r"effort \(7,\)"),
    (np.zeros(6), np.zeros(6), np.zeros((6, 8)), r"status \(6, 8\).*status \(6, 9\) for 6 joints"),
])
def test_an_arm_state_of_the_wrong_shape_is_refused(y, effort, status, match) -> None:
    arm, sim, _reference = _arm("nr", True)
    q, qd = sim.measured()
    ok = np.zeros((6, 9))
    for _ in range(3):  # the joints are fused from the second state on
        sim.step(arm.step(sim.t_ns, q, qd, sim.last_tau_applied_nm, ok))
        q, qd = sim.measured()
    with pytest.raises(GPCError, match=match):
        arm.step(sim.t_ns, y, np.zeros(6), effort, status)
    assert arm.loops[0].steps == 3  # nothing was stepped


@pytest.mark.skipif(INTERPRETED, reason="already the interpreted run")
def test_fused_path_passes_as_plain_python() -> None:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    run = subprocess.run([sys.executable, "-m", "pytest", __file__, "-q", "-x", "-p", "no:cacheprovider",
                          "-k", "not plain_python"], env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
