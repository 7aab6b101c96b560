"""Phases 4 and 5, alignment and ascend: move onto the target seen in W, then climb to it.

Centring never happens just under the surface: there the ceiling effect pulls a holding drone
up onto the bare ceiling (docs/simulator.md, "Fidelity"), so an ascent off the perch gate at the
push distance, and a re-alignment close under the surface, back the gear off to
``ascend_backoff_gap_cm`` first.

The goal is the low-passed target position (``target.py``) plus a slow integral, the heading
the target's; every horizontal gate measures from it. Both phases hold position when the
target is lost and search again after ``lost_target_hold_s``; the ascent pushes instead when
it was lost just under the surface, centred (see ``Ascend._lost_at_the_surface``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from groundstation import records
from groundstation.frames import PoseError, wrap_deg
from groundstation.planner.flight import Flight
from groundstation.planner.held import HeldFor
from groundstation.planner.inputs import EstimateView
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.transition import Transition
from groundstation.vocabulary import EventLevel, Phase


def lost(f: Flight, where: str) -> Transition | None:
    """No usable estimate: hold position; after ``lost_target_hold_s`` search again."""
    if not f.ramp.frozen_for_loss:
        f.ramp.stop_here()  # once, when the loss begins
    lost_s = f.lost_for_s()
    if lost_s >= f.settings.lost_target_hold_s:
        return Transition(Phase.SEARCH, f"target lost {lost_s:.1f} s{where}: search")
    return None


def track_target(f: Flight, d: records.DroneState, e: PoseError, dt_s: float) -> None:
    """Goal = the target seen in W: drone position + R_WL e (horizontal), yaw + e_psi, plus
    the integral of the remaining horizontal error (``TargetTrack.integrate``)."""
    s = f.settings
    f.ramp.frozen_for_loss = False
    offset_m, horizontal_cm = f.horizontal_error(d, e)
    if s.align_integral_gain_per_s > 0 and horizontal_cm <= s.align_integral_zone_cm:
        f.target.integrate(offset_m, dt_s, s.align_integral_gain_per_s, s.align_integral_limit_cm)
    bias = f.target.bias_m
    f.ramp.goal[0] = d.x_m + offset_m[0] + bias[0]
    f.ramp.goal[1] = d.y_m + offset_m[1] + bias[1]
    f.ramp.goal_yaw_deg = wrap_deg(d.yaw_deg + e.psi_deg)


@dataclass(slots=True)
class AlignmentState:
    in_gate: HeldFor = field(default_factory=HeldFor)  # both gates met, without a break


class Alignment(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = AlignmentState()

    def enter(self, f: Flight, t: Transition) -> None:
        s = f.settings
        f.ramp.stop_here()
        f.ramp.set_speeds(s.align_speed_mps, s.ascend_speed_mps)
        f.ramp.yaw_rate_dps = s.align_yaw_rate_dps
        self.state = AlignmentState()

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        e = view.usable_error
        if e is None:
            self.state.in_gate.reset()
            return lost(f, "")
        if d is None:
            return None
        track_target(f, d, e, dt_s)
        if 0 < e.z_cm < s.ascend_backoff_gap_cm:  # re-aligning just under the surface
            f.ramp.goal[2] = d.z_m + (e.z_cm - s.ascend_backoff_gap_cm) / 100.0  # move away
        _, h_cm = f.horizontal_error(d, e)
        in_gate = h_cm <= s.align_gate_cm and abs(e.psi_deg) <= s.align_gate_deg
        if self.state.in_gate.update(in_gate, f.now_s, s.align_hold_s):
            return Transition(
                Phase.ASCEND, f"aligned: {h_cm:.1f} cm, {abs(e.psi_deg):.1f} deg: ascend"
            )
        return None


@dataclass(slots=True)
class AscendState:
    #: The last sighting: gear-to-surface (cm), horizontal error (cm), drone z (m).
    seen: tuple[float, float, float] | None = None
    #: Off the perch gate at the push distance: centring ``ascend_backoff_gap_cm`` down.
    backing_off: bool = False


class Ascend(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = AscendState()

    def enter(self, f: Flight, t: Transition) -> None:
        s = f.settings
        self.state = AscendState()
        f.ramp.set_speeds(s.align_speed_mps, s.ascend_speed_mps)
        f.ramp.yaw_rate_dps = s.align_yaw_rate_dps

    def _lost_at_the_surface(
        self, f: Flight, d: records.DroneState | None
    ) -> tuple[float, float] | None:
        """Lost just under the surface, centred, not come down since: (e_z, horizontal) cm.

        Within a few centimetres the camera sees little of the target and frames come late
        (the large marker overfills the view, the small one fills it), while the drone is
        centred and often already pulled up by the ceiling effect. Searching would pull it
        down off the magnet; the push and its ramp-down check decide from the state estimate
        alone, and a failed attempt retries 10 cm lower as usual.
        """
        s = f.settings
        seen = self.state.seen
        if seen is None or d is None or s.lost_push_distance_cm <= 0:
            return None
        z_cm, h_cm, z_m = seen
        if z_cm > s.lost_push_distance_cm or h_cm > s.perch_gate_cm:
            return None
        if d.z_m < z_m - s.drop_tolerance_m:  # it has come down since: not at the surface
            return None
        return z_cm, h_cm

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        e = view.usable_error
        if e is None:
            surface = self._lost_at_the_surface(f, d)
            if surface is None:
                return lost(f, " during ascend")
            lost_s = f.lost_for_s()
            if lost_s < s.lost_target_hold_s:
                if not f.ramp.frozen_for_loss:
                    f.ramp.stop_here()
                return None
            z_cm, h_cm = surface
            return Transition(
                Phase.PERCH_EXECUTION,
                f"target lost {lost_s:.1f} s {z_cm:.1f} cm below the surface, {h_cm:.1f} cm "
                "off: push (the attachment check needs no camera)",
            )
        sp = f.ramp.sp
        if d is None or sp is None:
            f.ramp.freeze()
            return None
        _, h_cm = f.horizontal_error(d, e)
        self.state.seen = (e.z_cm, h_cm, d.z_m)
        f.surface_z_m = d.z_m + e.z_cm / 100.0  # where the push ends (push.py)
        if e.z_cm <= s.perch_contact_distance_cm:
            return Transition(
                Phase.PERCH_EXECUTION, f"gear touching ({e.z_cm:.1f} cm), {h_cm:.1f} cm off: push"
            )
        near = e.z_cm < s.ascend_near_distance_cm
        gate_cm = s.ascend_gate_near_cm if near else s.ascend_gate_cm
        if h_cm > gate_cm:
            return Transition(
                Phase.ALIGNMENT,
                f"error left the ascend gate: {h_cm:.1f} cm > {gate_cm} cm: re-align",
            )
        if abs(e.psi_deg) > s.ascend_gate_deg:
            return Transition(
                Phase.ALIGNMENT,
                f"heading left the ascend gate: {abs(e.psi_deg):.1f} deg > "
                f"{s.ascend_gate_deg} deg: re-align",
            )
        track_target(f, d, e, dt_s)
        speed_mps = math.hypot(d.vx_mps, d.vy_mps)
        centred = h_cm <= s.perch_gate_cm and speed_mps <= s.perch_max_horizontal_speed_mps
        if e.z_cm <= s.perch_start_distance_cm:
            if centred:
                return Transition(
                    Phase.PERCH_EXECUTION,
                    f"gear {e.z_cm:.1f} cm below the surface, {h_cm:.1f} cm off: push",
                )
            if s.ascend_backoff_gap_cm <= 0:
                f.ramp.goal[2] = sp[2]  # close enough: stop climbing, keep centring
                return None
            if not self.state.backing_off:
                self.state.backing_off = True
                f.event(
                    EventLevel.INFO,
                    f"{h_cm:.1f} cm off at {e.z_cm:.1f} cm below the surface: back off to "
                    f"{s.ascend_backoff_gap_cm:.0f} cm and centre there",
                )
        if self.state.backing_off:
            if not centred:  # the ceiling effect is weak at the gap: hold there, centring
                f.ramp.speed_z_mps = s.ascend_near_speed_mps
                f.ramp.goal[2] = d.z_m + (e.z_cm - s.ascend_backoff_gap_cm) / 100.0
                return None
            self.state.backing_off = False  # centred: the climb goes on
        f.ramp.speed_z_mps = s.ascend_near_speed_mps if near else s.ascend_speed_mps
        cap_m = d.z_m + (e.z_cm - s.ascend_setpoint_margin_cm) / 100.0
        f.ramp.goal[2] = min(cap_m, d.z_m + s.ascend_max_lead_m)
        return None
