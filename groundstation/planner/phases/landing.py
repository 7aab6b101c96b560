"""Landing (a high-level Land where the drone is) and the terminal phases (motors stopped).

A landing ends with the motors cut, so LANDED needs evidence that the drone is on the floor:
a fresh state estimate within ``landed_height_m`` of the floor (either side: a drone below the
configured floor is not on it) and still (``landed_max_speed_mps`` vertically), held for
``landed_settle_s``. The floor is the configured one unless the drone stood lower
(``floor.py``).

The firmware stops the motors when a Land's trajectory ends, wherever the drone is. So
``land_renew_lead_s`` before it ends, a drone that is neither touching down (within
``land_renew_height_m`` of the floor), nor held at the ceiling by the magnet (its controller
asking for little thrust), nor resting on something after a second Land, gets a new Land from
where it is: a drone pinned on the ceiling by a wound-up integrator, or descending slower than
its Land, is never let fall when its trajectory runs out (in the soak, one fell 1.96 m). The
firmware refuses a Land while one is flying, so the renewal first streams a hold where the
drone is for ``RENEW_HOLD_S`` (a streamed setpoint ends the high-level trajectory), then
gives the new Land.

The Land duration, bounded by the room, plus ``land_timeout_margin_s`` is a deadline, and what
happens at it depends on what the drone shows, because cutting the motors of a drone in the air
is a fall:
- no fresh state (a lost link or estimate): motors off; the firmware has flown the Land it was
  given, and its watchdog stops the motors anyway;
- still, at ceiling height (above ``ceiling_height_m - min_ceiling_clearance_m``, where only the
  climb and the push go) with the logged thrust command at most ``HELD_THRUST_FRACTION`` of
  hover: the magnet holds it against a descending setpoint, so PERCHED; with more thrust (or
  no thrust log) something presses it up there and a cut would be a fall: land again;
- still, above the floor, after a second Land that did not move it: it rests on something
  (a table, a wrong floor), so LANDED there;
- otherwise (still moving, or the first Land did not bring it down): a new Land from where it
  is, with a new deadline, and a warning. The motors are never cut in the air except by the
  operator's emergency stop.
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
from groundstation.planner.transition import Cause, Transition
from groundstation.vocabulary import EventLevel, Phase

#: Held at the ceiling under a descending Land with at most this fraction of the hover thrust:
#: the magnet carries the weight (the firmware's position controller, asked to go down, has
#: cut its thrust to its minimum, ~20000 of ~56000).
HELD_THRUST_FRACTION = 0.6

#: The reason of a LANDED no state confirmed: the drone's end was not seen.
NO_STATE_AT_THE_DEADLINE = "land time elapsed (no state): motors off"

#: A renewal streams a hold this long (several setpoints, in order before the new Land) to end
#: the Land still flying: the firmware's high-level commander refuses a Land while landing.
RENEW_HOLD_S = 0.2


@dataclass(slots=True)
class LandingState:
    floor_m: float = 0.0
    deadline_s: float = math.inf
    landed: HeldFor = field(default_factory=HeldFor)
    still: HeldFor = field(default_factory=HeldFor)  # after the deadline, at any height
    lands: int = 1  # Land commands given in this landing
    land_z_m: float | None = None  # z when the last Land was given
    land_end_s: float = math.inf  # when the last Land's trajectory ends (motors off there)
    #: A renewal in progress: the hold streamed until then, then the new Land.
    renew_at_s: float | None = None


class Landing(PhaseBehaviour):
    def __init__(self) -> None:
        self.state = LandingState()

    def enter(self, f: Flight, t: Transition) -> None:
        f.ramp.release()
        f.requests = dataclasses.replace(
            f.requests, deferred_land=None, deferred_hold=None, land=None, hold=None
        )
        self.state = LandingState(floor_m=f.floor_m())
        self._land(f)

    def _land(self, f: Flight) -> None:
        """Give a Land from where the drone is to the floor and set its deadline."""
        s = f.settings
        floor_m = self.state.floor_m
        d = f.drone
        height_m = (d.z_m - floor_m) if d is not None else 0.0
        # Bounded by the room: a descent never lasts longer than from the ceiling.
        height_m = min(height_m, s.ceiling_height_m - floor_m)
        duration_s = max(s.land_min_duration_s, height_m / s.land_speed_mps)
        if not math.isfinite(duration_s):
            duration_s = s.land_min_duration_s
        self.state.deadline_s = f.now_s + duration_s + s.land_timeout_margin_s
        self.state.land_end_s = f.now_s + duration_s
        self.state.land_z_m = d.z_m if d is not None else None
        self.state.still.reset()
        f.command = records.Land(height_m=floor_m, duration_s=duration_s)

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        s = f.settings
        fresh = d if d is not None and f.now_s - d.time_s <= s.max_state_age_s else None
        still = fresh is not None and abs(fresh.vz_mps) <= s.landed_max_speed_mps
        down = (
            still and fresh is not None and abs(fresh.z_m - self.state.floor_m) <= s.landed_height_m
        )
        if self.state.landed.update(down, f.now_s, s.landed_settle_s) and fresh is not None:
            return Transition(Phase.LANDED, f"on the floor (z {fresh.z_m:.2f} m): motors off")
        if self.state.renew_at_s is not None:
            if f.now_s < self.state.renew_at_s:
                return None  # the hold streams on (it preempted the old trajectory)
            self.state.renew_at_s = None
            self._land(f)
            return None
        if fresh is not None and f.now_s >= self.state.land_end_s - s.land_renew_lead_s:
            self._before_the_end(f, fresh, still)
        if f.now_s < self.state.deadline_s:
            return None
        if fresh is None:
            return Transition(
                Phase.LANDED, NO_STATE_AT_THE_DEADLINE, cause=Cause.NO_STATE_AT_THE_DEADLINE
            )
        return self._after_deadline(f, fresh, still)

    def _before_the_end(self, f: Flight, d: records.DroneState, still: bool) -> None:
        """The Land's trajectory is about to end, and with it the motors: see the docstring."""
        s = f.settings
        st = self.state
        if d.z_m - st.floor_m <= s.land_renew_height_m:
            return  # touching down: the trajectory's end is the floor
        if d.z_m >= s.ceiling_height_m - s.min_ceiling_clearance_m:
            if still and self._held(f, d):
                return  # the magnet carries it: motors off up there is a perch
            self._again(f, d, "pressed against the ceiling as its Land ends", warn_ahead=True)
            return
        moved_m = abs(st.land_z_m - d.z_m) if st.land_z_m is not None else math.inf
        if st.lands >= 2 and still and moved_m <= s.landed_height_m:
            return  # rests on something: the deadline lands it there
        self._again(f, d, "in the air as its Land ends", warn_ahead=True)

    @staticmethod
    def _held(f: Flight, d: records.DroneState) -> bool:
        """The controller asks for little thrust: the magnet, not the rotors, holds it up."""
        s = f.settings
        hover = f.hover_thrust.measured_cmd(s) or float(s.perch_thrust)
        return d.thrust_cmd is not None and d.thrust_cmd <= HELD_THRUST_FRACTION * hover

    def _after_deadline(self, f: Flight, d: records.DroneState, still: bool) -> Transition | None:
        """The deadline passed with a fresh state: see the module docstring."""
        s = f.settings
        st = self.state
        if not st.still.update(still, f.now_s, s.landed_settle_s):
            if not still:
                self._again(f, d, "still moving")
            return None
        if d.z_m >= s.ceiling_height_m - s.min_ceiling_clearance_m:
            # Up there and still under a descending Land: the magnet holds it, or thrust
            # (a wound-up integrator, the ceiling effect) presses it on. Only a controller
            # asking for little thrust shows the magnet carries the weight.
            if self._held(f, d):
                return Transition(
                    Phase.PERCHED,
                    f"held at the ceiling (z {d.z_m:.2f} m, thrust {d.thrust_cmd:.0f}) "
                    "through the land time: motors off",
                )
            self._again(f, d, "still at the ceiling")
            return None
        moved_m = abs(st.land_z_m - d.z_m) if st.land_z_m is not None else math.inf
        if st.lands >= 2 and moved_m <= s.landed_height_m:
            return Transition(
                Phase.LANDED,
                f"resting at z {d.z_m:.2f} m, {d.z_m - st.floor_m:.2f} m above the floor, "
                f"after {st.lands} Land commands: motors off",
            )
        self._again(f, d, "still")
        return None

    def _again(
        self, f: Flight, d: records.DroneState, how: str, *, warn_ahead: bool = False
    ) -> None:
        """A new Land from where the drone is: the last one ends (or ended) with it in the air."""
        self.state.lands += 1
        when = "" if warn_ahead else "land time elapsed "
        f.event(
            EventLevel.WARNING,
            f"{when}{how} at z {d.z_m:.2f} m: landing again (Land {self.state.lands})",
            z_m=d.z_m,
            lands=self.state.lands,
        )
        if not warn_ahead:
            self._land(f)  # the old trajectory has ended: the commander takes a new Land
            return
        # The firmware refuses a Land while one is still flying: a streamed hold where the
        # drone is first preempts (and ends) it, then the new Land follows.
        f.command = records.PositionSetpoint(d.x_m, d.y_m, d.z_m, d.yaw_deg)
        self.state.renew_at_s = f.now_s + RENEW_HOLD_S
        self.state.land_end_s = math.inf


class Terminal(PhaseBehaviour):
    """Perched, landed, aborted, crashed: the motors stop once, nothing more is commanded."""

    def enter(self, f: Flight, t: Transition) -> None:
        f.ramp.release()
        f.command = records.StopMotors()
