"""The drone's recent attitude, to take "up" at a frame's capture time, not at its arrival."""

from __future__ import annotations

import bisect
from collections import deque


class AttitudeHistory:
    """Recent (time, roll, pitch) from the state estimate, to take "up" at a frame's capture time."""

    def __init__(self, horizon_s: float = 2.0):
        self._t: deque[float] = deque()
        self._rp: deque[tuple[float, float]] = deque()
        self._horizon_s = horizon_s

    def add(self, time_s: float, roll_deg: float, pitch_deg: float) -> None:
        if self._t and time_s < self._t[-1]:
            return
        self._t.append(time_s)
        self._rp.append((roll_deg, pitch_deg))
        while self._t and self._t[0] < time_s - self._horizon_s:
            self._t.popleft()
            self._rp.popleft()

    def at(self, time_s: float) -> tuple[float, float]:
        """Linear interpolation; level (0, 0) before any telemetry arrived."""
        if not self._t:
            return 0.0, 0.0
        ts = list(self._t)
        i = bisect.bisect_left(ts, time_s)
        if i <= 0:
            return self._rp[0]
        if i >= len(ts):
            return self._rp[-1]
        t0, t1 = ts[i - 1], ts[i]
        (r0, p0), (r1, p1) = self._rp[i - 1], self._rp[i]
        a = 0.0 if t1 == t0 else (time_s - t0) / (t1 - t0)
        return r0 + a * (r1 - r0), p0 + a * (p1 - p0)
