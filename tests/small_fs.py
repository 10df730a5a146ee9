"""A real, small, full-able file system for disk-full tests: a tmpfs of a few hundred kB.

Mounting needs root (or CAP_SYS_ADMIN); elsewhere the tests that use it are skipped with the
reason. ``RLIMIT_FSIZE`` is no substitute: it gives EFBIG, not ENOSPC.
"""
from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path
from typing import Iterator

import pytest


@contextlib.contextmanager
def small_filesystem(path: Path, size_bytes: int) -> Iterator[Path]:
    """Mount a tmpfs of ``size_bytes`` at ``path`` (created) for the duration of the block."""
    if os.geteuid() != 0:
        pytest.skip("a disk-full test mounts a small tmpfs, which needs root")
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_bytes},mode=0755", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def resize(path: Path, size_bytes: int) -> None:
    """Grow (or shrink) the tmpfs mounted at ``path``."""
    subprocess.run(["mount", "-o", f"remount,size={size_bytes}", str(path)], check=True, capture_output=True)


def fill(path: Path, name: str = "filler") -> Path:
    """Write zeros into ``path/name`` until the file system is full; return the file."""
    filler = path / name
    block = b"\0" * 4096
    with open(filler, "ab", buffering=0) as fh:
        try:
            while True:
                fh.write(block)
        except OSError:
            pass
        try:  # the last partial block
            while True:
                fh.write(b"\0")
        except OSError:
            pass
    return filler
