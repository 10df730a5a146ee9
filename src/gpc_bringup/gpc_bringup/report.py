"""The experiment report: the seed paper's Tables II–IV beside ours, further measures and figures.

:func:`build_report` writes ``report.md`` (tables, definitions, embedded figures) and ``report.json``
(every number; top-level keys are the run labels, each holding ``"mode"``, ``"joints"`` ->
joint -> metric and ``"overall"`` -> metric, plus the reserved keys ``"paper"``, ``"meta"`` and
``"extra"``). NaN (e.g. solver statistics of a run without status) is written as ``null``.

Validity (:mod:`gpc_bringup.validity`): each run's entry carries ``"valid"`` (bool),
``"invalid_reasons"`` and ``"allowed_reasons"`` (lists of strings) and ``"realtime"`` (the
simulator's deadline misses, state-to-command latency, overruns, safety and saturation counters;
``null`` where unknown); the top level carries ``"valid"`` and ``"invalid_reasons"`` over all runs
(each reason prefixed with its run's label). ``report.md`` and :func:`summary_table` start with
``INVALID`` and the reasons when a run is invalid.

CLI: ``gpc_report BAG [BAG ...] -o DIR [--allow-short]`` loads each bag with
:func:`gpc_bringup.rundata.run_data_from_bag` and builds the report. Exit codes
(:mod:`gpc_msgs_py.contract`): 0 every run valid; 3 (``EXIT_RUN_INVALID``) the report was written
but a run is invalid; 2 a usage error or a missing or unreadable bag (named); 1 the report could not
be written (e.g. a full disk).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Sequence

import numpy as np

from gpc_bringup.metrics import DEFINITIONS, ForwardKinematics, compute_metrics
from gpc_bringup.rundata import RunData, RunDataError, run_data_from_bag
from gpc_bringup.validity import judge_runs, overall_reasons, realtime_summary
from gpc_msgs_py.contract import EXIT_CONFIG_ERROR, EXIT_OK, EXIT_RUN_FAILED, EXIT_RUN_INVALID, JOINT_NAMES
from trajectory_publisher.parameters import PAPER_DESIRED_RAD, PAPER_INITIAL_RAD

if TYPE_CHECKING:
    from gpc_controller.margins import NominalMargins

RESERVED_KEYS: Final[frozenset[str]] = frozenset({"paper", "meta", "extra", "valid", "invalid_reasons",
                                                   "nominal_margins"})

PAPER: Final[dict[str, Any]] = {
    "source": "Durmus et al., IMECS 2008, Section V, Tables II-IV",
    "joints": list(JOINT_NAMES),
    "table_ii": {
        "initial_rad": list(PAPER_INITIAL_RAD),
        "desired_rad": list(PAPER_DESIRED_RAD),
        "nr": {"final_rad": [0.1744, 0.0004, 0.5237, -0.1745, 0.3491, 0.6981],
               "final_error_rad": [0.0001, 0.0004, 0.0002, 0.0000, 0.0001, 0.0000]},
        "rls": {"final_rad": [0.1746, 0.0011, 0.5228, -0.1745, 0.3480, 0.6980],
                "final_error_rad": [0.0001, 0.0011, 0.0007, 0.0000, -0.0020, 0.0010]},
    },
    "table_iii": {"nr": [0.0000, 0.0193, 0.0026, 0.0000, 0.0003, 0.000],
                  "rls": [0.0016, 0.1940, 0.0108, 0.0004, 0.0071, 0.001]},
    "table_iv": {"nr": {"ee_error_mm": 0.4772, "processing_time_ms": 2625.0},
                 "rls": {"ee_error_mm": 0.7681, "processing_time_ms": 3469.0}},
}

PAPER_NOTES: Final = (
    "The paper's Table II error column is mostly |desired - actual| (joint 2: 0.0000 - 0.0004 printed 0.0004; "
    "joints 3 and 5 N-R and joint 1 RLS likewise), and two RLS entries match neither sign: joint 5 "
    "(0.3490 - 0.3480 = 0.0010, printed -0.0020) and joint 6 (0.6981 - 0.6980 = 0.0001, printed 0.0010). "
    "Ours is the signed desired - final. Its Table III unit is printed as rad/sec2 and the quantity (sum, mean "
    "or integral) is not stated; its Table IV does not say whether the position error is final, RMS or maximum, "
    "nor what the processing time includes. Our definitions are listed above."
)


def _clean(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    return value


def _fmt(v: Any, spec: str = ".4f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, str):
        return v
    return format(float(v), spec)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _check_runs(runs: Sequence[RunData]) -> None:
    if not runs:
        raise ValueError("build_report needs at least one run, got 0")
    labels = [r.label for r in runs]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise ValueError(f"run labels must be unique, {dup} repeat in {labels}")
    bad = sorted(set(labels) & RESERVED_KEYS)
    if bad:
        raise ValueError(f"run labels {bad} collide with the report's reserved keys {sorted(RESERVED_KEYS)}")
    joints = runs[0].joint_names
    for r in runs[1:]:
        if r.joint_names != joints:
            raise ValueError(f"run {r.label!r} has joints {list(r.joint_names)}, run {runs[0].label!r} has {list(joints)}")


def _paper_joint(joint: str) -> int | None:
    return PAPER["joints"].index(joint) if joint in PAPER["joints"] else None


def _markdown(runs: Sequence[RunData], report: dict[str, Any], figures: dict[str, Path], out: Path,
              extra: dict | None, margins: Sequence[NominalMargins] = ()) -> str:
    joints = runs[0].joint_names
    labels = [r.label for r in runs]
    md: list[str] = ["# GPC of the PUMA 560: N-R against RLS — experiment report", ""]
    md += verdict_lines(report, markdown=True) + [""]
    md.append(_table(
        ["run", "mode", "samples", "duration (s)", "dt (s)", "motion ends (s)"],
        [[r.label, r.mode, r.t_s.size, _fmt(report[r.label]["overall"]["duration_s"], ".3f"),
          _fmt(r.dt_s, ".4g"), _fmt(r.move_end_s, ".3f")] for r in runs]))
    md += ["", "## Definitions", "",
           "Sample k is the state published at t_k; tau[k] is the torque held over [t_k, t_k+1). "
           "Errors are reference minus measured unless stated.", ""]
    md += [f"- `{k}`: {v}" for k, v in DEFINITIONS.items()]
    md += ["", f"Paper: {PAPER['source']}. {PAPER_NOTES}", ""]

    md += ["## Table II — initial, desired and final angles (rad)", ""]
    header = ["joint", "initial", "desired"]
    for lab in labels:
        header += [f"{lab} final", f"{lab} desired − final"]
    header += ["paper N-R final", "paper N-R error", "paper RLS final", "paper RLS error"]
    rows = []
    for j, joint in enumerate(joints):
        row: list[Any] = [joint, _fmt(runs[0].q_initial_rad[j]), _fmt(runs[0].q_desired_rad[j])]
        for lab in labels:
            m = report[lab]["joints"][joint]
            row += [_fmt(m["final_rad"]), _fmt(m["final_error_rad"], ".2e")]
        pj = _paper_joint(joint)
        for mode in ("nr", "rls"):
            t2 = PAPER["table_ii"][mode]
            row += [_fmt(t2["final_rad"][pj]), _fmt(t2["final_error_rad"][pj])] if pj is not None else ["–", "–"]
        rows.append(row)
    md += [_table(header, rows), ""]
    if any(r.q_true_rad is not None for r in runs):
        md += ["Final errors of the true state (measurement model on): " + "; ".join(
            f"{r.label}: " + ", ".join(_fmt(report[r.label]["joints"][jn].get("final_error_true_rad"), ".2e")
                                       for jn in joints) for r in runs if r.q_true_rad is not None), ""]

    md += ["## Table III — squares of angular velocity errors", "",
           "Ours: mean over the run of (qd_ref − qd)² in rad²/s² (and dt·Σ in rad²/s); paper: as printed.", ""]
    header = ["row"] + list(joints)
    rows = []
    for lab in labels:
        rows.append([f"{lab} mean (rad²/s²)"] + [_fmt(report[lab]["joints"][jn]["vel_err_sq_mean_rad2_s2"], ".4g")
                                                 for jn in joints])
        rows.append([f"{lab} dt·Σ (rad²/s)"] + [_fmt(report[lab]["joints"][jn]["vel_err_sq_integral_rad2_s"], ".4g")
                                                for jn in joints])
    for mode, name in (("nr", "paper N-R"), ("rls", "paper RLS")):
        vals = PAPER["table_iii"][mode]
        rows.append([name] + [_fmt(vals[_paper_joint(jn)]) if _paper_joint(jn) is not None else "–" for jn in joints])
    md += [_table(header, rows), ""]

    md += ["## Table IV — end-effector position error and processing time", ""]
    rows = []
    for r in runs:
        o = report[r.label]["overall"]
        rows.append([r.label, _fmt(o.get("ee_final_error_mm")), _fmt(o.get("ee_rms_error_mm")),
                     _fmt(o.get("ee_max_error_mm")), _fmt(o["processing_time_ms"], ".1f")])
    for mode, name in (("nr", "paper N-R"), ("rls", "paper RLS")):
        t4 = PAPER["table_iv"][mode]
        rows.append([name, _fmt(t4["ee_error_mm"]), "–", "–", _fmt(t4["processing_time_ms"], ".0f")])
    md += [_table(["run", "final (mm)", "RMS over run (mm)", "max over run (mm)", "processing (ms)"], rows), "",
           "Processing time is the sum of the controllers' own step times (status solve_time_us, all joints); "
           "it excludes the simulator and messaging.", ""]

    md += ["## Tracking, effort and torque limits (not in the paper)", ""]
    for r in runs:
        md += [f"### {r.label}", ""]
        rows = []
        for jn in joints:
            m = report[r.label]["joints"][jn]
            rows.append([jn, _fmt(m["track_rms_motion_rad"], ".2e"), _fmt(m["track_max_motion_rad"], ".2e"),
                         _fmt(m["track_rms_run_rad"], ".2e"), _fmt(m["track_max_run_rad"], ".2e"),
                         _fmt(m["effort_rms_nm"], ".3g"), _fmt(m["effort_max_abs_nm"], ".3g"),
                         _fmt(m["effort_sq_integral_nm2_s"], ".4g"), _fmt(m["tau_max_nm"], ".3g"),
                         _fmt(m["time_at_limit_s"], ".4g")])
        md += [_table(["joint", "RMS e motion (rad)", "max |e| motion (rad)", "RMS e run (rad)", "max |e| run (rad)",
                       "RMS tau (N m)", "max |tau| (N m)", "∫tau² dt (N²m²s)", "tau_max (N m)", "at limit (s)"],
                      rows), ""]

    md += ["## Controller solver statistics (not in the paper)", ""]
    for r in runs:
        md += [f"### {r.label}", ""]
        rows = []
        for key in list(joints) + ["overall"]:
            m = report[r.label]["overall"] if key == "overall" else report[r.label]["joints"][key]
            rows.append([key, _fmt(m["status_count"], ".0f"), _fmt(m["iterations_mean"], ".3f"),
                         _fmt(m["iterations_max"], ".0f"), _fmt(m["converged_pct"], ".2f"),
                         _fmt(m["fallback_count"], ".0f"), _fmt(m["solve_time_mean_us"], ".1f"),
                         _fmt(m["solve_time_p50_us"], ".1f"),
                         _fmt(m["solve_time_p90_us"], ".1f"), _fmt(m["solve_time_p99_us"], ".1f"),
                         _fmt(m["solve_time_max_us"], ".1f"), _fmt(m["solve_time_total_ms"], ".1f")])
        md += [_table(["joint", "steps", "N-R it. mean", "it. max", "converged %", "fallbacks", "mean (µs)", "p50 (µs)",
                       "p90 (µs)", "p99 (µs)", "max (µs)", "total (ms)"], rows), ""]

    md += ["## Real time and safety (the simulator's counters)", "",
           "Deadline misses: steps whose command set was incomplete at their wall-clock deadline (real time); "
           "late commands: commands applied later than the state they answer; latency: wall time from "
           "publishing a state to the last command answering it. – = not reported (offline run, or "
           "/diagnostics not recorded).", ""]
    rows = []
    for r in runs:
        rt = report[r.label]["realtime"]
        lat = rt["latency_us"]
        known = [v for v in rt["saturation"].values() if v is not None]
        safety = "–" if rt["safety"]["tripped"] is None else (
            f"stopped at {_fmt(rt['safety']['t_s'], '.3f')} s: {rt['safety']['reason']}" if rt["safety"]["tripped"]
            else "not tripped")
        rows.append([r.label, rt["stepping"] or "–", _fmt(rt["steps"], ".0f"), _fmt(rt["deadline_misses"], ".0f"),
                     _fmt(rt["late_commands"], ".0f"), _fmt(lat["p50"], ".0f"), _fmt(lat["p99"], ".0f"),
                     _fmt(lat["max"], ".0f"), _fmt(rt["overruns"], ".0f"), _fmt(sum(known) if known else None, ".0f"),
                     safety, "valid" if report[r.label]["valid"] else "INVALID"])
    md += [_table(["run", "stepping", "steps", "deadline misses", "late commands", "latency p50 (µs)",
                   "latency p99 (µs)", "latency max (µs)", "overruns", "saturated commands", "safety", "verdict"],
                  rows), ""]

    if margins:
        from gpc_bringup.nominal_models import margins_markdown

        md += ["## Nominal loop margins (not in the paper)", "",
               "Each controller on its own fixed model, unconstrained (docs/margins.md): the largest closed-loop "
               "pole modulus (T's roots included), the factors on the loop gain (up and down) and the phase and "
               "extra dead time that make it unstable, and the gain crossover of the phase margin. Settings: "
               + "; ".join(dict.fromkeys(m.settings for m in margins)) + ".", "",
               margins_markdown(margins), ""]
    md += ["## Figures", ""]
    for name, path in figures.items():
        md += [f"![{name}]({Path(path).relative_to(out).as_posix()})", ""]
    if extra:
        md += ["## Configuration and extra data", "", "```json", json.dumps(_clean(extra), indent=2, sort_keys=True),
               "```", ""]
    return "\n".join(md)


def build_report(
    runs: Sequence[RunData], out_dir: str | Path, *, extra: dict | None = None,
    fk: ForwardKinematics | None = None, robot_file: str | Path | None = None, figures: bool = True,
    allow_short: bool = False, nominal_margins: Sequence[NominalMargins] = (),
) -> dict:
    """Compute every metric of ``runs``, write ``report.md``, ``report.json`` and the figures.

    Parameters
    ----------
    runs : sequence of RunData
        Runs with unique labels (not ``"paper"``, ``"meta"``, ``"extra"``) and equal joint names.
    out_dir : str or pathlib.Path
        Created if needed; figures go to ``out_dir/figures``.
    extra : dict, optional
        JSON-serialisable data stored under ``"extra"`` and printed in the report (e.g. the config).
    fk : callable, optional
        Forward kinematics for Table IV; default
        :func:`gpc_bringup.metrics.robot_forward_kinematics` of ``robot_file``.
    robot_file : str or pathlib.Path, optional
        Robot YAML for the default ``fk``.
    figures : bool
        Write the figures (default True).
    allow_short : bool
        A run that ended before the motion ended stays valid (``--allow-short``); the reason is
        kept under ``"allowed_reasons"``.
    nominal_margins : sequence of NominalMargins, optional
        The controllers' nominal loop margins (:func:`gpc_bringup.nominal_models.config_margins`):
        stored under ``"nominal_margins"`` -> joint -> figure, and tabled in ``report.md``.

    Returns
    -------
    dict
        The content of ``report.json``.
    """
    _check_runs(runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if fk is None:
        from gpc_bringup.metrics import robot_forward_kinematics

        fk = robot_forward_kinematics(robot_file)
    verdicts = judge_runs(runs, allow_short=allow_short)
    report: dict[str, Any] = {"valid": all(v.valid for v in verdicts.values()),
                              "invalid_reasons": overall_reasons(verdicts)}
    for r in runs:
        v = verdicts[r.label]
        metrics = compute_metrics(r, fk)
        report[r.label] = {"label": metrics.pop("label"), "mode": metrics.pop("mode"), "valid": v.valid,
                           "invalid_reasons": list(v.invalid_reasons), "allowed_reasons": list(v.allowed_reasons),
                           "realtime": realtime_summary(r), **metrics}
    fig_paths: dict[str, Path] = {}
    if figures:
        from gpc_bringup.figures import make_figures

        fig_paths = make_figures(runs, out / "figures", fk=fk)
    report["paper"] = PAPER
    report["meta"] = {
        "definitions": dict(DEFINITIONS),
        "paper_notes": PAPER_NOTES,
        "labels": [r.label for r in runs],
        "joints": list(runs[0].joint_names),
        "figures": {k: Path(v).relative_to(out).as_posix() for k, v in fig_paths.items()},
    }
    report["extra"] = extra or {}
    if nominal_margins:
        report["nominal_margins"] = {m.joint: m.as_dict() for m in nominal_margins}
    report = _clean(report)
    (out / "report.json").write_text(json.dumps(report, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    (out / "report.md").write_text(_markdown(runs, report, fig_paths, out, extra, nominal_margins), encoding="utf-8")
    return report


def verdict_lines(report: dict, *, markdown: bool = False) -> list[str]:
    """``INVALID`` and the reasons (one line each) when a run of ``report`` is invalid, else one "valid" line."""
    labels = report.get("meta", {}).get("labels") or [k for k in report if k not in RESERVED_KEYS]
    allowed = [f"{lab}: {a}" for lab in labels for a in report[lab].get("allowed_reasons", [])]
    bullet = "- " if markdown else "  - "
    if report.get("valid", True):
        lines = ["**Every run is valid.**" if markdown else "every run is valid"]
    else:
        lines = ["**INVALID** — the results below do not meet the run's contract:" if markdown
                 else "INVALID: the results below do not meet the run's contract:"]
        lines += [bullet + reason for reason in report.get("invalid_reasons", [])]
    if allowed:
        lines.append("Permitted by --allow-short:" if markdown else "permitted by --allow-short:")
        lines += [bullet + reason for reason in allowed]
    return lines


def summary_table(report: dict) -> str:
    """A compact terminal table of the headline numbers of every run in ``report`` (and the paper's).

    It starts with :func:`verdict_lines` and shows each run's deadline misses and p99
    state-to-command latency (– when unknown).
    """
    labels = report.get("meta", {}).get("labels") or [k for k in report if k not in RESERVED_KEYS]
    cols = [("max|final err| rad", "final_error_max_abs_rad", ".2e"),
            ("max TabIII rad2/s2", "vel_err_sq_mean_max_rad2_s2", ".3e"),
            ("EE final mm", "ee_final_error_mm", ".4f"),
            ("EE RMS mm", "ee_rms_error_mm", ".4f"),
            ("proc ms", "processing_time_ms", ".1f"),
            ("NR it mean", "iterations_mean", ".2f"),
            ("conv %", "converged_pct", ".1f"),
            ("p99 us", "solve_time_p99_us", ".1f")]
    header = ["run"] + [c[0] for c in cols] + ["misses", "lat p99 us", "verdict"]
    rows = []
    for lab in labels:
        o = report[lab]["overall"]
        rt = report[lab].get("realtime") or {}
        rows.append([f"{lab} ({report[lab]['mode']})"] + [_fmt(o.get(key), spec) for _, key, spec in cols]
                    + [_fmt(rt.get("deadline_misses"), ".0f"), _fmt((rt.get("latency_us") or {}).get("p99"), ".0f"),
                       "valid" if report[lab].get("valid", True) else "INVALID"])
    paper = report.get("paper", PAPER)
    for mode in ("nr", "rls"):
        t2 = paper["table_ii"][mode]["final_error_rad"]
        rows.append([f"paper {mode}", _fmt(max(abs(v) for v in t2), ".2e"),
                     _fmt(max(paper["table_iii"][mode]), ".3e"), _fmt(paper["table_iv"][mode]["ee_error_mm"], ".4f"),
                     "–", _fmt(paper["table_iv"][mode]["processing_time_ms"], ".1f"), "–", "–", "–", "–", "–", ""])
    widths = [max(len(str(r[i])) for r in [header] + rows) for i in range(len(header))]
    lines = ["  ".join(str(c).rjust(w) if i else str(c).ljust(w) for i, (c, w) in enumerate(zip(row, widths)))
             for row in [header] + rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(verdict_lines(report) + lines)


def _unique_label(label: str, taken: set[str]) -> str:
    if label not in taken and label not in RESERVED_KEYS:
        return label
    k = 2
    while f"{label}-{k}" in taken:
        k += 1
    return f"{label}-{k}"


def main(argv: Sequence[str] | None = None) -> int:
    """``gpc_report BAG [BAG ...] -o DIR [--robot-file YAML] [--no-figures]``; exit 2 on a bad bag."""
    parser = argparse.ArgumentParser(prog="gpc_report", description=__doc__.splitlines()[0])
    parser.add_argument("bags", nargs="+", metavar="BAG", help="recorded MCAP bag (file or directory), one per run")
    parser.add_argument("-o", "--out-dir", required=True, metavar="DIR", help="output directory of the report")
    parser.add_argument("--robot-file", default=None, help="robot YAML (torque limits, kinematics)")
    parser.add_argument("--label", action="append", default=None,
                        help="label of each bag's run, in order (default: its mode)")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--allow-short", action="store_true",
                        help="a run that ended before the motion ended is still valid (nothing else is permitted)")
    args = parser.parse_args(argv)
    if args.label is not None and len(args.label) != len(args.bags):
        parser.error(f"{len(args.label)} --label given for {len(args.bags)} bags")
    from gpc_bringup.errors import UserPathError
    from gpc_bringup.user_paths import check_output_dir

    try:
        check_output_dir(args.out_dir, "-o")
    except UserPathError as exc:
        print(f"gpc_report: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    runs: list[RunData] = []
    taken: set[str] = set()
    for i, bag in enumerate(args.bags):
        try:
            run = run_data_from_bag(bag, robot_file=args.robot_file)
        except (RunDataError, OSError, ValueError) as exc:
            print(f"gpc_report: cannot load bag {bag!r}: {exc}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
        wanted = args.label[i] if args.label else run.label
        run.label = _unique_label(wanted, taken)
        taken.add(run.label)
        runs.append(run)
    try:
        report = build_report(runs, args.out_dir, robot_file=args.robot_file, figures=not args.no_figures,
                              extra={"bags": [str(Path(b).resolve()) for b in args.bags]}, allow_short=args.allow_short)
    except ValueError as exc:
        print(f"gpc_report: cannot build the report in {args.out_dir!r}: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    except OSError as exc:
        print(f"gpc_report: cannot write the report in {args.out_dir!r}: {(exc.strerror or str(exc)).lower()}",
              file=sys.stderr)
        return EXIT_RUN_FAILED
    print(summary_table(report))
    print(f"report written to {Path(args.out_dir) / 'report.md'}")
    return EXIT_OK if report["valid"] else EXIT_RUN_INVALID


if __name__ == "__main__":
    sys.exit(main())
