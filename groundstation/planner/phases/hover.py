"""Phase 3, pose estimation, and the operator's hold: hover at a point, judge, wait.

Both hover either where the setpoint is or at a given point (the retry point 10 cm below the
failed attempt). Pose estimation waits for the drone at its point and a stable window of
measured frames; it starts the perch clock on the first sighting. A hold waits for a resume
(``safety.judge``) or its timeout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation import records
from groundstation.planner.flight import Flight
from groundstation.planner.inputs import EstimateView
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.transition import Transition
from groundstation.vocabulary import Phase


def _hover(f: Flight, t: Transition) -> None:
    if t.hover_goal_m is not None:
        f.ramp.hover_at(t.hover_goal_m)
    else:
        f.ramp.freeze()
    s = f.settings
    f.ramp.set_speeds(s.reposition_speed_mps, s.reposition_speed_mps)


class PoseEstimation(PhaseBehaviour):
    def enter(self, f: Flight, t: Transition) -> None:
        _hover(f, t)
        f.watch.restart(f.now_s)  # grace: lost-target timing restarts here
        if f.perch_clock_s is None:
            f.perch_clock_s = f.now_s

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        if view.usable_error is None:
            lost_s = f.lost_for_s()
            if lost_s >= s.lost_target_hold_s:
                return Transition(Phase.SEARCH, f"target lost {lost_s:.1f} s: search")
            return None
        if f.time_in_phase_s >= s.pose_estimation_timeout_s:
            return Transition(
                Phase.SEARCH, f"no stable estimate in {s.pose_estimation_timeout_s:.1f} s: search"
            )
        if d is None or not f.ramp.at_goal():
            return None
        dist_m = float(np.linalg.norm(np.array([d.x_m, d.y_m, d.z_m]) - f.ramp.goal))
        if dist_m > s.hover_tolerance_m or len(f.watch.stable) < s.stable_estimate_count:
            return None
        spread_cm, spread_deg = f.watch.spread()
        if spread_cm <= s.stable_spread_cm and spread_deg <= s.stable_spread_deg:
            return Transition(
                Phase.ALIGNMENT,
                f"stable estimate: {len(f.watch.stable)} frames within {spread_cm:.1f} cm, "
                f"{spread_deg:.1f} deg",
            )
        return None


@dataclass(slots=True)
class HoldState:
    held_from: Phase | None = None  # where a resume goes back to (safety.resume_transition)


class Hold(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = HoldState()

    def enter(self, f: Flight, t: Transition) -> None:
        self.state = HoldState(held_from=t.held_from)
        _hover(f, t)

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        if f.time_in_phase_s >= s.hold_timeout_s:
            return Transition(Phase.LANDING, f"hold timed out after {s.hold_timeout_s:.0f} s: land")
        return None
