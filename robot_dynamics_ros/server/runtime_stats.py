"""Counters, rates and latency percentiles for diagnostics (pure Python + numpy, no ROS).

Everything is O(1) per event with preallocated storage, so it can sit on the 1 kHz path.
Times are monotonic seconds; every method that needs the time takes it as ``now`` (the serving
core passes it in, so tests drive it), reading ``time.monotonic()`` only when it is omitted.
"""

from __future__ import annotations

from collections import Counter
import time

import numpy as np


class LatencyWindow:
    """The last ``size`` latencies (s) in a ring buffer; percentiles on demand.

    Example: after recording 1 ms a hundred times, ``percentile(50)`` is 0.001.
    """

    def __init__(self, size: int = 2048):
        # A list, not an array: recording runs once per 1 kHz message, and a list store is a
        # few ns where a numpy item assignment (a float converted into the array) is not.
        self._values = [0.0] * size
        self._count = 0

    def record(self, seconds: float) -> None:
        """Add one latency sample, s."""
        values = self._values
        values[self._count % len(values)] = seconds
        self._count += 1

    def percentile(self, percent: float) -> float:
        """The ``percent``-th percentile of the window, s (NaN when empty)."""
        filled = min(self._count, len(self._values))
        if filled == 0:
            return float("nan")
        return float(np.percentile(self._values[:filled], percent))


class RateMeter:
    """Events per second between two consecutive :meth:`rate` readings."""

    def __init__(self, now: float | None = None):
        self.total = 0
        self._last_total = 0
        self._last_time = time.monotonic() if now is None else now

    def tick(self, count: int = 1) -> None:
        """Count ``count`` events."""
        self.total += count

    def rate(self, now: float | None = None) -> float:
        """Events/s since the previous call, at time ``now`` (s; resets the window)."""
        now = time.monotonic() if now is None else now
        elapsed = max(now - self._last_time, 1e-9)
        value = (self.total - self._last_total) / elapsed
        self._last_total, self._last_time = self.total, now
        return value


class RejectionLog:
    """Counts rejected inputs by reason and decides when a log line is due (throttling).

    :param period: minimum time between two log lines of the same reason, s.
    """

    def __init__(self, period: float = 1.0):
        self.period = period
        self.counts: Counter[str] = Counter()
        self._last_logged: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def reject(self, reason: str, now: float | None = None) -> int | None:
        """Count one rejection at time ``now`` (s); say whether a log line is due.

        :return: the number of rejections of this reason suppressed since the last line, when a
            line is due now; None when it is not.
        """
        self.counts[reason] += 1
        now = time.monotonic() if now is None else now
        if now - self._last_logged.get(reason, -np.inf) >= self.period:
            self._last_logged[reason] = now
            suppressed = self._suppressed.pop(reason, 0)
            return suppressed
        self._suppressed[reason] += 1
        return None
