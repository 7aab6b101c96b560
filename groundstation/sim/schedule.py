"""When a scheduled moment has come, the same wherever the clock started.

The simulator keeps the clock's own seconds (on a ``MonotonicClock``: seconds since the machine
booted), and its schedules (the estimator's 100 Hz predict, the room's mocap feed, log blocks,
trajectories, battery and supervisor timers) fall due exactly on physics steps. Compared as
plain floats, such a tie is decided by rounding, and the rounding depends on the clock's start:
one machine's uptime draws a noise sample a step later than another's and the flight drifts
apart (a deterministic test then passes or fails with the uptime). A tolerance far below a
physics step settles every tie the same way: a moment due on this step is reached on it.
"""

from __future__ import annotations

TIE_S = 1e-9
"""Two clock readings this close are the same moment (a physics step is 2 ms by default)."""


def reached(now_s: float, due_s: float) -> bool:
    """``now_s`` is at or past ``due_s``."""
    return now_s + TIE_S >= due_s


def lasted(now_s: float, since_s: float, duration_s: float) -> bool:
    """``duration_s`` has passed between ``since_s`` and ``now_s``."""
    return now_s - since_s + TIE_S >= duration_s


class Periodic:
    """A moment every ``period_s`` from ``start_s``, each computed from the start: summing the
    period step by step would carry a rounding error that grows with the count and with the
    clock's magnitude, past any tolerance."""

    def __init__(self, period_s: float, start_s: float):
        self.period_s = period_s
        self._start_s = start_s
        self._count = 0

    @property
    def next_s(self) -> float:
        return self._start_s + self._count * self.period_s

    def take(self, now_s: float) -> bool:
        """True (once per moment) when the next moment has come. A schedule that fell behind
        (a lag skip) realigns on ``now_s`` instead of bursting."""
        if not reached(now_s, self.next_s):
            return False
        self._count += 1
        if reached(now_s, self.next_s):
            self._start_s, self._count = now_s, 1
        return True
