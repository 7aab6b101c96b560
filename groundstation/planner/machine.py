"""The perching planner: the paper's seven phases as a pure state machine (the thin driver).

No asyncio, no radio, no clock of its own: the pipeline calls ``step(inputs)`` at
``planner.rate_hz`` with a snapshot whose ``now_s`` is the only time the planner knows, and
streams the command of the returned tick. That is what lets every transition, timeout, retry
and safe exit be unit-tested by advancing a number. ``docs/planner.md`` is the prose version
(phases, transitions and their conditions, the safe-exit table).

A tick: read the inputs (non-finite numbers refused), apply the safety rules
(``safety.judge``, pure), else step the current phase object (``phases/``), make the one
transition either returned, then stream the position setpoint through the guard (``guard.py``).

Command convention of a tick: ``PositionSetpoint`` (position phases, every tick),
``AttitudeSetpoint`` (push and ramp-down, every tick), ``Land`` (once, on entering LANDING),
``StopMotors`` (once, on entering a terminal phase), ``None`` = keep doing the previous one.
"""

from __future__ import annotations

import dataclasses
import math

from pydantic import ValidationError

from groundstation import records
from groundstation.errors import GroundStationError
from groundstation.planner.battery import BatteryWatch
from groundstation.planner.flight import Flight
from groundstation.planner.guard import Room, SetpointGuard
from groundstation.planner.inputs import EstimateView, PlannerInputs, finite_state
from groundstation.planner.phases.registry import behaviours
from groundstation.planner.phases.sets import POSITION_PHASES, TERMINAL_PHASES
from groundstation.planner.ride_out import RideOut
from groundstation.planner.safety import Facts, judge
from groundstation.planner.settings import PlannerSettings
from groundstation.planner.transition import Cause, Note, Transition
from groundstation.vocabulary import OUTCOME_OF, EventLevel, Outcome, Phase

__all__ = ["Phase", "Planner", "PlannerError", "PlannerInputs"]


class PlannerError(GroundStationError, RuntimeError):
    """The planner was used out of order (step before start, start twice, no state), or given
    settings or a time it cannot fly with."""


def _checked(settings: PlannerSettings) -> PlannerSettings:
    """Settings built without validation (``model_construct``) are validated here too."""
    try:
        PlannerSettings.model_validate(settings.model_dump())
    except ValidationError as exc:
        raise PlannerError(f"planner settings refused: {exc}") from exc
    return settings


def _finite_time(now_s: float, where: str) -> float:
    if not math.isfinite(now_s):
        raise PlannerError(f"Planner.{where}() needs a finite inputs.now_s, got {now_s}")
    return now_s


class Planner:
    """One perch, from approach to a terminal phase. Create a new one per flight."""

    def __init__(self, settings: PlannerSettings | None = None) -> None:
        s = _checked(settings if settings is not None else PlannerSettings())
        self.phase: Phase | None = None
        self.outcome: Outcome | None = None
        self.reason = ""
        #: The last transition's :class:`Cause` (None: none that matters downstream).
        self.cause: Cause | None = None
        self._flight = Flight(s)
        self._phases = behaviours()
        self._guard = SetpointGuard()
        self._battery = BatteryWatch()
        self._ride_out = RideOut()  # short radio outages (ride_out.py)
        self._started = False
        self._state_refused = False  # a non-finite state estimate is being ignored
        self._last_tick_s = 0.0
        self._max_dt_s = 2.5 / s.rate_hz

    # ---- public API --------------------------------------------------------------------

    @property
    def settings(self) -> PlannerSettings:
        return self._flight.settings

    @property
    def attempt(self) -> int:
        return self._flight.attempt

    @property
    def search_attempt(self) -> int:
        return self._flight.search_attempt

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def time_in_phase_s(self) -> float:
        return self._flight.time_in_phase_s

    def start(self, inputs: PlannerInputs) -> records.PlannerTick:
        """Begin at APPROACH from the current pose (the first setpoint is where the drone is)."""
        if self._started:
            raise PlannerError("Planner.start() called twice; create a new Planner per flight")
        d = inputs.drone
        if d is None:
            raise PlannerError("Planner.start() needs a state estimate (inputs.drone is None)")
        if not finite_state(d):
            raise PlannerError(f"Planner.start() needs a finite state estimate, got {d}")
        f = self._flight
        self._started = True
        f.now_s = self._last_tick_s = _finite_time(inputs.now_s, "start")
        f.drone = d
        f.floor.start_z_m = d.z_m
        f.ramp.restart_at(d)
        s = self.settings
        goal = s.approach_position_m if s.approach_position_m is not None else (d.x_m, d.y_m, d.z_m)
        self._phases.approach.plan(goal, d.yaw_deg)
        self._enter(
            Transition(
                Phase.APPROACH,
                f"start at ({d.x_m:.2f}, {d.y_m:.2f}, {d.z_m:.2f}) m, approach "
                f"({goal[0]:.2f}, {goal[1]:.2f}, {goal[2]:.2f}) m",
            )
        )
        view, _ = self._observe(inputs)
        self._emit_position(0.0)
        return self._tick(view)

    def step(self, inputs: PlannerInputs) -> records.PlannerTick:
        """One clock tick: observe, apply safety rules and requests, run the phase, command."""
        if not self._started:
            raise PlannerError("Planner.step() called before start()")
        f = self._flight
        now = _finite_time(inputs.now_s, "step")
        dt = min(max(0.0, now - self._last_tick_s), self._max_dt_s)
        f.now_s = self._last_tick_s = max(now, self._last_tick_s)
        view, drone = self._observe(inputs)
        phase = self.phase
        if phase is not None and self._ride_out.holding(
            self._flight, phase, inputs.link_riding_out, inputs.link_ok
        ):
            return self._tick(view)
        if phase is not None and phase not in TERMINAL_PHASES:
            t = self._safety(phase, inputs, drone)
            if t is None:
                t = self._phases.by_phase[phase].step(f, drone, view, dt)
            if t is not None:
                self._enter(t)
            self._emit_position(dt)
        return self._tick(view)

    def drain_events(self) -> list[records.PhaseChange | records.Event]:
        f = self._flight
        events, f.log = f.log, []
        return events

    def request_hold(self, reason: str = "operator hold") -> None:
        f = self._flight
        f.requests = dataclasses.replace(f.requests, hold=reason, resume=False)

    def request_resume(self) -> None:
        f = self._flight
        f.requests = dataclasses.replace(f.requests, resume=True, hold=None)

    def request_land(self, reason: str = "operator land") -> None:
        f = self._flight
        f.requests = dataclasses.replace(f.requests, land=reason)

    def link_lost(self, reason: str = "link lost") -> None:
        """The pipeline lost the radio link: the planner decides to land (firmware watchdog
        covers the case where nothing can be sent any more)."""
        f = self._flight
        f.requests = dataclasses.replace(f.requests, link_lost=reason)

    def emergency_stop(self, reason: str = "emergency stop") -> records.StopMotors:
        """Stop the motors now (takes effect immediately, not on the next tick)."""
        if self.phase not in TERMINAL_PHASES:
            self._enter(Transition(Phase.ABORTED, reason))
        else:
            self._flight.event(
                EventLevel.WARNING, f"emergency stop in {self.phase}: motors already stopped"
            )
        return records.StopMotors()

    # ---- per-tick machinery ----------------------------------------------------------------

    def _tick(self, view: EstimateView) -> records.PlannerTick:
        f = self._flight
        command, f.command = f.command, None
        assert self.phase is not None  # set by start()
        return records.PlannerTick(
            time_s=f.now_s,
            phase=self.phase,
            time_in_phase_s=f.time_in_phase_s,
            attempt=f.attempt,
            command=command,
            error=view.error,
            estimate_age_s=view.age_s,
        )

    def _enter(self, t: Transition) -> None:
        """The one place a phase changes: log it, hand over position control, enter."""
        f = self._flight
        previous = self.phase
        self.phase = t.to
        f.phase_since_s = f.now_s
        self.reason = t.reason
        self.cause = t.cause
        f.log.append(
            records.PhaseChange(
                time_s=f.now_s, phase=t.to, previous=previous, reason=t.reason, attempt=f.attempt
            )
        )
        if t.to in POSITION_PHASES:
            f.ramp.ensure_position_mode(f.drone)
        else:
            self._guard = SetpointGuard()  # nothing is streamed: a held setpoint is over
        self._phases.by_phase[t.to].enter(f, t)
        if t.to in TERMINAL_PHASES:
            self.outcome = OUTCOME_OF[t.to]

    def _observe(self, inputs: PlannerInputs) -> tuple[EstimateView, records.DroneState | None]:
        """This tick's estimate view and state estimate (None when missing or not finite)."""
        f, s = self._flight, self.settings
        notes: list[Note] = []
        drone = inputs.drone
        if drone is not None and not finite_state(drone):
            if not self._state_refused:
                self._state_refused = True
                notes.append(
                    Note(
                        EventLevel.WARNING,
                        f"state estimate not finite ({drone}): ignored, setpoint held",
                    )
                )
            drone = None
        elif drone is not None and self._state_refused:
            self._state_refused = False
            notes.append(Note(EventLevel.INFO, "state estimate finite again"))
        if drone is not None:
            f.drone = drone
            if self.phase in POSITION_PHASES:
                f.hover_thrust.observe(drone, s)
        f.floor.observe(drone, inputs.supervisor, s.floor_height_m, s.landed_height_m, notes)
        view = f.watch.observe(inputs.estimate, f.now_s, s.max_estimate_age_s, notes)
        e = view.usable_error
        if e is not None and view.new_frame and view.measured and f.drone is not None:
            f.target.fold(e, f.drone, f.now_s, s.target_filter_tau_s, s.target_filter_reset_s)
        f.note(notes)
        return view, drone

    def _safety(
        self, phase: Phase, inputs: PlannerInputs, drone: records.DroneState | None
    ) -> Transition | None:
        f, s = self._flight, self.settings
        if inputs.drone is None:
            state_age_s = math.inf
        else:  # a refused (non-finite) state ages from the last finite one (or the link's return)
            last = drone if drone is not None else f.drone
            since_s = max(last.time_s, self._ride_out.back_s) if last is not None else None
            state_age_s = f.now_s - since_s if since_s is not None else math.inf
        facts = Facts(
            now_s=f.now_s,
            supervisor=inputs.supervisor,
            link_ok=inputs.link_ok,
            state_age_s=state_age_s,
            state_missing=inputs.drone is None,
            battery_low=self._battery.low(inputs.battery, f.now_s, s),
            bad_setpoint=self._guard.bad_for_s(f.now_s),
            perch_clock_s=f.perch_clock_s,
            held_from=self._phases.hold.state.held_from,
        )
        verdict = judge(phase, facts, f.requests, s)
        f.requests = verdict.requests
        f.note(verdict.notes)
        return verdict.transition

    def _room(self) -> Room:
        s, floor_m = self.settings, self._flight.floor_m()
        return Room(
            floor_m=floor_m,
            bottom_m=floor_m - s.landed_height_m,
            top_m=s.ceiling_height_m - s.ascend_setpoint_margin_cm / 100.0,
            ceiling_m=s.ceiling_height_m,
        )

    def _emit_position(self, dt_s: float) -> None:
        f = self._flight
        sp = f.ramp.sp
        if f.command is not None or self.phase not in POSITION_PHASES or sp is None:
            return
        notes: list[Note] = []
        accepted = self._guard.check(
            f.now_s,
            goal=(f.ramp.goal, f.ramp.goal_yaw_deg),
            current=(sp, f.ramp.sp_yaw_deg),
            candidate=f.ramp.candidate(dt_s),
            room=self._room(),
            notes=notes,
        )
        f.note(notes)
        f.command = f.ramp.accept(*accepted)
