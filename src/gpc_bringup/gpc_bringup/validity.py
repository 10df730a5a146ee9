"""Is a run valid? The verdict the report and the launcher's exit code rest on (no rclpy).

A run is **invalid** when any of these holds (each gives one reason, in words and numbers):

- it ended before the motion ended: its last state (:func:`last_state_step`: the simulator's, where
  the launcher saw it live, not the bag's) is more than half a step before the reference's last knot,
  so its "final" errors are taken mid-move (permitted with ``--allow-short``, which permits nothing
  else); a bag that lost the run's tail is missing states instead;
- its bag was recovered by ``bag_reindex`` (the recorder did not close it: data may be missing);
- states are missing: the stamps on ``/joint_states`` do not cover every step ``k dt`` from the first
  to the last (the recorder did not take them, e.g. when it fell behind a faster loop);
- the simulator's last ``/diagnostics`` in the bag say ``valid = 0`` (its reasons are quoted:
  deadline misses beyond its threshold, a joint without control too long, …);
- the simulator's safety layer stopped the arm;
- torque commands beyond a joint's actuator limit were saturated (the simulator's ``saturation``
  counters, or commands in the bag beyond ``tau_max``).

What the simulator does not report (an older simulator, ``/diagnostics`` not recorded, an offline
run) is unknown, not a failure: such keys are ``None`` in :func:`realtime_summary`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from gpc_bringup.rundata import RunData
from gpc_msgs_py.contract import JOINT_STATES_TOPIC, SimDiag

SHORT_RUN_REASON = "ended before the motion ended"
"""The start of the one reason ``--allow-short`` permits."""


@dataclass
class Verdict:
    """The verdict on one run: ``valid``, the reasons it is not, and the reasons the user permitted."""

    valid: bool
    invalid_reasons: list[str] = field(default_factory=list)
    allowed_reasons: list[str] = field(default_factory=list)


def _int(values: Mapping[str, str] | None, key: str) -> int | None:
    try:
        return int(float(values[key])) if values is not None else None
    except (KeyError, ValueError):
        return None


def _float(values: Mapping[str, str] | None, key: str) -> float | None:
    try:
        return float(values[key]) if values is not None else None
    except (KeyError, ValueError):
        return None


def realtime_summary(run: RunData) -> dict[str, Any]:
    """The simulator's timing and safety counters of a run, from its last ``/diagnostics`` (``None`` = unknown).

    Keys: ``stepping``, ``steps``, ``deadline_misses``, ``late_commands``, ``overruns``,
    ``latency_us`` (``p50``, ``p99``, ``max``: wall time from publishing a state to the last command
    that answers it), ``safety`` (``tripped``, ``reason``, ``t_s``), ``saturation`` (joint to
    count), ``sim_valid`` and ``sim_invalid_reasons``.
    """
    d = run.sim_diagnostics
    valid = _int(d, SimDiag.VALID)
    tripped = _int(d, SimDiag.SAFETY_TRIPPED)
    return {
        "source": "simulator /diagnostics" if d is not None else None,
        "stepping": (d or {}).get(SimDiag.STEPPING),
        "steps": _int(d, SimDiag.STEPS),
        "deadline_misses": _int(d, SimDiag.DEADLINE_MISSES),
        "late_commands": _int(d, SimDiag.LATE_COMMANDS),
        "overruns": _int(d, SimDiag.OVERRUNS),
        "latency_us": {"p50": _float(d, SimDiag.LATENCY_P50_US), "p99": _float(d, SimDiag.LATENCY_P99_US),
                       "max": _float(d, SimDiag.LATENCY_MAX_US)},
        "safety": {"tripped": None if tripped is None else bool(tripped),
                   "reason": (d or {}).get(SimDiag.SAFETY_REASON) or None, "t_s": _float(d, SimDiag.SAFETY_TIME_S)},
        "saturation": {j: _int(d, SimDiag.per_joint(SimDiag.SATURATION, j)) for j in run.joint_names},
        "sim_valid": None if valid is None else bool(valid),
        "sim_invalid_reasons": (d or {}).get(SimDiag.INVALID_REASONS) or None,
    }


def last_state_step(run: RunData) -> int:
    """The step of the run's last state: the later of its last stamp and the simulator's final time as
    the launcher received it live (:attr:`RunData.sim_final_t_s`)."""
    candidates = [int(np.rint(float(np.max(run.t_s)) / run.dt_s))] if len(run.t_s) else []
    if run.sim_final_t_s is not None:
        candidates.append(int(np.rint(run.sim_final_t_s / run.dt_s)))
    return max(candidates, default=-1)


def missing_states(run: RunData) -> tuple[int, int]:
    """``(missing, expected)``: states ``k dt`` from the first state's time to the run's last
    (:func:`last_state_step`), absent from ``run``."""
    steps = np.unique(np.rint(np.asarray(run.t_s, dtype=float) / run.dt_s).astype(np.int64))
    if steps.size == 0:
        return 0, 0
    expected = last_state_step(run) - int(steps[0]) + 1
    return expected - steps.size, expected


def judge_run(run: RunData, *, allow_short: bool = False) -> Verdict:
    """The :class:`Verdict` on ``run`` by the rules of this module."""
    reasons: list[str] = []
    allowed: list[str] = []
    t_end = last_state_step(run) * run.dt_s
    if t_end < run.move_end_s - 0.5 * run.dt_s:
        short = (f"{SHORT_RUN_REASON}: the last state is at t = {t_end:.3f} s, the reference moves until "
                 f"{run.move_end_s:.3f} s (its final errors are taken mid-move)")
        (allowed if allow_short else reasons).append(short)
    if run.bag_recovered:
        reasons.append(f"its bag was recovered, not closed by the recorder ({run.bag_recovered}); data may be missing")
    missing, expected = missing_states(run)
    if missing > 0:
        reasons.append(f"{missing} of its {expected} states (t = {float(np.min(run.t_s)):.3f} to "
                       f"{last_state_step(run) * run.dt_s:.3f} s "
                       f"every {run.dt_s:g} s) are missing "
                       f"from {JOINT_STATES_TOPIC}: the recorder did not take them")
    rt = realtime_summary(run)
    sim_reasons = rt["sim_invalid_reasons"] or ""
    if rt["sim_valid"] is False:
        reasons.append(f"the simulator marked the run invalid: {sim_reasons or 'no reason given'}")
    # The launcher stops a run on the simulator's verdict too: say only what the simulator did not.
    reasons += [f"the launcher stopped it: {r}" for r in run.supervisor_reasons
                if not (rt["sim_valid"] is False and sim_reasons and sim_reasons in r)]
    safety = rt["safety"]
    if safety["tripped"] and not (safety["reason"] and safety["reason"] in sim_reasons):
        at = f" at t = {safety['t_s']:.3f} s" if safety["t_s"] is not None else ""
        reasons.append(f"the safety layer stopped the arm{at}: {safety['reason'] or 'no reason given'}")
    for j, joint in enumerate(run.joint_names):
        # The simulator counts what it applied at the limit; the bag's commands beyond the limit stand
        # in only where it did not report (they include commands it rejected, e.g. a rogue's).
        n = rt["saturation"][joint]
        if n is None:
            n = 0 if run.commands_beyond_limit is None else int(run.commands_beyond_limit[j])
        if n > 0:
            reasons.append(f"{joint}: {n} torque commands beyond the actuator limit {run.tau_max_nm[j]:g} N m "
                           f"were saturated")
    return Verdict(valid=not reasons, invalid_reasons=reasons, allowed_reasons=allowed)


def judge_runs(runs: Sequence[RunData], *, allow_short: bool = False) -> dict[str, Verdict]:
    """Run label to :class:`Verdict`."""
    return {r.label: judge_run(r, allow_short=allow_short) for r in runs}


def overall_reasons(verdicts: Mapping[str, Verdict]) -> list[str]:
    """Every run's reasons, each prefixed with its run's label (``"nr: …"``)."""
    return [f"{label}: {reason}" for label, v in verdicts.items() for reason in v.invalid_reasons]
