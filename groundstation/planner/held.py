"""``HeldFor``: has a condition held, without a break, for long enough?

The planner's settle times, gate hold times and debounces are all this one rule.
"""

from __future__ import annotations


class HeldFor:
    __slots__ = ("since_s",)

    def __init__(self) -> None:
        self.since_s: float | None = None

    def reset(self) -> None:
        self.since_s = None

    def update(self, condition: bool, now_s: float, hold_s: float) -> bool:
        """Feed this tick's condition; True once it has held for ``hold_s`` up to ``now_s``."""
        if not condition:
            self.since_s = None
            return False
        if self.since_s is None:
            self.since_s = now_s
        return now_s - self.since_s >= hold_s
