"""One flight's state that outlives a phase, shared by the phase objects.

Phase objects keep their own state (a dataclass each, reset on entry); what several phases
read or hand on lives here, each concern its own small object: the setpoint ramp and its goal,
the low-passed target, the estimate watch, the floor evidence, the request latches, the current
perch attempt, the attempt counters and the event log. ``Planner`` (machine.py) owns one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation import records
from groundstation.frames import PoseError
from groundstation.planner.floor import FloorEvidence
from groundstation.planner.goal import SetpointRamp
from groundstation.planner.hover_thrust import HoverThrust
from groundstation.planner.ramp import Vec3
from groundstation.planner.requests import Requests
from groundstation.planner.settings import THRUST_MAX, PlannerSettings
from groundstation.planner.target import TargetTrack
from groundstation.planner.transition import Note
from groundstation.planner.watch import EstimateWatch
from groundstation.vocabulary import EventLevel


@dataclass(slots=True)
class PushAttempt:
    """One perch attempt from the push to its outcome (phases 6 and 7 and the retry point)."""

    z_ref_m: float = -math.inf  # highest z since the push started
    max_drop_m: float = 0.0
    thrust: float = 0.0  # the push's command (the ramp-down starts from it)
    surface_z_m: float = math.inf  # drone z at which the gear meets the surface seen last


class Flight:
    __slots__ = (
        "attempt",
        "command",
        "drone",
        "floor",
        "hover_thrust",
        "log",
        "now_s",
        "perch_clock_s",
        "phase_since_s",
        "push",
        "ramp",
        "requests",
        "search_attempt",
        "settings",
        "surface_z_m",
        "target",
        "watch",
    )

    def __init__(self, settings: PlannerSettings) -> None:
        self.settings = settings
        self.now_s = 0.0
        self.phase_since_s = 0.0
        self.attempt = 1  # perch attempt, +1 per failed attachment
        self.search_attempt = 0
        self.perch_clock_s: float | None = None  # first entry into pose estimation
        self.drone: records.DroneState | None = None  # the last finite state estimate
        self.ramp = SetpointRamp(settings.reposition_speed_mps, settings.align_yaw_rate_dps)
        self.target = TargetTrack()
        self.watch = EstimateWatch(settings.stable_estimate_count)
        self.floor = FloorEvidence()
        self.requests = Requests()
        self.push = PushAttempt()
        self.hover_thrust = HoverThrust()  # measured from the thrust log (position phases)
        #: Drone z at which the gear meets the surface, from the last usable error in ascend.
        self.surface_z_m: float | None = None
        #: This tick's command so far (None: the position ramp or nothing emits one).
        self.command: records.Command | None = None
        self.log: list[records.PhaseChange | records.Event] = []

    @property
    def time_in_phase_s(self) -> float:
        return self.now_s - self.phase_since_s

    def event(self, level: EventLevel, text: str, **data: object) -> None:
        self.log.append(records.Event(self.now_s, level, text, data))

    def note(self, notes: list[Note] | tuple[Note, ...]) -> None:
        for n in notes:
            self.log.append(records.Event(self.now_s, n.level, n.text, dict(n.data)))

    def lost_for_s(self) -> float:
        return self.watch.lost_for_s(self.now_s)

    def horizontal_error(self, d: records.DroneState, e: PoseError) -> tuple[Vec3, float]:
        return self.target.horizontal_error(d, e, self.settings.target_filter_tau_s)

    def floor_m(self) -> float:
        s = self.settings
        return self.floor.floor_m(s.floor_height_m, s.landed_height_m)

    @staticmethod
    def push_command(thrust: float) -> records.AttitudeSetpoint:
        """Level attitude at ``thrust``, bounded to the firmware's 0..65535 command."""
        value = round(thrust) if math.isfinite(thrust) else 0
        return records.AttitudeSetpoint(0.0, 0.0, 0.0, min(max(value, 0), THRUST_MAX))
