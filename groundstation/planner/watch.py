"""The planner's memory of the estimate stream: frames counted once, losses timed, warnings.

Phases ask three questions of it: how long has there been no usable estimate (losses and
their holds), are the last N measured frames stable (pose estimation), and is this tick's
frame new. It also says once, not every tick, that estimates went stale or non-finite.
"""

from __future__ import annotations

import math
from collections import deque

from groundstation import records
from groundstation.frames import PoseError, wrap_deg
from groundstation.planner.inputs import EstimateView, read_estimate
from groundstation.planner.transition import Note
from groundstation.vocabulary import EventLevel


def psi_spread_deg(values: list[float]) -> float:
    ref = values[0]
    rel = [wrap_deg(v - ref) for v in values]
    return max(rel) - min(rel)


class EstimateWatch:
    __slots__ = ("frame_key", "last_usable_s", "nonfinite_warned", "stable", "stale_warned")

    def __init__(self, stable_count: int) -> None:
        self.frame_key: tuple[int, float] | None = None
        self.last_usable_s: float | None = None
        self.stable: deque[PoseError] = deque(maxlen=stable_count)
        self.stale_warned = False
        self.nonfinite_warned = False

    def observe(
        self,
        estimate: records.EstimateRecord | None,
        now_s: float,
        max_age_s: float,
        notes: list[Note],
    ) -> EstimateView:
        """Judge this tick's estimate; a new measured frame joins the stability window."""
        view, self.frame_key = read_estimate(estimate, now_s, max_age_s, self.frame_key)
        e = view.usable_error
        if e is not None:
            self.last_usable_s = now_s
            if view.new_frame and view.measured:
                self.stable.append(e)
            if self.stale_warned:
                self.stale_warned = False
                notes.append(
                    Note(EventLevel.INFO, f"estimates fresh again ({view.age_s:.2f} s old)")
                )
        else:
            self.stable.clear()
            stale = view.age_s is not None and view.age_s > max_age_s
            if view.error is not None and stale and not self.stale_warned:
                self.stale_warned = True
                notes.append(
                    Note(
                        EventLevel.WARNING,
                        f"estimate {view.age_s:.2f} s old > {max_age_s} s: not used",
                        {"age_s": view.age_s},
                    )
                )
        if not view.finite and not self.nonfinite_warned:
            self.nonfinite_warned = True
            notes.append(
                Note(
                    EventLevel.WARNING,
                    f"estimate not finite (error {view.error}, {view.age_s} s old): not used",
                )
            )
        elif view.finite and view.error is not None and self.nonfinite_warned:
            self.nonfinite_warned = False
            notes.append(Note(EventLevel.INFO, "estimates finite again"))
        return view

    def lost_for_s(self, now_s: float) -> float:
        """Time without a usable estimate (infinite if there never was one)."""
        if self.last_usable_s is None:
            return math.inf
        return now_s - self.last_usable_s

    def restart(self, now_s: float) -> None:
        """A fresh stability window, and lost-target timing restarts here (a grace period)."""
        self.stable.clear()
        self.last_usable_s = now_s

    def spread(self) -> tuple[float, float]:
        """Spread (max - min) of the (non-empty) window: cm (worst of x, y, z) and psi deg."""
        errs = list(self.stable)
        spread_cm = max(
            max(v) - min(v)
            for v in (
                [e.x_cm for e in errs],
                [e.y_cm for e in errs],
                [e.z_cm for e in errs],
            )
        )
        return spread_cm, psi_spread_deg([e.psi_deg for e in errs])
