"""``gpc_experiment`` on a disk that fills during the run: exit 1 and the exact ``bag_reindex`` command.

``--out`` is a real tmpfs of 400 kB (:mod:`small_fs`; skipped without root): the parameter files and
logs fit, the bag (about 0.8 MB for 1 s) does not. The recorder stops writing without crashing, the
launcher stops the run, exits 1 and prints the command that recovers the bag; once there is room that
command recovers it, and ``gpc_report`` marks the run invalid (recovered bag).
"""
from __future__ import annotations

import json
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from gpc_msgs_py.contract import EXIT_OK, EXIT_RUN_FAILED, EXIT_RUN_INVALID
from gpc_msgs_py.executables import resolve_executable
from small_fs import resize, small_filesystem

pytestmark = pytest.mark.ros


def test_full_disk_fails_the_run_with_the_recovery_command(tmp_path: Path) -> None:
    with small_filesystem(tmp_path / "fs", 400 * 1024) as fs:
        out = fs / "out"
        r = subprocess.run([str(resolve_executable("gpc_bringup", "gpc_experiment")), "--mode", "nr", "--duration",
                            "1.0", "--allow-short", "--out", str(out)], capture_output=True, text=True, timeout=600)
        text = r.stdout + r.stderr
        assert r.returncode == EXIT_RUN_FAILED, text[-3000:]
        assert "Traceback" not in r.stderr, r.stderr
        bag = out / "nr" / "bag"
        m = re.search(r"gpc_experiment: bag (\S+) is unfinished \(the disk is full; free space, then recover it with: "
                      r"(bag_reindex \S+)\)", r.stderr)
        assert m is not None, r.stderr
        assert m.group(1) == str(bag) and shlex.split(m.group(2)) == ["bag_reindex", str(bag)]
        assert not (bag / "metadata.yaml").exists() and not (out / "report.json").exists()

        resize(fs, 64 << 20)
        argv = shlex.split(m.group(2))
        fixed = subprocess.run([str(resolve_executable("gpc_msgs_py", argv[0])), *argv[1:]], capture_output=True,
                               text=True, timeout=300)
        assert fixed.returncode == EXIT_OK, fixed.stderr
        report = subprocess.run([str(resolve_executable("gpc_bringup", "gpc_report")), str(bag), "-o",
                                 str(tmp_path / "report"), "--no-figures", "--allow-short"],
                                capture_output=True, text=True, timeout=300)
        assert report.returncode == EXIT_RUN_INVALID, report.stdout + report.stderr
        reasons = json.loads((tmp_path / "report" / "report.json").read_text())["nr"]["invalid_reasons"]
        assert len(reasons) == 1 and reasons[0].startswith("its bag was recovered, not closed by the recorder")
