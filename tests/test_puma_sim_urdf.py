"""The simulator built from a URDF (``robot_description``): the same arm as the YAML build, the node
publishing the URDF it runs on /robot_description, and bad descriptions refused with one line and exit 2."""
from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gpc_msgs_py.contract import EXIT_CONFIG_ERROR, EXIT_OK, JOINT_NAMES, ROBOT_DESCRIPTION_TOPIC, SIM_NODE
from gpc_msgs_py.executables import resolve_executable, share_file
from puma_sim.dynamics import ArmSimulator
from puma_sim.robot import load_robot
from puma_sim.setup_from_parameters import SimParameterError, robot_from_parameters, simulator_from_parameters
from puma_sim.urdf import generate_urdf, read_urdf
from rostest_utils import wait_until

N_STEPS = 2000
# Worst difference between the URDF and the YAML builds over N_STEPS (measured: q 5.6e-17 to 5.1e-15 rad,
# qd 2.2e-16 to 1.3e-15 rad/s); the bounds leave ~10x.
MAX_Q_DIFF_RAD = 5e-14
MAX_QD_DIFF_RAD_S = 1.5e-14


@pytest.fixture(scope="module")
def puma_urdf() -> Path:
    return share_file("puma_sim", "urdf/puma560.urdf")


@pytest.fixture(scope="module")
def puma_yaml() -> Path:
    return share_file("puma_sim", "config/puma560.yaml")


def _torque(sim: ArmSimulator, k: int, q0: np.ndarray) -> np.ndarray:
    """Computed torque towards sines of 0.3 rad about ``q0``: every joint moves, through many configurations."""
    t = k * sim.dt_s
    q, qd = sim.q_rad, sim.qd_rad
    q_ref = q0 + 0.3 * np.sin(2.0 * t + np.arange(6))
    return sim.dynamics.gravity_torque(q) + sim.dynamics.mass_matrix(q) @ (100.0 * (q_ref - q) - 20.0 * qd)


def _trajectory(sim: ArmSimulator) -> tuple[np.ndarray, np.ndarray]:
    qs, qds = [sim.q_rad], [sim.qd_rad]
    for k in range(N_STEPS):
        sim.step(_torque(sim, k, qs[0]))
        qs.append(sim.q_rad)
        qds.append(sim.qd_rad)
    return np.array(qs), np.array(qds)


@pytest.mark.parametrize("settings", [
    {"integrator": "semi_implicit_euler"},
    {"integrator": "rk4", "friction": True},
    {"armature": False, "payload_mass": 0.0},
], ids=["euler", "rk4-friction", "bare"])
def test_urdf_simulator_steps_the_yaml_simulators_trajectory(puma_urdf: Path, puma_yaml: Path, settings: dict) -> None:
    """puma560.urdf plus puma560.yaml's gravity and drive train is the YAML's arm: same limits, same trajectory."""
    by_yaml = simulator_from_parameters(settings)
    by_urdf = simulator_from_parameters({**settings, "robot_description": str(puma_urdf), "model_file": str(puma_yaml)})
    ry, ru = by_yaml.dynamics.robot, by_urdf.dynamics.robot
    assert (ry.urdf, ru.urdf) == ("", read_urdf(puma_urdf))
    assert ru.joint_names == ry.joint_names == JOINT_NAMES
    for key in ("q_min_rad", "q_max_rad", "qd_max_rad_s", "tau_max_nm", "armature_kgm2", "viscous_nm_s_rad",
                "coulomb_pos_nm", "coulomb_neg_nm", "payload_com_m"):
        assert_allclose(getattr(ru, key), getattr(ry, key), rtol=0, atol=0, err_msg=key)
    assert (ru.gravity_m_s2, ru.payload_mass_kg) == (ry.gravity_m_s2, ry.payload_mass_kg)
    qy, qdy = _trajectory(by_yaml)
    qu, qdu = _trajectory(by_urdf)
    assert np.ptp(qy, axis=0).min() > 0.2  # every joint moved
    dq, dqd = float(np.max(np.abs(qu - qy))), float(np.max(np.abs(qdu - qdy)))
    print(f"{settings}: max |dq| {dq:.1e} rad, |dqd| {dqd:.1e} rad/s over {N_STEPS} steps")
    assert dq <= MAX_Q_DIFF_RAD and dqd <= MAX_QD_DIFF_RAD_S, (dq, dqd)
    assert_allclose(by_urdf.dynamics.flange_pose(qu[-1])[1], by_yaml.dynamics.flange_pose(qy[-1])[1], rtol=0, atol=1e-12)


def test_urdf_alone_has_the_default_gravity_and_no_drive_train(puma_urdf: Path) -> None:
    robot = robot_from_parameters({"robot_description": str(puma_urdf)})
    assert robot.gravity_m_s2 == load_robot().gravity_m_s2 == 9.8062
    assert robot.payload_mass_kg == 5.0  # the payload_mass parameter's default
    for key in ("armature_kgm2", "viscous_nm_s_rad", "coulomb_pos_nm", "coulomb_neg_nm"):
        assert not np.any(getattr(robot, key)), key
    # URDF text works as well as a path
    assert robot_from_parameters({"robot_description": read_urdf(puma_urdf)}).urdf == robot.urdf
    # the bare URDF arm is the YAML arm without armature and friction
    a = simulator_from_parameters({"robot_description": str(puma_urdf)})
    b = simulator_from_parameters({"armature": False})
    qa, _ = _trajectory(a)
    qb, _ = _trajectory(b)
    print(f"URDF alone vs YAML without armature: max |dq| {float(np.max(np.abs(qa - qb))):.1e} rad")
    assert float(np.max(np.abs(qa - qb))) <= MAX_Q_DIFF_RAD


def _five_joints(text: str) -> str:
    return text.replace('<joint name="joint6" type="revolute">', '<joint name="joint6" type="fixed">')


BAD_DESCRIPTIONS = [
    ("missing", lambda tmp: str(tmp / "absent.urdf"),
     r"robot_description='.*absent\.urdf': robot description file '.*absent\.urdf' cannot be read: No such file or directory"),
    ("not-xml", lambda tmp: "<robot name='x'><link name='a'></robot>",
     r"robot_description=\"<robot name='x'><link name='a'></robot>\": robot description is not XML: mismatched tag"),
    ("prismatic", lambda tmp: _write(tmp, read_urdf(None).replace('<joint name="joint3" type="revolute">', '<joint name="joint3" type="prismatic">')),
     r"robot_description='.*arm\.urdf': joint 'joint3' is prismatic; only revolute \(and fixed\) joints are supported"),
    ("five-joints", lambda tmp: _write(tmp, _five_joints(read_urdf(None))),
     r"robot_description='.*arm\.urdf' has 5 revolute joints \['joint1', 'joint2', 'joint3', 'joint4', 'joint5'\]; "
     r"this stack's controllers, controlled_joints and topics use the 6 joints"),
]


def _write(tmp: Path, text: str) -> str:
    path = tmp / "arm.urdf"
    path.write_text(text, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("make, match", [(m, r) for _n, m, r in BAD_DESCRIPTIONS], ids=[n for n, _m, _r in BAD_DESCRIPTIONS])
def test_bad_robot_description_is_named(tmp_path: Path, make: Callable[[Path], str], match: str) -> None:
    with pytest.raises(SimParameterError, match=match):
        simulator_from_parameters({"robot_description": make(tmp_path)})


def test_model_file_for_another_arm_is_refused(puma_urdf: Path, tmp_path: Path) -> None:
    text = share_file("puma_sim", "config/puma560.yaml").read_text().replace("joints: [joint1, joint2", "joints: [j1, joint2")
    (tmp_path / "other.yaml").write_text(text)
    with pytest.raises(SimParameterError, match=r"model_file='.*other\.yaml' has joints \['j1', .*not the robot_description=.*'s \['joint1'"):
        robot_from_parameters({"robot_description": str(puma_urdf), "model_file": str(tmp_path / "other.yaml")})


# ---------------------------------------------------------------------------------------------- the node
@pytest.mark.ros
@pytest.mark.parametrize("make, match", [(m, r) for _n, m, r in BAD_DESCRIPTIONS], ids=[n for n, _m, _r in BAD_DESCRIPTIONS])
def test_node_refuses_a_bad_robot_description_with_one_line_and_exit_2(ros_domain: Any, tmp_path: Path,
                                                                        make: Callable[[Path], str], match: str) -> None:
    import re

    from rostest_utils import ros_env

    argv = [str(resolve_executable("puma_sim", "puma_sim")), "--ros-args", "-p", f"robot_description:={make(tmp_path)}"]
    res = subprocess.run(argv, env=ros_env(ros_domain, tmp_path / "log"), capture_output=True, text=True, timeout=60)
    assert res.returncode == EXIT_CONFIG_ERROR, res.stdout + res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and re.search(match, lines[0]), res.stderr
    assert "Traceback" not in res.stdout + res.stderr


@pytest.mark.ros
def test_node_with_robot_description_publishes_it_and_steps(rclpy_context: Any, start_node: Callable, puma_urdf: Path,
                                                            puma_yaml: Path) -> None:
    """``-p robot_description:=puma560.urdf``: the latched URDF reaches a late subscriber, from one publisher
    (the simulator), and the lockstep run equals the core's replay bitwise."""
    from rclpy.qos import DurabilityPolicy
    from std_msgs.msg import String

    from gpc_msgs_py.qos import LATCHED_QOS
    from test_puma_sim_node import DT, SimClient, replay, run_until_exit, sim_argv, sim_params

    n = 100
    extra = ("-p", f"robot_description:={puma_urdf}", "-p", f"model_file:={puma_yaml}")
    proc = start_node(sim_argv(n * DT, *extra))
    client = SimClient(rclpy_context)
    descriptions: list[str] = []
    client.node.create_subscription(String, ROBOT_DESCRIPTION_TOPIC, lambda m: descriptions.append(m.data), LATCHED_QOS)
    try:
        rc = run_until_exit(proc, client, 60.0)
        assert rc == EXIT_OK, proc.output[-3000:]
        wait_until(lambda: bool(descriptions), 10.0, "the latched /robot_description", poll=client.spin)
        assert descriptions == [read_urdf(puma_urdf)]
        assert LATCHED_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL and LATCHED_QOS.depth == 1
        assert "puma560 from robot_description" in proc.output
        _sim, _safety, measured, _true = replay(
            sim_params(n * DT, robot_description=str(puma_urdf), model_file=str(puma_yaml)), client, n)
        assert sorted(client.states) == list(range(n + 1))
        for k, (q, qd, _effort) in client.states.items():
            assert_allclose(q, measured[k][0], rtol=0, atol=0, err_msg=f"state {k}")
            assert_allclose(qd, measured[k][1], rtol=0, atol=0, err_msg=f"state {k}")
    finally:
        client.close()


@pytest.mark.ros
def test_node_with_a_yaml_model_publishes_the_generated_urdf_alone(rclpy_context: Any, start_node: Callable) -> None:
    """The default (YAML) simulator publishes the URDF generated from puma560.yaml; robot_state_publisher, started
    beside it, takes that description and publishes none itself: /robot_description has one publisher."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    from gpc_msgs_py.contract import STATE_PUBLISHER_NODE, TF_TOPIC
    from gpc_msgs_py.qos import LATCHED_QOS

    rsp = start_node([str(resolve_executable("puma_sim", "robot_state_publisher"))], name="rsp")
    node = Node("description_test", context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    descriptions: list[str] = []
    tf: list[Any] = []
    sim = None
    try:
        node.create_subscription(String, ROBOT_DESCRIPTION_TOPIC, lambda m: descriptions.append(m.data), LATCHED_QOS)
        node.create_subscription(TFMessage, TF_TOPIC, tf.append, 10)
        spin = lambda: ex.spin_once(timeout_sec=0.02)  # noqa: E731
        # /tf is volatile: its publisher must know this subscriber before the first state
        wait_until(lambda: node.count_publishers(TF_TOPIC) == 1 or not rsp.alive(), 30.0, "the /tf publisher", poll=spin)
        sim = start_node([str(resolve_executable("puma_sim", "puma_sim")), "--ros-args", "-p", "duration:=0.0",
                          "-p", "wait_for_subscribers:=['/joint_states:1']"], name="sim")
        wait_until(lambda: (descriptions and tf) or not (sim.alive() and rsp.alive()), 30.0,
                   "/robot_description and a /tf from the state publisher", poll=spin)
        assert sim.alive() and rsp.alive(), sim.output + rsp.output
        assert descriptions == [generate_urdf(load_robot())]
        publishers = node.get_publishers_info_by_topic(ROBOT_DESCRIPTION_TOPIC)
        assert [f"/{p.node_name}" for p in publishers] == [SIM_NODE]
        subscribers = {f"/{p.node_name}" for p in node.get_subscriptions_info_by_topic(ROBOT_DESCRIPTION_TOPIC)}
        assert STATE_PUBLISHER_NODE in subscribers
        assert [t.child_frame_id for t in tf[0].transforms] == ["link1", "link2", "link3", "link4", "link5", "link6", "flange"]
        assert "from the URDF on /robot_description" in rsp.output
    finally:
        ex.shutdown()
        node.destroy_node()
        if sim is not None:
            sim.stop()
    assert rsp.stop() == 0, rsp.output
