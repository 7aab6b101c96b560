"""A short radio outage in a position phase: hold the phase instead of landing.

The radio gets the link back within the firmware's 2 s window (the firmware's watchdog levels
the drone out 0.5 s after its last setpoint, and it sinks), and landing for a 0.3 s blip threw
the perch away. While the radio rides out an outage the planner neither steps the phase nor
moves the setpoint: the radio streams the last one again at its first answer. Push and landing
phases are not held: the link rules end them as before. Once the link is back, a state
estimate has ``max_state_age_s`` from that moment to arrive before the stale-state rule lands.
"""

from __future__ import annotations

import math

from groundstation.planner.flight import Flight
from groundstation.planner.phases.sets import POSITION_PHASES
from groundstation.vocabulary import EventLevel, Phase


class RideOut:
    __slots__ = ("back_s", "since_s")

    def __init__(self) -> None:
        self.since_s: float | None = None  # the outage being ridden out began
        self.back_s = -math.inf  # the link came back last

    def holding(self, f: Flight, phase: Phase, riding_out: bool, link_ok: bool) -> bool:
        """True while the phase is held for an outage (logs its start and end)."""
        if riding_out and phase in POSITION_PHASES:
            if self.since_s is None:
                self.since_s = f.now_s
                f.event(
                    EventLevel.WARNING,
                    f"link interrupted in {phase}: holding the phase while the radio reconnects",
                )
            return True
        if self.since_s is not None:
            lasted_s = f.now_s - self.since_s
            if link_ok:
                f.event(EventLevel.INFO, f"link back after {lasted_s:.2f} s: {phase} goes on")
            else:  # the link rules take it from here
                f.event(EventLevel.ERROR, f"link not back after {lasted_s:.2f} s in {phase}")
            self.since_s = None
            self.back_s = f.now_s
        return False
