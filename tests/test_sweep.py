"""Sweeps (``gpc_experiment --offline --sweep``): bad sweep files, failed points, a real Dask cluster,
a local worker killed mid-sweep, and ``--resume`` after the sweep itself was killed.

Every engine must give the same rows, bit for bit, as the in-process reference (``--workers 1``);
only ``wall_s`` and ``worker`` may differ. Points are short (0.3-0.5 s simulated) to keep this fast.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import pytest

from gpc_bringup.experiment import main as experiment_main
from gpc_bringup.outdir import OutputLock
from gpc_bringup.sweep import (
    METRIC_COLUMNS,
    NON_DETERMINISTIC_COLUMNS,
    SweepError,
    load_sweep,
    read_rows,
    run_sweep,
    worker_label,
)
from gpc_msgs_py.contract import EXIT_CONFIG_ERROR, EXIT_INTERRUPTED, EXIT_OK, EXIT_RUN_FAILED, TRAJECTORY_NODE
from rostest_utils import wait_until

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "src" / "gpc_bringup" / "config" / "paper.yaml"
NOISY = REPO / "src" / "gpc_bringup" / "config" / "noisy.yaml"

GRID_4 = """\
grid:
  mode: [nr, rls]
  puma_sim:payload_mass: [0.0, 10.0]
  puma_sim:duration: [0.3]
"""
GRID_4_NOISY = """\
grid:
  mode: [nr, rls]
  puma_sim:measurement.seed: [1, 2]
  puma_sim:duration: [0.3]
"""
GRID_12 = """\
grid:
  mode: [nr, rls]
  puma_sim:payload_mass: [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
  puma_sim:duration: [0.3]
"""


@pytest.fixture
def sweep_file(tmp_path: Path) -> Callable[[str], Path]:
    """Write a sweep file into the test's directory."""
    def write(text: str, name: str = "sweep.yaml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path
    return write


def _deterministic(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in NON_DETERMINISTIC_COLUMNS} for r in rows]


def _metrics(rows: list[dict[str, str]]) -> np.ndarray:
    return np.array([[float(r[m]) for m in METRIC_COLUMNS] for r in rows])


def assert_same_rows(rows: list[dict[str, str]], reference: list[dict[str, str]]) -> None:
    """Equal to 1e-12 (NaN where the reference has NaN), and in fact bit for bit."""
    assert [r["point_id"] for r in rows] == [r["point_id"] for r in reference]
    np.testing.assert_allclose(_metrics(rows), _metrics(reference), rtol=0.0, atol=1e-12)
    assert _deterministic(rows) == _deterministic(reference)


@pytest.fixture(scope="module")
def reference_12(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, str]]]:
    """The 12-point grid run in this process, one point after the other: the reference rows."""
    base = tmp_path_factory.mktemp("ref12")
    path = base / "grid12.yaml"
    path.write_text(GRID_12)
    result = run_sweep([PAPER], path, base / "out", workers=1, figures=False, progress=False)
    assert result.failed == 0 and result.invalid == 0
    return path, read_rows(result.csv_path)


# --------------------------------------------------------------------------------------------
# bad sweep files and command lines: exit 2, one line, nothing written


@pytest.mark.parametrize("text, message", [
    ("grid: {}\n", r"needs a non-empty 'grid' mapping"),
    ("grid: [nr, rls]\n", r"needs a non-empty 'grid' mapping"),
    ("grid: {mode: [nr]\n", r"is not valid YAML \(line \d+\)"),
    ("grdi: {mode: [nr]}\ngrid: {mode: [nr]}\n", r"unknown key 'grdi'.*did you mean grid\?"),
    ("grid: {mode: [nr, pid]}\n", r"grid key 'mode': value 'pid' is not one of \['nr', 'rls'\]"),
    ("grid: {'/gpc/*:lamda': [1.0e-8]}\n", r"'lamda' is not a parameter of /gpc/\*.*did you mean /gpc/\*:lambda\?"),
    ("grid: {'/gpc/joint9:N2': [5]}\n", r"grid key '/gpc/joint9:N2': node '/gpc/joint9' is not one of"),
    (f"grid: {{'{TRAJECTORY_NODE}:move_tim': [1.0]}}\n",
     rf"'move_tim' is not a parameter of {TRAJECTORY_NODE}.*did you mean {TRAJECTORY_NODE}:move_time\?"),
    (f"grid: {{'{TRAJECTORY_NODE}:move_time': [fast]}}\n",
     r"value 'fast' is a string, the parameter is a number \(e.g. [0-9.]+\)"),
    ("grid: {'/gpc/*:mode': [rls]}\n", r"sweep the controller mode with the 'mode' axis"),
    ("grid: {payload_mass: [1.0]}\n", r"grid key 'payload_mass' must be 'mode' or '<node>:<parameter>'"),
    ("grid: {'puma_sim:payload_mass': []}\n", r"'puma_sim:payload_mass' must be a non-empty list of values, got \[\]"),
    ("grid: {'puma_sim:payload_mass': 5.0}\n", r"must be a non-empty list of values, got 5.0"),
    ("grid: {'puma_sim:payload_mass': [1.0, 1.0]}\n", r"value 1.0 appears twice"),
    ("grid: {'puma_sim:payload_mass': [heavy]}\n", r"value 'heavy' is a string, the parameter is a number \(e.g. 5.0\)"),
    ("grid: {'/gpc/*:N2': [10, .nan]}\n", r"value nan is not finite"),
    ("grid: {'puma_sim:duration': [0.0]}\n", r"value 0.0 must be a positive number of seconds"),
    ("duration: -1\ngrid: {mode: [nr]}\n", r"duration=-1 must be a positive number of seconds"),
    ("grid: {mode: [nr], 'puma_sim:payload_mass': [1.0, 2.0]}\nmaps: [[mode, 'puma_sim:payload_mass']]\n",
     r"maps entry \['mode', 'puma_sim:payload_mass'\] must be two different swept keys"),
])
def test_bad_sweep_file_is_a_config_error(sweep_file: Callable[[str], Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str], text: str, message: str) -> None:
    path = sweep_file(text)
    with pytest.raises(SweepError, match=message):
        load_sweep(path, [PAPER])
    out = tmp_path / "out"
    assert experiment_main(["--offline", "--sweep", str(path), "--out", str(out)]) == EXIT_CONFIG_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"gpc_experiment: error: sweep file {path}"), err
    assert not (out / "sweep.csv").exists()


@pytest.mark.parametrize("args, message", [
    (("--workers", "0"), r"--workers=0 must be >= 1"),
    (("--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"), r"--workers sets the local pool"),
    (("--scheduler", "127.0.0.1"), r"--scheduler='127.0.0.1' must be an address such as tcp://HOST:PORT"),
])
def test_bad_sweep_options_are_config_errors(sweep_file: Callable[[str], Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str], args: tuple[str, ...],
                                             message: str) -> None:
    path = sweep_file(GRID_4)
    rc = experiment_main(["--offline", "--sweep", str(path), "--out", str(tmp_path / "out"), *args])
    assert rc == EXIT_CONFIG_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert re.search(message, err[0]), err


def test_resume_refuses_another_sweeps_results(sweep_file: Callable[[str], Path], tmp_path: Path) -> None:
    first = sweep_file("grid:\n  mode: [nr]\n  puma_sim:duration: [0.05]\n", "a.yaml")
    run_sweep([PAPER], first, tmp_path / "out", workers=1, figures=False, progress=False)
    other = sweep_file("grid:\n  mode: [rls]\n  puma_sim:duration: [0.05]\n", "b.yaml")
    with pytest.raises(SweepError, match=r"--resume: .*sweep.csv holds another sweep"):
        run_sweep([PAPER], other, tmp_path / "out", workers=1, resume=True, figures=False, progress=False)
    assert [r["mode"] for r in read_rows(tmp_path / "out" / "sweep.csv")] == ["nr"]


def test_a_trajectory_publisher_parameter_is_an_axis(sweep_file: Callable[[str], Path], tmp_path: Path) -> None:
    """A grid key of the trajectory publisher loads (it raised ImportError) and reaches the planner."""
    key = f"{TRAJECTORY_NODE}:move_time"
    path = sweep_file(f"grid:\n  {key}: [0.5, 1]\n  puma_sim:duration: [0.2]\n")
    spec = load_sweep(path, [PAPER])
    assert [t.overrides[TRAJECTORY_NODE] for t in spec.tasks] == [{"move_time": 0.5}, {"move_time": 1.0}]
    result = run_sweep([PAPER], path, tmp_path / "out", workers=1, figures=False, progress=False)
    fast, slow = read_rows(result.csv_path)
    assert result.failed == 0 and (fast[key], slow[key]) == ("0.5", "1")
    assert float(fast["track_max_rad"]) != float(slow["track_max_rad"])


def test_a_sweep_holds_the_output_lock(sweep_file: Callable[[str], Path], tmp_path: Path) -> None:
    """One lock for ``--out``: a sweep refuses an ``out`` another process holds, and runs inside its own."""
    path = sweep_file("grid:\n  mode: [nr]\n  puma_sim:duration: [0.05]\n")
    out = tmp_path / "out"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; from gpc_bringup.outdir import OutputLock\n"
         "with OutputLock(Path(sys.argv[1])):\n    print('locked', flush=True); time.sleep(60)", str(out)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        with pytest.raises(SweepError, match=rf"--out {re.escape(str(out))} is in use by another .*\(pid {holder.pid}, "):
            run_sweep([PAPER], path, out, workers=1, figures=False, progress=False)
    finally:
        holder.kill()
        holder.wait()
    assert not (out / "sweep.csv").exists()
    with OutputLock(out):  # the launcher's lock, held by this process
        result = run_sweep([PAPER], path, out, workers=1, figures=False, progress=False)
    assert result.failed == 0 and len(read_rows(result.csv_path)) == 1
    free = subprocess.run([sys.executable, "-c", "import sys; from pathlib import Path; "
                           "from gpc_bringup.outdir import OutputLock; OutputLock(Path(sys.argv[1])).acquire()",
                           str(out)], capture_output=True, text=True, timeout=60)
    assert free.returncode == 0, free.stderr  # released by the sweep and then by the launcher


# --------------------------------------------------------------------------------------------
# failures are rows


def test_failed_point_is_a_row_and_the_exit_code_says_so(sweep_file: Callable[[str], Path], tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    path = sweep_file("grid:\n  /gpc/*:N2: [4]\n  /gpc/*:Nu: [1, 5]\n  puma_sim:duration: [0.05]\n")
    out = tmp_path / "out"
    assert experiment_main(["--offline", "--sweep", str(path), "--out", str(out), "--workers", "1"]) == EXIT_RUN_FAILED
    ok, bad = read_rows(out / "sweep.csv")
    assert ok["error"] == "" and ok["valid"] == "1" and float(ok["track_max_rad"]) > 0
    assert bad["/gpc/*:Nu"] == "5" and bad["valid"] == "0"
    assert bad["error"] == "GPCConfigError: N2, Nu: Nu=5 must be in [1, N2=4]"
    assert all(np.isnan(float(bad[m])) for m in METRIC_COLUMNS)
    err = capsys.readouterr().err
    assert "point 1 (mode=nr, /gpc/*:N2=4, /gpc/*:Nu=5, puma_sim:duration=0.05) failed: GPCConfigError" in err
    md = (out / "sweep.md").read_text()
    assert "Failed points: 1; invalid runs: 0." in md and "- point 1 (nr, " in md


# --------------------------------------------------------------------------------------------
# a real Dask cluster of two worker processes


@pytest.fixture
def dask_cluster() -> Iterator[tuple[str, set[str]]]:
    """A scheduler and two single-threaded worker processes on 127.0.0.1: (address, their host:pid)."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0", silence_logs=40) as cluster:
        with distributed.Client(cluster, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=60)
            labels = set(client.run(worker_label).values())
        yield cluster.scheduler_address, labels


def test_dask_cluster_gives_the_rows_of_one_local_worker(sweep_file: Callable[[str], Path], tmp_path: Path,
                                                         dask_cluster: tuple[str, set[str]]) -> None:
    """Noisy sensors: the seeds are an axis of the grid, so even the noise is the same on every engine."""
    path = sweep_file(GRID_4_NOISY)
    serial = run_sweep([PAPER, NOISY], path, tmp_path / "serial", workers=1, figures=False, progress=False)
    address, workers = dask_cluster
    result = run_sweep([PAPER, NOISY], path, tmp_path / "dask", scheduler=address, workers=None, progress=False)
    rows, reference = read_rows(result.csv_path), read_rows(serial.csv_path)
    assert len(rows) == 4 and result.failed == 0
    assert_same_rows(rows, reference)
    assert {r["worker"] for r in rows} == workers and len(workers) == 2
    assert {r["worker"] for r in reference} == {worker_label()}
    seed1, seed2 = (float(r["final_error_true_rad_max"]) for r in rows[:2])
    assert np.isfinite(seed1) and seed1 != seed2, "two seeds, two noise realisations"
    # the robustness map and the summary, from the CSV
    assert [f.name for f in result.figures] == ["map_puma_sim_measurement_seed.png"]
    assert result.figures[0].stat().st_size > 10_000
    md = (tmp_path / "dask" / "sweep.md").read_text()
    assert "![map_puma_sim_measurement_seed](figures/map_puma_sim_measurement_seed.png)" in md
    assert "Failed points: 0; invalid runs: 0." in md


# --------------------------------------------------------------------------------------------
# a local worker killed mid-sweep; the sweep itself killed, then --resume


def _start_sweep(path: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "gpc_bringup.experiment", "--offline", "--sweep", str(path), "--out", str(out), *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _rows_now(csv_path: Path) -> list[dict[str, str]]:
    return read_rows(csv_path) if csv_path.exists() else []


def test_killed_local_worker_is_replaced_and_the_sweep_completes(reference_12: tuple[Path, list[dict[str, str]]],
                                                                 tmp_path: Path) -> None:
    path, reference = reference_12
    out = tmp_path / "out"
    proc = _start_sweep(path, out, "--workers", "2", "--no-report")
    try:
        wait_until(lambda: len(_rows_now(out / "sweep.csv")) >= 1, 90.0, what="the first row")
        victim = int(_rows_now(out / "sweep.csv")[0]["worker"].rsplit(":", 1)[1])
        os.kill(victim, signal.SIGKILL)
        rows_at_kill = len(_rows_now(out / "sweep.csv"))
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert rows_at_kill < len(reference), "the sweep finished before the worker was killed"
    assert proc.returncode == EXIT_OK, stderr
    assert "a worker process died;" in stderr
    rows = read_rows(out / "sweep.csv")
    assert_same_rows(rows, reference)


def test_resume_after_ctrl_c_and_after_a_killed_sweep_is_exact(reference_12: tuple[Path, list[dict[str, str]]],
                                                                tmp_path: Path) -> None:
    path, reference = reference_12
    out = tmp_path / "out"
    csv_path = out / "sweep.csv"
    # 1. Ctrl-C: exit 130, the finished rows stay
    proc = _start_sweep(path, out, "--workers", "2", "--no-report")
    try:
        wait_until(lambda: len(_rows_now(csv_path)) >= 2, 90.0, what="two rows")
        os.killpg(proc.pid, signal.SIGINT)
        _stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    assert "rerun with --resume to run the rest" in stderr and "Traceback" not in stderr, stderr
    first = _rows_now(csv_path)
    # 2. --resume, then SIGKILL of the sweep, its pool and its fork server (a power cut)
    proc = _start_sweep(path, out, "--workers", "2", "--no-report", "--resume")
    try:
        wait_until(lambda: len(_rows_now(csv_path)) >= len(first) + 1, 90.0, what="one more row")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        _stdout, stderr = proc.communicate()
    assert f"resuming {csv_path}: {len(first)} of {len(reference)} points done" in stderr
    before = _rows_now(csv_path)
    assert len(first) < len(before) < len(reference)
    # 3. --resume once more, to the end
    result = run_sweep([PAPER], path, out, workers=1, resume=True, progress=False)
    assert (result.resumed, result.ran) == (len(before), len(reference) - len(before))
    rows = read_rows(csv_path)
    assert_same_rows(rows, reference)
    by_id = {r["point_id"]: r for r in rows}
    assert all(by_id[r["point_id"]] == r for r in before), "a finished point was run again"
    assert result.summary is not None and result.figures
