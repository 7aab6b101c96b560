"""Phase 1, approach: fly to the perching area (``approach_position_m``) and settle there.

The goal is fixed at start (the configured point, or where the drone was): a resume after a
hold in approach flies to the same point again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from groundstation import records
from groundstation.planner.flight import Flight
from groundstation.planner.held import HeldFor
from groundstation.planner.inputs import EstimateView
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.ramp import Vec3
from groundstation.planner.transition import Transition
from groundstation.vocabulary import Phase


@dataclass(slots=True)
class ApproachState:
    arrived: HeldFor = field(default_factory=HeldFor)  # within tolerance, setpoint at the goal


class Approach(PhaseBehaviour):
    def __init__(self) -> None:
        self.goal_m: Vec3 = np.zeros(3)
        self.yaw_deg = 0.0
        self.state = ApproachState()

    def plan(self, goal_m: tuple[float, float, float], yaw_deg: float) -> None:
        self.goal_m = np.array(goal_m, dtype=float)
        self.yaw_deg = yaw_deg

    def enter(self, f: Flight, t: Transition) -> None:
        s = f.settings
        f.ramp.goal = self.goal_m.copy()
        f.ramp.goal_yaw_deg = self.yaw_deg
        f.ramp.set_speeds(s.approach_speed_mps, s.approach_climb_speed_mps)
        self.state = ApproachState()

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        if f.time_in_phase_s >= s.approach_timeout_s:
            return Transition(
                Phase.LANDING, f"perching area not reached in {s.approach_timeout_s:.0f} s: land"
            )
        if d is None or f.ramp.sp is None:
            return None
        goal = f.ramp.goal
        dist_m = float(np.linalg.norm(np.array([d.x_m, d.y_m, d.z_m]) - goal))
        arrived = f.ramp.at_goal() and dist_m <= s.approach_tolerance_m
        if self.state.arrived.update(arrived, f.now_s, s.approach_settle_s):
            return Transition(
                Phase.SEARCH,
                f"perching area reached ({dist_m * 100:.0f} cm from the goal): search",
            )
        return None
