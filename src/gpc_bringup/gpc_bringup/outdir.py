"""The launcher's output directory: one run at a time (an ``fcntl`` lock), earlier outputs moved aside.

A run holds an exclusive ``flock`` on ``OUT/.gpc_experiment.lock`` from before it touches ``OUT``
until it exits (the kernel releases it if the launcher dies). A second launcher on the same ``OUT``
is refused at once, with the first one's pid, so it can neither move the first run's directories
aside nor let the first run's recorder write into the second run's bag. The lock file stays in
``OUT`` (deleting it would let a third run lock a different inode); its content names the holder.

Before a run writes anything, :func:`prepare_out` moves what an earlier run left (its per-mode
directories, report, figures, sweep table, timing) to ``OUT/previous-<YYYYmmdd-HHMMSS>/``: nothing
is overwritten or deleted.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Final, Sequence

from gpc_bringup.errors import OutputLockedError

LOCK_FILE: Final = ".gpc_experiment.lock"
OUTPUT_FILES: Final[tuple[str, ...]] = ("report.md", "report.json", "figures", "sweep.csv", "timing.json")
"""What a run writes in ``OUT`` besides its per-mode directories."""


class OutputLock:
    """Exclusive lock of an output directory for the lifetime of one launcher run.

    Parameters
    ----------
    out : pathlib.Path
        The output directory; it must exist.

    Raises
    ------
    OutputLockedError
        On :meth:`acquire` (or entering the context) while another process holds the lock; the
        message names that process's pid and start time.
    """

    def __init__(self, out: Path) -> None:
        self.out = Path(out)
        self.path = self.out / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock without waiting and record this process as its holder."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise OutputLockedError(f"--out {self.out}: cannot create the lock file {self.path}: "
                                    f"{(exc.strerror or str(exc)).lower()}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise OutputLockedError(
                f"--out {self.out} is in use by another gpc_experiment run ({holder}); wait for it to finish "
                f"or choose another --out") from None
        except OSError as exc:
            os.close(fd)
            raise OutputLockedError(f"--out {self.out}: cannot lock {self.path}: "
                                    f"{(exc.strerror or str(exc)).lower()}") from None
        info = {"pid": os.getpid(), "started": time.strftime("%Y-%m-%d %H:%M:%S"), "argv": sys.argv}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        except OSError:
            pass  # the lock holds without the note (a full disk); a second run then names "pid unknown"
        self._fd = fd

    def release(self) -> None:
        """Give the lock up (idempotent)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "OutputLock":
        self.acquire()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.release()


def _read_holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
        return f"pid {int(info['pid'])}, started {info.get('started', '?')}"
    except (OSError, ValueError, KeyError, TypeError):
        return "pid unknown"


def prepare_out(out: Path, modes: Sequence[str], names: Sequence[str] = OUTPUT_FILES) -> Path | None:
    """Move an earlier run's outputs in ``out`` aside; return where they went (``None``: nothing to move).

    The per-mode directories ``out/<mode>`` of ``modes`` and the entries ``names`` (default
    :data:`OUTPUT_FILES`) go to a new ``out/previous-<YYYYmmdd-HHMMSS>[-k]/``. Call it while holding
    :class:`OutputLock`.
    """
    stale = [out / m for m in modes if (out / m).exists()]
    stale += [out / n for n in names if (out / n).exists()]
    if not stale:
        return None
    dest = out / f"previous-{time.strftime('%Y%m%d-%H%M%S')}"
    k = 1
    while dest.exists():
        k += 1
        dest = out / f"previous-{time.strftime('%Y%m%d-%H%M%S')}-{k}"
    dest.mkdir(parents=True)
    for p in stale:
        shutil.move(str(p), str(dest / p.name))
    return dest
