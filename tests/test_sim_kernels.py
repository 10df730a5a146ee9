"""The compiled simulator step (:mod:`puma_sim.kernels`) against the reference (Pinocchio + numpy).

Random states, torques (some beyond tau_max), both integrators, friction on and off, the PUMA 560 of
the DH table and the UR5 of its URDF; then a 10 s closed loop through the safety layer. The same
tests run with ``NUMBA_DISABLE_JIT=1`` (the kernels as plain Python), in a subprocess.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from gpc_msgs_py.contract import TABLE_II_INITIAL_RAD
import pinocchio as pin
import pytest
from numba import config as numba_config
from numpy.testing import assert_allclose, assert_array_equal

from gpc_msgs_py.executables import share_file
from puma_sim import kernels
from puma_sim.dynamics import ArmDynamics, ArmSimulator
from puma_sim.robot import RobotDescription, load_robot
from puma_sim.safety import SafetyLayer
from puma_sim.setup_from_parameters import simulator_from_parameters
from puma_sim.urdf import read_urdf, robot_from_urdf

Q_INITIAL = np.array(TABLE_II_INITIAL_RAD)
JIT = not numba_config.DISABLE_JIT
RTOL = 1e-12


def _ur5() -> RobotDescription:
    urdf = share_file("puma_sim", "urdf/ur5.urdf")
    return robot_from_urdf(read_urdf(urdf), payload_mass_kg=2.0)


@pytest.fixture(scope="module", params=["puma560", "ur5_urdf"])
def robot(request: pytest.FixtureRequest) -> RobotDescription:
    return load_robot(payload_mass_kg=5.0) if request.param == "puma560" else _ur5()


def _random_state(robot: RobotDescription, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(np.maximum(robot.q_min_rad, -math.pi), np.minimum(robot.q_max_rad, math.pi))
    qd = rng.uniform(-1.0, 1.0, robot.nq) * robot.qd_max_rad_s
    return q, qd


def _pair(robot: RobotDescription, q0: np.ndarray, qd0: np.ndarray, **options) -> tuple[ArmSimulator, ArmSimulator]:
    friction = options.pop("friction", False)
    dyn = ArmDynamics(robot, armature=True, friction=friction)
    return (ArmSimulator(dyn, q0_rad=q0, qd0_rad=qd0, compiled=True, **options),
            ArmSimulator(dyn, q0_rad=q0, qd0_rad=qd0, compiled=False, **options))


def _packed(robot: RobotDescription, dyn: ArmDynamics) -> np.ndarray:
    return kernels.pack_model(
        dyn.model, tau_max=robot.tau_max_nm, qd_max=robot.qd_max_rad_s, q_min=robot.q_min_rad, q_max=robot.q_max_rad,
        viscous=robot.viscous_nm_s_rad, coulomb_pos=robot.coulomb_pos_nm, coulomb_neg=robot.coulomb_neg_nm,
        inv_eps=100.0, friction=False, dt_s=1e-3, rk4=False)


@pytest.mark.parametrize("armature", [True, False])
def test_aba_matches_pinocchio(robot: RobotDescription, armature: bool) -> None:
    dyn = ArmDynamics(robot, armature=armature)
    packed = _packed(robot, dyn)
    rng = np.random.default_rng(7)
    qdd = np.empty(robot.nq)
    for _ in range(40):
        q, qd = _random_state(robot, rng)
        tau = rng.uniform(-1.0, 1.0, robot.nq) * robot.tau_max_nm
        expected = pin.aba(dyn.model, dyn.data, q, qd, tau)
        kernels.aba(packed, q, qd, tau, qdd)
        assert_allclose(qdd, expected, rtol=RTOL, atol=RTOL * float(np.max(np.abs(expected))))


@pytest.mark.parametrize("payload", [5.0, 0.0])
@pytest.mark.parametrize("armature", [True, False])
def test_chain_from_dh_is_the_pinocchio_model(payload: float, armature: bool) -> None:
    robot = load_robot(payload_mass_kg=payload)
    by_dh = kernels.chain_from_dh(robot, armature=armature)
    by_pin = kernels.chain_from_pinocchio(ArmDynamics(robot, armature=armature).model)
    for field in ("rotation", "position", "axis", "parent", "armature", "gravity"):
        assert_array_equal(getattr(by_dh, field), getattr(by_pin, field), err_msg=field)
    assert_allclose(by_dh.inertia, by_pin.inertia, rtol=0, atol=RTOL * float(np.max(np.abs(by_pin.inertia))))


def test_rnea_mass_matrix_and_gravity_match_pinocchio(robot: RobotDescription) -> None:
    dyn = ArmDynamics(robot, armature=True)
    sim = ArmSimulator(dyn, q0_rad=np.clip(np.zeros(robot.nq), robot.q_min_rad, robot.q_max_rad), compiled=True)
    ref = ArmSimulator(dyn, q0_rad=np.clip(np.zeros(robot.nq), robot.q_min_rad, robot.q_max_rad), compiled=False)
    rng = np.random.default_rng(5)
    tau = np.empty(robot.nq)
    for _ in range(20):
        q, qd = _random_state(robot, rng)
        qdd = rng.uniform(-5.0, 5.0, robot.nq)
        kernels.rnea(_packed(robot, dyn), q, qd, qdd, tau)
        expected = pin.rnea(dyn.model, dyn.data, q, qd, qdd)
        assert_allclose(tau, expected, rtol=RTOL, atol=RTOL * float(np.max(np.abs(expected))))
        m, m_ref = sim.mass_matrix(q), ref.mass_matrix(q)
        assert_array_equal(m, m.T)
        assert_allclose(m, m_ref, rtol=RTOL, atol=RTOL * float(np.max(np.abs(m_ref))))
        g, g_ref = sim.gravity_torque(q), ref.gravity_torque(q)
        assert_allclose(g, g_ref, rtol=RTOL, atol=RTOL * float(np.max(np.abs(g_ref))))


def test_a_compiled_dh_simulator_runs_without_pinocchio() -> None:
    code = ("import sys, numpy as np\n"
            "from puma_sim.setup_from_parameters import simulator_from_parameters\n"
            "from puma_sim.safety import SafetyLayer\n"
            "sim = simulator_from_parameters({})\n"
            "safety = SafetyLayer(sim)\n"
            "safety.brake.apply(sim, np.zeros(6), range(6), sim.q_rad)\n"
            "safety.step(sim, sim.gravity_torque(sim.q_rad))\n"
            "assert sim.compiled and 'pinocchio' not in sys.modules, sorted(m for m in sys.modules if 'pin' in m)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_aba_matches_pinocchio_on_a_random_branched_tree() -> None:
    """Joints about x, y, z and an unaligned axis, random placements, inertias and armature, two branches."""
    rng = np.random.default_rng(3)
    pin.seed(3)
    model = pin.Model()
    kinds = [pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRZ(),
             pin.JointModelRevoluteUnaligned(*(rng.normal(size=3) / 2.0))]
    parents = [0, 1, 2, 2, 4, 1, 6]
    for i, parent in enumerate(parents):
        axis = kinds[i % len(kinds)]
        jid = model.addJoint(parent, axis, pin.SE3.Random(), f"j{i}")
        model.appendBodyToJoint(jid, pin.Inertia.Random(), pin.SE3.Identity())
    model.armature = rng.uniform(0.0, 2.0, model.nv)
    model.gravity = pin.Motion(np.array([0.3, -0.2, -9.81, 0.0, 0.0, 0.0]))
    data = model.createData()
    nq = model.nq
    packed = kernels.pack_model(model, tau_max=np.ones(nq), qd_max=np.ones(nq), q_min=-np.ones(nq), q_max=np.ones(nq),
                                viscous=np.zeros(nq), coulomb_pos=np.zeros(nq), coulomb_neg=np.zeros(nq), inv_eps=1.0,
                                friction=False, dt_s=1e-3, rk4=False)
    qdd = np.empty(nq)
    for _ in range(20):
        q, qd, tau = rng.uniform(-3.0, 3.0, nq), rng.uniform(-2.0, 2.0, nq), rng.uniform(-5.0, 5.0, nq)
        expected = pin.aba(model, data, q, qd, tau)
        kernels.aba(packed, q, qd, tau, qdd)
        assert_allclose(qdd, expected, rtol=RTOL, atol=RTOL * float(np.max(np.abs(expected))))


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
@pytest.mark.parametrize("friction", [False, True])
def test_compiled_step_matches_reference(robot: RobotDescription, integrator: str, friction: bool) -> None:
    rng = np.random.default_rng(11)
    for trial in range(12):
        q0, qd0 = _random_state(robot, rng)
        if trial % 4 == 1:
            qd0[trial % robot.nq] = 1.5 * robot.qd_max_rad_s[trial % robot.nq]   # beyond qd_max
        if trial % 4 == 2:
            j = trial % robot.nq
            q0[j], qd0[j] = robot.q_max_rad[j] - 1e-6, 0.5                      # leaves the position range
        fast, ref = _pair(robot, q0, qd0, integrator=integrator, friction=friction)
        assert fast.compiled and not ref.compiled
        for _ in range(3):
            cmd = rng.uniform(-1.5, 1.5, robot.nq) * robot.tau_max_nm          # some beyond tau_max
            a, b = fast.step(cmd), ref.step(cmd)
            assert_array_equal(a, b)
            assert_array_equal(fast.last_tau_applied_nm, b)
            assert_allclose(fast.q_rad, ref.q_rad, rtol=RTOL, atol=RTOL)
            assert_allclose(fast.qd_rad, ref.qd_rad, rtol=RTOL, atol=RTOL)
            assert (fast.saturated_last_step, fast.beyond_limits, fast.t_ns) == (ref.saturated_last_step, ref.beyond_limits, ref.t_ns)
            assert_array_equal(fast.last_saturated_command_nm, ref.last_saturated_command_nm)
        assert_array_equal(fast.saturation_counts, ref.saturation_counts)
        assert_array_equal(fast.velocity_limit_counts, ref.velocity_limit_counts)
        assert fast.saturation_counts.dtype == ref.saturation_counts.dtype == np.int64
        if trial % 4 in (1, 2):
            assert fast.beyond_limits


@pytest.mark.parametrize("compiled", [True, False])
def test_nan_command_is_refused_and_the_state_kept(compiled: bool) -> None:
    sim = ArmSimulator(ArmDynamics(load_robot()), q0_rad=Q_INITIAL, compiled=compiled)
    with pytest.raises(ValueError, match="contains NaN"):
        sim.step([0.0, math.nan, 0.0, 0.0, 0.0, 0.0])
    assert_array_equal(sim.q_rad, Q_INITIAL)
    assert sim.step_index == 0 and not sim.saturation_counts.any()
    applied = sim.step([math.inf, 0.0, 0.0, 0.0, 0.0, -math.inf])
    assert_array_equal(applied[[0, 5]], [97.6, -21.3])
    assert_array_equal(sim.saturation_counts, [1, 0, 0, 0, 0, 1])


def test_compiled_step_refuses_a_command_of_the_wrong_length() -> None:
    sim = ArmSimulator(ArmDynamics(load_robot()), q0_rad=Q_INITIAL, compiled=True)
    with pytest.raises(ValueError, match=r"tau_cmd_nm has shape \(5,\), expected \(6,\)"):
        sim.step(np.zeros(5))


def test_compiled_step_takes_any_sequence_of_numbers() -> None:
    fast, ref = (ArmSimulator(ArmDynamics(load_robot()), q0_rad=Q_INITIAL, compiled=c) for c in (True, False))
    strided = np.arange(12.0)[::2] * 10.0
    for cmd in (strided, [1, 2, 3, 4, 5, 6], np.arange(6, dtype=np.int64), tuple(strided)):
        assert_array_equal(fast.step(cmd), ref.step(cmd))
        assert_allclose(fast.qd_rad, ref.qd_rad, rtol=RTOL, atol=RTOL)


def test_reset_restores_the_compiled_state() -> None:
    sim = ArmSimulator(ArmDynamics(load_robot()), q0_rad=Q_INITIAL, compiled=True)
    for _ in range(50):
        sim.step(np.zeros(6))
    assert not np.array_equal(sim.q_rad, Q_INITIAL)
    sim.reset()
    assert_array_equal(sim.q_rad, Q_INITIAL)
    assert_array_equal(sim.qd_rad, np.zeros(6))
    assert sim.step_index == 50


def test_closed_run_matches_reference() -> None:
    """A PD-plus-gravity loop along a moving target, 10 s of 1 ms steps, through the safety layer."""
    robot = load_robot(payload_mass_kg=5.0)
    dyn = ArmDynamics(robot, armature=True)
    fast, ref = (ArmSimulator(dyn, q0_rad=Q_INITIAL, compiled=c) for c in (True, False))
    guards = SafetyLayer(fast), SafetyLayer(ref)
    kp, kd = 400.0 * np.ones(6), 40.0 * np.ones(6)
    steps = 10_000 if JIT else 200
    worst = 0.0
    for k in range(steps):
        target = Q_INITIAL + 0.2 * math.sin(2.0 * math.pi * 0.25 * k * 1e-3)
        for sim, guard in zip((fast, ref), guards):
            q, qd = sim.measured()
            tau = dyn.gravity_torque(q) + kp * (target - q) - kd * qd
            guard.step(sim, tau)
        worst = max(worst, float(np.max(np.abs(fast.q_rad - ref.q_rad))))
    print(f"MEASURED compiled - reference over {steps} steps: max |dq| = {worst:.3g} rad")
    assert worst <= 1e-12
    assert_allclose(fast.qd_rad, ref.qd_rad, rtol=0, atol=1e-10)
    assert guards[0].trip is None and guards[1].trip is None
    assert_array_equal(fast.saturation_counts, ref.saturation_counts)


def test_unsupported_joint_is_refused() -> None:
    model = pin.Model()
    model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide")
    with pytest.raises(kernels.UnsupportedModelError, match="'slide' is a JointModelPX"):
        kernels.pack_model(model, tau_max=np.ones(1), qd_max=np.ones(1), q_min=-np.ones(1), q_max=np.ones(1),
                           viscous=np.zeros(1), coulomb_pos=np.zeros(1), coulomb_neg=np.zeros(1), inv_eps=1.0,
                           friction=False, dt_s=1e-3, rk4=False)


def test_simulator_from_parameters_chooses_the_step() -> None:
    assert simulator_from_parameters({}).compiled
    assert not simulator_from_parameters({}, compiled=False).compiled


@pytest.mark.skipif(not JIT, reason="already running without the JIT")
def test_same_tests_pass_with_numba_disable_jit() -> None:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-m", "pytest", str(Path(__file__)), "-q", "-p", "no:cacheprovider",
                           "-k", "not numba_disable_jit"], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert " passed" in proc.stdout and " failed" not in proc.stdout
