"""Where the floor is: the configured height, checked against what the drone has shown.

A landing ends with the motors cut, so "on the floor" must not rest on one number alone: a
wrong ``floor_height_m`` above the real floor made the drone hover at that height and had its
motors cut there. The only evidence a Crazyflie gives of a surface is its state estimate while
it stands: the firmware's supervisor reports *flying* while any motor has run above idle in the
last 2 s (``supervisor.c``, ``isFlyingCheck``), so *not flying* means it rests on something,
and the height it rests at is a surface. A configured floor above such a height is refused in
favour of it. While the motors run the bit says nothing about touchdown, so the landing check
itself (``phases/landing.py``) also asks for the drone to be still.
"""

from __future__ import annotations

import math

from groundstation import records
from groundstation.planner.transition import Note
from groundstation.vocabulary import EventLevel


class FloorEvidence:
    __slots__ = ("contradicted", "standing_z_m", "start_z_m")

    def __init__(self) -> None:
        self.standing_z_m: float | None = None  # lowest z seen while standing (not flying)
        self.start_z_m: float | None = None  # z at start(), the fallback of last resort
        self.contradicted = False

    def observe(
        self,
        d: records.DroneState | None,
        supervisor: records.SupervisorState | None,
        configured_m: float,
        tolerance_m: float,
        notes: list[Note],
    ) -> None:
        """Record a standing height (finite state, supervisor says not flying)."""
        if d is None or supervisor is None or supervisor.flying:
            return
        if self.standing_z_m is None or d.z_m < self.standing_z_m:
            self.standing_z_m = d.z_m
        if not self.contradicted and not configured_m <= self.standing_z_m + tolerance_m:
            self.contradicted = True
            notes.append(
                Note(
                    EventLevel.WARNING,
                    f"planner.floor_height_m = {configured_m} is above where the drone stands "
                    f"(z {self.standing_z_m:.2f} m): landing targets z {self.standing_z_m:.2f} m",
                    {"floor_height_m": configured_m, "standing_z_m": self.standing_z_m},
                )
            )

    def floor_m(self, configured_m: float, tolerance_m: float) -> float:
        """The height a landing targets and the landed check measures from."""
        standing = self.standing_z_m
        if not math.isfinite(configured_m):
            if standing is not None:
                return standing
            return self.start_z_m if self.start_z_m is not None else 0.0
        if standing is not None and not configured_m <= standing + tolerance_m:
            return standing
        return configured_m
