"""The README's "Harder scenarios", asserted: the scenario files shipped in ``config/``, run offline.

- ``noisy.yaml`` layered on ``paper.yaml`` (1e-4 rad encoder counts, sigma = 2e-5 rad noise): the TRUE
  final error within 1-2 counts and the limit cycle over the last 2 s no worse than 2 counts;
- ``payload_sweep.yaml`` (payloads 0-10 kg, the 5 kg models unchanged): worst final error <= 1e-5 rad
  (achieved 4.5e-12 N-R, 9.2e-7 RLS at 7.5 kg and <= 4.7e-11 elsewhere), worst max tracking error
  4.8e-4 / 2.9e-3 rad, 0 s at a torque limit;
- ``realtime_processes.yaml`` layered on ``paper.yaml`` (50 Hz, models generated for that dt): worst
  final error <= 1e-5 rad (achieved 4.0e-7 N-R, 8.0e-10 RLS);
- the sweep path (:func:`gpc_bringup.offline.run_sweep`) on a small grid: one row per point, in grid
  order, in the CSV as returned, finite and within bounds.

The noisy targets are the README's own (counts are the physical resolution, so no 10x margin below
them); the payload bounds are about 10x the achieved values. Runs are shared through ``offline_run``.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import yaml

from gpc_bringup.offline import load_experiment, run_sweep
from gpc_bringup.sweep import METRIC_COLUMNS
from gpc_msgs_py.executables import share_file

PAPER = "config/paper.yaml"
NOISY = (PAPER, "config/noisy.yaml")
REALTIME_PROCESSES = (PAPER, "config/realtime_processes.yaml")
COUNT_RAD = 2 * np.pi / 62832.0
LIMIT_CYCLE_WINDOW_S = 2.0


def _payloads() -> list[float]:
    spec = yaml.safe_load(share_file("gpc_bringup", "config/payload_sweep.yaml").read_text())
    assert spec["grid"]["mode"] == ["nr", "rls"]
    assert float(spec["duration"]) == 10.0
    return [float(m) for m in spec["grid"]["puma_sim:payload_mass"]]


PAYLOADS = _payloads()
NOMINAL_PAYLOAD = float(load_experiment(share_file("gpc_bringup", PAPER)).sim["payload_mass"])


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_noisy_true_final_error_within_two_counts(offline_run, mode: str) -> None:
    run, metrics = offline_run(NOISY, mode)
    overall = metrics["overall"]
    assert run.q_true_rad is not None, "noisy.yaml turns the measurement model on"
    assert np.max(np.abs(run.q_rad - run.q_true_rad)) > 0.3 * COUNT_RAD, "the controllers see quantised states"
    # achieved 8.1e-5 (N-R) and 5.1e-5 rad (RLS), 0.8 and 0.5 count
    assert overall["final_error_true_max_abs_rad"] <= 2 * COUNT_RAD
    assert overall["time_at_limit_max_s"] == 0.0
    assert overall["converged_pct"] == 100.0 and overall["fallback_count"] == 0.0


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_noisy_limit_cycle_within_two_counts(offline_run, mode: str) -> None:
    run, _metrics = offline_run(NOISY, mode)
    last = run.t_s >= run.t_s[-1] - LIMIT_CYCLE_WINDOW_S
    p2p = np.ptp(run.q_true_rad[last], axis=0)
    # achieved 1.75e-4 (N-R) and 1.84e-4 rad (RLS) on the worst joint
    assert np.max(p2p) <= 2 * COUNT_RAD, f"{mode}: true peak-to-peak over the last 2 s {p2p} rad"


# mode -> (worst final error, worst max tracking error) bounds over the payload sweep
PAYLOAD_BOUNDS = {"nr": (5e-11, 5e-3), "rls": (1e-5, 3e-2)}


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_payload_sweep(offline_run, mode: str) -> None:
    final, track, at_limit = [], [], []
    for mass in PAYLOADS:
        overrides = None if mass == NOMINAL_PAYLOAD else {"puma_sim": {"payload_mass": mass}}
        _run, metrics = offline_run((PAPER,), mode, overrides=overrides)
        o = metrics["overall"]
        final.append(o["final_error_max_abs_rad"])
        track.append(o["track_max_run_max_rad"])
        at_limit.append(o["time_at_limit_max_s"])
    final_bound, track_bound = PAYLOAD_BOUNDS[mode]
    assert max(final) <= final_bound, f"{mode}: final errors {final} over payloads {PAYLOADS}"
    assert max(track) <= track_bound, f"{mode}: max tracking errors {track}"
    assert at_limit == [0.0] * len(PAYLOADS)
    # all but the worst point settle to round-off (README: the others <= 4.7e-11 rad)
    assert sorted(final)[-2] <= 5e-10, f"{mode}: final errors {final}"


SMALL_GRID = {"duration": 1.0, "grid": {"mode": ["nr", "rls"], "puma_sim:payload_mass": [0.0, 10.0]}}


@pytest.mark.parametrize("mode", ["nr", "rls"])
def test_realtime_processes_scenario_tracks_at_50_hz(offline_run, mode: str) -> None:
    run, metrics = offline_run(REALTIME_PROCESSES, mode)
    assert run.dt_s == pytest.approx(0.02)
    overall = metrics["overall"]
    assert overall["final_error_max_abs_rad"] <= 1e-5, overall


def test_sweep_path_writes_one_row_per_point(tmp_path: Path, effort_limits_nm: tuple[float, ...]) -> None:
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump(SMALL_GRID))
    out = tmp_path / "out" / "sweep.csv"
    rows = run_sweep([share_file("gpc_bringup", PAPER)], sweep, out)
    assert [(r["mode"], float(r["puma_sim:payload_mass"])) for r in rows] == [
        ("nr", 0.0), ("nr", 10.0), ("rls", 0.0), ("rls", 10.0)]
    with out.open() as fh:
        written = list(csv.DictReader(fh))
    assert len(written) == len(rows)
    for row, line in zip(rows, written):
        assert np.isnan(row["final_error_true_rad_max"]), "no sensor model: there is no separate true error"
        for m in (m for m in METRIC_COLUMNS if m != "final_error_true_rad_max"):
            assert np.isfinite(row[m]), f"{m} of {row}"
            assert float(line[m]) == row[m], f"{m}: CSV {line[m]} against {row[m]}"
        assert row["error"] == "" and row["valid"] in (1, True, "1"), row
        # the largest tracking error of the payload sweep comes in its first second (the 5 kg
        # models and u_init meet another load): 4.8e-4 / 2.9e-3 rad achieved; nothing at a limit
        assert row["track_max_run_rad"] <= PAYLOAD_BOUNDS[row["mode"]][1]
        assert row["track_max_run_rad"] >= 1e-5, "off-nominal payload: the start cannot be bumpless"
        assert row["time_at_limit_s"] == 0.0
        assert 60.0 <= row["effort_max_abs_nm"] <= max(effort_limits_nm)
