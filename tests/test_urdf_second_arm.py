"""A second arm, the UR5: its YAML is the published model, its URDF is generated, and GPC tracks offline."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from numpy.testing import assert_allclose

from gpc_msgs_py.executables import share_file
from puma_sim.robot import build_pinocchio_model, load_robot
from puma_sim.urdf import build_model_for_robot, generate_urdf, read_urdf

# K. M. Lynch and F. C. Park, Modern Robotics (2017), the UR5 model of its software: the centre-of-mass
# frames at the zero pose (Mlist), the spatial inertias diag(Ixx, Iyy, Izz, m, m, m) (Glist) and the joint
# screw axes in the space frame (Slist, one per row here).
MR_MLIST = [
    [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.089159], [0, 0, 0, 1]],
    [[0, 0, 1, 0.28], [0, 1, 0, 0.13585], [-1, 0, 0, 0], [0, 0, 0, 1]],
    [[1, 0, 0, 0], [0, 1, 0, -0.1197], [0, 0, 1, 0.395], [0, 0, 0, 1]],
    [[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0.14225], [0, 0, 0, 1]],
    [[1, 0, 0, 0], [0, 1, 0, 0.093], [0, 0, 1, 0], [0, 0, 0, 1]],
    [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.09465], [0, 0, 0, 1]],
    [[1, 0, 0, 0], [0, 0, 1, 0.0823], [0, -1, 0, 0], [0, 0, 0, 1]],
]
MR_GLIST = [
    ([0.010267495893, 0.010267495893, 0.00666], 3.7),
    ([0.22689067591, 0.22689067591, 0.0151074], 8.393),
    ([0.049443313556, 0.049443313556, 0.004095], 2.275),
    ([0.111172755531, 0.111172755531, 0.21942], 1.219),
    ([0.111172755531, 0.111172755531, 0.21942], 1.219),
    ([0.0171364731454, 0.0171364731454, 0.033822], 0.1879),
]
MR_SLIST = [
    [0, 0, 1, 0, 0, 0],
    [0, 1, 0, -0.089159, 0, 0],
    [0, 1, 0, -0.089159, 0, 0.425],
    [0, 1, 0, -0.089159, 0, 0.81725],
    [0, 0, -1, -0.10915, 0.81725, 0],
    [0, 1, 0, 0.005491, 0, 0.81725],
]
# Table II's move, shifted to a usual UR5 working pose.
Q_START = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]
Q_GOAL = [0.1745, -1.4836, 1.7453, -1.3963, -1.1346, 0.6981]


@pytest.fixture(scope="module")
def ur5_file() -> Path:
    return share_file("puma_sim", "config/ur5.yaml")


def _frame_on_axis(axis: np.ndarray, point: np.ndarray) -> pin.SE3:
    """A frame at ``point`` whose z axis is ``axis``."""
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return pin.SE3(np.column_stack([x, np.cross(z, x), z]), point)


def modern_robotics_model(gravity: float, payload_kg: float) -> tuple[pin.Model, int]:
    """Pinocchio model built straight from the book's lists (joint frames on the screw axes), and its tool frame."""
    model = pin.Model()
    parent, parent_frame = 0, pin.SE3.Identity()
    com = pin.SE3.Identity()
    for i, ((inertia, mass), s) in enumerate(zip(MR_GLIST, MR_SLIST)):
        w, v = np.array(s[:3], float), np.array(s[3:], float)
        point = np.cross(w, v)  # the point of the axis closest to the origin (|w| = 1)
        joint_frame = _frame_on_axis(w, point)
        jid = model.addJoint(parent, pin.JointModelRZ(), parent_frame.actInv(joint_frame), f"joint{i + 1}")
        com = com * pin.SE3(np.array(MR_MLIST[i], float))
        model.appendBodyToJoint(jid, joint_frame.actInv(com).act(pin.Inertia(mass, np.zeros(3), np.diag(inertia))), pin.SE3.Identity())
        parent, parent_frame = jid, joint_frame
    tool = com * pin.SE3(np.array(MR_MLIST[6], float))
    placement = parent_frame.actInv(tool)
    model.appendBodyToJoint(parent, placement.act(pin.Inertia(payload_kg, np.zeros(3), np.zeros((3, 3)))), pin.SE3.Identity())
    fid = model.addFrame(pin.Frame("tool", parent, 0, placement, pin.FrameType.OP_FRAME))
    model.gravity = pin.Motion(np.array([0.0, 0.0, -gravity, 0.0, 0.0, 0.0]))
    return model, fid


def test_committed_urdf_is_what_the_yaml_generates(ur5_file: Path) -> None:
    assert generate_urdf(load_robot(ur5_file)) == read_urdf(share_file("puma_sim", "urdf/ur5.urdf"))


def test_yaml_and_urdf_are_the_published_model(ur5_file: Path) -> None:
    """Same mass matrix, torques and tool pose as Modern Robotics' UR5; its space frame is DH frame 0 turned by pi about z."""
    robot = load_robot(ur5_file)
    dh = build_pinocchio_model(robot)
    ur = build_model_for_robot(robot, read_urdf(share_file("puma_sim", "urdf/ur5.urdf")))
    mr, tool = modern_robotics_model(robot.gravity_m_s2, robot.payload_mass_kg)
    turn = pin.SE3(np.diag([-1.0, -1.0, 1.0]), np.zeros(3))
    rng = np.random.default_rng(5)
    datas = [m.createData() for m in (dh, ur, mr)]
    for _ in range(30):
        q, v, a = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2, 2, 6), rng.uniform(-5, 5, 6)
        ms = [np.triu(pin.crba(m, d, q)) for m, d in zip((dh, ur, mr), datas)]
        taus = [pin.rnea(m, d, q, v, a) for m, d in zip((dh, ur, mr), datas)]
        assert_allclose(ms[0], ms[2], rtol=0, atol=1e-12)
        assert_allclose(ms[1], ms[2], rtol=0, atol=1e-12)
        assert_allclose(taus[0], taus[2], rtol=0, atol=1e-11)
        assert_allclose(taus[1], taus[2], rtol=0, atol=1e-11)
        pin.framesForwardKinematics(dh, datas[0], q)
        pin.framesForwardKinematics(mr, datas[2], q)
        flange_in_mr = turn * datas[0].oMf[dh.getFrameId("flange")]
        assert_allclose(flange_in_mr.homogeneous, datas[2].oMf[tool].homogeneous, rtol=0, atol=1e-12)


# Issue 6's targets: final error 1e-6 rad, RMS 2e-4 rad, max 2e-3 rad. The bounds below are 2x to 12x the
# worst measured over both descriptions (N-R final 4.8e-11 YAML / 4.8e-11 URDF, RMS 1.6e-6, max 4.0e-6 rad;
# RLS final 3.8e-11 / 3.2e-11, RMS 5.0e-7, max 1.3e-6 rad). The final errors are round-off: 1e-15
# differences between the two dynamics builds move them by up to 10x.
BOUNDS = {"nr": (9e-11, 1.2e-5, 3e-5), "rls": (4e-10, 3e-6, 1.6e-5)}
# Largest joint-angle difference between the URDF-built and the YAML-built closed loops (measured
# N-R 5.7e-12 rad, RLS 1.3e-10 rad: RLS's estimator amplifies the builds' 1e-15 differences).
SAME_RUN_RAD = {"nr": 6e-11, "rls": 1.3e-7}


def _scenario(tmp_path: Path, sim: dict, robot_file: str) -> Path:
    scenario = tmp_path / "ur5.yaml"
    scenario.write_text(yaml.safe_dump({
        "puma_sim": {"ros__parameters": {"dt": 0.001, "initial_positions": Q_START, "payload_mass": 5.0, **sim}},
        "trajectory_publisher": {"ros__parameters": {"robot_file": robot_file, "start_positions": Q_START,
                                                     "goal_positions": Q_GOAL}},
    }))
    return scenario


def _run(scenario: Path, mode: str):
    from gpc_bringup.nominal_models import compute_nominal_models
    from gpc_bringup.offline import run_offline

    models = compute_nominal_models(scenario)
    return run_offline([share_file("gpc_bringup", "config/paper.yaml"), scenario], mode,
                       overrides={f"/gpc/{j}": m for j, m in models.items()})


def _check_tracking(run, mode: str, label: str, tau_max: np.ndarray) -> None:
    err = run.q_ref_rad - run.q_rad
    final, rms, worst = np.max(np.abs(err[-1])), np.max(np.sqrt(np.mean(err**2, axis=0))), np.max(np.abs(err))
    print(f"UR5 {label} {mode}: final {final:.2e}, RMS {rms:.2e}, max {worst:.2e} rad")
    assert_allclose(run.q_rad[0], Q_START, rtol=0, atol=0)
    assert_allclose(run.q_ref_rad[-1], Q_GOAL, rtol=0, atol=1e-12)
    max_final, max_rms, max_err = BOUNDS[mode]
    assert final <= max_final and rms <= max_rms and worst <= max_err
    assert np.all(np.abs(run.tau_nm) <= tau_max)


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_gpc_tracks_the_ur5_offline(ur5_file: Path, tmp_path: Path, mode: str) -> None:
    scenario = _scenario(tmp_path, {"model_file": str(ur5_file), "armature": False}, str(ur5_file))
    _check_tracking(_run(scenario, mode), mode, "YAML", load_robot(ur5_file).tau_max_nm)


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_gpc_tracks_the_ur5_from_its_urdf_alone(tmp_path: Path, mode: str) -> None:
    """The URDF is the only description: the simulator (robot_description), the nominal models and the
    trajectory's limits (robot_file) all read ur5.urdf; gravity is the default 9.8062 m/s^2, no drive train."""
    from puma_sim.setup_from_parameters import robot_from_parameters

    urdf = str(share_file("puma_sim", "urdf/ur5.urdf"))
    scenario = _scenario(tmp_path, {"robot_description": urdf}, urdf)
    robot = robot_from_parameters({"robot_description": urdf})
    assert (robot.name, robot.gravity_m_s2, robot.urdf) == ("ur5", load_robot().gravity_m_s2, read_urdf(urdf))
    assert not np.any(robot.armature_kgm2)
    run = _run(scenario, mode)
    _check_tracking(run, mode, "URDF", robot.tau_max_nm)


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_ur5_urdf_run_equals_the_yaml_run(ur5_file: Path, tmp_path: Path, mode: str) -> None:
    """robot_description=ur5.urdf with model_file=ur5.yaml (its g = 9.81) is the YAML's arm: the closed loop is the same run."""
    urdf = str(share_file("puma_sim", "urdf/ur5.urdf"))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    by_yaml = _run(_scenario(tmp_path / "a", {"model_file": str(ur5_file)}, str(ur5_file)), mode)
    by_urdf = _run(_scenario(tmp_path / "b", {"robot_description": urdf, "model_file": str(ur5_file)}, urdf), mode)
    diff = float(np.max(np.abs(by_urdf.q_rad - by_yaml.q_rad)))
    print(f"UR5 {mode}: URDF and YAML runs differ by {diff:.2e} rad at most")
    assert diff <= SAME_RUN_RAD[mode]
    assert_allclose(by_urdf.q_ref_rad, by_yaml.q_ref_rad, rtol=0, atol=0)
