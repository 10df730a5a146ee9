"""``gpc_experiment`` without nodes: option and config errors, the derived parameter file, ``--out`` reuse."""
from __future__ import annotations

import json
import subprocess
import threading
from pathlib import Path

import pytest
import yaml

from config_data import load_effort_limits_nm
from gpc_bringup.experiment import (
    EXIT_USAGE,
    ExperimentConfigError,
    derive_params,
    key_matches,
    load_config,
    prepare_out,
    recorded_topics,
    write_params,
)
from gpc_bringup.params_file import node_parameters
from gpc_bringup.supervisor import describe_exit, reserve_domain
from gpc_msgs_py.executables import resolve_executable

TAU3 = load_effort_limits_nm()[2]
"""Joint 3's actuator limit, N m (paper.yaml's generated u_max of /gpc/joint3)."""
SMALL_CONFIG = {
    "/**": {"ros__parameters": {"use_sim_time": True}},
    "puma_sim": {"ros__parameters": {"dt": 0.001, "duration": 10.0, "stepping": "lockstep"}},
    "/gpc/*": {"ros__parameters": {"mode": "nr", "N2": 20}},
    "/gpc/joint2": {"ros__parameters": {"joint": "joint2", "mode": "nr"}},
    "mcap_recorder": {"ros__parameters": {"topics": []}},
}


@pytest.fixture
def small_config(tmp_path: Path) -> Path:
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL_CONFIG))
    return path


@pytest.fixture(scope="module")
def exe() -> Path:
    return resolve_executable("gpc_bringup", "gpc_experiment")


def run(exe: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=60, cwd=cwd)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--mode", "fast"), "invalid choice: 'fast'"),
        (("--duration", "-1"), "--duration=-1.0 must be a positive"),
        (("--duration", "nan"), "--duration=nan must be a positive"),
        (("--duration", "abc"), "invalid float value"),
        (("--domain-id", "300"), "--domain-id=300 must be in 0..232"),
        (("--sweep", "sweep.yaml"), "--sweep needs --offline"),
        (("--offline", "--sweep", "nope.yaml"), "sweep file nope.yaml does not exist"),
        (("--offline", "--composed"), "--offline runs no ROS nodes"),
        (("--config", "missing.yaml"), "config file missing.yaml does not exist"),
        (("--grace", "0"), "--grace=0.0 must be positive"),
        (("--bogus",), "unrecognized arguments: --bogus"),
    ],
)
def test_bad_options_exit_2_with_message(exe: Path, tmp_path: Path, args: tuple[str, ...], message: str) -> None:
    r = run(exe, *args, cwd=tmp_path)
    assert r.returncode == EXIT_USAGE, r.stderr
    assert message in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[1, 2]", "must map node names"),
        ("puma_sim: {dt: 1}", "block 'puma_sim' has no 'ros__parameters'"),
        ("/gpc/joint1: {ros__parameters: {mode: nr}}", "has no '/puma_sim' block"),
        ("puma_sim: [", "is not valid YAML"),
    ],
)
def test_bad_config_files(exe: Path, tmp_path: Path, text: str, message: str) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(ExperimentConfigError, match=message):
        load_config(bad)
    r = run(exe, "--config", str(bad), cwd=tmp_path)
    assert message in _one_error_line(r)


def test_a_rewritten_params_file_is_never_seen_in_part(small_config: Path, tmp_path: Path) -> None:
    # The launcher rewrites params.yaml (the simulator's gate) while the run's nodes may be reading it;
    # once a controller read it empty and exited 2. A reader must see one whole file or the other.
    doc = load_config(small_config)
    path = tmp_path / "params.yaml"
    write_params(doc, path)
    seen: list[object] = []
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            seen.append(type(yaml.safe_load(path.read_text())))

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for k in range(200):
            write_params(derive_params(doc, "nr", bag_dir=tmp_path / "bag", gate=[f"/joint_states:{k}"]), path)
    finally:
        stop.set()
        reader.join()
    assert seen and set(seen) == {dict}
    assert not list(tmp_path.glob("*.tmp"))


def test_derived_params_change_only_run_keys(small_config: Path, tmp_path: Path) -> None:
    doc = load_config(small_config)
    derived = derive_params(doc, "rls", bag_dir=tmp_path / "bag", duration_s=1.5, realtime=True,
                            gate=["/joint_states:7"])
    path = tmp_path / "params.yaml"
    write_params(derived, path)
    text = path.read_text()
    assert "&id" not in text and "*id" not in text
    back = yaml.safe_load(text)
    for j in range(1, 7):
        p = node_parameters(back, f"/gpc/joint{j}")
        assert p["mode"] == "rls" and p["N2"] == 20 and p["use_sim_time"] is True
    assert "mode" not in node_parameters(back, "/puma_sim")
    sim = node_parameters(back, "/puma_sim")
    assert sim == {"use_sim_time": True, "dt": 0.001, "duration": 1.5, "stepping": "realtime",
                   "wait_for_subscribers": ["/joint_states:7"]}
    assert node_parameters(back, "/mcap_recorder")["output"] == str(tmp_path / "bag")
    assert doc == load_config(small_config)  # the input is not modified
    assert recorded_topics(back) is None


def test_derive_params_rejects_unknown_mode(small_config: Path, tmp_path: Path) -> None:
    with pytest.raises(ExperimentConfigError, match="mode 'fast' is not one of"):
        derive_params(load_config(small_config), "fast", bag_dir=tmp_path)


def test_out_reuse_moves_old_outputs_aside(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert prepare_out(out, ["nr"]) is None
    (out / "nr" / "bag").mkdir(parents=True)
    (out / "nr" / "bag" / "metadata.yaml").write_text("x")
    (out / "rls").mkdir()
    (out / "report.json").write_text("{}")
    moved = prepare_out(out, ["nr"])
    assert moved is not None and moved.parent == out and moved.name.startswith("previous-")
    assert (moved / "nr" / "bag" / "metadata.yaml").read_text() == "x"
    assert (moved / "report.json").exists()
    assert not (out / "nr").exists() and (out / "rls").exists()  # rls is not re-run, so it stays
    (out / "nr").mkdir()
    second = prepare_out(out, ["nr"])
    assert second is not None and second != moved and moved.exists()


@pytest.mark.parametrize(
    ("key", "fqn", "expected"),
    [("/**", "/gpc/joint1", True), ("/gpc/*", "/gpc/joint1", True), ("/gpc/*", "/puma_sim", False),
     ("puma_sim", "/puma_sim", True), ("/gpc/joint1", "/gpc/joint2", False), ("/**/joint1", "/gpc/joint1", True)],
)
def test_key_matches_like_rcl(key: str, fqn: str, expected: bool) -> None:
    assert key_matches(key, fqn) is expected
    assert (node_parameters({key: {"ros__parameters": {"x": 1}}}, fqn) == {"x": 1}) is expected


def test_reserve_domain_is_exclusive(tmp_path: Path) -> None:
    with reserve_domain(tmp_path) as a, reserve_domain(tmp_path) as b:
        assert a != b and 1 <= a <= 101 and 1 <= b <= 101


def test_describe_exit() -> None:
    assert describe_exit(None) == "running"
    assert describe_exit(2) == "exit code 2"
    assert describe_exit(-9) == "killed by SIGKILL"


# --------------------------------------------------------------------------------------------
# every user path through one checker; bad config keys and values; --duration; --out lock


def _one_error_line(r: subprocess.CompletedProcess[str]) -> str:
    assert r.returncode == EXIT_USAGE, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("gpc_experiment: error: "), r.stderr
    return lines[0].removeprefix("gpc_experiment: error: ")


def _paper() -> Path:
    from gpc_msgs_py.executables import share_file

    return share_file("gpc_bringup", "config/paper.yaml")


@pytest.mark.parametrize(("make", "args", "message"), [
    (lambda d: (d / "out.txt").write_text("x"), ("--out", "out.txt"), "--out out.txt is a file, not a directory"),
    (lambda d: (d / "f").write_text("x"), ("--out", "f/sub"), "--out f/sub: f is a file, not a directory"),
    (lambda d: (d / "bin.yaml").write_bytes(b"\x89PNG\r\n\x1a\n"), ("--config", "bin.yaml"),
     "config file bin.yaml is not a UTF-8 text file (byte 0x89 at offset 0)"),
    (lambda d: (d / "nul.yaml").write_bytes(b"puma_sim:\x00"), ("--config", "nul.yaml"),
     "config file nul.yaml is not a text file (NUL byte at offset 9)"),
    (lambda d: (d / "cfg").mkdir(), ("--config", "cfg"), "config file cfg is a directory, not a file"),
    (lambda d: None, ("--config", "/dev/null"), "config file /dev/null is not a regular file"),
    (lambda d: (d / "sw").mkdir(), ("--offline", "--sweep", "sw"), "sweep file sw is a directory, not a file"),
    (lambda d: (d / "sw.yaml").write_bytes(b"\xff\xfe"), ("--offline", "--sweep", "sw.yaml"),
     "sweep file sw.yaml is not a UTF-8 text file (byte 0xff at offset 0)"),
    (lambda d: (d / "sw.yaml").write_text("grid: {'/gpc/*:lambdaa': [[1.0e-8]]}"), ("--offline", "--sweep", "sw.yaml"),
     "sweep file sw.yaml: lambdaa: no such parameter of /gpc/*; did you mean lambda?"),
    (lambda d: None, ("--duration", "0.0004"), "--duration=0.0004 s is less than one step (dt=0.001 s of /puma_sim)"),
    (lambda d: None, ("--duration", "1e9"), "--duration=1e+09 s is beyond the simulator's limit of 1e+06 s"),
])
def test_bad_paths_and_durations_give_one_line_and_exit_2(exe: Path, tmp_path: Path, make, args: tuple[str, ...],
                                                          message: str) -> None:
    make(tmp_path)
    r = run(exe, *args, cwd=tmp_path)
    assert _one_error_line(r) == message
    assert not (tmp_path / "out").exists()


def test_unwritable_out_gives_one_line_and_exit_2(exe: Path, tmp_path: Path) -> None:
    import os

    locked = tmp_path / "ro"
    locked.mkdir()
    if os.geteuid() == 0:  # root writes through permissions: a read-only file system it cannot
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(locked)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a read-only tmpfs: {r.stderr!r}")
        why = "read-only file system"
    else:
        locked.chmod(0o500)
        why = "permission denied"
    try:
        assert _one_error_line(run(exe, "--out", "ro", cwd=tmp_path)) == f"--out ro is not writable: {why}"
        assert _one_error_line(run(exe, "--out", "ro/new", cwd=tmp_path)) == f"--out ro/new cannot be created: {why}"
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(locked)], capture_output=True)
        else:
            locked.chmod(0o700)


@pytest.mark.parametrize(("overlay", "message"), [
    ({"/gpc/*": {"N22": 5}}, "N22: no such parameter of /gpc/*; did you mean N2?"),
    ({"/gpc/joint2": {"nr": {"ss": 1.0}}}, "nr.ss: no such parameter of /gpc/joint2; did you mean nr.s?"),
    ({"puma_sim": {"dtt": 0.001}}, "dtt: no such parameter of /puma_sim; did you mean dt?"),
    ({"trajectory_publisher": {"move_tim": 4.0}}, "move_tim: no such parameter of /trajectory_publisher; did you mean move_time?"),
    ({"mcap_recorder": {"compresion": "lz4"}}, "compresion: no such parameter of /mcap_recorder; did you mean compression?"),
    ({"/**": {"dt": 0.001}}, "dt: no such parameter of /trajectory_publisher (block /**)"),
    ({"puma_simm": {"dt": 0.001}}, "block 'puma_simm' applies to no node of the stack (/puma_sim, /trajectory_publisher, "
                                   "/mcap_recorder, /robot_state_publisher, /gpc/joint1, /gpc/joint2, /gpc/joint3, "
                                   "/gpc/joint4, /gpc/joint5, /gpc/joint6); did you mean /puma_sim?"),
    ({"puma_sim": {"dt": 1}}, "/puma_sim: dt=1 must be a double (write 1.0, not 1)"),
    ({"/gpc/*": {"mode": "pid"}}, "/gpc/*: mode='pid' must be one of ['nr', 'rls']"),
    ({"puma_sim": {"payload_mass": -2.0}}, "/puma_sim: payload_mass=-2.0 must be in [0, 50]"),
    ({"/gpc/joint3": {"dt": 0.002}}, "dt=0.002 of /gpc/joint3 must equal dt=0.001 of /puma_sim: a controller samples "
                                     "at the simulator's step"),
    ({"/gpc/joint3": {"u_max": 500.0}}, f"u_max=500 of /gpc/joint3 exceeds joint3's actuator limit {TAU3:g} N m"),
    ({"/gpc/joint3": {"u_init": 500.0}}, f"/gpc/joint3: u_max, u_init: u_init=500 must be in [u_min={-TAU3:g}, u_max={TAU3:g}]"),
    ({"trajectory_publisher": {"goal_positions": [0.1, 0.2]}}, "/trajectory_publisher: "),
])
def test_config_keys_and_values_are_checked_before_the_start(exe: Path, tmp_path: Path, overlay: dict,
                                                             message: str) -> None:
    path = tmp_path / "overlay.yaml"
    path.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in overlay.items()}))
    r = run(exe, "--config", str(_paper()), "--config", str(path), "--out", "out", cwd=tmp_path)
    assert _one_error_line(r).startswith(message)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", ["paper.yaml", "noisy.yaml"])
def test_shipped_configs_pass_the_checks(name: str) -> None:
    from gpc_bringup.config_check import check_stack_config
    from gpc_msgs_py.executables import share_file

    check_stack_config(load_config([_paper(), share_file("gpc_bringup", f"config/{name}")]))


def test_implicit_rclpy_parameters_are_allowed() -> None:
    from gpc_bringup.config_check import check_stack_config

    doc = load_config([_paper()])
    doc["/**"]["ros__parameters"]["qos_overrides./joint_states.publisher.depth"] = 10
    check_stack_config(doc)


def test_second_run_on_a_locked_out_is_refused_naming_the_holder(exe: Path, tmp_path: Path) -> None:
    import os

    from gpc_bringup.outdir import OutputLock

    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text("{}")
    with OutputLock(out):
        r = run(exe, "--offline", "--mode", "nr", "--duration", "0.05", "--allow-short", "--out", "out", cwd=tmp_path)
        line = _one_error_line(r)
    assert line.startswith(f"--out out is in use by another gpc_experiment run (pid {os.getpid()}, started ")
    assert line.endswith("); wait for it to finish or choose another --out")
    assert sorted(p.name for p in out.iterdir()) == [".gpc_experiment.lock", "report.json"]  # nothing moved


def test_offline_moves_earlier_reports_aside(exe: Path, tmp_path: Path) -> None:
    args = ("--offline", "--mode", "nr", "--duration", "0.05", "--allow-short", "--out", "out")
    first = run(exe, *args, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    report = (tmp_path / "out" / "report.json").read_text()
    second = run(exe, *args, cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    moved = [p for p in (tmp_path / "out").iterdir() if p.name.startswith("previous-")]
    assert len(moved) == 1 and (moved[0] / "report.json").read_text() == report
    assert (moved[0] / "figures").is_dir() and (tmp_path / "out" / "report.json").is_file()
    assert f"moved to out/{moved[0].name}" in second.stderr


def test_short_offline_run_is_invalid_unless_allowed(exe: Path, tmp_path: Path) -> None:
    from gpc_msgs_py.contract import EXIT_RUN_INVALID

    r = run(exe, "--offline", "--mode", "nr", "--duration", "0.05", "--out", "out", cwd=tmp_path)
    assert r.returncode == EXIT_RUN_INVALID, r.stderr
    assert r.stdout.startswith("INVALID: the results below do not meet the run's contract:\n"
                               "  - nr: ended before the motion ended: the last state is at t = 0.050 s, the "
                               "reference moves until 4.000 s")
    assert "gpc_experiment: the run is INVALID: nr: ended before the motion ended" in r.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["valid"] is False and report["nr"]["valid"] is False
    assert (tmp_path / "out" / "report.md").read_text().splitlines()[2].startswith("**INVALID**")


def test_output_lock_is_exclusive_and_released(tmp_path: Path) -> None:
    from gpc_bringup.errors import OutputLockedError
    from gpc_bringup.outdir import OutputLock

    first = OutputLock(tmp_path)
    first.acquire()
    with pytest.raises(OutputLockedError, match=rf"is in use by another gpc_experiment run \(pid {__import__('os').getpid()}, "):
        OutputLock(tmp_path).acquire()
    first.release()
    with OutputLock(tmp_path):  # free again
        pass
