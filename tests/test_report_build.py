"""build_report / summary_table on synthetic N-R and RLS runs of the six-joint arm (no bag, no ROS)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from config_data import load_effort_limits_nm, load_table_ii
from gpc_bringup.metrics import compute_metrics, robot_forward_kinematics
from gpc_bringup.report import PAPER, build_report, summary_table
from gpc_bringup.rundata import RunData
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.status import STATUS_FIELDS

Q0 = np.array(load_table_ii().initial_rad)
QF = np.array(load_table_ii().desired_rad)
TAU_MAX = np.array(load_effort_limits_nm())


def synthetic_run(label: str, mode: str, lag_s: float, n_steps: int = 400, dt_s: float = 0.005) -> RunData:
    """A minimum-jerk move over 1.5 s tracked with a pure time lag ``lag_s``."""
    t = np.arange(n_steps) * dt_s
    T = 1.5

    def mj(tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(tt / T, 0.0, 1.0)[:, None]
        pos = Q0 + (QF - Q0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        vel = (QF - Q0) * (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        return pos, vel

    q_ref, qd_ref = mj(t)
    q, qd = mj(t - lag_s)
    tau = np.clip(50.0 * np.sin(t)[:, None] * np.arange(1, 7), -TAU_MAX, TAU_MAX)
    status = {}
    for j, joint in enumerate(JOINT_NAMES):
        block = {f: np.zeros(n_steps) for f in STATUS_FIELDS}
        block.update(t_s=t.copy(), mode=np.full(n_steps, 0.0 if mode == "nr" else 1.0),
                     J=1e-3 + (q_ref[:, j] - q[:, j]) ** 2, iterations=np.full(n_steps, 2.0 if mode == "nr" else 0.0),
                     converged=np.ones(n_steps), solve_time_us=np.full(n_steps, 40.0 + j), u=tau[:, j])
        status[joint] = block
    return RunData(label=label, mode=mode, joint_names=JOINT_NAMES, t_s=t, q_rad=q, qd_rad_s=qd, tau_nm=tau,
                   q_ref_rad=q_ref, qd_ref_rad_s=qd_ref, q_initial_rad=Q0, q_desired_rad=QF, tau_max_nm=TAU_MAX,
                   dt_s=dt_s, move_end_s=T, status=status)


@pytest.fixture(scope="module")
def runs() -> list[RunData]:
    return [synthetic_run("nr", "nr", 0.01), synthetic_run("rls", "rls", 0.03)]


@pytest.fixture(scope="module")
def built(runs: list[RunData], tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("report")
    report = build_report(runs, out, extra={"config": {"N2": 10, "lambda": 0.1}})
    return report, out


def test_json_on_disk_equals_returned_dict(built: tuple[dict, Path]) -> None:
    report, out = built
    assert json.loads((out / "report.json").read_text()) == report
    assert set(report) == {"valid", "invalid_reasons", "nr", "rls", "paper", "meta", "extra"}
    assert report["valid"] is True and report["invalid_reasons"] == []
    assert report["nr"]["valid"] is True and report["nr"]["realtime"]["deadline_misses"] is None
    assert report["extra"] == {"config": {"N2": 10, "lambda": 0.1}}


def test_json_numbers_are_the_metrics(runs: list[RunData], built: tuple[dict, Path]) -> None:
    report, _ = built
    fk = robot_forward_kinematics()
    for run in runs:
        expected = compute_metrics(run, fk)
        for joint in JOINT_NAMES:
            for key, value in expected["joints"][joint].items():
                assert report[run.label]["joints"][joint][key] == pytest.approx(value, nan_ok=True), (joint, key)
        for key, value in expected["overall"].items():
            assert report[run.label]["overall"][key] == pytest.approx(value, nan_ok=True), key
    # the larger lag must show in every error measure
    assert report["rls"]["overall"]["ee_rms_error_mm"] > report["nr"]["overall"]["ee_rms_error_mm"] > 0
    assert report["nr"]["overall"]["processing_time_ms"] == pytest.approx(400 * sum(40.0 + j for j in range(6)) / 1000)


def test_markdown_has_tables_paper_values_and_figures(built: tuple[dict, Path]) -> None:
    report, out = built
    md = (out / "report.md").read_text()
    for heading in ("Table II", "Table III", "Table IV", "Definitions", "Figures"):
        assert heading in md
    for published in ("0.4772", "0.7681", "2625", "3469", "0.0193", "0.1940", "-0.0020"):
        assert published in md
    figs = report["meta"]["figures"]
    assert {"angular_paths", "torques", "cost_iterations", "end_effector_path"} <= set(figs)
    assert {f"velocity_error_{j}" for j in JOINT_NAMES} <= set(figs)
    for rel in figs.values():
        png = out / rel
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f"]({rel})" in md
    assert '"lambda": 0.1' in md


def test_summary_table_lists_runs_and_paper(built: tuple[dict, Path]) -> None:
    report, _ = built
    text = summary_table(report)
    lines = text.splitlines()
    assert lines[0] == "every run is valid"
    assert lines[1].startswith("run") and len(lines) == 1 + 2 + 2 + 2
    assert any(line.startswith("nr (nr)") for line in lines)
    assert any(line.startswith("paper rls") and "0.7681" in line and "3469.0" in line for line in lines)
    nr_line = next(line for line in lines if line.startswith("nr (nr)"))
    assert f"{report['nr']['overall']['ee_final_error_mm']:.4f}" in nr_line


def test_nan_is_written_as_null(runs: list[RunData], tmp_path: Path) -> None:
    bare = synthetic_run("nr", "nr", 0.01, n_steps=50)
    bare.status = {}
    report = build_report([bare], tmp_path, figures=False, fk=lambda q: q[:3])
    assert report["nr"]["overall"]["iterations_mean"] is None
    assert "NaN" not in (tmp_path / "report.json").read_text()
    assert math.isfinite(report["nr"]["overall"]["ee_final_error_mm"])


@pytest.mark.parametrize(
    ("labels", "match"),
    [(["nr", "nr"], r"unique, \['nr'\] repeat"), (["paper"], "collide with the report's reserved keys"), ([], "at least one run")],
)
def test_bad_run_sets_are_refused(labels: list[str], match: str, tmp_path: Path) -> None:
    runs = [synthetic_run(lab, "nr", 0.01, n_steps=20) for lab in labels]
    with pytest.raises(ValueError, match=match):
        build_report(runs, tmp_path, figures=False, fk=lambda q: q[:3])


def test_paper_values_are_the_seeds() -> None:
    assert PAPER["table_iii"]["nr"] == [0.0000, 0.0193, 0.0026, 0.0000, 0.0003, 0.000]
    assert PAPER["table_iii"]["rls"] == [0.0016, 0.1940, 0.0108, 0.0004, 0.0071, 0.001]
    assert PAPER["table_iv"]["nr"] == {"ee_error_mm": 0.4772, "processing_time_ms": 2625.0}
    assert PAPER["table_iv"]["rls"] == {"ee_error_mm": 0.7681, "processing_time_ms": 3469.0}
    np.testing.assert_allclose(PAPER["table_ii"]["initial_rad"], Q0)
    np.testing.assert_allclose(PAPER["table_ii"]["desired_rad"], QF)


def test_iteration_plot_keeps_spikes() -> None:
    from gpc_bringup.figures import MAX_PLOT_POINTS, _binned_max

    t = np.arange(3 * MAX_PLOT_POINTS + 7) * 1e-3
    it = np.ones_like(t)
    it[[5, 3 * MAX_PLOT_POINTS + 5]] = [9.0, 7.0]
    tb, yb = _binned_max(t, it)
    assert tb.size <= MAX_PLOT_POINTS + 1 and yb.max() == 9.0 and yb[-1] == 7.0
    assert yb.sum() == tb.size - 2 + 9.0 + 7.0
