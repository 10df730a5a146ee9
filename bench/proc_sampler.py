"""Sample running processes from ``/proc``: peak RSS (``VmHWM``) and CPU time per thread.

Linux only, no rclpy. :class:`ProcSampler` polls a changing set of named pids from a background
thread; afterwards :meth:`ProcSampler.peak_rss_mb` gives each one's peak resident set and
:meth:`ProcSampler.thread_cpu_s` the CPU time (user + system) each of its threads used between two
wall-clock instants (threads of the same name are summed: DDS pools have several; a process-id
suffix is dropped from the name).
"""
from __future__ import annotations

import os
import re
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Callable

CLK_TCK = os.sysconf("SC_CLK_TCK")
_PID_SUFFIX = re.compile(r"\.\d{3,}$")
"""DDS names some threads after the process id (``dds.shm.15923``): one name across runs."""

Snapshot = tuple[float, dict[str, float]]
"""(wall time, thread name -> CPU s) of one process."""


def vm_hwm_kb(pid: int) -> int | None:
    """Peak resident set size of ``pid`` in kB (``VmHWM`` of ``/proc/<pid>/status``), None if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds (utime + stime) per thread name of ``pid`` (same names summed); {} if gone."""
    out: dict[str, float] = defaultdict(float)
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return {}
    for tid in tids:
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        # comm is in parentheses and may hold spaces; the fields after it are space separated
        name = _PID_SUFFIX.sub("", stat[stat.index("(") + 1:stat.rindex(")")])
        fields = stat[stat.rindex(")") + 2:].split()
        out[name] += (int(fields[11]) + int(fields[12])) / CLK_TCK
    return dict(out)


class ProcSampler:
    """Poll the pids ``pids()`` returns (name -> pid) every ``period_s`` until :meth:`stop`.

    Parameters
    ----------
    pids : callable
        Returns the current ``{name: pid}``; called every period (a respawned node changes pid).
    period_s : float
        Polling period, s.
    """

    def __init__(self, pids: Callable[[], dict[str, int]], period_s: float = 0.25) -> None:
        self._pids = pids
        self.period_s = period_s
        self.hwm_kb: dict[str, int] = {}
        self.snapshots: dict[str, list[Snapshot]] = defaultdict(list)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="proc_sampler", daemon=True)

    def start(self) -> ProcSampler:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                pids = self._pids()
            except (OSError, ValueError):
                pids = {}
            for name, pid in pids.items():
                hwm = vm_hwm_kb(pid)
                if hwm is not None:
                    self.hwm_kb[name] = max(hwm, self.hwm_kb.get(name, 0))
                cpu = thread_cpu(pid)
                if cpu:
                    self.snapshots[name].append((time.time(), cpu))
            self._stop.wait(self.period_s)

    def peak_rss_mb(self) -> dict[str, float]:
        """Peak RSS per process, MB (10^6 bytes), as last seen alive."""
        return {name: kb * 1024 / 1e6 for name, kb in sorted(self.hwm_kb.items())}

    def thread_cpu_s(self, t_from: float, t_to: float) -> tuple[float, dict[str, dict[str, float]]]:
        """(wall s between the snapshots used, ``{process: {thread: CPU s}}``) over ``[t_from, t_to]``.

        Uses each process's first and last snapshot inside the window; the wall span returned is
        the one of the process with the most snapshots in it (they are taken together).
        """
        span = 0.0
        out: dict[str, dict[str, float]] = {}
        for name, snaps in self.snapshots.items():
            inside = [s for s in snaps if t_from <= s[0] <= t_to]
            if len(inside) < 2:
                continue
            (ta, a), (tb, b) = inside[0], inside[-1]
            span = max(span, tb - ta)
            out[name] = {thread: b[thread] - a.get(thread, 0.0) for thread in b}
        return span, out
