"""The arm pictures are drawn from the URDF's own visuals, placed by the same kinematics as /tf."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gpc_bringup.robot_pictures import draw_arm, flange_path, urdf_visuals
from puma_sim.kinematic_tree import KinematicTree
from puma_sim.robot import build_pinocchio_model, load_robot
from puma_sim.urdf import read_urdf


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return read_urdf(None)


def test_every_visual_primitive_is_drawn(urdf_text: str) -> None:
    visuals = urdf_visuals(urdf_text)
    root = ET.fromstring(urdf_text)
    assert len(visuals) == len(root.findall("link/visual"))
    assert {v.link for v in visuals} == {e.get("name") for e in root.findall("link")}
    assert {v.shape for v in visuals} == {"cylinder", "box"}
    pedestal = next(v for v in visuals if v.link == "base_link")
    assert pedestal.size == (0.0654, 0.4318) and pedestal.origin[2, 3] == pytest.approx(-0.2159)


def test_flange_path_is_the_dh_forward_kinematics(urdf_text: str) -> None:
    import pinocchio as pin

    tree = KinematicTree.from_urdf(urdf_text)
    robot = load_robot()
    model = build_pinocchio_model(robot)
    data = model.createData()
    q_rows = np.random.default_rng(1).uniform(robot.q_min_rad, robot.q_max_rad, (20, 6))
    want = []
    for q in q_rows:
        pin.framesForwardKinematics(model, data, q)
        want.append(data.oMf[model.getFrameId("flange")].translation.copy())
    assert_allclose(flange_path(tree, q_rows), want, rtol=0, atol=1e-12)


def test_draw_arm_adds_one_artist_per_primitive(urdf_text: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tree, visuals = KinematicTree.from_urdf(urdf_text), urdf_visuals(urdf_text)
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    draw_arm(ax, tree, visuals, np.zeros(6))
    n_cyl = sum(v.shape == "cylinder" for v in visuals)
    n_box = len(visuals) - n_cyl
    assert len(ax.collections) == 3 * n_cyl + n_box  # a surface and two caps per cylinder, one box each
    plt.close(fig)
