"""Lockstep flow control to the recorder: the loop does not run further ahead of the bag than a bound.

No rclpy. The recorder (``mcap_recorder``) publishes the stamp of the last ``/joint_states`` message it
took on :data:`gpc_msgs_py.contract.RECORDER_PROGRESS_TOPIC` every
:data:`gpc_msgs_py.contract.RECORDER_PROGRESS_EVERY` states. A reliable ``KEEP_LAST`` writer overwrites
samples that a slow reader has not acknowledged once its history (:data:`gpc_msgs_py.contract.STREAM_DEPTH`)
is full, so a lockstep loop that outruns a starved recorder loses states from the bag. The simulator
therefore holds a step (with every command already in) while the state it would publish is more than
``limit_states`` ahead of the recorder's progress, as a bounded producer-consumer queue does.

- Until the first progress arrives the loop is never held (no recorder in the run, or one that does not
  report, such as ``ros2 bag record``), unless the recorder is known to report
  (:meth:`RecorderPacer.expect_reports`): then its lag counts from before state 0, and a recorder starved
  from the start holds the loop too.
- A recorder that reports nothing new for ``stall_timeout_s`` of wall time while the loop is held is
  given up: the loop stops waiting for it (:attr:`RecorderPacer.gave_up` says why) and the run goes on;
  states the recorder then misses make the run invalid (``gpc_bringup.validity.missing_states``).
- Realtime stepping is paced by the wall clock and never held.
"""
from __future__ import annotations

import math


class RecorderPacer:
    """Hold lockstep steps while the recorder is more than ``limit_states`` states behind.

    Parameters
    ----------
    limit_states : int
        Most states the loop may publish beyond the recorder's progress; ``0`` disables pacing.
    dt_ns : int
        Simulation step, ns (the states' stamps are ``k * dt_ns``).
    stall_timeout_s : float
        Wall time without new progress, while held, after which the recorder is given up.
    """

    def __init__(self, limit_states: int, dt_ns: int, stall_timeout_s: float) -> None:
        if limit_states < 0:
            raise ValueError(f"limit_states={limit_states} must be >= 0")
        if dt_ns <= 0:
            raise ValueError(f"dt_ns={dt_ns} must be > 0")
        if not stall_timeout_s > 0.0:
            raise ValueError(f"stall_timeout_s={stall_timeout_s} must be > 0")
        self.limit_states = int(limit_states)
        self.dt_ns = int(dt_ns)
        self.stall_timeout_s = float(stall_timeout_s)
        self.recorded_ns: int | None = None
        """Stamp of the last state the recorder reported taking (``None``: no report yet)."""
        self.holds = 0
        """How many times a step was held."""
        self.held_s = 0.0
        """Wall time spent held, s (finished holds only)."""
        self.max_lag_states = 0
        """The largest lag seen when a step was due, in states."""
        self.gave_up: str | None = None
        """Why the pacer stopped waiting for the recorder (``None`` while it paces)."""
        self._held_since: float | None = None
        self._last_news_s = -math.inf

    def expect_reports(self, now_s: float) -> None:
        """The recorder is known to report (it publishes progress before state 0): count its lag from there.

        Until its first report it has taken no state, so the state stamped ``k * dt_ns`` is ``k + 1``
        states ahead of it.
        """
        if self.recorded_ns is None:
            self.recorded_ns = -self.dt_ns
            self._last_news_s = now_s

    def progress(self, recorded_ns: int, now_s: float) -> None:
        """Take a progress report: the recorder has taken the state stamped ``recorded_ns``."""
        if self.recorded_ns is None or recorded_ns > self.recorded_ns:
            self.recorded_ns = int(recorded_ns)
            self._last_news_s = now_s

    def lag_states(self, next_state_ns: int) -> int:
        """States between the recorder's progress and the state stamped ``next_state_ns`` (0 before any report)."""
        if self.recorded_ns is None:
            return 0
        return max(0, (next_state_ns - self.recorded_ns) // self.dt_ns)

    def hold(self, next_state_ns: int, now_s: float) -> bool:
        """True if the step that publishes the state stamped ``next_state_ns`` must wait for the recorder."""
        if self.limit_states == 0 or self.gave_up is not None or self.recorded_ns is None:
            return False
        lag = self.lag_states(next_state_ns)
        self.max_lag_states = max(self.max_lag_states, lag)
        if lag <= self.limit_states:
            self._release(now_s)
            return False
        if self._held_since is None:
            self._held_since = now_s
            self.holds += 1
        if now_s - max(self._held_since, self._last_news_s) > self.stall_timeout_s:
            self.gave_up = (f"the recorder reported no progress for {self.stall_timeout_s:g} s while the loop waited "
                            f"for it {lag} states ahead (limit {self.limit_states}); the loop no longer waits for it")
            self._release(now_s)
            return False
        return True

    def _release(self, now_s: float) -> None:
        if self._held_since is not None:
            self.held_s += now_s - self._held_since
            self._held_since = None

    def summary(self) -> str:
        """One line for the end-of-run log."""
        if self.limit_states == 0:
            return "recorder pacing off"
        if self.recorded_ns is None:
            return "recorder pacing: no progress report received (not paced)"
        return (f"recorder pacing: held {self.holds} times, {self.held_s:.3f} s in all; largest lag "
                f"{self.max_lag_states} states (limit {self.limit_states})")
