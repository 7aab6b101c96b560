"""The pipeline's clock: monotonic seconds, optionally running faster than the wall.

Everything that reasons about time (the simulator's physics and firmware watchdog, the radio's
link-loss detection, the planner's timeouts, frame capture stamps) reads one ``Clock``. A dry run
shown to an operator uses ``MonotonicClock``; benchmarks may use ``ScaledClock(k)`` so that k
simulated seconds pass per wall second through the very same code, cflib included.
"""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Protocol


class Clock(Protocol):
    scale: float

    def now(self) -> float: ...

    async def sleep(self, duration_s: float) -> None: ...

    def sleep_blocking(self, duration_s: float) -> None: ...


class MonotonicClock:
    """Wall time from ``time.monotonic``."""

    scale = 1.0

    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, duration_s: float) -> None:
        await asyncio.sleep(max(0.0, duration_s))

    def sleep_blocking(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s)


class ScaledClock:
    """``scale`` clock seconds per wall second, starting at ``start_s``."""

    def __init__(self, scale: float, start_s: float = 0.0):
        if scale <= 0:
            raise ValueError(f"clock scale must be > 0, got {scale}")
        self.scale = float(scale)
        self._start_s = start_s
        self._wall0 = time.monotonic()

    def now(self) -> float:
        return self._start_s + (time.monotonic() - self._wall0) * self.scale

    async def sleep(self, duration_s: float) -> None:
        await asyncio.sleep(max(0.0, duration_s) / self.scale)

    def sleep_blocking(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s / self.scale)


class ManualClock:
    """A clock that only moves when told: for pure-logic unit tests (planner, filters)."""

    scale = 1.0

    def __init__(self, start_s: float = 0.0):
        self._now = start_s
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._now

    def advance(self, duration_s: float) -> float:
        with self._lock:
            self._now += duration_s
            return self._now

    async def sleep(self, duration_s: float) -> None:
        self.advance(duration_s)
        await asyncio.sleep(0)

    def sleep_blocking(self, duration_s: float) -> None:
        self.advance(duration_s)
