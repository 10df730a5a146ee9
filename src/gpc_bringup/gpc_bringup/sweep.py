"""Parameter sweeps of the offline engine: a grid of runs on a local process pool or a Dask cluster.

``gpc_experiment --offline --sweep FILE`` runs every point of the grid in ``FILE`` with
:func:`gpc_bringup.offline.run_offline` and writes one row per point to ``OUT/sweep.csv``, then
robustness maps to ``OUT/figures/`` and a summary ``OUT/sweep.md`` (:mod:`gpc_bringup.sweep_figures`).

The sweep file reads like the grid; every combination of the ``grid`` values is one point::

    duration: 10.0                       # optional, s of simulated time (default: the config's)
    grid:
      mode: [nr, rls]                    # optional; default: the config's /gpc/* mode
      puma_sim:payload_mass: [0.0, 5.0, 10.0]
      /gpc/*:lambda: [1.0e-8, 1.0e-6]    # a scalar for a list parameter means a one-element list
      puma_sim:measurement.seed: [1, 2]  # noise realisations are axes of the grid too
    maps:                                # optional: the axis pairs to draw (default: every pair)
      - [puma_sim:payload_mass, /gpc/*:lambda]

Keys are ``mode`` or ``<node>:<parameter>`` with the node spelled as in a parameter file
(``puma_sim``, ``trajectory_publisher``, ``/gpc/*`` or ``/gpc/jointN``).

Engines (one function, :func:`run_point`, computes a point on all of them):

- ``--workers 1``: the points run one after the other in this process (the reference);
- ``--workers N`` (default: the cores this process may use): a local
  :class:`concurrent.futures.ProcessPoolExecutor`; a worker process that dies is replaced and
  its point run again (at most :data:`MAX_ATTEMPTS` times);
- ``--scheduler tcp://HOST:PORT``: a running Dask distributed cluster; Dask reschedules the
  points of a worker that dies (``distributed.scheduler.allowed-failures``).

A point depends only on the sweep file and the parameter files (sent to the workers as text) -
the noise seeds are parameters of the grid - so its row is the same, bit for bit, on any engine,
with any number of workers and in any order of completion; only ``wall_s`` and ``worker`` differ.
Rows are appended to ``OUT/sweep.csv`` (flushed and fsynced) as they arrive; at the end the file
is rewritten in grid order. ``--resume`` keeps the rows of an earlier run of the same sweep in
``OUT`` and runs only the missing or failed points. A point that raises is a row with its
``error``; the sweep exits :data:`~gpc_msgs_py.contract.EXIT_RUN_FAILED` if any point failed.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import yaml

from gpc_bringup.errors import OutputLockedError
from gpc_bringup.offline import OfflineError, load_experiment, run_offline
from gpc_bringup.outdir import OutputLock, prepare_out, replace_text
from gpc_msgs_py.contract import (
    CONTROLLER_NAMESPACE,
    EXIT_CONFIG_ERROR,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_RUN_FAILED,
    JOINT_NAMES,
    SIM_NODE,
    TRAJECTORY_NODE,
)
from gpc_msgs_py.params import closest

MODES: tuple[str, ...] = ("nr", "rls")
SWEEP_FILE_KEYS: tuple[str, ...] = ("duration", "grid", "maps")
MAX_ATTEMPTS = 3
"""Times a point may take its local worker process down before it is recorded as failed."""

METRIC_COLUMNS: dict[str, str] = {
    "final_error_rad_max": "final_error_max_abs_rad",
    "track_max_rad": "track_max_motion_max_rad",
    "track_rms_rad": "track_rms_motion_max_rad",
    "time_at_limit_s": "time_at_limit_max_s",
    "track_max_run_rad": "track_max_run_max_rad",
    "vel_err_sq_mean_rad2_s2": "vel_err_sq_mean_max_rad2_s2",
    "ee_final_error_mm": "ee_final_error_mm",
    "ee_max_error_mm": "ee_max_error_mm",
    "effort_max_abs_nm": "effort_max_abs_max_nm",
    "iterations_max": "iterations_max",
    "fallback_count": "fallback_count",
    "final_error_true_rad_max": "final_error_true_max_abs_rad",
}
"""Sweep column -> key of ``compute_metrics(run)["overall"]`` (:mod:`gpc_bringup.metrics`)."""

COLUMN_DEFINITIONS: dict[str, str] = {
    "point": "index of the point in the grid (the last axis varies fastest)",
    "mode": "controller mode of the point",
    "final_error_rad_max": "max over joints of |desired - final| (Table II), rad",
    "track_max_rad": "max over joints of max |q_ref - q| during the motion (t <= move end), rad",
    "track_rms_rad": "max over joints of the RMS of q_ref - q during the motion, rad",
    "time_at_limit_s": "max over joints of the time with |tau| at the torque limit, s",
    "track_max_run_rad": "max over joints of max |q_ref - q| over the whole run, rad",
    "vel_err_sq_mean_rad2_s2": "max over joints of the Table III mean of (qd_ref - qd)^2, rad^2/s^2",
    "ee_final_error_mm": "Table IV final flange position error, mm",
    "ee_max_error_mm": "max over the run of the flange position error, mm",
    "effort_max_abs_nm": "max over joints of max |tau|, N m",
    "iterations_max": "max Newton-Raphson iterations of any step (0 in RLS mode)",
    "fallback_count": "steps whose solver fell back, all joints",
    "final_error_true_rad_max": "as final_error_rad_max on the true state (only with a sensor model)",
    "valid": "1 if the safety layer did not stop the arm and every state and torque is finite, within the "
             "joint's position range and below qd_max",
    "invalid_reasons": "why valid is 0",
    "wall_s": "wall time of the point on its worker, s (not deterministic)",
    "worker": "host:pid of the process that ran the point (not deterministic)",
    "error": "empty when the point ran; else the exception, one line",
    "point_id": "digest of the point's mode and values (what --resume matches)",
}
NON_DETERMINISTIC_COLUMNS: tuple[str, ...] = ("wall_s", "worker")


class SweepError(OfflineError):
    """The sweep file, its grid or the sweep's command line cannot describe a sweep."""


class SweepInterrupted(RuntimeError):
    """Ctrl-C or SIGTERM during a sweep."""


# --------------------------------------------------------------------------------------------
# the sweep file


@dataclass(frozen=True)
class SweepAxis:
    """One swept key: its values as written in the sweep file and as handed to the node."""

    key: str
    node: str
    param: str
    values: tuple[Any, ...]
    run_values: tuple[Any, ...]


@dataclass(frozen=True)
class PointTask:
    """Everything a worker needs to compute one point (picklable, no paths of this machine)."""

    index: int
    point_id: str
    mode: str
    overrides: dict[str, dict[str, Any]]
    duration_s: float | None
    config: tuple[tuple[str, str], ...]
    """The parameter files, layered in order, as (file name, text)."""
    values: tuple[tuple[str, Any], ...]
    """The swept keys other than ``mode`` with their values as written in the sweep file."""


@dataclass
class SweepSpec:
    """A parsed, checked sweep: its axes, points and the digest that ``--resume`` compares."""

    path: Path
    axes: tuple[SweepAxis, ...]
    modes: tuple[str, ...]
    mode_swept: bool
    duration_s: float | None
    maps: tuple[tuple[str, str | None], ...]
    tasks: tuple[PointTask, ...]
    digest: str

    @property
    def columns(self) -> list[str]:
        """The CSV columns, in order."""
        return ["point", "mode", *(a.key for a in self.axes), *METRIC_COLUMNS, "valid", "invalid_reasons",
                "wall_s", "worker", "error", "point_id"]


def cell(value: Any) -> str:
    """How a swept value is written in the CSV: scalars as Python prints them, lists as JSON."""
    if isinstance(value, (list, tuple)):
        return json.dumps(list(value))
    return str(value)


def _where(path: Path) -> str:
    return f"sweep file {path}"


def _known_parameters(node: str) -> list[str]:
    """The parameters of ``node`` that the offline engine reads (a node's table when it has one)."""
    if node == SIM_NODE:
        from puma_sim.setup_from_parameters import MODEL_PARAMETER_DEFAULTS

        return [*MODEL_PARAMETER_DEFAULTS, "duration"]
    if node == TRAJECTORY_NODE:
        from trajectory_publisher.parameters import PLAN_PARAMETERS

        return [*PLAN_PARAMETERS, "joints", "robot_file"]
    from gpc_controller.parameters import PARAMETERS

    return [p for p in PARAMETERS if p != "mode"]


def _node_of(key: str, path: Path) -> tuple[str, str]:
    node, _, param = key.rpartition(":")
    name = "/" + node.strip("/")
    controllers = {f"{CONTROLLER_NAMESPACE}/{j}" for j in JOINT_NAMES} | {f"{CONTROLLER_NAMESPACE}/*"}
    if name not in (SIM_NODE, TRAJECTORY_NODE) and name not in controllers:
        raise SweepError(f"{_where(path)}: grid key {key!r}: node {node!r} is not one of puma_sim, "
                         f"trajectory_publisher, /gpc/* or /gpc/joint1../gpc/joint6")
    if param == "mode" and name in controllers:
        raise SweepError(f"{_where(path)}: grid key {key!r}: sweep the controller mode with the 'mode' axis")
    known = _known_parameters(name)
    if param not in known:
        near = closest(param, known)
        hint = f"; did you mean {node}:{near}?" if near else ""
        raise SweepError(f"{_where(path)}: grid key {key!r}: {param!r} is not a parameter of {node} "
                         f"that the offline engine reads{hint}")
    return name, param


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, (list, tuple)):
        return "list"
    return type(value).__name__


def _base_value(params: Any, node: str, param: str) -> Any:
    if node == SIM_NODE:
        from puma_sim.setup_from_parameters import MODEL_PARAMETER_DEFAULTS

        return params.sim.get(param, MODEL_PARAMETER_DEFAULTS.get(param, 10.0))
    if node == TRAJECTORY_NODE:
        from trajectory_publisher.parameters import PARAMETERS as TRAJECTORY_PARAMETERS

        return params.trajectory.get(param, TRAJECTORY_PARAMETERS[param].default)
    from gpc_controller.parameters import parameter_default

    block = params.controllers[JOINT_NAMES[0] if node.endswith("*") else node.rsplit("/", 1)[1]]
    return block.get(param, parameter_default(param))


def _run_value(key: str, value: Any, base: Any, path: Path) -> Any:
    """``value`` as the node receives it: a scalar for a list parameter becomes a one-element list,
    an integer for a float parameter a float; anything of another kind is refused."""
    kind, base_kind = _kind(value), _kind(base)
    if base is None or kind == base_kind:
        if kind == "number" and isinstance(base, float):
            return float(value)
        if kind == "list" and isinstance(base, (list, tuple)) and base and isinstance(base[0], float):
            if all(_kind(v) == "number" for v in value):
                return [float(v) for v in value]
        return value
    if base_kind == "list" and kind == "number":
        return [float(value)] if (not base or isinstance(base[0], float)) else [value]
    raise SweepError(f"{_where(path)}: grid key {key!r}: value {value!r} is a {kind}, "
                     f"the parameter is a {base_kind} (e.g. {base!r})")


def _axis_values(key: str, values: Any, path: Path) -> tuple[Any, ...]:
    if not isinstance(values, list) or not values:
        raise SweepError(f"{_where(path)}: grid key {key!r} must be a non-empty list of values, got {values!r}")
    seen: set[str] = set()
    for v in values:
        if cell(v) in seen:
            raise SweepError(f"{_where(path)}: grid key {key!r}: value {v!r} appears twice")
        seen.add(cell(v))
        if isinstance(v, float) and not math.isfinite(v):
            raise SweepError(f"{_where(path)}: grid key {key!r}: value {v!r} is not finite")
    return tuple(values)


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def load_sweep(path: str | Path, config: Sequence[str | Path], *, duration_s: float | None = None) -> SweepSpec:
    """Parse and check a sweep file against the parameter files ``config``; build its points.

    ``duration_s`` (``--duration``) beats the sweep file's ``duration``, which beats the config's.

    Raises
    ------
    SweepError
        A one-line message naming the file, the key and the value: unreadable file, unknown top-level
        key, a grid key that names no node or no parameter the offline engine reads, an empty or
        repeated value, a value of the wrong kind, a mode other than nr/rls, a bad ``duration`` or
        ``maps`` entry.
    """
    path = Path(path)
    try:
        text = path.read_text()
        doc = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"cannot read sweep file {path}: {exc}") from None
    except yaml.YAMLError as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        raise SweepError(f"{_where(path)} is not valid YAML{at}: {first}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("grid"), dict) or not doc["grid"]:
        raise SweepError(f"{_where(path)} needs a non-empty 'grid' mapping of key: [values]")
    for key in doc:
        if key not in SWEEP_FILE_KEYS:
            near = closest(str(key), SWEEP_FILE_KEYS)
            raise SweepError(f"{_where(path)}: unknown key {key!r} (expected {', '.join(SWEEP_FILE_KEYS)})"
                             + (f"; did you mean {near}?" if near else ""))
    duration = doc.get("duration")
    if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                 or not math.isfinite(duration) or duration <= 0):
        raise SweepError(f"{_where(path)}: duration={duration!r} must be a positive number of seconds")
    if duration_s is not None:
        duration = duration_s
    config_paths = [Path(c) for c in config]
    try:
        params = load_experiment(config_paths)
        layers = tuple((p.name, p.read_text()) for p in config_paths)
    except (OSError, ValueError) as exc:
        raise SweepError(str(exc)) from None

    grid: dict[str, Any] = doc["grid"]
    modes: tuple[str, ...] = (str(params.controllers[JOINT_NAMES[0]].get("mode", "nr")),)
    axes: list[SweepAxis] = []
    for key, raw in grid.items():
        key = str(key)
        values = _axis_values(key, raw, path)
        if key == "mode":
            for m in values:
                if m not in MODES:
                    raise SweepError(f"{_where(path)}: grid key 'mode': value {m!r} is not one of {list(MODES)}")
            modes = tuple(values)
            continue
        if ":" not in key:
            raise SweepError(f"{_where(path)}: grid key {key!r} must be 'mode' or '<node>:<parameter>'")
        node, param = _node_of(key, path)
        if node == SIM_NODE and param == "duration":
            for v in values:
                if _kind(v) != "number" or v <= 0:
                    raise SweepError(f"{_where(path)}: grid key {key!r}: value {v!r} must be a positive number of seconds")
        base = _base_value(params, node, param)
        axes.append(SweepAxis(key, node, param, values, tuple(_run_value(key, v, base, path) for v in values)))
    if modes[0] not in MODES:
        raise SweepError(f"config: /gpc/* mode={modes[0]!r} is not one of {list(MODES)}")
    mode_swept = "mode" in grid

    keys = [a.key for a in axes]
    maps: list[tuple[str, str | None]] = []
    if doc.get("maps") is not None:
        if not isinstance(doc["maps"], list):
            raise SweepError(f"{_where(path)}: maps={doc['maps']!r} must be a list of [x key, y key] pairs")
        for pair in doc["maps"]:
            if not (isinstance(pair, list) and len(pair) == 2 and all(p in keys for p in pair) and pair[0] != pair[1]):
                raise SweepError(f"{_where(path)}: maps entry {pair!r} must be two different swept keys of {keys}")
            maps.append((pair[0], pair[1]))
    else:
        multi = [a.key for a in axes if len(a.values) > 1]
        maps = list(itertools.combinations(multi, 2)) or [(k, None) for k in multi[:1]]

    # Grid order: the axes as written (mode where it is written), the last varying fastest.
    order = list(grid)
    by_key = {a.key: a for a in axes}
    choices = [range(len(modes)) if k == "mode" else range(len(by_key[str(k)].values)) for k in order]
    tasks: list[PointTask] = []
    for index, combo in enumerate(itertools.product(*choices)):
        pick = dict(zip(map(str, order), combo))
        mode = modes[pick["mode"]] if mode_swept else modes[0]
        overrides: dict[str, dict[str, Any]] = {}
        point_values: list[tuple[str, Any]] = []
        for a in axes:
            i = pick[a.key]
            overrides.setdefault(a.node, {})[a.param] = a.run_values[i]
            point_values.append((a.key, a.values[i]))
        point_id = _digest([mode, [(k, cell(v)) for k, v in point_values]])[:16]
        tasks.append(PointTask(index=index, point_id=point_id, mode=mode, overrides=overrides,
                               duration_s=None if duration is None else float(duration), config=layers,
                               values=tuple(point_values)))
    digest = _digest({"grid": [(k, [cell(v) for v in (modes if k == "mode" else by_key[str(k)].values)])
                               for k in order],
                      "duration": duration, "config": layers})
    return SweepSpec(path=path, axes=tuple(axes), modes=modes, mode_swept=mode_swept,
                     duration_s=None if duration is None else float(duration), maps=tuple(maps),
                     tasks=tuple(tasks), digest=digest)


# --------------------------------------------------------------------------------------------
# one point (runs on the workers)


def worker_label() -> str:
    """``host:pid`` of this process."""
    return f"{socket.gethostname()}:{os.getpid()}"


def run_validity(run: Any, robot: Any) -> list[str]:
    """Why the run is not valid: the simulator's safety stop (when the engine has one), non-finite
    values, a joint outside its position range or above qd_max."""
    reasons = []
    trip = getattr(run, "safety_trip", None)
    if trip is not None:
        reasons.append(f"safety stop: {getattr(trip, 'reason', trip)}")
    for name, arr in (("q", run.q_rad), ("qd", run.qd_rad_s), ("tau", run.tau_nm)):
        if not np.all(np.isfinite(arr)):
            reasons.append(f"non-finite {name}")
    if reasons:
        return reasons
    for j, joint in enumerate(run.joint_names):
        lo, hi = float(np.min(run.q_rad[:, j])), float(np.max(run.q_rad[:, j]))
        if lo < robot.q_min_rad[j] or hi > robot.q_max_rad[j]:
            reasons.append(f"{joint} left [{robot.q_min_rad[j]:.4g}, {robot.q_max_rad[j]:.4g}] rad ({lo:.4g}..{hi:.4g})")
        qd = float(np.max(np.abs(run.qd_rad_s[:, j])))
        if qd > robot.qd_max_rad_s[j]:
            reasons.append(f"{joint} |qd| {qd:.4g} rad/s above qd_max {robot.qd_max_rad_s[j]:.4g}")
    return reasons


def _error_text(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def failed_row(exc: BaseException | str, wall_s: float = float("nan"), worker: str = "") -> dict[str, Any]:
    """The result columns of a point that did not run to the end."""
    row: dict[str, Any] = {m: float("nan") for m in METRIC_COLUMNS}
    row.update(valid=0, invalid_reasons="", wall_s=wall_s, worker=worker,
               error=exc if isinstance(exc, str) else _error_text(exc))
    return row


def run_point(task: PointTask) -> dict[str, Any]:
    """Run one point offline and return its result columns (metrics, valid, wall_s, worker, error).

    The parameter files travel as text and are written to a temporary directory here, so a worker
    needs the workspace's packages but none of this machine's paths. Exceptions become the row's
    ``error``.
    """
    from gpc_bringup.metrics import compute_metrics, robot_forward_kinematics
    from puma_sim.robot import load_robot

    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="gpc_sweep_") as tmp:
            paths = []
            for i, (name, text) in enumerate(task.config):
                p = Path(tmp) / f"{i}_{name}"
                p.write_text(text)
                paths.append(p)
            params = load_experiment(paths, task.overrides)
            run = run_offline(paths, task.mode, duration_s=task.duration_s, overrides=task.overrides, label=task.mode)
        model_file = params.sim.get("model_file") or None
        overall = compute_metrics(run, robot_forward_kinematics(model_file))["overall"]
        reasons = run_validity(run, load_robot(model_file))
    except Exception as exc:  # a failed point is a row, whatever failed
        return failed_row(exc, time.perf_counter() - t0, worker_label())
    row: dict[str, Any] = {col: float(overall.get(key, float("nan"))) for col, key in METRIC_COLUMNS.items()}
    row.update(valid=0 if reasons else 1, invalid_reasons="; ".join(reasons), wall_s=time.perf_counter() - t0,
               worker=worker_label(), error="")
    return row


# --------------------------------------------------------------------------------------------
# engines

OnRow = Callable[[PointTask, dict[str, Any]], None]
Notify = Callable[[str], None]


class SerialEngine:
    """The reference engine: the points one after the other in this process."""

    def __init__(self) -> None:
        self.label = f"serial ({worker_label()})"
        self.workers = 1

    def run(self, tasks: Sequence[PointTask], on_row: OnRow, notify: Notify) -> None:
        for task in tasks:
            on_row(task, run_point(task))

    def close(self) -> None:
        pass


def _worker_signals() -> None:
    # The sweep process handles Ctrl-C for the whole pool and stops its workers with SIGTERM; a
    # forked worker must not inherit the sweep's own SIGTERM handler.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class LocalPoolEngine:
    """A local :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers`` processes.

    At most ``workers`` points are in flight, so all of them are running. When a worker process dies
    the pool breaks: every point in flight is resubmitted to a new pool, up to :data:`MAX_ATTEMPTS`
    times each, then recorded as failed.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.label = f"local process pool, {workers} workers"
        # fork starts a worker in milliseconds with the engine already imported, but is only safe
        # without other threads (the pool forks all its workers before starting its own thread);
        # a pool that replaces a broken one, with the old pool's queue threads about, uses forkserver.
        self._fork = threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods()
        import gpc_bringup.metrics  # noqa: F401  (imported once, before the workers fork)
        import puma_sim.robot  # noqa: F401
        self._forkserver = multiprocessing.get_context("forkserver")
        self._forkserver.set_forkserver_preload(["gpc_bringup.sweep", "gpc_bringup.metrics", "puma_sim.dynamics",
                                                 "gpc_controller.controller"])
        self._pools = 0
        self._pool: Any = None

    def _new_pool(self) -> Any:
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("fork") if self._fork and self._pools == 0 else self._forkserver
        self._pools += 1
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_worker_signals)

    def run(self, tasks: Sequence[PointTask], on_row: OnRow, notify: Notify) -> None:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        pending = deque(tasks)
        attempts: dict[int, int] = {}
        while pending:
            self._pool = self._new_pool()
            inflight: dict[Any, PointTask] = {}
            broken: list[PointTask] = []
            while pending or inflight:
                while pending and not broken and len(inflight) < self.workers:
                    task = pending.popleft()
                    try:
                        inflight[self._pool.submit(run_point, task)] = task
                    except BrokenProcessPool:
                        pending.appendleft(task)
                        broken.append(task)
                        break
                if not inflight:
                    break
                done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                for fut in done:
                    task = inflight.pop(fut)
                    try:
                        on_row(task, fut.result())
                    except BrokenProcessPool:
                        broken.append(task)
            self._pool.shutdown(wait=True)
            self._pool = None
            if not broken:
                continue
            lost = [t for t in broken if t not in pending]
            for task in lost:
                attempts[task.index] = attempts.get(task.index, 0) + 1
                if attempts[task.index] >= MAX_ATTEMPTS:
                    on_row(task, failed_row(f"WorkerDied: a worker process died while running this point "
                                            f"{MAX_ATTEMPTS} times"))
            retry = sorted((t for t in lost if attempts[t.index] < MAX_ATTEMPTS), key=lambda t: t.index)
            pending.extendleft(reversed(retry))
            notify(f"a worker process died; a new pool takes over, {len(retry)} point(s) that were in flight "
                   f"run again" + (f" (points {', '.join(str(t.index) for t in retry)})" if retry else ""))

    def close(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # Stop the points in flight now (the workers ignore SIGINT); their rows are lost, as promised.
        for proc in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(OSError):
                proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


class DaskEngine:
    """A running Dask distributed cluster at ``address`` (``dask scheduler`` + ``dask worker``)."""

    def __init__(self, address: str, connect_timeout_s: float = 10.0) -> None:
        from distributed import Client

        try:
            self.client = Client(address, timeout=f"{connect_timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler={address}: cannot reach the Dask scheduler: {_error_text(exc)}") from None
        self.address = address
        self.workers = len(self.client.scheduler_info().get("workers", {}))
        self.label = f"Dask cluster {address}, {self.workers} workers at start"
        self._futures: list[Any] = []

    def run(self, tasks: Sequence[PointTask], on_row: OnRow, notify: Notify) -> None:
        from distributed import as_completed

        if self.workers == 0:
            notify(f"the scheduler {self.address} has no workers yet; the points wait for one")
        by_key: dict[Any, PointTask] = {}  # keyed by the futures' keys
        for task in tasks:
            fut = self.client.submit(run_point, task, pure=False, key=f"gpc-sweep-{task.point_id}-{os.urandom(4).hex()}")
            by_key[fut.key] = task
            self._futures.append(fut)
        for fut in as_completed(self._futures, loop=self.client.loop):
            task = by_key[fut.key]
            try:
                row = fut.result()
            except Exception as exc:  # KilledWorker, a worker without the packages, ...
                row = failed_row(exc)
            on_row(task, row)
            fut.release()
        self._futures = []

    def close(self) -> None:
        if self._futures:
            with contextlib.suppress(Exception):
                self.client.cancel(self._futures)
        with contextlib.suppress(Exception):
            self.client.close()


def default_workers() -> int:
    """The number of cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def make_engine(workers: int | None, scheduler: str | None) -> SerialEngine | LocalPoolEngine | DaskEngine:
    """The engine for ``--workers`` / ``--scheduler``."""
    if scheduler is not None:
        return DaskEngine(scheduler)
    n = default_workers() if workers is None else workers
    return SerialEngine() if n == 1 else LocalPoolEngine(n)


# --------------------------------------------------------------------------------------------
# results on disk


def _csv_text(columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def read_rows(path: Path) -> list[dict[str, str]]:
    """The complete rows of a sweep CSV as strings (a line cut short by a crash is dropped)."""
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        fields = reader.fieldnames or []
        return [r for r in reader if None not in r and None not in r.values() and len(r) == len(fields)]


class ResultsFile:
    """``OUT/sweep.csv``: rows appended (flushed, fsynced) as they arrive, rewritten in grid order at the end."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        self.rows: dict[int, dict[str, Any]] = {}
        self._fh: io.TextIOWrapper | None = None
        self._writer: Any = None

    def start(self, kept: Mapping[int, Mapping[str, Any]]) -> None:
        """Write the header and the ``kept`` rows (a clean file even if the last one was cut), then append."""
        self.rows = {i: dict(r) for i, r in kept.items()}
        replace_text(self.path, _csv_text(self.columns, [self.rows[i] for i in sorted(self.rows)]))
        self._fh = self.path.open("a", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, lineterminator="\n")

    def append(self, index: int, row: Mapping[str, Any]) -> None:
        """Record one point's row and put it on disk now."""
        assert self._fh is not None
        self.rows[index] = dict(row)
        self._writer.writerow(row)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self, *, sort: bool) -> None:
        """Close; with ``sort`` rewrite the file with the rows in grid order."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if sort:
            replace_text(self.path, _csv_text(self.columns, [self.rows[i] for i in sorted(self.rows)]))


OUTPUT_NAMES: tuple[str, ...] = ("sweep.csv", "sweep.json", "sweep.md", "figures")


def move_aside(out: Path) -> Path | None:
    """Move an earlier sweep's outputs in ``out`` to ``out/previous-<time>/``; return where (``None``: none)."""
    return prepare_out(out, [], names=OUTPUT_NAMES)


@contextlib.contextmanager
def _out_lock(out: Path) -> Iterator[None]:
    """``out``'s :class:`~gpc_bringup.outdir.OutputLock` (the launcher's, when it runs the sweep)."""
    out.mkdir(parents=True, exist_ok=True)
    lock = OutputLock(out, reentrant=True)
    try:
        lock.acquire()
    except OutputLockedError as exc:
        raise SweepError(str(exc)) from None
    try:
        yield
    finally:
        lock.release()


def _manifest(spec: SweepSpec, config: Sequence[Path], engine: str) -> dict[str, Any]:
    return {
        "sweep_file": str(spec.path), "config": [str(c) for c in config], "digest": spec.digest,
        "points": len(spec.tasks), "duration_s": spec.duration_s, "modes": list(spec.modes),
        "mode_swept": spec.mode_swept, "axes": {a.key: [cell(v) for v in a.values] for a in spec.axes},
        "maps": [list(m) for m in spec.maps], "columns": spec.columns, "engine": engine,
    }


def resumable_rows(out: Path, spec: SweepSpec) -> dict[int, dict[str, str]]:
    """The finished rows of an earlier run of ``spec`` in ``out`` (failed ones are run again).

    Raises
    ------
    SweepError
        ``out`` holds the rows of another sweep (a different sweep file, config or duration).
    """
    csv_path, manifest_path = out / "sweep.csv", out / "sweep.json"
    if not csv_path.exists():
        return {}
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        raise SweepError(f"--resume: {csv_path} has no readable {manifest_path.name}; cannot tell which sweep "
                         f"wrote it (use another --out)") from None
    if manifest.get("digest") != spec.digest:
        raise SweepError(f"--resume: {csv_path} holds another sweep ({manifest.get('sweep_file')}, or the sweep "
                         f"file, config or duration changed since); use another --out or drop --resume")
    by_id = {t.point_id: t.index for t in spec.tasks}
    kept: dict[int, dict[str, str]] = {}
    for row in read_rows(csv_path):
        index = by_id.get(row.get("point_id", ""))
        if index is not None and row.get("error") == "" and list(row) == spec.columns:
            kept[index] = row
    return kept


# --------------------------------------------------------------------------------------------
# progress


@dataclass
class Progress:
    """Points done, failures, throughput and ETA on one line (redrawn on a terminal, every 5 s otherwise)."""

    total: int
    resumed: int
    workers: str
    stream: Any = field(default_factory=lambda: sys.stderr)
    interval_s: float = 5.0
    done: int = 0
    failed: int = 0
    invalid: int = 0
    t0: float = field(default_factory=time.monotonic)
    _last: float = 0.0

    def __post_init__(self) -> None:
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        """The progress line."""
        elapsed = time.monotonic() - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = self.total - self.resumed - self.done
        eta = f"{left / rate:.0f} s" if rate > 0 else "-"
        resumed = f" ({self.resumed} resumed)" if self.resumed else ""
        return (f"sweep: {self.resumed + self.done}/{self.total} points{resumed}, {self.failed} failed, "
                f"{self.invalid} invalid, {rate:.2f} points/s, ETA {eta}, {self.workers}")

    def update(self, task: PointTask, row: Mapping[str, Any]) -> None:
        """Count one finished point and redraw; a failure is printed on its own line."""
        self.done += 1
        if row.get("error"):
            self.failed += 1
            what = ", ".join([f"mode={task.mode}", *(f"{k}={cell(v)}" for k, v in task.values)])
            self.message(f"point {task.index} ({what}) failed: {row['error']}")
        elif not int(row.get("valid", 1)):
            self.invalid += 1
        self.show()

    def message(self, text: str) -> None:
        """A line of its own, above the progress line."""
        prefix = "\r" + " " * 100 + "\r" if self._tty else ""
        print(prefix + "  " + text, file=self.stream, flush=True)
        if self._tty:
            self.show(force=True)

    def show(self, force: bool = False) -> None:
        """Redraw (terminal) or print every ``interval_s``."""
        now = time.monotonic()
        if self._tty:
            print("\r  " + self.line().ljust(98), end="", file=self.stream, flush=True)
        elif force or now - self._last >= self.interval_s:
            print("  " + self.line(), file=self.stream, flush=True)
            self._last = now

    def end(self) -> None:
        """The final line."""
        if self._tty:
            print("\r  " + self.line().ljust(98), file=self.stream, flush=True)
        else:
            print("  " + self.line(), file=self.stream, flush=True)


# --------------------------------------------------------------------------------------------
# the sweep


@dataclass
class SweepResult:
    """What a sweep produced."""

    rows: list[dict[str, Any]]
    failed: int
    invalid: int
    resumed: int
    ran: int
    wall_s: float
    engine: str
    csv_path: Path
    figures: list[Path]
    summary: Path | None


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    def handler(signum: int, _frame: Any) -> None:
        raise SweepInterrupted(signal.Signals(signum).name)

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def run_sweep(config: Sequence[str | Path] | str | Path, sweep_file: str | Path, out: str | Path, *,
              workers: int | None = 1, scheduler: str | None = None, resume: bool = False,
              duration_s: float | None = None, figures: bool = True, progress: bool = True,
              csv_name: str = "sweep.csv") -> SweepResult:
    """Run the sweep of ``sweep_file`` over the parameter files ``config`` into ``out``.

    Writes ``out/sweep.csv`` (as the rows arrive, in grid order at the end), ``out/sweep.json``
    (what ``--resume`` checks) and, with ``figures``, ``out/figures/*.png`` and ``out/sweep.md``.
    Without ``resume`` an earlier sweep's outputs in ``out`` are moved to ``out/previous-<time>/``.

    Raises
    ------
    SweepError
        A bad sweep file, an unreachable scheduler, or ``--resume`` into another sweep's ``out``.
    SweepInterrupted
        Ctrl-C or SIGTERM; the rows written so far stay in ``out/sweep.csv``.
    """
    config_paths = [Path(config)] if isinstance(config, (str, Path)) else [Path(c) for c in config]
    if workers is not None and workers < 1:
        raise SweepError(f"--workers={workers} must be >= 1")
    spec = load_sweep(sweep_file, config_paths, duration_s=duration_s)
    out = Path(out)
    csv_path = out / csv_name
    t_start = time.monotonic()
    with _out_lock(out):
        kept = resumable_rows(out, spec) if resume else {}
        todo = [t for t in spec.tasks if t.index not in kept]
        engine = make_engine(workers, scheduler)  # an unreachable scheduler moves nothing aside
        if not resume:
            moved = move_aside(out)
            if moved is not None and progress:
                print(f"earlier sweep outputs in {out} moved to {moved}", file=sys.stderr)
        report = Progress(total=len(spec.tasks), resumed=len(kept), workers=engine.label,
                          stream=sys.stderr if progress else io.StringIO())
        if resume and progress:
            print(f"resuming {csv_path}: {len(kept)} of {len(spec.tasks)} points done, {len(todo)} to run",
                  file=sys.stderr)
        replace_text(out / "sweep.json", json.dumps(_manifest(spec, config_paths, engine.label), indent=2) + "\n")
        results = ResultsFile(csv_path, spec.columns)
        results.start(kept)

        def on_row(task: PointTask, row: dict[str, Any]) -> None:
            full = {"point": task.index, "mode": task.mode, **{k: cell(v) for k, v in task.values}, **row,
                    "point_id": task.point_id}
            results.append(task.index, full)
            report.update(task, row)

        interrupted = False
        try:
            with _sigterm_interrupts():
                report.show(force=True)
                engine.run(todo, on_row, report.message)
        except (KeyboardInterrupt, SweepInterrupted):
            interrupted = True
        finally:
            engine.close()
            results.close(sort=not interrupted)
        if interrupted:
            report.end()
            raise SweepInterrupted(f"{len(results.rows)} of {len(spec.tasks)} points are in {csv_path}; "
                                   f"rerun with --resume to run the rest")
        report.end()
    rows = [results.rows[i] for i in sorted(results.rows)]
    failed = sum(1 for r in rows if r.get("error"))
    invalid = sum(1 for r in rows if not r.get("error") and str(r.get("valid")) == "0")
    figs: list[Path] = []
    summary = None
    wall = time.monotonic() - t_start
    if figures:
        from gpc_bringup.sweep_figures import write_figures, write_summary

        figs = write_figures(out, csv_path)
        summary = write_summary(out, figs, wall_s=wall, csv_path=csv_path)
    return SweepResult(rows=rows, failed=failed, invalid=invalid, resumed=len(kept), ran=len(todo), wall_s=wall,
                       engine=engine.label, csv_path=csv_path, figures=figs, summary=summary)


# --------------------------------------------------------------------------------------------
# command line (gpc_experiment --offline --sweep FILE)


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the sweep options of ``gpc_experiment`` (with ``--offline --sweep FILE``)."""
    g = parser.add_argument_group("sweeps (--offline --sweep FILE)")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"local worker processes (default: the number of cores, {default_workers()} here; "
                        "1 = in this process, one point after the other)")
    g.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the points on this running Dask distributed cluster instead")
    g.add_argument("--resume", action="store_true",
                   help="keep the finished rows of OUT/sweep.csv and run only the missing or failed points")


def sweep_main(args: argparse.Namespace, config: Sequence[Path]) -> int:
    """``gpc_experiment --offline --sweep FILE``: run the sweep, print where the results are; the exit code."""
    try:
        if args.scheduler is not None and args.workers is not None:
            raise SweepError("--workers sets the local pool; with --scheduler the cluster's workers run the points")
        if args.scheduler is not None and "://" not in args.scheduler:
            raise SweepError(f"--scheduler={args.scheduler!r} must be an address such as tcp://HOST:PORT")
        result = run_sweep(config, args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                           resume=args.resume, duration_s=args.duration,
                           figures=not getattr(args, "no_report", False))
    except SweepInterrupted as exc:
        print(f"\ngpc_experiment: sweep interrupted: {exc}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except SweepError as exc:
        print(f"gpc_experiment: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    print(f"sweep: {len(result.rows)} points ({result.ran} run, {result.resumed} resumed), {result.failed} failed, "
          f"{result.invalid} invalid, {result.wall_s:.1f} s on {result.engine} -> {result.csv_path}")
    if result.summary is not None:
        print(f"sweep: {len(result.figures)} maps in {result.csv_path.parent / 'figures'}, summary {result.summary}")
    return EXIT_RUN_FAILED if result.failed else EXIT_OK
