"""The URDF robot description: generated from puma560.yaml, and the same dynamics as the DH build."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from numpy.testing import assert_allclose

from config_data import load_effort_limits_nm
from puma_sim.robot import RobotDescription, build_pinocchio_model, load_robot
from puma_sim.urdf import (
    BASE_LINK,
    UrdfError,
    build_model_for_robot,
    build_model_from_urdf,
    default_urdf_file,
    generate_urdf,
    main,
    parse_serial_arm,
    read_urdf,
    robot_from_urdf,
)

REPO_URDF = Path(__file__).resolve().parents[1] / "src" / "puma_sim" / "urdf" / "puma560.urdf"
N_STATES = 50
EFFORT_1 = f'effort="{load_effort_limits_nm()[0]:g}"'
EFFORT_3 = f'effort="{load_effort_limits_nm()[2]:g}"'


@pytest.fixture(scope="module")
def robot() -> RobotDescription:
    return load_robot()


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return REPO_URDF.read_text(encoding="utf-8")


def test_committed_urdf_is_what_the_yaml_generates(robot: RobotDescription, urdf_text: str) -> None:
    assert generate_urdf(robot) == urdf_text


def test_puma_urdf_check_and_write(tmp_path: Path, urdf_text: str) -> None:
    out = tmp_path / "arm.urdf"
    assert main(["-o", str(out)]) == 0
    assert out.read_bytes() == urdf_text.encode("utf-8")
    assert main(["-o", str(out), "--check"]) == 0
    assert EFFORT_1 in urdf_text
    out.write_text(urdf_text.replace(EFFORT_1, 'effort="1000"', 1), encoding="utf-8")
    assert main(["-o", str(out), "--check"]) == 1


def test_installed_urdf_is_the_committed_one(urdf_text: str) -> None:
    assert default_urdf_file().read_text(encoding="utf-8") == urdf_text
    assert read_urdf(None) == urdf_text
    assert read_urdf(str(REPO_URDF)) == urdf_text
    assert read_urdf(urdf_text) == urdf_text


def test_structure_names_limits_inertials(robot: RobotDescription, urdf_text: str) -> None:
    root = ET.fromstring(urdf_text)
    links = [e.get("name") for e in root.findall("link")]
    assert links == [BASE_LINK, "link1", "link2", "link3", "link4", "link5", "link6", "flange"]
    joints = root.findall("joint")
    assert [j.get("name") for j in joints] == [*robot.joint_names, "flange_joint"]
    for i, j in enumerate(joints[:6]):
        assert j.get("type") == "revolute"
        assert (j.find("parent").get("link"), j.find("child").get("link")) == (links[i], links[i + 1])
        lim = j.find("limit")
        got = [float(lim.get(k)) for k in ("lower", "upper", "velocity", "effort")]
        assert got == [robot.q_min_rad[i], robot.q_max_rad[i], robot.qd_max_rad_s[i], robot.tau_max_nm[i]]
        assert j.find("dynamics") is None  # no drive-train terms in the description
    assert joints[6].get("type") == "fixed"
    for i, link in enumerate(root.findall("link")[1:7]):
        assert float(link.find("inertial/mass").get("value")) == robot.links[i].mass_kg
        assert link.find("visual") is not None and link.find("collision") is not None
    # bare arm: the links' masses sum to the YAML's, without the 5 kg payload
    total = sum(float(m.get("value")) for m in root.iter("mass"))
    assert total == pytest.approx(sum(lk.mass_kg for lk in robot.links), abs=1e-12)


def _random_states(model: pin.Model, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    return [(rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, model.nv), rng.uniform(-5.0, 5.0, model.nv)) for _ in range(n)]


@pytest.mark.parametrize("payload_kg, armature", [(0.0, False), (5.0, True)], ids=["bare", "as-simulated"])
def test_urdf_and_dh_build_have_the_same_dynamics(urdf_text: str, payload_kg: float, armature: bool) -> None:
    robot = load_robot(payload_mass_kg=payload_kg)
    dh = build_pinocchio_model(robot, armature=armature)
    ur = build_model_for_robot(robot, urdf_text, armature=armature)
    assert ur.nq == dh.nq == 6 and list(ur.names)[1:] == list(robot.joint_names)
    assert_allclose(ur.lowerPositionLimit, dh.lowerPositionLimit, rtol=0, atol=0)
    assert_allclose(ur.effortLimit, dh.effortLimit, rtol=0, atol=0)
    dd, ud = dh.createData(), ur.createData()
    fd, fu = dh.getFrameId("flange"), ur.getFrameId("flange")
    worst = np.zeros(3)
    for q, v, a in _random_states(dh, N_STATES, seed=14):
        m_dh, m_ur = pin.crba(dh, dd, q), pin.crba(ur, ud, q)
        tau_dh, tau_ur = pin.rnea(dh, dd, q, v, a), pin.rnea(ur, ud, q, v, a)
        pin.framesForwardKinematics(dh, dd, q)
        pin.framesForwardKinematics(ur, ud, q)
        h_dh, h_ur = dd.oMf[fd].homogeneous, ud.oMf[fu].homogeneous
        assert_allclose(np.triu(m_ur), np.triu(m_dh), rtol=0, atol=1e-12)
        assert_allclose(tau_ur, tau_dh, rtol=0, atol=1e-12)
        assert_allclose(h_ur, h_dh, rtol=0, atol=1e-12)
        worst = np.maximum(worst, [np.max(np.abs(np.triu(m_ur - m_dh))), np.max(np.abs(tau_ur - tau_dh)), np.max(np.abs(h_ur - h_dh))])
    print(f"max |dM|, |dtau|, |dT| over {N_STATES} states: {worst}")


def test_urdf_model_without_payload_or_armature_differs(urdf_text: str, robot: RobotDescription) -> None:
    """The comparison above can fail: the bare URDF model is not the simulated (payload + armature) one."""
    dh = build_pinocchio_model(robot, armature=True)
    bare = build_model_from_urdf(urdf_text, gravity_m_s2=robot.gravity_m_s2)
    q = np.zeros(6)
    assert np.max(np.abs(pin.rnea(bare, bare.createData(), q, q, q) - pin.rnea(dh, dh.createData(), q, q, q))) > 1.0


@pytest.mark.parametrize("mutate, match", [
    (lambda t: t.replace('type="revolute"', 'type="prismatic"', 1), "joint 'joint1' is prismatic; only revolute"),
    (lambda t: t.replace('type="revolute"', 'type="continuous"', 1), "joint 'joint1' is continuous; only revolute"),
    (lambda t: t.replace("<robot", "<robt", 1), "not XML: mismatched tag"),
    (lambda t: t.replace('<robot name="puma560">', '<model name="puma560">').replace("</robot>", "</model>"), "expected <robot>"),
    (lambda t: t.replace('<parent link="link2"/>', '<parent link="link1"/>', 1), r"joints 'joint[23]' and 'joint[23]' are on different branches: .* not a serial chain"),
    (lambda t: t.replace('type="revolute"', 'type="fixed"'), "has no revolute joint"),
    (lambda t: t.replace(" " + EFFORT_3, "", 1), r"joint 'joint3' has no <limit effort=\.\.\.>"),
    (lambda t: t.replace(EFFORT_3, 'effort="0"', 1), "joint 'joint3' <limit effort=0> must be > 0"),
    (lambda t: t.replace('velocity="2"', 'velocity="fast"', 1), "joint 'joint1' <limit velocity='fast'> is not a number"),
    (lambda t: t.replace('upper="2.792526803190927"', 'upper="-3"', 1), "joint 'joint1' <limit lower=-2.79253> must be < upper=-3"),
    (lambda t: t.replace('<mass value="17.4"/>', '<mass value="heavy"/>'), "link 'link2' inertial mass value='heavy' must be 1 finite number"),
    (lambda t: t.replace('<mass value="17.4"/>', '<mass value="-1"/>'), "link 'link2' inertial mass value=-1 must be >= 0"),
    (lambda t: t.replace('ixx="0.13"', 'ixx="nan"'), "link 'link2' inertial inertia ixx='nan' must be 1 finite number"),
])
def test_bad_descriptions(urdf_text: str, mutate, match: str) -> None:
    with pytest.raises(UrdfError, match=match):
        build_model_from_urdf(mutate(urdf_text), gravity_m_s2=9.81)
    with pytest.raises(UrdfError, match=match):
        robot_from_urdf(mutate(urdf_text))


def test_a_named_flange_must_exist(urdf_text: str) -> None:
    renamed = urdf_text.replace('link name="flange"', 'link name="tool0"').replace('link="flange"', 'link="tool0"')
    with pytest.raises(UrdfError, match="no link 'flange'"):
        build_model_from_urdf(renamed, gravity_m_s2=9.81, flange_frame="flange")


def test_without_a_flange_link_the_tip_is_the_flange(urdf_text: str, robot: RobotDescription) -> None:
    """A URDF whose last link is not called ``flange`` (``tool0`` here): the tip, followed down fixed joints, is."""
    renamed = urdf_text.replace('link name="flange"', 'link name="tool0"').replace('link="flange"', 'link="tool0"')
    assert parse_serial_arm(renamed).tip == "tool0"
    assert parse_serial_arm(urdf_text).tip == "flange"
    dh = build_pinocchio_model(robot)
    ur = build_model_for_robot(robot, renamed)
    q = np.array([0.3, -0.5, 0.7, 0.1, -0.9, 1.3])
    dd, ud = dh.createData(), ur.createData()
    pin.framesForwardKinematics(dh, dd, q)
    pin.framesForwardKinematics(ur, ud, q)
    assert_allclose(ud.oMf[ur.getFrameId("flange")].homogeneous, dd.oMf[dh.getFrameId("flange")].homogeneous, rtol=0, atol=1e-12)
    assert_allclose(pin.rnea(ur, ud, q, q, q), pin.rnea(dh, dd, q, q, q), rtol=0, atol=1e-11)  # payload at the tip


def test_serial_arm_reads_the_urdf_joints_and_limits(urdf_text: str, robot: RobotDescription) -> None:
    arm = parse_serial_arm(urdf_text)
    assert (arm.name, arm.root, arm.joint_names) == ("puma560", BASE_LINK, robot.joint_names)
    for got, want in ((arm.q_min_rad, robot.q_min_rad), (arm.q_max_rad, robot.q_max_rad),
                      (arm.qd_max_rad_s, robot.qd_max_rad_s), (arm.tau_max_nm, robot.tau_max_nm)):
        assert_allclose(got, want, rtol=0, atol=0)
    # joints inside <transmission> are not joints of the chain
    with_transmission = urdf_text.replace("</robot>", '<transmission name="t1"><joint name="joint1"/></transmission></robot>')
    assert parse_serial_arm(with_transmission).joint_names == robot.joint_names


def test_armature_length_checked(urdf_text: str) -> None:
    with pytest.raises(UrdfError, match="armature has 3 values, expected 6"):
        build_model_from_urdf(urdf_text, gravity_m_s2=9.81, armature_kgm2=[1.0, 2.0, 3.0])


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(UrdfError, match="missing.urdf.* cannot be read: No such file or directory"):
        read_urdf(tmp_path / "missing.urdf")
