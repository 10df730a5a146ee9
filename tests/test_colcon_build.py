"""The workspace builds with colcon, and the installed executables sit where ``ros2 run`` looks.

ros2cli cannot be installed from PyPI, so this is the nearest honest check of
``colcon build && ros2 run PKG EXE``: build into a temporary install space, source its
``setup.bash``, resolve every package through ament_index_python, check each console script at
``install/<pkg>/lib/<pkg>/<exe>``, then start one installed executable as ``ros2 run`` would.
"""
from __future__ import annotations

import configparser
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gpc_msgs_py.contract import EXIT_RUN_INVALID

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("gpc_msgs_py", "puma_sim", "gpc_controller", "trajectory_publisher", "gpc_bringup")


def _console_scripts(pkg: str) -> list[str]:
    text = (REPO / "src" / pkg / "setup.py").read_text()
    return re.findall(r"'(\w+) = [\w.]+:\w+'", text)


@pytest.fixture(scope="module")
def install_space(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = shutil.which("colcon") or str(Path(sys.prefix) / "bin" / "colcon")
    base = tmp_path_factory.mktemp("colcon")
    proc = subprocess.run(
        [colcon, "--log-base", str(base / "log"), "build", "--base-paths", str(REPO / "src"),
         "--build-base", str(base / "build"), "--install-base", str(base / "install")],
        cwd=base, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return base / "install"


def _in_install(install: Path, script: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    cmd = f"source {install}/setup.bash && {script}"
    return subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_metadata(pkg: str) -> None:
    root = REPO / "src" / pkg
    assert (root / "resource" / pkg).is_file()
    xml = (root / "package.xml").read_text()
    assert '<package format="3">' in xml and f"<name>{pkg}</name>" in xml
    assert "<build_type>ament_python</build_type>" in xml
    cfg = configparser.ConfigParser()
    cfg.read(root / "setup.cfg")
    assert cfg["develop"]["script_dir"] == f"$base/lib/{pkg}"
    assert cfg["install"]["install_scripts"] == f"$base/lib/{pkg}"


def test_every_executable_where_ros2_run_looks(install_space: Path) -> None:
    for pkg in PACKAGES:
        marker = install_space / pkg / "share" / "ament_index" / "resource_index" / "packages" / pkg
        assert marker.is_file(), marker
        for exe in _console_scripts(pkg):
            path = install_space / pkg / "lib" / pkg / exe
            assert path.is_file() and path.stat().st_mode & 0o111, path
    probe = "; ".join(f"print(get_package_prefix('{p}'))" for p in PACKAGES)
    proc = _in_install(install_space, f"{sys.executable} -c \"from ament_index_python.packages import get_package_prefix; {probe}\"")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [str(install_space / p) for p in PACKAGES]


def test_installed_executable_runs(install_space: Path, ros_domain: int, tmp_path: Path) -> None:
    """Start the installed simulator as ``ros2 run puma_sim puma_sim --ros-args ...`` would."""
    exe = install_space / "puma_sim" / "lib" / "puma_sim" / "puma_sim"
    proc = _in_install(
        install_space,
        f"ROS_LOG_DIR={tmp_path} ROS_DOMAIN_ID={ros_domain} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "
        f"{exe} --ros-args -p stepping:=realtime -p duration:=0.05",
        timeout=60,
    )
    # No controller answers, so the simulator steps the 50 states, then judges the run invalid: it ran.
    assert proc.returncode == EXIT_RUN_INVALID, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert re.search(r"run invalid: controllers missed \d+ of 50 deadlines", proc.stdout + proc.stderr), proc.stderr[-2000:]
    # It must have imported the installed copy of the package, not the source tree.
    check = _in_install(install_space, f"{sys.executable} -c 'import puma_sim; print(puma_sim.__file__)'")
    assert str(install_space) in check.stdout, check.stdout + check.stderr
