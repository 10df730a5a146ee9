"""The robustness plateau of the shipped tuning, at its edges (issue "Robust control").

``config/paper.yaml`` with the models computed for 5 kg, run offline for 10 s in both modes:

- **the plateau**: lambda 0.1x and 10x the shipped (relative) value and N2 = 15 and 80, each with a
  0 kg and a 10 kg payload and the plant's friction on; the targets are final error <= 1e-6 rad, max
  tracking error <= 2e-3 rad and no time at a torque limit. The bounds below are a few times what the
  runs achieve (the worst, at lambda 10x: final 6.3e-11 rad, max tracking 2.6e-4 rad at 0 kg; the plateau is
  measured in docs/sweeps/), so a change that narrows the plateau fails here long before the targets;
- **beyond it**: lambda 0.01x and 100x, and N2 = 10, with a 10 kg payload and friction: stable, inside
  the torque limits, final error <= 1e-3 rad (achieved <= 2.0e-10 rad, max tracking <= 4.2e-4 rad);
- **RLS against N-R**: where the plant differs from the model (payload 0 or 10 kg, friction, armature
  x0.5 and x2), RLS tracks no worse than N-R; where both are round-off (final errors below 1e-10 rad)
  the estimator's rounding decides, not the model. This is not adaptation: on this move the input
  increments carry little information on b, and with ``rls.scaled_prior`` the estimate stays near its
  prior (b0 at 2.0x the local true value on the wrist with the armature x2).

Without the terminal cost (``terminal: none``, eq. 4 as printed) lambda 10x ends 5.6e-3 rad off and
N2 = 10 9.3e-2 rad off: ``test_the_finite_horizon_law_falls_off_the_plateau`` keeps that contrast.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from gpc_bringup.offline import load_experiment
from gpc_msgs_py.executables import share_file

PAPER = "config/paper.yaml"
MODES = ("nr", "rls")
FINAL_TARGET_RAD = 1e-6
TRACK_TARGET_RAD = 2e-3
PLATEAU_FINAL_BOUND_RAD = 1e-10     # achieved <= 6.3e-11
PLATEAU_TRACK_BOUND_RAD = 4e-4      # achieved <= 2.6e-4
BEYOND_FINAL_BOUND_RAD = 3e-10      # achieved <= 2.0e-10 (target 1e-3)
BEYOND_TRACK_BOUND_RAD = 6e-4       # achieved <= 4.2e-4
ROUND_OFF_RAD = 1e-10


@pytest.fixture(scope="module")
def shipped() -> dict[str, Any]:
    """The shared controller tuning of paper.yaml (joint1's block: every joint shares it)."""
    block = load_experiment(share_file("gpc_bringup", PAPER)).controllers["joint1"]
    assert block["lambda_relative"] is True and block["terminal"] == "lq"
    return block


def _lam(shipped: dict[str, Any], factor: float) -> list[float]:
    return [float(x) * factor for x in shipped["lambda"]]


def _overall(offline_run, mode: str, gpc: dict[str, Any], sim: dict[str, Any]) -> dict[str, float]:
    overrides = {k: v for k, v in (("/gpc/*", gpc), ("puma_sim", sim)) if v}
    return offline_run((PAPER,), mode, overrides=overrides or None)[1]["overall"]


PLATEAU_EDGES = [("lambda", 0.1), ("lambda", 10.0), ("N2", 15), ("N2", 80)]
MISMATCHED_PAYLOADS = [0.0, 10.0]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("payload_kg", MISMATCHED_PAYLOADS)
@pytest.mark.parametrize("edge", PLATEAU_EDGES, ids=[f"{k}={v}" for k, v in PLATEAU_EDGES])
def test_plateau_edges_hold_the_targets(offline_run, shipped, mode: str, payload_kg: float, edge) -> None:
    key, value = edge
    gpc = {"lambda": _lam(shipped, value)} if key == "lambda" else {key: value}
    o = _overall(offline_run, mode, gpc, {"payload_mass": payload_kg, "friction": True})
    assert o["final_error_max_abs_rad"] <= PLATEAU_FINAL_BOUND_RAD < FINAL_TARGET_RAD, o
    assert o["track_max_motion_max_rad"] <= PLATEAU_TRACK_BOUND_RAD < TRACK_TARGET_RAD, o
    assert o["time_at_limit_max_s"] == 0.0
    assert o["fallback_count"] == 0.0


BEYOND = [("lambda", 0.01), ("lambda", 100.0), ("N2", 10)]


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("edge", BEYOND, ids=[f"{k}={v}" for k, v in BEYOND])
def test_beyond_the_plateau_the_loop_degrades_gracefully(offline_run, shipped, mode: str, edge) -> None:
    key, value = edge
    gpc = {"lambda": _lam(shipped, value)} if key == "lambda" else {key: value}
    run, metrics = offline_run((PAPER,), mode, overrides={"/gpc/*": gpc,
                                                          "puma_sim": {"payload_mass": 10.0, "friction": True}})
    o = metrics["overall"]
    assert getattr(run, "safety_trip", None) is None
    assert np.all(np.abs(run.tau_nm) <= run.tau_max_nm)
    assert o["final_error_max_abs_rad"] <= BEYOND_FINAL_BOUND_RAD, o
    assert o["track_max_motion_max_rad"] <= BEYOND_TRACK_BOUND_RAD, o
    assert o["time_at_limit_max_s"] == 0.0


MISMATCHES = [{"payload_mass": 0.0}, {"payload_mass": 10.0}, {"friction": True}, {"armature_scale": 0.5},
              {"armature_scale": 2.0}]


@pytest.mark.parametrize("sim", MISMATCHES, ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()))
def test_rls_tracks_a_mismatched_plant_no_worse_than_nr(offline_run, sim: dict[str, Any]) -> None:
    nr = _overall(offline_run, "nr", {}, sim)
    rls = _overall(offline_run, "rls", {}, sim)
    for o in (nr, rls):
        assert o["final_error_max_abs_rad"] <= PLATEAU_FINAL_BOUND_RAD
        assert o["track_max_motion_max_rad"] <= PLATEAU_TRACK_BOUND_RAD
        assert o["time_at_limit_max_s"] == 0.0
    assert rls["track_max_motion_max_rad"] <= nr["track_max_motion_max_rad"] * (1.0 + 1e-4), (nr, rls)
    assert rls["final_error_max_abs_rad"] <= max(nr["final_error_max_abs_rad"], ROUND_OFF_RAD), (nr, rls)


@pytest.mark.parametrize("sim", [{"armature_scale": 0.5}, {"armature_scale": 2.0}], ids=["x0.5", "x2"])
def test_rls_tracks_closer_than_nr_where_the_inertia_is_wrong(offline_run, sim: dict[str, Any]) -> None:
    """As on the nominal plant (6.2e-6 against 1.3e-6 rad): N-R stops at |dU| <= 1e-7 relative, RLS
    solves eq. (10) exactly; the estimate barely moves (see the module docstring)."""
    nr = _overall(offline_run, "nr", {}, sim)
    rls = _overall(offline_run, "rls", {}, sim)
    # achieved: N-R 6.1e-6 / 6.5e-6 rad, RLS 1.3e-6 / 1.3e-6 rad
    assert rls["track_max_motion_max_rad"] <= 0.5 * nr["track_max_motion_max_rad"], (nr, rls)


FINITE_HORIZON = [{"lambda": [1e-7]}, {"N2": 10}]


@pytest.mark.parametrize("gpc", FINITE_HORIZON, ids=["lambda=1e-7", "N2=10"])
def test_the_finite_horizon_law_falls_off_the_plateau(offline_run, gpc: dict[str, Any]) -> None:
    """The contrast: eq. (4) as printed with the paper's absolute weight 1e-8, ten times heavier or with
    N2 = 10, ends far off; the terminal cost is what holds these points."""
    over: dict[str, Any] = {"terminal": "none", "lambda_relative": False, "lambda": [1e-8], **gpc}
    o = _overall(offline_run, "nr", over, {"payload_mass": 0.0})
    assert o["final_error_max_abs_rad"] > 1e3 * FINAL_TARGET_RAD, o
