"""Process supervision for the experiment launcher (stands in for ``launch``, not installable here).

No rclpy. Each node runs as its own process, in its own session (a Ctrl-C at the terminal reaches
only the launcher, which then stops the nodes in a chosen order), with its output in a log file and
``PR_SET_PDEATHSIG`` so that a launcher killed with SIGKILL does not leave nodes running.

Also :func:`reserve_domain`: the same lock-file reservation of a ROS domain id as the tests use
(same lock directory, so launcher runs and test runs on one machine never share a domain).
"""
from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterator, Sequence

LOCK_DIR = Path(tempfile.gettempdir()) / "gpc_ros_domains"
DOMAIN_MIN, DOMAIN_MAX = 1, 101
_PR_SET_PDEATHSIG = 1


RESPAWN_ENV: dict[str, str] = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
"""Environment a respawned node gets on top of the run's: UDP only. A process killed by a signal can
leave its Fast DDS shared-memory port unusable, and a participant that reopens it is then discovered
but receives nothing (eProsima/Fast-DDS issues 2811 and 5469). Over UDP on loopback the new process
reaches every node of the run, which keep their shared memory among themselves."""


DOMAIN_COOLDOWN_S = 30.0
"""A domain released less than this long ago is taken only if no other is free: a participant killed
with SIGKILL is still "discovered" by Fast DDS until its lease (20 s by default) runs out, and its
ghost endpoints would cross-talk with the next run on that domain."""


@contextlib.contextmanager
def reserve_domain(lock_dir: Path = LOCK_DIR, cooldown_s: float = DOMAIN_COOLDOWN_S) -> Iterator[int]:
    """Hold an exclusive, otherwise unused ROS_DOMAIN_ID in 1..101 for the duration of the block.

    The reservation is an ``flock`` on ``<lock_dir>/<id>.lock``; it ends with the block or with the
    process, so a crashed launcher never leaks one. Releasing touches the lock file, and domains
    released within ``cooldown_s`` are used last (see :data:`DOMAIN_COOLDOWN_S`), as are domains
    whose holder died without releasing them (the file still says "held by pid N"): their ghosts'
    leases may not have run out.
    """
    lock_dir.mkdir(exist_ok=True)
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    start = (os.getpid() * 7 + 50) % span
    now = time.time()

    def cooling(domain: int) -> bool:
        path = lock_dir / f"{domain}.lock"
        try:
            if path.read_text(errors="replace").startswith(_HELD):
                return True  # held now, or its holder died without releasing it (when is unknown)
            return now - path.stat().st_mtime < cooldown_s
        except FileNotFoundError:
            return False

    order = [DOMAIN_MIN + (start + k) % span for k in range(span)]
    order = [d for d in order if not cooling(d)] + [d for d in order if cooling(d)]
    for domain in order:
        path = lock_dir / f"{domain}.lock"
        fh = open(path, "a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        _mark(fh, f"{_HELD} {os.getpid()}\n")
        try:
            yield domain
        finally:
            _mark(fh, "released\n")
            os.utime(path)
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()
        return
    raise RuntimeError(f"no free ROS domain id in {DOMAIN_MIN}..{DOMAIN_MAX} (locks in {lock_dir})")


_HELD = "held by pid"


def _mark(fh: IO[str], text: str) -> None:
    fh.seek(0)
    fh.truncate()
    fh.write(text)
    fh.flush()


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


def describe_exit(code: int | None) -> str:
    """Human text for a ``Popen.returncode``: ``exit code 2``, ``killed by SIGKILL``, ``running``."""
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


@dataclass
class ManagedProcess:
    """One supervised node process.

    Attributes
    ----------
    name : str
        Label used in messages and for the log file name.
    argv : list of str
        Command line.
    log_path : pathlib.Path
        File receiving the process's stdout and stderr.
    fqn : str
        Fully qualified node name it runs (``/gpc/joint1``), for messages.
    hosts : tuple of str
        The nodes a process of several runs (the composed layout's), fully qualified.
    respawns : int
        Times :meth:`respawn` started it again.
    """

    name: str
    argv: list[str]
    log_path: Path
    fqn: str = ""
    hosts: tuple[str, ...] = ()
    proc: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    ended_at: float | None = None
    respawns: int = 0
    _log: IO[bytes] | None = field(default=None, repr=False)

    def start(self, env: dict[str, str], *, append: bool = False) -> None:
        """Start the process (new session, output to :attr:`log_path`, dies with the launcher).

        ``append`` keeps the log's earlier content (a respawn), else the log is started afresh.
        """
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.close_log()
        self._log = open(self.log_path, "ab" if append else "wb")
        self.started_at = time.monotonic()
        self.ended_at = None
        self.proc = subprocess.Popen(
            self.argv, env=env, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
            start_new_session=True, preexec_fn=_die_with_parent,
        )

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def poll(self) -> int | None:
        """Return the exit code, or ``None`` while it runs; records the end time once."""
        if self.proc is None:
            return None
        code = self.proc.poll()
        if code is not None and self.ended_at is None:
            self.ended_at = time.monotonic()
        return code

    def alive(self) -> bool:
        return self.proc is not None and self.poll() is None

    def signal(self, sig: int) -> None:
        """Send ``sig`` if the process still runs."""
        if self.alive():
            assert self.proc is not None
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    def respawn(self, env: dict[str, str], note: str) -> None:
        """Start the same command line again after the process ended, with :data:`RESPAWN_ENV`; its log gets
        ``note`` and then the new output."""
        if self.alive():
            raise RuntimeError(f"{self.fqn or self.name} (pid {self.pid}) still runs")
        self.respawns += 1
        with open(self.log_path, "ab") as fh:
            fh.write(f"\n--- {note} ---\n".encode())
        self.start({**env, **RESPAWN_ENV}, append=True)

    def tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines of the log."""
        if self._log is not None and not self._log.closed:
            self._log.flush()
        try:
            text = self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""
        return "\n".join(text.rstrip().splitlines()[-lines:])

    def close_log(self) -> None:
        if self._log is not None and not self._log.closed:
            self._log.close()


def stop_all(groups: Sequence[Sequence[ManagedProcess]], grace_s: float = 10.0, sig: int = signal.SIGINT) -> None:
    """Stop process groups one after the other: ``sig`` to a group, wait, SIGKILL stragglers.

    Groups are stopped in order, so that e.g. the simulator stops before the controllers and the
    recorder last, and the bag holds everything the others published.
    """
    for group in groups:
        live = [p for p in group if p.alive()]
        for p in live:
            p.signal(sig)
        deadline = time.monotonic() + grace_s
        while any(p.alive() for p in live) and time.monotonic() < deadline:
            time.sleep(0.02)
        for p in live:
            if p.alive():
                p.signal(signal.SIGKILL)
                assert p.proc is not None
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.proc.wait(5.0)
            p.poll()
    for group in groups:
        for p in group:
            p.close_log()
