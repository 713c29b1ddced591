# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Loop rate and lateness statistics for a periodic callback, reported in diagnostics.

The clock is a parameter: :meth:`LoopMonitor.tick` takes the time [s] of each iteration, so the
same monitor works on wall time, steady time or simulated time.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class LoopStats:
    """Statistics of the ticks since the last :meth:`LoopMonitor.take`.

    :ivar count: ticks in the window.
    :ivar rate: mean rate [Hz] (0 for fewer than two ticks).
    :ivar mean_interval: mean time between ticks [s].
    :ivar max_interval: longest time between ticks [s].
    :ivar late: ticks that came later than ``late_factor`` nominal periods after the previous one.
    """

    count: int
    rate: float
    mean_interval: float
    max_interval: float
    late: int


class LoopMonitor:
    """Accumulate tick intervals of a loop with a nominal period.

    :param period: nominal period [s].
    :param late_factor: an interval longer than ``late_factor * period`` counts as late.
    """

    def __init__(self, period: float, late_factor: float = 1.5) -> None:
        self._period = period
        self._late_after = late_factor * period
        self._last: float | None = None
        self._reset_window()
        self.total = 0

    def _reset_window(self) -> None:
        self._count = 0
        self._intervals = 0
        self._sum = 0.0
        self._max = 0.0
        self._late = 0

    def tick(self, t: float) -> None:
        """Record one iteration at time ``t`` [s]."""
        if self._last is not None:
            interval = t - self._last
            self._intervals += 1
            self._sum += interval
            self._max = max(self._max, interval)
            if interval > self._late_after:
                self._late += 1
        self._last = t
        self._count += 1
        self.total += 1

    def take(self) -> LoopStats:
        """Return the statistics of the window and start a new one."""
        mean = self._sum / self._intervals if self._intervals else math.nan
        stats = LoopStats(count=self._count, rate=1.0 / mean if mean > 0.0 else 0.0,
                          mean_interval=mean, max_interval=self._max, late=self._late)
        self._reset_window()
        return stats
