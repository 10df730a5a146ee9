"""The launcher's output directory: one run at a time (an ``fcntl`` lock), earlier outputs moved aside.

A run holds an exclusive ``flock`` on ``OUT/.gpc_experiment.lock`` from before it touches ``OUT``
until it exits (the kernel releases it if the launcher dies). A second launcher on the same ``OUT``
is refused at once, with the first one's pid, so it can neither move the first run's directories
aside nor let the first run's recorder write into the second run's bag. The lock file stays in
``OUT`` (deleting it would let a third run lock a different inode); its content names the holder.

A lock made with ``reentrant=True`` joins the lock when this process already holds it (a sweep run
by the launcher locks the ``OUT`` the launcher holds); the lock goes with the process's last release.

Before a run writes anything, :func:`prepare_out` moves what an earlier run left (its per-mode
directories, report, figures, sweep table, timing) to ``OUT/previous-<YYYYmmdd-HHMMSS>/``: nothing
is overwritten or deleted.

:func:`write_or_check` is the command line shape of a generated document (``gpc_param_docs``,
``gpc_results``): write it, or with ``--check`` say whether the file on disk is current.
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
from gpc_msgs_py.contract import EXIT_OK, EXIT_RUN_FAILED

LOCK_FILE: Final = ".gpc_experiment.lock"
_HELD: dict[str, tuple[int, int, int]] = {}
"""Lock file path -> (holder pid, its descriptor, how many acquires of that process are open)."""
OUTPUT_FILES: Final[tuple[str, ...]] = ("report.md", "report.json", "figures", "sweep.csv", "timing.json")
"""What a run writes in ``OUT`` besides its per-mode directories."""


class OutputLock:
    """Exclusive lock of an output directory for the lifetime of one launcher run.

    Parameters
    ----------
    out : pathlib.Path
        The output directory; it must exist.
    reentrant : bool
        Join the lock if this process holds it already.

    Raises
    ------
    OutputLockedError
        On :meth:`acquire` (or entering the context) while another process holds the lock; the
        message names that process's pid and start time.
    """

    def __init__(self, out: Path, *, reentrant: bool = False) -> None:
        self.out = Path(out)
        self.path = self.out / LOCK_FILE
        self.reentrant = reentrant
        self._key = str(self.path.resolve())
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock without waiting and record this process as its holder.

        Without ``reentrant`` a lock this process already holds is refused like any other.
        """
        if self._fd is not None:
            return
        held = _HELD.get(self._key)
        if self.reentrant and held is not None and held[0] == os.getpid():
            _HELD[self._key] = (held[0], held[1], held[2] + 1)
            self._fd = held[1]
            return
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
        _HELD[self._key] = (os.getpid(), fd, 1)

    def release(self) -> None:
        """Give this acquire up (idempotent); the lock itself goes with the process's last one."""
        if self._fd is None:
            return
        pid, fd, count = _HELD.pop(self._key, (os.getpid(), self._fd, 1))
        self._fd = None
        if count > 1:
            _HELD[self._key] = (pid, fd, count - 1)
            return
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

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


def replace_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file beside it and ``os.replace``: a reader of
    ``path`` (a node reading its parameter file, a resumed sweep) sees the old file or the new one,
    never a part."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_or_check(prog: str, output: Path, text: str, *, check: bool, regenerate: str) -> int:
    """Write the generated document ``text`` to ``output``, or with ``check`` compare it with the file.

    Parameters
    ----------
    prog : str
        The command, first word of every message.
    output : pathlib.Path
        The document's file (its directory is created when writing).
    text : str
        What the file must hold.
    check : bool
        Compare instead of writing.
    regenerate : str
        The command line that rewrites the file, named when it is stale.

    Returns
    -------
    int
        ``EXIT_OK`` when written or current; ``EXIT_RUN_FAILED`` when stale, unreadable or not
        writable (the reason on stderr, one line).
    """
    if check:
        try:
            current = output.read_text()
        except OSError as exc:
            print(f"{prog}: cannot read {output}: {exc.strerror}", file=sys.stderr)
            return EXIT_RUN_FAILED
        if current != text:
            print(f"{prog}: {output} is stale; regenerate it with: {regenerate}", file=sys.stderr)
            return EXIT_RUN_FAILED
        return EXIT_OK
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(text)
    except OSError as exc:
        print(f"{prog}: cannot write {output}: {exc.strerror}", file=sys.stderr)
        return EXIT_RUN_FAILED
    return EXIT_OK
