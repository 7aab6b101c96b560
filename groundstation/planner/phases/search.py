"""Phase 2, search: hover and look; without the target, climb a step and look again.

The climb is bounded by ``ceiling_height_m - min_ceiling_clearance_m``. A search entered above
that bound (the target lost just under the ceiling) looks there first, then moves down to it.
Entering a search forgets the old sighting (low-passed target, integral).
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation import records
from groundstation.planner.flight import Flight
from groundstation.planner.inputs import EstimateView
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.transition import Transition
from groundstation.vocabulary import EventLevel, Phase


@dataclass(slots=True)
class SearchState:
    window_start_s: float = 0.0  # the current look started (once the climb is done)


class Search(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = SearchState()

    def enter(self, f: Flight, t: Transition) -> None:
        s = f.settings
        f.ramp.freeze()
        f.target.reset()
        f.ramp.set_speeds(s.search_climb_speed_mps, s.search_climb_speed_mps)
        f.search_attempt = 1
        self.state = SearchState(window_start_s=f.now_s)

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        e = view.usable_error
        if e is not None:
            return Transition(
                Phase.POSE_ESTIMATION,
                f"target found (stage {view.stage}): {e.horizontal_cm:.1f} cm off, "
                f"{e.z_cm:.0f} cm below",
            )
        if f.ramp.sp is not None and not f.ramp.at_goal():
            self.state.window_start_s = f.now_s  # the window starts once the climb is done
            return None
        if f.now_s - self.state.window_start_s < s.search_time_s:
            return None
        if f.search_attempt >= s.search_max_attempts:
            return Transition(
                Phase.LANDING,
                f"target not found in {s.search_max_attempts} searches of "
                f"{s.search_time_s:.1f} s: land",
            )
        goal = f.ramp.goal
        top_m = s.ceiling_height_m - s.min_ceiling_clearance_m
        new_z_m = min(goal[2] + s.search_climb_step_m, top_m)
        if new_z_m < goal[2] - 1e-9:  # searching from above the bound (after a loss)
            text = (
                f"search {f.search_attempt}/{s.search_max_attempts}: nothing in "
                f"{s.search_time_s:.1f} s, down to the ceiling clearance bound {top_m:.2f} m"
            )
        elif new_z_m > goal[2] + 1e-9:
            text = (
                f"search {f.search_attempt}/{s.search_max_attempts}: nothing in "
                f"{s.search_time_s:.1f} s, climbing to {new_z_m:.2f} m"
            )
        else:
            new_z_m = goal[2]
            text = (
                f"search {f.search_attempt}/{s.search_max_attempts}: nothing in "
                f"{s.search_time_s:.1f} s, at the ceiling clearance bound {top_m:.2f} m: "
                "looking again"
            )
        f.event(EventLevel.INFO, text, search_attempt=f.search_attempt, z_m=new_z_m)
        f.search_attempt += 1
        goal[2] = new_z_m
        self.state.window_start_s = f.now_s
        return None
