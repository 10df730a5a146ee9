"""The type checker (mypy, configured in mypy.ini) is clean over the modules mypy.ini lists.

mypy.ini names the checked files (the contract package with its bag I/O, the trajectory publisher,
the launcher's tools and report modules); the modules they import are read for their types. Every package ships ``py.typed``, so a
package outside the workspace that imports ours is checked against our hints too.
"""
from __future__ import annotations

import configparser
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("gpc_msgs_py", "gpc_controller", "puma_sim", "trajectory_publisher", "gpc_bringup")


def test_mypy_is_clean() -> None:
    done = subprocess.run([sys.executable, "-m", "mypy", "--config-file", "mypy.ini"], cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_configuration_checks_files_without_silencing_them() -> None:
    config = configparser.ConfigParser()
    config.read(REPO / "mypy.ini")
    files = [f.strip() for f in config["mypy"]["files"].split(",") if f.strip()]
    assert files and all((REPO / f).exists() for f in files), files
    for section in config.sections():
        assert config[section].get("ignore_errors", "False") != "True", f"[{section}] silences its errors"


def _module_of(file: str) -> str:
    """``src/<pkg>/<pkg>/a/b.py`` -> ``<pkg>.a.b`` (a directory names its package)."""
    parts = Path(file).with_suffix("").parts[2:]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_no_checked_module_is_also_silenced() -> None:
    config = configparser.ConfigParser()
    config.read(REPO / "mypy.ini")
    checked = {_module_of(f.strip()) for f in config["mypy"]["files"].split(",") if f.strip()}
    assert "gpc_msgs_py.bag" in checked
    for section in config.sections():
        if config[section].get("follow_imports") != "silent":
            continue
        for pattern in section.removeprefix("mypy-").split(","):
            silenced = {m for m in checked if m == pattern or (pattern.endswith(".*")
                                                                and (m + ".").startswith(pattern[:-1]))}
            assert not silenced, f"[{section}] silences the checked modules {sorted(silenced)}"


def test_every_package_ships_py_typed() -> None:
    for pkg in PACKAGES:
        assert (REPO / "src" / pkg / pkg / "py.typed").is_file(), pkg
        assert "package_data={PACKAGE: ['py.typed']}" in (REPO / "src" / pkg / "setup.py").read_text(), pkg
