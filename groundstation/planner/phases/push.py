"""Phases 6 and 7, the push and its completion: press level against the surface, ramp the
thrust down, and decide attached (motors off) or not (retry lower, or land).

Both fly attitude setpoints, so position control is released on the way in; the attempt's
record (highest z since the push) is the flight's ``PushAttempt``. A land or hold request
during these phases waits for the outcome (``safety.judge``); a failed attempt then lands or
holds instead of retrying.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from groundstation import records
from groundstation.planner.flight import Flight, PushAttempt
from groundstation.planner.hover_thrust import push_thrust
from groundstation.planner.inputs import EstimateView
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.transition import Transition
from groundstation.vocabulary import EventLevel, Phase


class PerchExecution(PhaseBehaviour):
    """Press up at ``perch_thrust_ratio`` x the measured hover thrust until the state estimate
    reaches the surface and stops there (or ``perch_push_max_s``), for at least
    ``perch_push_s``.

    Why not a fixed time: the firmware's thrust margin is small (1.07 x weight at the RPYT
    cap for the default 42 g), so the push accelerates at well under 1 m/s^2 and 5 cm can take
    0.3-0.4 s from rest; a ramp-down started before contact is a fall."""

    def enter(self, f: Flight, t: Transition) -> None:
        f.ramp.release()  # position control ends here
        d = f.drone
        thrust, source = push_thrust(f.hover_thrust.measured_cmd(f.settings), f.settings)
        surface = f.surface_z_m if f.surface_z_m is not None else math.inf
        f.push = PushAttempt(
            z_ref_m=d.z_m if d is not None else -math.inf, thrust=thrust, surface_z_m=surface
        )
        f.event(EventLevel.INFO, f"push thrust {source}", thrust_cmd=round(thrust))
        f.command = f.push_command(thrust)

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        push = f.push
        if d is not None:
            push.z_ref_m = max(push.z_ref_m, d.z_m)
        t_s = f.time_in_phase_s
        # At the surface: up to it (within the contact distance) and stopped there.
        reached = (
            d is not None
            and push.z_ref_m >= push.surface_z_m - s.perch_contact_distance_cm / 100.0
            and d.vz_mps <= s.perch_stopped_speed_mps
        )
        if t_s >= s.perch_push_max_s or (t_s >= s.perch_push_s and reached):
            why = "at the surface" if reached else "surface not reached"
            return Transition(
                Phase.COMPLETION,
                f"pushed {t_s:.1f} s at thrust {push.thrust:.0f} ({why}): ramp down and watch",
            )
        f.command = f.push_command(push.thrust)
        return None


@dataclass(slots=True)
class CompletionState:
    ramp_elapsed_s: float = 0.0  # ramp time counted on fresh state estimates only


class Completion(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = CompletionState()

    def enter(self, f: Flight, t: Transition) -> None:
        self.state = CompletionState()
        f.command = f.push_command(f.push.thrust)

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        attempt = f.push
        if d is not None and f.now_s - d.time_s <= s.completion_max_state_age_s:
            self.state.ramp_elapsed_s += dt_s
            attempt.z_ref_m = max(attempt.z_ref_m, d.z_m)
            drop_m = attempt.z_ref_m - d.z_m
            attempt.max_drop_m = max(attempt.max_drop_m, drop_m)
            if drop_m > s.drop_tolerance_m:
                return attempt_failed(f, f"dropped {drop_m * 100:.1f} cm during ramp-down")
            if d.vz_mps < -s.drop_speed_mps:
                return attempt_failed(f, f"falling at {-d.vz_mps:.2f} m/s during ramp-down")
        elapsed_s = self.state.ramp_elapsed_s
        if elapsed_s >= s.ramp_down_s + s.attach_confirm_s:
            if f.requests.deferred_land or f.requests.deferred_hold:
                f.event(EventLevel.INFO, "perched: pending land/hold request dropped")
            return Transition(
                Phase.PERCHED,
                f"attached: no drop during ramp-down (max {attempt.max_drop_m * 100:.1f} cm)",
            )
        frac = min(1.0, elapsed_s / s.ramp_down_s)
        thrust = attempt.thrust + (s.ramp_down_end_thrust - attempt.thrust) * frac
        f.command = f.push_command(thrust)
        return None


def attempt_failed(f: Flight, what: str) -> Transition:
    """Not attached: land (no attempts or time left, or a land request waited), hold (a hold
    request waited), or retry from pose estimation ``retry_descend_m`` below the attempt."""
    s = f.settings
    n, limit = f.attempt, s.max_perch_attempts
    elapsed_s = f.now_s - (f.perch_clock_s if f.perch_clock_s is not None else 0.0)
    if n >= limit:
        return Transition(Phase.LANDING, f"{what}: attempt {n}/{limit} failed, none left: land")
    if elapsed_s >= s.perch_time_limit_s:
        return Transition(
            Phase.LANDING,
            f"{what}: attempt {n} failed and the perch time limit "
            f"{s.perch_time_limit_s:.0f} s passed: land",
        )
    deferred_land = f.requests.deferred_land
    if deferred_land is not None:
        return Transition(Phase.LANDING, f"{what}: attempt {n} failed; {deferred_land}: land")
    d = f.drone
    goal: tuple[float, float, float] | None = None
    if d is not None:
        z_ref = f.push.z_ref_m
        top_m = z_ref if math.isfinite(z_ref) else d.z_m
        goal = (d.x_m, d.y_m, top_m - s.retry_descend_m)
    f.attempt += 1
    text = f"{what}: attempt {n}/{limit} failed, descend {s.retry_descend_m * 100:.0f} cm and retry"
    deferred_hold = f.requests.deferred_hold
    if deferred_hold is not None:
        f.requests = dataclasses.replace(f.requests, deferred_hold=None)
        return Transition(
            Phase.HOLD, f"{text}; {deferred_hold}", hover_goal_m=goal, held_from=Phase.COMPLETION
        )
    return Transition(Phase.POSE_ESTIMATION, text, hover_goal_m=goal)
