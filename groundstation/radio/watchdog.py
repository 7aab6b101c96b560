"""Judging link silence on the clock without mistaking a ground-station stall for it.

Log blocks arrive ~110 times a second, so a live link is never quiet for ``link_timeout_s``.
But silence is only evidence while the ground station itself runs: when the watchdog's check
comes far too late, the process stalled (a JIT compile or GC holding the GIL, an overloaded
CPU; a ScaledClock multiplies the wall stall) and cflib's receive thread stalled with it, so
the packets the radio holds have not been handed over yet. The verdict then waits a few
on-schedule checks. Pure: fed clock times, no threads, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

#: A check this many periods late means the ground station stalled.
STALL_CHECK_PERIODS = 3
#: After a stall, silence is judged again only after this many on-schedule checks.
RESUME_GRACE_CHECKS = 5


@dataclass(frozen=True, slots=True)
class Verdict:
    silent_s: float  # clock seconds since the last packet
    silent: bool  # longer than the timeout, and the ground station has been running


class SilenceWatch:
    def __init__(self, check_s: float, timeout_s: float, started_s: float) -> None:
        self.check_s = check_s
        self.timeout_s = timeout_s
        self._started_s = started_s
        self._last_check_s = started_s
        self._resumed_s = started_s  # since when the checks have come on schedule

    @property
    def grace_s(self) -> float:
        return RESUME_GRACE_CHECKS * self.check_s

    def catching_up(self, now_s: float) -> bool:
        """True shortly after a stall: silence seen now may be the ground station's own."""
        return now_s - self._resumed_s < self.grace_s

    def check(self, now_s: float, last_rx_s: float | None) -> Verdict:
        if now_s - self._last_check_s > STALL_CHECK_PERIODS * self.check_s:
            self._resumed_s = now_s
        self._last_check_s = now_s
        last = self._started_s if last_rx_s is None else last_rx_s
        silent_s = now_s - last
        return Verdict(silent_s, silent_s > self.timeout_s and not self.catching_up(now_s))
