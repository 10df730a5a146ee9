"""How well a run kept its real-time contract: latency statistics and the run's verdict.

No rclpy. :class:`LatencyHistogram` keeps state-to-command latencies in bounded memory;
:func:`judge_run` turns the simulator's counters into a verdict (valid, or the reasons why not).

Verdict rules (limits are ``puma_sim`` parameters, see :mod:`puma_sim.parameters`):

- the safety layer tripped (:mod:`puma_sim.safety`);
- realtime: more than ``max_deadline_miss_ratio`` of the run's steps were deadline misses. The
  default 0.01 lets a controller miss one step in a hundred: a missed step applies the previous
  command once more, a one-step delay the GPC design tolerates now and then, while a loop that keeps
  missing runs on a delay it was not designed for. The share counts against the run's planned steps (``duration / dt``), so it never goes back
  from invalid to valid as the run goes on; an unlimited run (``duration`` 0) counts the steps taken;
- a controlled joint was without control (timed out: held or braked; or, in realtime, no command
  yet) for more than ``max_uncontrolled_time`` of simulated time (default in
  :data:`puma_sim.parameters.PARAMETERS`: long enough for a controller that ``gpc_experiment``
  respawns to come back, 20 % of the paper's 10 s run).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from puma_sim.parameters import PARAMETERS
from puma_sim.safety import SafetyTrip

LATENCY_BINS_PER_OCTAVE = 32
LATENCY_MAX_US = 2.0 ** 27  # about 134 s; larger samples go into the last bin (the exact max is kept)


class LatencyHistogram:
    """Latencies in microseconds, in geometric bins (32 per octave, 1 µs to 134 s): constant memory.

    :meth:`percentile` returns the upper edge of the bin holding the nearest-rank sample, capped at
    the exact maximum, so it over-states a percentile by at most ``2^(1/32) - 1`` = 2.2 %.
    """

    def __init__(self) -> None:
        self._n_bins = int(math.log2(LATENCY_MAX_US)) * LATENCY_BINS_PER_OCTAVE + 1
        self._counts = np.zeros(self._n_bins, dtype=np.int64)
        self._scale = LATENCY_BINS_PER_OCTAVE / math.log(2.0)
        self.count = 0
        self.max_us = 0.0

    def add(self, latency_us: float) -> None:
        """Record one latency (negative values count as 0)."""
        x = max(float(latency_us), 0.0)
        i = 0 if x <= 1.0 else min(math.ceil(math.log(x) * self._scale), self._n_bins - 1)
        self._counts[i] += 1
        self.count += 1
        if x > self.max_us:
            self.max_us = x

    def percentile(self, p: float) -> float:
        """The ``p``-th percentile (0 < p <= 100) in µs, see the class docstring; NaN when empty."""
        if not 0.0 < p <= 100.0:
            raise ValueError(f"p={p!r} must be in (0, 100]")
        if self.count == 0:
            return math.nan
        rank = max(1, math.ceil(p / 100.0 * self.count))
        i = int(np.searchsorted(np.cumsum(self._counts), rank))
        upper = 1.0 if i == 0 else math.exp(i / self._scale)
        return min(upper, self.max_us)


@dataclass(frozen=True)
class RunLimits:
    """The verdict's limits: share of missed deadlines, simulated seconds without control per joint."""

    max_deadline_miss_ratio: float = PARAMETERS["max_deadline_miss_ratio"].default
    max_uncontrolled_s: float = PARAMETERS["max_uncontrolled_time"].default


@dataclass(frozen=True)
class Verdict:
    """A run's verdict: ``valid``, else the reasons (each one line naming the numbers)."""

    reasons: tuple[str, ...] = field(default_factory=tuple)

    @property
    def valid(self) -> bool:
        return not self.reasons

    def text(self) -> str:
        """The reasons joined by ``"; "`` (empty when valid)."""
        return "; ".join(self.reasons)


def judge_run(*, limits: RunLimits, lockstep: bool, steps: int, total_steps: int, deadline_misses: int,
              uncontrolled_s: Mapping[str, float], safety_trip: SafetyTrip | None,
              controlled: Sequence[str]) -> Verdict:
    """The verdict of a run so far (module docstring for the rules)."""
    reasons: list[str] = []
    if not lockstep and steps > 0:
        basis = total_steps if total_steps > 0 else steps
        if deadline_misses > limits.max_deadline_miss_ratio * basis:
            reasons.append(f"controllers missed {deadline_misses} of {steps} deadlines "
                           f"({100.0 * deadline_misses / steps:.1f} % > {100.0 * limits.max_deadline_miss_ratio:g} %)")
    if safety_trip is not None:
        reasons.append(safety_trip.reason)
    for joint in controlled:
        s = uncontrolled_s.get(joint, 0.0)
        if s > limits.max_uncontrolled_s:
            reasons.append(f"{joint} was without control for {s:.3f} s of simulated time (> {limits.max_uncontrolled_s:g} s)")
    return Verdict(tuple(reasons))
