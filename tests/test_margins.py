"""Nominal closed-loop poles and margins (gpc_controller.margins): a textbook loop, paper.yaml's joints
checked against the closed-loop poles, the RST law against JointGPC, the launcher's check, the report."""
from __future__ import annotations

import dataclasses
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.signal import lfilter

from gpc_bringup.offline import gpc_config_from_parameters, load_experiment
from gpc_controller.controller import GPCConfig, JointGPC
from gpc_controller.errors import GPCConfigError
from gpc_controller.margins import (
    DELAY_MARGIN_MIN_SAMPLES, GAIN_MARGIN_MIN_DB, PHASE_MARGIN_MIN_DEG, check_nominal_stability, closed_loop_poles,
    controller_polynomials, frequency_margins, loop_polynomials, margin_warnings, nominal_margins,
)
from gpc_msgs_py.contract import JOINT_NAMES
from gpc_msgs_py.executables import resolve_executable, share_file
from gpc_msgs_py.node_runtime import EXIT_CONFIG_ERROR

UNSTABLE = {"terminal": "none", "lambda": [1.0e6], "N2": 10}
"""Eq. (4) as printed with a heavy move weight and a short horizon: nominally unstable (|z| ~ 1.02)."""
LOW_MARGINS = {"terminal": "none", "lambda": [1.0e4], "N2": 10}
"""Stable, but with gain, phase and delay margins below the thresholds."""


def _paper() -> Path:
    return share_file("gpc_bringup", "config/paper.yaml")


def _params(joint: str) -> dict:
    return load_experiment([_paper()]).controllers[joint]


def _config(joint: str, **overrides: object) -> GPCConfig:
    return gpc_config_from_parameters({**_params(joint), **overrides}, mode="nr")


def _dt(joint: str) -> float:
    return float(_params(joint)["dt"])


def _stable(num: np.ndarray, den: np.ndarray, **kw: float) -> bool:
    return bool(np.abs(closed_loop_poles(num, den, **kw)).max() < 1.0)  # type: ignore[arg-type]


# -- the frequency-domain routine alone -----------------------------------------------------------

@pytest.mark.parametrize("k", [0.1, 0.5, 1.2])
def test_integrator_with_a_gain_has_the_textbook_margins(k: float) -> None:
    # L = k z^-1 / (1 - z^-1): closed-loop pole 1 - k; L(pi) = -k/2, so GM = 2/k; |L| = 1 at
    # w_c = 2 asin(k/2), where arg L = -pi/2 - w_c/2, so PM = pi/2 - w_c/2 and DM = PM / w_c.
    num, den = np.array([0.0, k]), np.array([1.0, -1.0])
    assert np.allclose(closed_loop_poles(num, den), [1.0 - k])
    fm = frequency_margins(num, den)
    wc = 2.0 * math.asin(k / 2.0)
    pm = math.pi / 2.0 - wc / 2.0
    assert fm.gain_margin_upper == pytest.approx(2.0 / k, rel=1e-9)
    assert fm.gain_margin_lower == 0.0
    assert fm.crossover_rad_sample == pytest.approx(wc, rel=1e-9)
    assert fm.phase_margin_deg == pytest.approx(math.degrees(pm), rel=1e-9)
    assert fm.delay_margin_samples == pytest.approx(pm / wc, rel=1e-9)
    assert fm.phase_crossovers_rad_sample == (math.pi,)


def test_integral_action_on_a_double_integrator_is_conditionally_stable() -> None:
    # a PID-like law 0.3 (3 - 5.4 q^-1 + 2.5 q^-2) / Delta on q^-1 / Delta^2: stable between two critical gains
    num = 0.3 * np.array([0.0, 3.0, -5.4, 2.5])
    den = np.convolve(np.convolve([1.0, -1.0], [1.0, -1.0]), [1.0, -1.0])
    fm = frequency_margins(num, den)
    assert _stable(num, den)
    assert 0.0 < fm.gain_margin_lower < 1.0 < fm.gain_margin_upper < math.inf
    assert 0.0 < fm.phase_margin_deg < 90.0
    for k, stable in ((fm.gain_margin_lower * 0.999, False), (fm.gain_margin_lower * 1.001, True),
                      (fm.gain_margin_upper * 0.999, True), (fm.gain_margin_upper * 1.001, False)):
        assert _stable(num, den, gain=k) is stable, k


# -- paper.yaml's joints -----------------------------------------------------------------------------

@pytest.mark.parametrize("joint", JOINT_NAMES)
def test_paper_margins_agree_with_the_closed_loop_poles(joint: str) -> None:
    cfg = _config(joint)
    m = nominal_margins(cfg, _dt(joint), joint)
    num, den = loop_polynomials(cfg)
    assert m.stable and m.spectral_radius == pytest.approx(float(np.abs(m.poles).max()))
    assert np.allclose(np.sort_complex(m.poles), np.sort_complex(closed_loop_poles(num, den)))
    # T's roots are closed-loop poles (the observer), whatever the law
    for root in np.roots(cfg.t_poly()):
        assert np.abs(m.poles - root).min() < 1e-5
    up, low = m.gain_margin_upper, m.gain_margin_lower
    assert 1.0 < up < math.inf and 0.0 < low < 1.0
    assert m.gain_margin_upper_db == pytest.approx(20 * math.log10(up))
    assert _stable(num, den, gain=up * (1 - 1e-3)) and not _stable(num, den, gain=up * (1 + 1e-3))
    assert _stable(num, den, gain=low * (1 + 1e-3)) and not _stable(num, den, gain=low * (1 - 1e-3))
    dm = m.delay_margin_samples
    assert 0.0 < dm < math.inf and m.delay_margin_s == pytest.approx(dm * _dt(joint))
    assert not _stable(num, den, extra_delay=round(dm) + 1)
    for extra in range(math.ceil(dm)):  # every whole number of samples below the margin is survived
        assert _stable(num, den, extra_delay=extra), extra
    assert m.phase_margin_deg > 0.0
    assert m.crossover_rad_s > 0.0
    below = (m.gain_margin_upper_db < GAIN_MARGIN_MIN_DB) + (m.gain_margin_lower_db > -GAIN_MARGIN_MIN_DB) + (
        m.phase_margin_deg < PHASE_MARGIN_MIN_DEG) + (m.delay_margin_samples < DELAY_MARGIN_MIN_SAMPLES)
    assert len(margin_warnings(m)) == below
    check_nominal_stability(m)


def test_paper_joints_share_one_loop() -> None:
    # lambda relative to B(1)^2 on a double integrator: the loop does not depend on the inertia
    ms = [nominal_margins(_config(j), _dt(j), j) for j in JOINT_NAMES]
    for m in ms[1:]:
        for key in ("spectral_radius", "gain_margin_upper_db", "gain_margin_lower_db", "phase_margin_deg",
                    "delay_margin_samples"):
            assert getattr(m, key) == pytest.approx(getattr(ms[0], key), rel=1e-6), key


def test_rst_law_reproduces_the_controller() -> None:
    """R u = S y is what JointGPC.step computes (reference zero, no limit or barrier in the way)."""
    cfg = dataclasses.replace(_config("joint3"), u_min=-1e12, u_max=1e12, u_init=0.0, nr_s=1e-300)
    r, s = controller_polynomials(cfg)
    ctl = JointGPC(cfg, compiled=False)
    rng = np.random.default_rng(5)
    y = np.concatenate(([0.0], 1e-4 * rng.standard_normal(200)))
    w = np.zeros(cfg.N2)
    u = np.array([ctl.step(float(v), w).u_nm for v in y])
    assert r[0] == 1.0 and abs(r.sum()) < 1e-12  # integral action: R(1) = 0
    assert np.allclose(u, lfilter(s, r, y), rtol=0.0, atol=1e-9 * np.abs(u).max())


def test_a_heavy_weight_without_terminal_cost_is_unstable_and_refused() -> None:
    cfg = _config("joint2", **UNSTABLE)
    m = nominal_margins(cfg, _dt("joint2"), "/gpc/joint2")
    assert not m.stable and math.isnan(m.gain_margin_upper_db)
    assert margin_warnings(m) == []
    with pytest.raises(GPCConfigError, match=rf"/gpc/joint2: .*unstable.*\|z\|={m.spectral_radius:.6g} >= 1 "
                                             r"\(lambda=1e\+06 \(relative\), N2=10, Nu=3, terminal=none\)"):
        check_nominal_stability(m)
    # the terminal cost makes the same weight and horizon stable
    assert nominal_margins(dataclasses.replace(cfg, terminal="lq"), _dt("joint2")).stable


def test_small_margins_are_warned_with_the_numbers() -> None:
    m = nominal_margins(_config("joint4", **LOW_MARGINS), _dt("joint4"), "joint4")
    assert m.stable
    text = "\n".join(margin_warnings(m))
    assert m.gain_margin_upper_db < GAIN_MARGIN_MIN_DB and f"upper gain margin {m.gain_margin_upper_db:.3g} dB" in text
    assert m.phase_margin_deg < PHASE_MARGIN_MIN_DEG and f"phase margin {m.phase_margin_deg:.3g} deg" in text
    assert m.delay_margin_samples >= DELAY_MARGIN_MIN_SAMPLES and "delay margin" not in text
    assert all(line.startswith("joint4: ") and "terminal=none" in line for line in margin_warnings(m))


# -- the launcher's pre-start check, the CLI, the report -----------------------------------------------

def _overlay(tmp_path: Path, block: str, values: dict) -> Path:
    path = tmp_path / "overlay.yaml"
    path.write_text(yaml.safe_dump({block: {"ros__parameters": values}}))
    return path


@pytest.mark.parametrize(("block", "values"), [
    ("/gpc/*", UNSTABLE),
    ("/gpc/joint5", UNSTABLE),
    ("/gpc/joint1", {"terminal": "none", "lambda": [1.0e3], "N2": 3}),
])
def test_launcher_refuses_a_nominally_unstable_loop(tmp_path: Path, block: str, values: dict) -> None:
    joint = "joint1" if block == "/gpc/*" else block.rsplit("/", 1)[1]
    m = nominal_margins(_config(joint, **values), _dt(joint), f"/gpc/{joint}")
    assert not m.stable
    exe = resolve_executable("gpc_bringup", "gpc_experiment")
    r = subprocess.run([str(exe), "--config", str(_paper()), "--config", str(_overlay(tmp_path, block, values)),
                        "--out", "out"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == EXIT_CONFIG_ERROR, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert re.match(rf"gpc_experiment: error: /gpc/{joint}: the nominal loop is unstable: a closed-loop pole has "
                    rf"\|z\|={re.escape(f'{m.spectral_radius:.6g}')} >= 1 \(", lines[0]), lines[0]
    assert not (tmp_path / "out").exists()


def test_launcher_prints_margin_warnings_and_goes_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from gpc_bringup import experiment

    started: list[str] = []
    monkeypatch.setattr(experiment, "run_live", lambda args, config, doc, modes: started.append("live") or 0)
    overlay = _overlay(tmp_path, "/gpc/joint6", LOW_MARGINS)
    assert experiment.main(["--config", str(_paper()), "--config", str(overlay), "--out", str(tmp_path / "out")]) == 0
    assert started == ["live"]
    m = nominal_margins(_config("joint6", **LOW_MARGINS), _dt("joint6"), "/gpc/joint6")
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("gpc_experiment: warning: /gpc/joint6:")]
    assert lines == [f"gpc_experiment: warning: {w}" for w in margin_warnings(m)] and len(lines) == 2


def test_config_check_returns_the_warnings_of_every_controller() -> None:
    from gpc_bringup.config_check import check_stack_config
    from gpc_bringup.experiment import load_config
    from gpc_bringup.nominal_models import config_margins

    for name in ("paper.yaml", "noisy.yaml"):
        files = [_paper(), share_file("gpc_bringup", f"config/{name}")]
        expected = [w for m in config_margins(files) for w in margin_warnings(m)]
        got = check_stack_config(load_config(files))
        assert [w.removeprefix("/gpc/") for w in got] == expected


def test_cli_prints_and_writes_the_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gpc_bringup.nominal_models import main

    md = tmp_path / "margins.md"
    assert main(["--config", str(_paper()), "--margins", "--margins-md", str(md)]) == 0
    out = capsys.readouterr().out
    m = nominal_margins(_config("joint1"), _dt("joint1"), "joint1")
    rows = md.read_text().splitlines()
    assert rows[0].startswith("| joint | max pole modulus | GM up (dB) |") and len(rows) == 2 + len(JOINT_NAMES)
    assert rows[2].startswith(f"| joint1 | {m.spectral_radius:.4f} | {m.gain_margin_upper_db:.2f} | "
                              f"{m.gain_margin_lower_db:.2f} | {m.phase_margin_deg:.1f} | {m.delay_margin_s * 1e3:.3f} |")
    assert f"settings: {m.settings}" in out and m.settings.endswith(f"N2={_config('joint1').N2}, "
                                                                    f"Nu={_config('joint1').Nu}, terminal=lq")


def test_report_has_the_margins(tmp_path: Path) -> None:
    from gpc_bringup.nominal_models import config_margins
    from gpc_bringup.report import build_report
    from test_report_build import synthetic_run

    margins = config_margins(_paper())
    report = build_report([synthetic_run("nr", "nr", 0.01)], tmp_path, figures=False, fk=lambda q: q[:3],
                          nominal_margins=margins)
    assert list(report["nominal_margins"]) == list(JOINT_NAMES)
    assert report["nominal_margins"]["joint2"]["phase_margin_deg"] == pytest.approx(margins[1].phase_margin_deg)
    md = (tmp_path / "report.md").read_text()
    assert "## Nominal loop margins" in md and f"| joint2 | {margins[1].spectral_radius:.4f} |" in md


def test_shipped_margins_document_is_what_the_cli_writes_and_meets_the_thresholds() -> None:
    """docs/margins.md quotes the table of paper.yaml as the CLI writes it, and the shipped tuning warns of nothing."""
    from gpc_bringup.nominal_models import config_margins, margins_markdown

    margins = config_margins(share_file("gpc_bringup", "config/paper.yaml"))
    doc = (Path(__file__).resolve().parents[1] / "docs" / "margins.md").read_text()
    assert margins_markdown(margins) in doc, "docs/margins.md is stale: gpc_nominal_models --margins-md"
    assert all(m.stable and not margin_warnings(m) for m in margins), [margin_warnings(m) for m in margins]
