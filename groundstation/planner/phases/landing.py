"""Landing (a high-level Land where the drone is) and the terminal phases (motors stopped).

A landing ends with the motors cut, so LANDED needs evidence that the drone is on the floor:
a fresh state estimate within ``landed_height_m`` of the floor (either side: a drone below the
configured floor is not on it) and still (``landed_max_speed_mps`` vertically), held for
``landed_settle_s``. The floor is the configured one unless the drone stood lower
(``floor.py``). A deadline ends the landing anyway when no such evidence comes (no state after
a lost link): the Land duration, bounded by the room, plus ``land_timeout_margin_s``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from groundstation import records
from groundstation.planner.flight import Flight
from groundstation.planner.held import HeldFor
from groundstation.planner.inputs import EstimateView
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.transition import Transition
from groundstation.vocabulary import Phase


@dataclass(slots=True)
class LandingState:
    floor_m: float = 0.0
    deadline_s: float = math.inf
    landed: HeldFor = field(default_factory=HeldFor)


class Landing(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = LandingState()

    def enter(self, f: Flight, t: Transition) -> None:
        s = f.settings
        f.ramp.release()
        f.requests = dataclasses.replace(
            f.requests, deferred_land=None, deferred_hold=None, land=None, hold=None
        )
        floor_m = f.floor_m()
        d = f.drone
        height_m = (d.z_m - floor_m) if d is not None else 0.0
        # Bounded by the room: a descent never lasts longer than from the ceiling.
        height_m = min(height_m, s.ceiling_height_m - floor_m)
        duration_s = max(s.land_min_duration_s, height_m / s.land_speed_mps)
        if not math.isfinite(duration_s):
            duration_s = s.land_min_duration_s
        self.state = LandingState(
            floor_m=floor_m, deadline_s=f.now_s + duration_s + s.land_timeout_margin_s
        )
        f.command = records.Land(height_m=floor_m, duration_s=duration_s)

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        floor_m = self.state.floor_m
        down = (
            d is not None
            and f.now_s - d.time_s <= s.max_state_age_s
            and abs(d.z_m - floor_m) <= s.landed_height_m
            and abs(d.vz_mps) <= s.landed_max_speed_mps
        )
        if self.state.landed.update(down, f.now_s, s.landed_settle_s) and d is not None:
            return Transition(Phase.LANDED, f"on the floor (z {d.z_m:.2f} m): motors off")
        if f.now_s >= self.state.deadline_s:
            where = f"z {d.z_m:.2f} m" if d is not None else "no state"
            return Transition(Phase.LANDED, f"land time elapsed ({where}): motors off")
        return None


class Terminal(PhaseBehaviour):
    """Perched, landed, aborted, crashed: the motors stop once, nothing more is commanded."""

    def enter(self, f: Flight, t: Transition) -> None:
        f.ramp.release()
        f.command = records.StopMotors()
