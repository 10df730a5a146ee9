"""PUMA 560 simulator core (no ROS): robot file, Pinocchio model, dynamics, integrators, sensor model.

Each test checks against an independent oracle: hand-written DH products, finite differences,
closed-form planar-arm dynamics, energy conservation, or the physics of holding still.
"""
from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np

from gpc_msgs_py.contract import TABLE_II_DESIRED_RAD, TABLE_II_INITIAL_RAD
import pytest
import yaml

from puma_sim.dynamics import ArmDynamics, ArmSimulator
from puma_sim.measurement import MeasurementModel
from puma_sim.robot import (
    DHRow, LinkInertial, RobotDescription, RobotModelError, build_pinocchio_model, default_robot_file, load_robot,
    parse_robot,
)

Q_INITIAL = np.array(TABLE_II_INITIAL_RAD)
Q_DESIRED = np.array(TABLE_II_DESIRED_RAD)


@pytest.fixture(scope="module")
def robot() -> RobotDescription:
    return load_robot()


@pytest.fixture(scope="module")
def raw_yaml() -> dict:
    return yaml.safe_load(default_robot_file().read_text())


def random_q(robot: RobotDescription, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(np.maximum(robot.q_min_rad, -math.pi), np.minimum(robot.q_max_rad, math.pi))


def test_robot_file_values(robot: RobotDescription) -> None:
    assert robot.joint_names == ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
    assert robot.payload_mass_kg == 5.0 and robot.gravity_m_s2 == pytest.approx(9.8062)
    np.testing.assert_allclose([r.a_m for r in robot.dh], [0, 0.4318, -0.0203, 0, 0, 0])
    np.testing.assert_allclose([r.d_m for r in robot.dh], [0, 0.1491, 0, 0.4331, 0, 0.056])
    np.testing.assert_allclose(robot.tau_max_nm, [97.6, 186.4, 89.4, 24.2, 20.1, 21.3])
    assert load_robot(payload_mass_kg=0.0).payload_mass_kg == 0.0


def test_limits_contain_table_ii(robot: RobotDescription) -> None:
    for q in (Q_INITIAL, Q_DESIRED):
        assert np.all(robot.q_min_rad < q) and np.all(q < robot.q_max_rad)


def test_mass_matrix_symmetric_positive_definite(robot: RobotDescription) -> None:
    rng = np.random.default_rng(1)
    for armature in (True, False):
        dyn = ArmDynamics(robot, armature=armature)
        for _ in range(50):
            m = dyn.mass_matrix(random_q(robot, rng))
            np.testing.assert_array_equal(m, m.T)
            assert np.linalg.eigvalsh(m)[0] > 0.0
    # The armature is exactly G^2 Jm on the diagonal.
    q = random_q(robot, rng)
    diff = ArmDynamics(robot, armature=True).mass_matrix(q) - ArmDynamics(robot, armature=False).mass_matrix(q)
    np.testing.assert_allclose(diff, np.diag(robot.armature_kgm2), atol=1e-12)


def test_gravity_is_gradient_of_potential(robot: RobotDescription) -> None:
    dyn = ArmDynamics(robot)
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(10):
        q = random_q(robot, rng)
        grad = np.array([(dyn.potential_energy(q + h * e) - dyn.potential_energy(q - h * e)) / (2 * h) for e in np.eye(6)])
        np.testing.assert_allclose(dyn.gravity_torque(q), grad, atol=1e-6)
    # Magnitude check against the reference value: about -65 N m on joint 2 at the initial pose.
    assert dyn.gravity_torque(Q_INITIAL)[1] == pytest.approx(-65.3, abs=0.5)


def test_inverse_forward_dynamics_round_trip(robot: RobotDescription) -> None:
    dyn = ArmDynamics(robot, friction=True)
    rng = np.random.default_rng(3)
    q, qd, qdd = random_q(robot, rng), rng.normal(size=6), rng.normal(size=6)
    np.testing.assert_allclose(dyn.forward_dynamics(q, qd, dyn.inverse_dynamics(q, qd, qdd)), qdd, atol=1e-9)


def test_energy_conservation_rk4(robot: RobotDescription) -> None:
    """Zero torque, no friction, RK4 at 0.1 ms for 1 s: total energy drifts < 1e-6 of the energy exchanged."""
    dyn = ArmDynamics(robot, armature=True, friction=False)
    sim = ArmSimulator(dyn, dt_s=1e-4, q0_rad=Q_INITIAL, qd0_rad=[0.5, -0.3, 0.4, 1.0, -1.0, 2.0], integrator="rk4")
    e0 = dyn.kinetic_energy(sim.q_rad, sim.qd_rad) + dyn.potential_energy(sim.q_rad)
    zero = np.zeros(6)
    energies, kinetic = [], []
    for k in range(10_000):
        sim.step(zero)
        if k % 100 == 0:
            ke = dyn.kinetic_energy(sim.q_rad, sim.qd_rad)
            kinetic.append(ke)
            energies.append(ke + dyn.potential_energy(sim.q_rad))
    swing = max(kinetic) - min(kinetic)
    assert swing > 10.0  # the arm really falls: energy is exchanged
    assert max(abs(e - e0) for e in energies) < 1e-6 * swing


def _hand_dh(alpha: float, a: float, d: float, theta: float) -> np.ndarray:
    rz = np.array([[math.cos(theta), -math.sin(theta), 0, 0], [math.sin(theta), math.cos(theta), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    tz = np.eye(4)
    tz[2, 3] = d
    tx = np.eye(4)
    tx[0, 3] = a
    rx = np.array([[1, 0, 0, 0], [0, math.cos(alpha), -math.sin(alpha), 0], [0, math.sin(alpha), math.cos(alpha), 0], [0, 0, 0, 1]])
    return rz @ tz @ tx @ rx


def test_flange_fk_equals_hand_dh_product(robot: RobotDescription) -> None:
    table = [(-math.pi / 2, 0.0, 0.0), (0.0, 0.4318, 0.1491), (math.pi / 2, -0.0203, 0.0),
             (-math.pi / 2, 0.0, 0.4331), (math.pi / 2, 0.0, 0.0), (0.0, 0.0, 0.056)]
    dyn = ArmDynamics(robot)
    rng = np.random.default_rng(4)
    for q in [np.zeros(6), Q_INITIAL, Q_DESIRED] + [random_q(robot, rng) for _ in range(10)]:
        t = np.eye(4)
        for (alpha, a, d), th in zip(table, q):
            t = t @ _hand_dh(alpha, a, d, th)
        r, p = dyn.flange_pose(q)
        np.testing.assert_allclose(r, t[:3, :3], atol=1e-12)
        np.testing.assert_allclose(p, t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(dyn.flange_position(q), t[:3, 3], atol=1e-12)
    # At q = 0 the arm points up: the flange is at (a2 + a3, d2, d4 + d6).
    np.testing.assert_allclose(dyn.flange_position(np.zeros(6)), [0.4318 - 0.0203, 0.1491, 0.4331 + 0.056], atol=1e-12)


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_gravity_torque_holds_arm_with_payload(robot: RobotDescription, integrator: str) -> None:
    dyn = ArmDynamics(robot, armature=True)
    tau_hold = dyn.gravity_torque(Q_INITIAL)
    sim = ArmSimulator(dyn, dt_s=1e-3, q0_rad=Q_INITIAL, integrator=integrator)
    for _ in range(1000):
        sim.step(tau_hold)
    assert np.max(np.abs(sim.q_rad - Q_INITIAL)) < 1e-8
    assert sim.t_ns == 1_000_000_000
    # Without the payload in the model the same torque no longer holds it: the 5 kg matter.
    light = ArmDynamics(load_robot(payload_mass_kg=0.0))
    sim2 = ArmSimulator(light, dt_s=1e-3, q0_rad=Q_INITIAL, integrator=integrator)
    for _ in range(200):
        sim2.step(tau_hold)
    assert np.max(np.abs(sim2.q_rad - Q_INITIAL)) > 1e-2


def test_friction_at_zero_velocity(robot: RobotDescription) -> None:
    dyn = ArmDynamics(robot, friction=True, coulomb_smoothing_rad_s=1e-2)
    np.testing.assert_array_equal(dyn.friction_torque(np.zeros(6)), np.zeros(6))
    for eps in (1e-9, 1e-6):
        up, down = dyn.friction_torque(np.full(6, eps)), dyn.friction_torque(np.full(6, -eps))
        assert np.all(np.isfinite(up)) and np.all(up > 0) and np.all(down < 0)
        # Continuous at 0: Lipschitz with slope B + max|Tc| / eps_smoothing.
        slope = robot.viscous_nm_s_rad + np.maximum(robot.coulomb_pos_nm, -robot.coulomb_neg_nm) / 1e-2
        assert np.all(np.abs(up) <= slope * eps * (1 + 1e-9)) and np.all(np.abs(down) <= slope * eps * (1 + 1e-9))
    fast = dyn.friction_torque(np.full(6, 1.0))
    np.testing.assert_allclose(fast, robot.viscous_nm_s_rad + robot.coulomb_pos_nm, rtol=1e-6)
    np.testing.assert_allclose(dyn.friction_torque(np.full(6, -1.0)), -robot.viscous_nm_s_rad + robot.coulomb_neg_nm, rtol=1e-6)
    np.testing.assert_array_equal(ArmDynamics(robot, friction=False).friction_torque(np.ones(6)), np.zeros(6))
    # An arm held by gravity torque and given a push comes to rest under friction.
    sim = ArmSimulator(dyn, q0_rad=Q_INITIAL, qd0_rad=np.full(6, 0.2))
    hold = dyn.gravity_torque(Q_INITIAL)
    for _ in range(1000):
        sim.step(dyn.gravity_torque(sim.q_rad))
    assert np.max(np.abs(sim.qd_rad)) < 1e-3
    assert np.all(np.isfinite(hold))


def _mutate(data: dict, path: str, value: object) -> dict:
    out = copy.deepcopy(data)
    keys = path.replace("]", "").replace("[", ".").split(".")
    node = out
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node[k]
    last = keys[-1]
    if value is _DELETE:
        del node[int(last) if last.isdigit() else last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return out


_DELETE = object()


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        ("robot.links.2.mass_kg", -1, r"robot\.links\[2\]\.mass_kg=-1 must be >= 0"),
        ("robot.links.1.com_m", [0.0, 0.0], r"robot\.links\[1\]\.com_m has 2 values, expected 3"),
        ("robot.links.3.inertia_kgm2", [1.0, -1.0, 1.0, 0, 0, 0], r"robot\.links\[3\]\.inertia_kgm2=.*not positive semi-definite"),
        ("robot.dh.0.a_m", "far", r"robot\.dh\[0\]\.a_m='far' must be a number"),
        ("robot.dh.4.d_m", float("nan"), r"robot\.dh\[4\]\.d_m=nan must be finite"),
        ("robot.dh.5", _DELETE, r"robot\.dh has 5 entries, expected 6"),
        ("robot.gravity_m_s2", _DELETE, r"robot\.gravity_m_s2 is missing"),
        ("robot.limits.effort_max_nm.1", 0.0, r"robot\.limits\.effort_max_nm\[1\]=0 must be > 0"),
        ("robot.limits.position_min_rad.3", 5.0, r"robot\.limits\.position_min_rad\[3\]=5 must be < position_max_rad\[3\]"),
        ("robot.drive.coulomb_neg_nm.0", 3.0, r"robot\.drive\.coulomb_neg_nm\[0\]=3\.0 must be <= 0"),
        ("robot.payload.mass_kg", -5.0, r"robot\.payload\.mass_kg=-5\.0 must be >= 0"),
        ("robot.joints", ["a", "a", "b", "c", "d", "e"], r"robot\.joints=.*duplicates"),
        ("robot.dh_convention", "modified", r"robot\.dh_convention='modified' must be 'standard'"),
    ],
)
def test_yaml_validation_errors(raw_yaml: dict, path: str, value: object, match: str) -> None:
    with pytest.raises(RobotModelError, match=match):
        parse_robot(_mutate(raw_yaml, path, value))


def test_load_robot_file_errors(tmp_path: Path) -> None:
    with pytest.raises(RobotModelError, match="cannot be read"):
        load_robot(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [unclosed")
    with pytest.raises(RobotModelError, match="not valid YAML"):
        load_robot(bad)
    with pytest.raises(RobotModelError, match=r"payload_mass_kg=-1 must be >= 0"):
        load_robot(payload_mass_kg=-1)


def _planar_robot(l1: float, l2: float, m1: float, m2: float, i1: float, i2: float) -> RobotDescription:
    links = (
        LinkInertial(m1, np.array([-l1 / 2, 0.0, 0.0]), np.diag([0.0, i1, i1])),
        LinkInertial(m2, np.array([-l2 / 2, 0.0, 0.0]), np.diag([0.0, i2, i2])),
    )
    two = np.ones(2)
    return RobotDescription(
        name="planar2", joint_names=("j1", "j2"), dh=(DHRow(0.0, l1, 0.0), DHRow(0.0, l2, 0.0)), links=links,
        gravity_m_s2=9.81, payload_mass_kg=0.0, payload_com_m=np.zeros(3), q_min_rad=-4 * two, q_max_rad=4 * two,
        qd_max_rad_s=10 * two, tau_max_nm=100 * two, armature_kgm2=np.array([0.1, 0.05]), viscous_nm_s_rad=0 * two,
        coulomb_pos_nm=0 * two, coulomb_neg_nm=0 * two,
    )


def test_generic_dh_builder_planar_two_link_closed_form() -> None:
    l1, l2, m1, m2, i1, i2 = 0.7, 0.5, 3.0, 2.0, 0.12, 0.05
    robot = _planar_robot(l1, l2, m1, m2, i1, i2)
    model = build_pinocchio_model(robot, armature=False)
    assert model.nq == 2
    dyn = ArmDynamics(robot, armature=False)
    dyn_arm = ArmDynamics(robot, armature=True)
    lc1, lc2 = l1 / 2, l2 / 2
    for q2 in np.linspace(-3, 3, 13):
        q = np.array([0.4, q2])
        c2 = math.cos(q2)
        m11 = m1 * lc1**2 + i1 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + i2
        m12 = m2 * (lc2**2 + l1 * lc2 * c2) + i2
        m22 = m2 * lc2**2 + i2
        expected = np.array([[m11, m12], [m12, m22]])
        np.testing.assert_allclose(dyn.mass_matrix(q), expected, atol=1e-12)
        np.testing.assert_allclose(dyn_arm.mass_matrix(q), expected + np.diag([0.1, 0.05]), atol=1e-12)
        # Horizontal plane (z up): gravity does no work.
        np.testing.assert_allclose(dyn.gravity_torque(q), 0.0, atol=1e-12)
        np.testing.assert_allclose(dyn.flange_position(q), [l1 * math.cos(0.4) + l2 * math.cos(0.4 + q2),
                                                            l1 * math.sin(0.4) + l2 * math.sin(0.4 + q2), 0.0], atol=1e-12)


def test_simulator_time_saturation_and_reset(robot: RobotDescription) -> None:
    dyn = ArmDynamics(robot)
    sim = ArmSimulator(dyn, dt_s=1e-3, q0_rad=Q_INITIAL)
    assert sim.dt_ns == 1_000_000 and sim.t_ns == 0
    applied = sim.step([1e3, 0, 0, 0, 0, -np.inf])
    np.testing.assert_array_equal(applied, [97.6, 0, 0, 0, 0, -21.3])
    np.testing.assert_array_equal(sim.last_tau_applied_nm, applied)
    np.testing.assert_array_equal(sim.saturation_counts, [1, 0, 0, 0, 0, 1])
    with pytest.raises(ValueError, match="NaN"):
        sim.step([0, 0, float("nan"), 0, 0, 0])
    assert sim.step_index == 1
    for _ in range(9):
        sim.step(np.zeros(6))
    assert sim.t_ns == 10 * 1_000_000 and not np.allclose(sim.q_rad, Q_INITIAL)
    sim.reset()
    np.testing.assert_array_equal(sim.q_rad, Q_INITIAL)
    np.testing.assert_array_equal(sim.qd_rad, np.zeros(6))
    assert sim.step_index == 10  # time keeps running
    with pytest.raises(RobotModelError, match=r"q0_rad\[1\]=-5 rad is outside the joint limits"):
        ArmSimulator(dyn, q0_rad=[0, -5, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="integrator='euler'"):
        ArmSimulator(dyn, q0_rad=Q_INITIAL, integrator="euler")


def test_measurement_model_quantisation_noise_delay() -> None:
    cpr = [4096.0] * 6
    mm = MeasurementModel(counts_per_rev=cpr)
    q = np.array([0.1, -0.2, 0.3, 1e-5, 0.0, 2.0])
    qm, qdm = mm.measure(q, np.ones(6))
    res = 2 * math.pi / 4096
    assert np.all(np.abs(qm - q) <= res / 2 + 1e-15)
    np.testing.assert_allclose(qm / res, np.round(qm / res), atol=1e-9)
    np.testing.assert_array_equal(qdm, np.ones(6))

    def run(seed: int) -> list[np.ndarray]:
        m = MeasurementModel(position_noise_std_rad=1e-3, velocity_noise_std_rad_s=1e-2, seed=seed)
        return [m.measure(np.zeros(6), np.zeros(6))[0] for _ in range(200)]

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert not np.allclose(np.array(a), np.array(c))
    assert np.std(np.array(a)) == pytest.approx(1e-3, rel=0.15)

    delayed = MeasurementModel(delay_steps=3)
    outs = [delayed.measure(np.full(6, float(k)), np.full(6, -float(k)))[0][0] for k in range(10)]
    assert outs == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6]
    delayed.reset()
    assert delayed.measure(np.full(6, 42.0), np.zeros(6))[0][0] == 42.0
    with pytest.raises(ValueError, match="delay_steps=-1"):
        MeasurementModel(delay_steps=-1)


def test_simulator_measured_uses_model_once_per_step(robot: RobotDescription) -> None:
    dyn = ArmDynamics(robot)
    sim = ArmSimulator(dyn, q0_rad=Q_INITIAL, measurement=MeasurementModel(position_noise_std_rad=1e-3, seed=1))
    a, b = sim.measured()[0], sim.measured()[0]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, sim.q_rad)
    sim.step(dyn.gravity_torque(Q_INITIAL))
    assert not np.array_equal(sim.measured()[0], a)
    plain = ArmSimulator(dyn, q0_rad=Q_INITIAL)
    np.testing.assert_array_equal(plain.measured()[0], Q_INITIAL)
