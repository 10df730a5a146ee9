"""paper.yaml's per-joint models are the physics, not hand-typed numbers; param-file resolution."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from config_data import load_effort_limits_nm
from gpc_bringup.nominal_models import compute_nominal_models, inherited_values, main as nominal_main, render
from gpc_bringup.params_file import ParamFileError, load_param_file, node_parameters

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "src" / "gpc_bringup" / "config" / "paper.yaml"
REALTIME = REPO / "src" / "gpc_bringup" / "config" / "realtime_processes.yaml"
NOISY = REPO / "src" / "gpc_bringup" / "config" / "noisy.yaml"
TAU_MAX_NM = load_effort_limits_nm()


def test_paper_yaml_is_up_to_date() -> None:
    assert nominal_main(["--config", str(PAPER), "--check"]) == 0


@pytest.mark.parametrize("scenario", [REALTIME, NOISY], ids=lambda p: p.name)
def test_layered_scenarios_are_up_to_date(scenario: Path) -> None:
    assert nominal_main(["--config", str(PAPER), "--config", str(scenario), "--check"]) == 0


def _scenario(tmp_path: Path, dt: float, joints: str = "") -> Path:
    path = tmp_path / "rate.yaml"
    path.write_text(f"puma_sim:\n  ros__parameters:\n    dt: {dt}\n/gpc/*:\n  ros__parameters:\n    dt: {dt}\n"
                    + joints)
    return path


def _b_lines(value: str = "[0.0, 0.0]") -> str:
    return "".join(f"/gpc/joint{i}:\n  ros__parameters:\n    model.b: {value}  # generated\n" for i in range(1, 7))


def test_layered_write_scales_b_with_dt_squared(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, 0.004, _b_lines())
    assert nominal_main(["--config", str(PAPER), "--config", str(scenario), "--check"]) == 1
    assert nominal_main(["--config", str(PAPER), "--config", str(scenario), "--write"]) == 0
    assert nominal_main(["--config", str(PAPER), "--config", str(scenario), "--check"]) == 0
    paper = compute_nominal_models(PAPER)
    layered = compute_nominal_models([PAPER, scenario])
    written = load_param_file(scenario)
    for joint, m in layered.items():
        np.testing.assert_allclose(m["model.b"], np.asarray(paper[joint]["model.b"]) * 16.0, rtol=1e-12)
        assert m["u_init"] == paper[joint]["u_init"]
        assert written[f"/gpc/{joint}"]["ros__parameters"]["model.b"] == m["model.b"]
        assert "u_init" not in written[f"/gpc/{joint}"]["ros__parameters"]
    assert "puma_sim" in written and "# generated" in scenario.read_text()


def test_layered_scenario_needs_lines_for_what_changes(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, 0.004)
    text = scenario.read_text()
    models = compute_nominal_models([PAPER, scenario])
    with pytest.raises(ParamFileError, match=r"block /gpc/joint1 lacks '# generated' lines for model.b \(earlier files"):
        render(text, models, inherited_values([PAPER, scenario], models))
    assert nominal_main(["--config", str(PAPER), "--config", str(scenario), "--check"]) == 2


def test_layered_scenario_at_the_same_dt_needs_no_lines(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path, 0.001)
    assert nominal_main(["--config", str(PAPER), "--config", str(scenario), "--check"]) == 0


def test_models_match_an_independent_double_integrator() -> None:
    from puma_sim.dynamics import ArmDynamics
    from puma_sim.robot import load_robot

    models = compute_nominal_models(PAPER)
    sim = node_parameters(load_param_file(PAPER), "/puma_sim")
    dyn = ArmDynamics(load_robot(payload_mass_kg=sim["payload_mass"]), armature=True)
    q0 = np.asarray(sim["initial_positions"])
    inertia = np.diag(dyn.mass_matrix(q0))
    dt = sim["dt"]
    shared = node_parameters(load_param_file(PAPER), "/gpc/joint1")
    for i, (joint, m) in enumerate(models.items()):
        # ZOH of 1/(J s^2): (dt^2 / 2J) (z + 1) / (z - 1)^2
        np.testing.assert_allclose(m["model.b"], [dt**2 / (2 * inertia[i])] * 2, rtol=1e-12)
        np.testing.assert_allclose(m["model.a"], shared["model.a"], rtol=0, atol=1e-15)
        np.testing.assert_allclose(m["u_init"], dyn.gravity_torque(q0)[i], atol=1e-12)
    assert models["joint2"]["u_init"] == pytest.approx(-65.3, abs=0.1)  # puma560.md: about -65 N m


def test_check_fails_on_drift(tmp_path: Path) -> None:
    bad = tmp_path / "paper.yaml"
    bad.write_text(PAPER.read_text().replace("u_init: -65.", "u_init: -60.", 1))
    assert nominal_main(["--config", str(bad), "--check"]) == 1


def test_render_needs_generated_lines() -> None:
    text = PAPER.read_text().replace("# generated", "# typed by hand")
    with pytest.raises(ParamFileError, match=r"block /gpc/joint1 lacks '# generated' lines"):
        render(text, compute_nominal_models(PAPER))


@pytest.mark.parametrize(
    ("node", "expected"),
    [
        ("/puma_sim", {"use_sim_time": True, "payload_mass": 5.0}),
        ("/gpc/joint3", {"use_sim_time": True, "joint": "joint3", "N2": 20, "u_max": TAU_MAX_NM[2]}),
        ("/trajectory_publisher", {"profile": "quintic"}),
    ],
)
def test_node_parameters_follow_rcl_wildcards(node: str, expected: dict) -> None:
    params = node_parameters(load_param_file(PAPER), node)
    assert {k: params[k] for k in expected} == expected
    if node == "/puma_sim":
        assert "N2" not in params


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[1, 2", "not valid YAML"),
        ("- a\n- b\n", "must map node names to blocks"),
    ],
)
def test_bad_param_files(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ParamFileError, match=match):
        load_param_file(path)


def test_block_without_ros_parameters(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    path.write_text("puma_sim:\n  dt: 0.001\n")
    with pytest.raises(ParamFileError, match="block 'puma_sim' has no 'ros__parameters'"):
        node_parameters(load_param_file(path), "/puma_sim")
