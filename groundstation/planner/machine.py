"""The perching planner: the paper's seven phases as a pure state machine.

No asyncio, no radio, no clock of its own: the pipeline calls ``step(inputs)`` at
``planner.rate_hz`` with a snapshot whose ``now_s`` is the only time the planner knows, and
streams the command of the returned tick. That is what lets every transition, timeout, retry
and safe exit be unit-tested by advancing a number. ``docs/planner.md`` is the prose version of
this file (phases, transitions and their conditions, the safe-exit table).

Command convention of a tick: ``PositionSetpoint`` (position phases, every tick),
``AttitudeSetpoint`` (push and ramp-down, every tick), ``Land`` (once, on entering LANDING),
``StopMotors`` (once, on entering a terminal phase), ``None`` = keep doing the previous one.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from groundstation import records
from groundstation.errors import GroundStationError
from groundstation.frames import PoseError, error_to_world_offset_m, wrap_deg
from groundstation.planner.held import HeldFor
from groundstation.planner.inputs import EstimateView, PlannerInputs, read_estimate
from groundstation.planner.phases import PUSH_PHASES, TERMINAL_PHASES, TIMED_PHASES
from groundstation.planner.ramp import at_goal, step_toward, step_yaw_toward
from groundstation.planner.settings import PlannerSettings
from groundstation.vocabulary import OUTCOME_OF, EventLevel, Outcome, Phase

__all__ = ["Phase", "Planner", "PlannerError", "PlannerInputs"]

#: Phases flown with position setpoints (the streamed setpoint follows a goal).
POSITION_PHASES = frozenset(
    {
        Phase.APPROACH,
        Phase.SEARCH,
        Phase.POSE_ESTIMATION,
        Phase.ALIGNMENT,
        Phase.ASCEND,
        Phase.HOLD,
    }
)


class PlannerError(GroundStationError, RuntimeError):
    """The planner was used out of order (step before start, start twice, no state)."""


def _psi_spread_deg(values: list[float]) -> float:
    ref = values[0]
    rel = [wrap_deg(v - ref) for v in values]
    return max(rel) - min(rel)


class Planner:
    """One perch, from approach to a terminal phase. Create a new one per flight."""

    def __init__(self, settings: PlannerSettings | None = None) -> None:
        self.settings = settings if settings is not None else PlannerSettings()
        s = self.settings
        self.phase: Phase | None = None
        self.attempt = 1
        self.search_attempt = 0
        self.outcome: Outcome | None = None
        self.reason = ""
        self._started = False
        self._now_s = 0.0
        self._last_tick_s = 0.0
        self._phase_since_s = 0.0
        self._events: list[records.PhaseChange | records.Event] = []
        self._command: records.Command | None = None
        self._max_dt_s = 2.5 / s.rate_hz
        # Setpoint and the goal it follows (W, metres / degrees).
        self._sp: np.ndarray | None = None
        self._sp_yaw = 0.0
        self._goal = np.zeros(3)
        self._goal_yaw = 0.0
        self._speed_xy_mps = s.reposition_speed_mps
        self._speed_z_mps = s.reposition_speed_mps
        self._yaw_rate_dps = s.align_yaw_rate_dps
        self._last_drone: records.DroneState | None = None
        self._bias_m = np.zeros(2)  # integral correction of the horizontal goal (W)
        self._hold_frozen = False  # goal already frozen for a target loss
        # Low-passed target position in W (x, y), from measured frames (see _update_target).
        self._target_xy_m: np.ndarray | None = None
        self._target_time_s = -math.inf
        # Ascend: the last sighting (gear-to-surface cm, horizontal cm, drone z m), if any.
        self._ascend_seen: tuple[float, float, float] | None = None
        # Estimate bookkeeping.
        self._frame_key: tuple[int, float] | None = None
        self._last_usable_s: float | None = None
        self._stable: deque[PoseError] = deque(maxlen=s.stable_estimate_count)
        self._stale_warned = False
        # Per-phase state.
        self._approach_goal = np.zeros(3)
        self._approach_yaw = 0.0
        self._arrived = HeldFor()
        self._search_window_s = 0.0
        self._in_gate = HeldFor()
        self._z_ref_m = -math.inf
        self._max_drop_m = 0.0
        self._ramp_elapsed_s = 0.0
        self._land_deadline_s = math.inf
        self._landed = HeldFor()
        self._held_from: Phase | None = None
        self._perch_clock_s: float | None = None
        # Requests and safety latches.
        self._hold_request: str | None = None
        self._resume_request = False
        self._land_request: str | None = None
        self._link_lost_reason: str | None = None
        self._deferred_land: str | None = None
        self._deferred_hold: str | None = None
        self._battery_low_held = HeldFor()

    # ---- public API --------------------------------------------------------------------

    @property
    def done(self) -> bool:
        return self.outcome is not None

    @property
    def time_in_phase_s(self) -> float:
        return self._now_s - self._phase_since_s

    def start(self, inputs: PlannerInputs) -> records.PlannerTick:
        """Begin at APPROACH from the current pose (the first setpoint is where the drone is)."""
        if self._started:
            raise PlannerError("Planner.start() called twice; create a new Planner per flight")
        d = inputs.drone
        if d is None:
            raise PlannerError("Planner.start() needs a state estimate (inputs.drone is None)")
        self._started = True
        self._now_s = self._last_tick_s = inputs.now_s
        self._last_drone = d
        self._sp = np.array([d.x_m, d.y_m, d.z_m])
        self._sp_yaw = d.yaw_deg
        s = self.settings
        goal = s.approach_position_m if s.approach_position_m is not None else (d.x_m, d.y_m, d.z_m)
        self._approach_goal = np.array(goal, dtype=float)
        self._approach_yaw = d.yaw_deg
        self._enter(
            Phase.APPROACH,
            f"start at ({d.x_m:.2f}, {d.y_m:.2f}, {d.z_m:.2f}) m, approach "
            f"({goal[0]:.2f}, {goal[1]:.2f}, {goal[2]:.2f}) m",
        )
        view = self._observe(inputs)
        self._emit_position(0.0)
        return self._tick(view)

    def step(self, inputs: PlannerInputs) -> records.PlannerTick:
        """One clock tick: observe, apply safety rules and requests, run the phase, command."""
        if not self._started:
            raise PlannerError("Planner.step() called before start()")
        now = inputs.now_s
        dt = min(max(0.0, now - self._last_tick_s), self._max_dt_s)
        self._now_s = self._last_tick_s = max(now, self._last_tick_s)
        view = self._observe(inputs)
        if self.phase not in TERMINAL_PHASES:
            if not self._safety(inputs):
                self._run_phase(inputs, view, dt)
            self._emit_position(dt)
        return self._tick(view)

    def drain_events(self) -> list[records.PhaseChange | records.Event]:
        events, self._events = self._events, []
        return events

    def request_hold(self, reason: str = "operator hold") -> None:
        self._hold_request = reason
        self._resume_request = False

    def request_resume(self) -> None:
        self._resume_request = True
        self._hold_request = None

    def request_land(self, reason: str = "operator land") -> None:
        self._land_request = reason

    def link_lost(self, reason: str = "link lost") -> None:
        """The pipeline lost the radio link: the planner decides to land (firmware watchdog
        covers the case where nothing can be sent any more)."""
        self._link_lost_reason = reason

    def emergency_stop(self, reason: str = "emergency stop") -> records.StopMotors:
        """Stop the motors now (takes effect immediately, not on the next tick)."""
        if self.phase not in TERMINAL_PHASES:
            self._enter(Phase.ABORTED, reason)
        else:
            self._event(
                EventLevel.WARNING, f"emergency stop in {self.phase}: motors already stopped"
            )
        return records.StopMotors()

    # ---- per-tick machinery ----------------------------------------------------------------

    def _tick(self, view: EstimateView) -> records.PlannerTick:
        command, self._command = self._command, None
        assert self.phase is not None  # set by start()
        return records.PlannerTick(
            time_s=self._now_s,
            phase=self.phase,
            time_in_phase_s=self.time_in_phase_s,
            attempt=self.attempt,
            command=command,
            error=view.error,
            estimate_age_s=view.age_s,
        )

    def _event(self, level: EventLevel, text: str, **data) -> None:
        self._events.append(records.Event(self._now_s, level, text, data))

    def _enter(self, phase: Phase, reason: str, hover_goal_m: np.ndarray | None = None) -> None:
        previous = self.phase
        self.phase = phase
        self._phase_since_s = self._now_s
        self.reason = reason
        self._events.append(
            records.PhaseChange(
                time_s=self._now_s,
                phase=phase,
                previous=previous,
                reason=reason,
                attempt=self.attempt,
            )
        )
        s = self.settings
        if phase in POSITION_PHASES:
            self._ensure_position_mode()
        if phase is Phase.APPROACH:
            self._goal = self._approach_goal.copy()
            self._goal_yaw = self._approach_yaw
            self._speed_xy_mps, self._speed_z_mps = s.approach_speed_mps, s.approach_climb_speed_mps
            self._arrived.reset()
        elif phase is Phase.SEARCH:
            self._freeze_goal()
            self._bias_m[:] = 0.0  # a new sighting starts without an old correction
            self._target_xy_m = None  # and without an old target position
            self._speed_xy_mps = self._speed_z_mps = s.search_climb_speed_mps
            self.search_attempt = 1
            self._search_window_s = self._now_s
        elif phase is Phase.POSE_ESTIMATION:
            if hover_goal_m is not None:
                self._goal = np.array(hover_goal_m, dtype=float)
                self._goal_yaw = self._sp_yaw
            else:
                self._freeze_goal()
            self._speed_xy_mps = self._speed_z_mps = s.reposition_speed_mps
            self._stable.clear()
            self._last_usable_s = self._now_s  # grace: lost-target timing restarts here
            if self._perch_clock_s is None:
                self._perch_clock_s = self._now_s
        elif phase is Phase.ALIGNMENT:
            self._stop_here()
            self._speed_xy_mps, self._speed_z_mps = s.align_speed_mps, s.ascend_speed_mps
            self._yaw_rate_dps = s.align_yaw_rate_dps
            self._in_gate.reset()
        elif phase is Phase.ASCEND:
            self._ascend_seen = None
            self._speed_xy_mps, self._speed_z_mps = s.align_speed_mps, s.ascend_speed_mps
            self._yaw_rate_dps = s.align_yaw_rate_dps
        elif phase is Phase.HOLD:
            if hover_goal_m is not None:
                self._goal = np.array(hover_goal_m, dtype=float)
                self._goal_yaw = self._sp_yaw
            else:
                self._freeze_goal()
            self._speed_xy_mps = self._speed_z_mps = s.reposition_speed_mps
        elif phase is Phase.PERCH_EXECUTION:
            self._sp = None  # position control ends here
            d = self._last_drone
            self._z_ref_m = d.z_m if d is not None else -math.inf
            self._max_drop_m = 0.0
            self._command = self._push_command(s.perch_thrust)
        elif phase is Phase.COMPLETION:
            self._ramp_elapsed_s = 0.0
            self._command = self._push_command(s.perch_thrust)
        elif phase is Phase.LANDING:
            self._sp = None
            self._deferred_land = self._deferred_hold = None
            self._land_request = self._hold_request = None
            d = self._last_drone
            height_m = (d.z_m - s.floor_height_m) if d is not None else 0.0
            duration_s = max(s.land_min_duration_s, height_m / s.land_speed_mps)
            self._land_deadline_s = self._now_s + duration_s + s.land_timeout_margin_s
            self._landed.reset()
            self._command = records.Land(height_m=s.floor_height_m, duration_s=duration_s)
        elif phase in TERMINAL_PHASES:
            self._sp = None
            self.outcome = OUTCOME_OF[phase]
            self._command = records.StopMotors()

    def _ensure_position_mode(self) -> None:
        """Coming back from attitude control: the setpoint restarts where the drone is."""
        if self._sp is None:
            d = self._last_drone
            if d is not None:
                self._sp = np.array([d.x_m, d.y_m, d.z_m])
                self._sp_yaw = d.yaw_deg
            else:
                self._sp = self._goal.copy()

    def _freeze_goal(self) -> None:
        if self._sp is not None:
            self._goal = self._sp.copy()
            self._goal_yaw = self._sp_yaw

    def _stop_here(self) -> None:
        """Stop moving the setpoint (the climb stops; a lagging drone still closes the at most
        ``ascend_max_lead_m`` to it, which never aims the gear closer to the surface than
        ``ascend_setpoint_margin_cm``). Freezing at the drone's height instead was tried: in
        gusts that throw the error in and out of the gate, it undid every climb and the perch
        time ran out (6/20 perched against 20/20 in benchmarks/planner_kinematic.py "hard")."""
        self._freeze_goal()
        self._hold_frozen = True

    def _emit_position(self, dt_s: float) -> None:
        if self._command is not None or self.phase not in POSITION_PHASES or self._sp is None:
            return
        self._sp = step_toward(
            self._sp, self._goal, self._speed_xy_mps * dt_s, self._speed_z_mps * dt_s
        )
        self._sp_yaw = step_yaw_toward(self._sp_yaw, self._goal_yaw, self._yaw_rate_dps * dt_s)
        self._command = records.PositionSetpoint(
            float(self._sp[0]), float(self._sp[1]), float(self._sp[2]), float(self._sp_yaw)
        )

    @staticmethod
    def _push_command(thrust: float) -> records.AttitudeSetpoint:
        return records.AttitudeSetpoint(0.0, 0.0, 0.0, round(thrust))

    def _observe(self, inputs: PlannerInputs) -> EstimateView:
        s = self.settings
        if inputs.drone is not None:
            self._last_drone = inputs.drone
        view, self._frame_key = read_estimate(
            inputs.estimate, self._now_s, s.max_estimate_age_s, self._frame_key
        )
        if view.usable:
            self._last_usable_s = self._now_s
            if view.new_frame and view.measured:
                self._stable.append(view.error)
                self._update_target(view.error)
            if self._stale_warned:
                self._stale_warned = False
                self._event(EventLevel.INFO, f"estimates fresh again ({view.age_s:.2f} s old)")
        else:
            self._stable.clear()
            stale = view.age_s is not None and view.age_s > s.max_estimate_age_s
            if view.error is not None and stale and not self._stale_warned:
                self._stale_warned = True
                self._event(
                    EventLevel.WARNING,
                    f"estimate {view.age_s:.2f} s old > {s.max_estimate_age_s} s: not used",
                    age_s=view.age_s,
                )
        return view

    def _update_target(self, e: PoseError) -> None:
        """Fold one measured frame into the low-passed target position in W.

        Each frame places the target at drone + R_WL e. The target is fixed, so averaging these
        points removes measurement noise without adding lag to the control loop (the drone's
        own motion cancels between its position and the error). Far below the target (1 m, hard
        camera noise) a single frame is off by ~2 cm, the size of the alignment gate, so gates
        on the raw error keep resetting; the average is off by a few millimetres.
        """
        d = self._last_drone
        if d is None:
            return
        s = self.settings
        point = np.array([d.x_m, d.y_m]) + error_to_world_offset_m(e, d.yaw_deg)[:2]
        gap_s = self._now_s - self._target_time_s
        if (
            self._target_xy_m is None
            or s.target_filter_tau_s <= 0
            or gap_s > s.target_filter_reset_s
        ):
            self._target_xy_m = point
        else:
            a = 1.0 - math.exp(-max(0.0, gap_s) / s.target_filter_tau_s)
            self._target_xy_m = self._target_xy_m + a * (point - self._target_xy_m)
        self._target_time_s = self._now_s

    def _horizontal_error(self, d: records.DroneState, e: PoseError) -> tuple[np.ndarray, float]:
        """The horizontal offset drone -> target in W (m) and its size (cm) that gates and goals
        act on: from the low-passed target when there is one, else from this tick's error."""
        if self._target_xy_m is not None and self.settings.target_filter_tau_s > 0:
            offset = self._target_xy_m - np.array([d.x_m, d.y_m])
        else:
            offset = error_to_world_offset_m(e, d.yaw_deg)[:2]
        return offset, float(np.hypot(*offset)) * 100.0

    def _lost_for_s(self) -> float:
        if self._last_usable_s is None:
            return math.inf
        return self._now_s - self._last_usable_s

    # ---- safety rules and requests ------------------------------------------------------------

    def _battery_low(self, battery: records.BatteryState | None) -> str | None:
        s = self.settings
        if battery is None:
            self._battery_low_held.reset()
            return None
        if battery.low:
            return f"low battery ({battery.power_state}, {battery.voltage_v:.2f} V)"
        below = s.low_battery_voltage_v > 0 and battery.voltage_v < s.low_battery_voltage_v
        if self._battery_low_held.update(below, self._now_s, s.low_battery_debounce_s):
            return (
                f"low battery: {battery.voltage_v:.2f} V < {s.low_battery_voltage_v} V "
                f"for {s.low_battery_debounce_s} s"
            )
        return None

    def _safety(self, inputs: PlannerInputs) -> bool:
        """Crash, link, state, battery, operator requests, time limit. True = tick consumed."""
        s = self.settings
        phase = self.phase
        sup = inputs.supervisor
        if sup is not None and (sup.crashed or sup.tumbled):
            self._enter(
                Phase.CRASHED, "supervisor reports " + ("crash" if sup.crashed else "tumble")
            )
            return True
        if not inputs.link_ok and self._link_lost_reason is None:
            self._link_lost_reason = "link lost"
        if phase is Phase.LANDING:
            # Already doing the safe thing; only a crash or an emergency stop overrides it.
            for name in ("_hold_request", "_land_request"):
                if getattr(self, name) is not None:
                    self._event(EventLevel.INFO, f"{getattr(self, name)}: ignored while landing")
                    setattr(self, name, None)
            if self._resume_request:
                self._resume_request = False
                self._event(EventLevel.WARNING, "resume ignored: landing")
            return False
        if self._link_lost_reason is not None:
            self._enter(Phase.LANDING, f"{self._link_lost_reason}: land")
            return True
        d = inputs.drone
        state_age_s = math.inf if d is None else self._now_s - d.time_s
        if state_age_s > s.max_state_age_s:
            shown = "none" if d is None else f"{state_age_s:.2f} s old"
            self._enter(Phase.LANDING, f"state estimate {shown} (> {s.max_state_age_s} s): land")
            return True
        land_reason = self._land_request or self._battery_low(inputs.battery)
        if land_reason is not None:
            if phase in PUSH_PHASES and s.defer_land_during_perch:
                if self._deferred_land is None:
                    self._deferred_land = land_reason
                    self._event(
                        EventLevel.WARNING, f"{land_reason}: land after this perch attempt ends"
                    )
                self._land_request = None
            else:
                self._enter(Phase.LANDING, land_reason)
                return True
        if self._hold_request is not None:
            reason, self._hold_request = self._hold_request, None
            if phase in PUSH_PHASES:
                self._deferred_hold = reason
                self._event(EventLevel.INFO, f"{reason}: hold after this perch attempt ends")
            elif phase is Phase.HOLD:
                self._event(EventLevel.INFO, f"{reason}: already holding")
            else:
                self._enter_hold(reason, from_phase=phase)
                return True
        if self._resume_request:
            self._resume_request = False
            if phase is Phase.HOLD:
                self._resume()
                return True
            if self._deferred_hold is not None:
                self._deferred_hold = None
                self._event(EventLevel.INFO, "resume: deferred hold cancelled")
            else:
                self._event(EventLevel.WARNING, f"resume ignored: not holding (phase {phase})")
        if (
            phase in TIMED_PHASES
            and self._perch_clock_s is not None
            and self._now_s - self._perch_clock_s >= s.perch_time_limit_s
        ):
            self._enter(
                Phase.LANDING, f"perch time limit {s.perch_time_limit_s:.0f} s passed: land"
            )
            return True
        return False

    def _enter_hold(self, reason: str, from_phase: Phase | None, goal_m=None) -> None:
        self._held_from = from_phase
        self._enter(Phase.HOLD, reason, hover_goal_m=goal_m)

    def _resume(self) -> None:
        held_from = self._held_from
        if held_from is Phase.APPROACH:
            self._enter(Phase.APPROACH, "resume: approach")
        elif held_from is Phase.SEARCH or held_from is None:
            self._enter(Phase.SEARCH, "resume: search")
        else:
            self._enter(Phase.POSE_ESTIMATION, f"resume after hold in {held_from}: re-estimate")

    # ---- phases -----------------------------------------------------------------------------

    def _run_phase(self, inputs: PlannerInputs, view: EstimateView, dt_s: float) -> None:
        handler = {
            Phase.APPROACH: self._approach,
            Phase.SEARCH: self._search,
            Phase.POSE_ESTIMATION: self._pose_estimation,
            Phase.ALIGNMENT: self._alignment,
            Phase.ASCEND: self._ascend,
            Phase.PERCH_EXECUTION: self._perch_execution,
            Phase.COMPLETION: self._completion,
            Phase.HOLD: self._hold,
            Phase.LANDING: self._landing,
        }[self.phase]
        handler(inputs.drone, view, dt_s)

    def _approach(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        if self.time_in_phase_s >= s.approach_timeout_s:
            self._enter(
                Phase.LANDING, f"perching area not reached in {s.approach_timeout_s:.0f} s: land"
            )
            return
        if d is None or self._sp is None:
            return
        dist_m = float(np.linalg.norm(np.array([d.x_m, d.y_m, d.z_m]) - self._goal))
        arrived = at_goal(self._sp, self._goal) and dist_m <= s.approach_tolerance_m
        if self._arrived.update(arrived, self._now_s, s.approach_settle_s):
            self._enter(
                Phase.SEARCH,
                f"perching area reached ({dist_m * 100:.0f} cm from the goal): search",
            )

    def _search(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        if view.usable:
            e = view.error
            self._enter(
                Phase.POSE_ESTIMATION,
                f"target found (stage {view.stage}): {e.horizontal_cm:.1f} cm off, "
                f"{e.z_cm:.0f} cm below",
            )
            return
        if self._sp is not None and not at_goal(self._sp, self._goal):
            self._search_window_s = self._now_s  # the window starts once the climb is done
            return
        if self._now_s - self._search_window_s < s.search_time_s:
            return
        if self.search_attempt >= s.search_max_attempts:
            self._enter(
                Phase.LANDING,
                f"target not found in {s.search_max_attempts} searches of "
                f"{s.search_time_s:.1f} s: land",
            )
            return
        top_m = s.ceiling_height_m - s.min_ceiling_clearance_m
        new_z_m = min(self._goal[2] + s.search_climb_step_m, top_m)
        if new_z_m < self._goal[2] - 1e-9:  # searching from above the bound (after a loss)
            text = (
                f"search {self.search_attempt}/{s.search_max_attempts}: nothing in "
                f"{s.search_time_s:.1f} s, down to the ceiling clearance bound {top_m:.2f} m"
            )
        elif new_z_m > self._goal[2] + 1e-9:
            text = (
                f"search {self.search_attempt}/{s.search_max_attempts}: nothing in "
                f"{s.search_time_s:.1f} s, climbing to {new_z_m:.2f} m"
            )
        else:
            new_z_m = self._goal[2]
            text = (
                f"search {self.search_attempt}/{s.search_max_attempts}: nothing in "
                f"{s.search_time_s:.1f} s, at the ceiling clearance bound {top_m:.2f} m: "
                "looking again"
            )
        self._event(EventLevel.INFO, text, search_attempt=self.search_attempt, z_m=new_z_m)
        self.search_attempt += 1
        self._goal[2] = new_z_m
        self._search_window_s = self._now_s

    def _lost(self, where: str) -> bool:
        """No usable estimate: hold position; after lost_target_hold_s search again."""
        if not self._hold_frozen:
            self._stop_here()  # once, when the loss begins
        lost_s = self._lost_for_s()
        if lost_s >= self.settings.lost_target_hold_s:
            self._enter(Phase.SEARCH, f"target lost {lost_s:.1f} s{where}: search")
            return True
        return False

    def _lost_at_the_surface(self, d: records.DroneState | None) -> bool:
        """Lost in ascend just under the surface, centred: push instead of searching.

        Within a few centimetres the camera sees little of the target and frames come late
        (the large marker overfills the view, the small one fills it), while the drone is
        centred and often already pulled up by the ceiling effect. Searching would pull it
        down off the magnet; the push and its ramp-down check decide from the state estimate
        alone, and a failed attempt retries 10 cm lower as usual.
        """
        s = self.settings
        seen = self._ascend_seen
        if seen is None or d is None or s.lost_push_distance_cm <= 0:
            return False
        z_cm, h_cm, z_m = seen
        if z_cm > s.lost_push_distance_cm or h_cm > s.perch_gate_cm:
            return False
        if d.z_m < z_m - s.drop_tolerance_m:  # it has come down since: not at the surface
            return False
        lost_s = self._lost_for_s()
        if lost_s < s.lost_target_hold_s:
            if not self._hold_frozen:
                self._stop_here()
            return True
        self._enter(
            Phase.PERCH_EXECUTION,
            f"target lost {lost_s:.1f} s {z_cm:.1f} cm below the surface, {h_cm:.1f} cm off: "
            "push (the attachment check needs no camera)",
        )
        return True

    def _pose_estimation(
        self, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> None:
        s = self.settings
        if not view.usable:
            lost_s = self._lost_for_s()
            if lost_s >= s.lost_target_hold_s:
                self._enter(Phase.SEARCH, f"target lost {lost_s:.1f} s: search")
            return
        if self.time_in_phase_s >= s.pose_estimation_timeout_s:
            self._enter(
                Phase.SEARCH, f"no stable estimate in {s.pose_estimation_timeout_s:.1f} s: search"
            )
            return
        if d is None or self._sp is None or not at_goal(self._sp, self._goal):
            return
        dist_m = float(np.linalg.norm(np.array([d.x_m, d.y_m, d.z_m]) - self._goal))
        if dist_m > s.hover_tolerance_m or len(self._stable) < s.stable_estimate_count:
            return
        errs = list(self._stable)
        spread_cm = max(
            max(getattr(e, a) for e in errs) - min(getattr(e, a) for e in errs)
            for a in ("x_cm", "y_cm", "z_cm")
        )
        spread_deg = _psi_spread_deg([e.psi_deg for e in errs])
        if spread_cm <= s.stable_spread_cm and spread_deg <= s.stable_spread_deg:
            self._enter(
                Phase.ALIGNMENT,
                f"stable estimate: {len(errs)} frames within {spread_cm:.1f} cm, "
                f"{spread_deg:.1f} deg",
            )

    def _track_target(self, d: records.DroneState, e: PoseError, dt_s: float) -> None:
        """Goal = the target seen in W: drone position + R_WL e (horizontal), yaw + e_psi.

        Plus a slow integral of the remaining horizontal error: the firmware's position loop
        settles off its setpoint in a steady wind, and without it the gear would stop short.
        """
        s = self.settings
        self._hold_frozen = False
        offset_m, horizontal_cm = self._horizontal_error(d, e)
        if s.align_integral_gain_per_s > 0 and horizontal_cm <= s.align_integral_zone_cm:
            self._bias_m += s.align_integral_gain_per_s * offset_m * dt_s
            norm_m = float(np.hypot(*self._bias_m))
            limit_m = s.align_integral_limit_cm / 100.0
            if norm_m > limit_m:
                self._bias_m *= limit_m / norm_m
        self._goal[0] = d.x_m + offset_m[0] + self._bias_m[0]
        self._goal[1] = d.y_m + offset_m[1] + self._bias_m[1]
        self._goal_yaw = wrap_deg(d.yaw_deg + e.psi_deg)

    def _alignment(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        if not view.usable:
            self._in_gate.reset()
            self._lost("")
            return
        if d is None:
            return
        e = view.error
        self._track_target(d, e, dt_s)
        _, h_cm = self._horizontal_error(d, e)
        in_gate = h_cm <= s.align_gate_cm and abs(e.psi_deg) <= s.align_gate_deg
        if self._in_gate.update(in_gate, self._now_s, s.align_hold_s):
            self._enter(
                Phase.ASCEND,
                f"aligned: {h_cm:.1f} cm, {abs(e.psi_deg):.1f} deg: ascend",
            )

    def _ascend(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        if not view.usable:
            if not self._lost_at_the_surface(d):
                self._lost(" during ascend")
            return
        if d is None or self._sp is None:
            self._freeze_goal()
            return
        e = view.error
        _, h_cm = self._horizontal_error(d, e)
        self._ascend_seen = (e.z_cm, h_cm, d.z_m)
        if e.z_cm <= s.perch_contact_distance_cm:
            self._enter(
                Phase.PERCH_EXECUTION,
                f"gear touching ({e.z_cm:.1f} cm), {h_cm:.1f} cm off: push",
            )
            return
        near = e.z_cm < s.ascend_near_distance_cm
        gate_cm = s.ascend_gate_near_cm if near else s.ascend_gate_cm
        if h_cm > gate_cm:
            self._enter(
                Phase.ALIGNMENT,
                f"error left the ascend gate: {h_cm:.1f} cm > {gate_cm} cm: re-align",
            )
            return
        if abs(e.psi_deg) > s.ascend_gate_deg:
            self._enter(
                Phase.ALIGNMENT,
                f"heading left the ascend gate: {abs(e.psi_deg):.1f} deg > "
                f"{s.ascend_gate_deg} deg: re-align",
            )
            return
        self._track_target(d, e, dt_s)
        if e.z_cm <= s.perch_start_distance_cm:
            speed_mps = math.hypot(d.vx_mps, d.vy_mps)
            if h_cm <= s.perch_gate_cm and speed_mps <= s.perch_max_horizontal_speed_mps:
                self._enter(
                    Phase.PERCH_EXECUTION,
                    f"gear {e.z_cm:.1f} cm below the surface, {h_cm:.1f} cm off: push",
                )
                return
            self._goal[2] = self._sp[2]  # close enough: stop climbing, keep centring
            return
        self._speed_z_mps = s.ascend_near_speed_mps if near else s.ascend_speed_mps
        cap_m = d.z_m + (e.z_cm - s.ascend_setpoint_margin_cm) / 100.0
        self._goal[2] = min(cap_m, d.z_m + s.ascend_max_lead_m)

    def _perch_execution(
        self, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> None:
        s = self.settings
        if d is not None:
            self._z_ref_m = max(self._z_ref_m, d.z_m)
        if self.time_in_phase_s >= s.perch_push_s:
            self._enter(
                Phase.COMPLETION,
                f"pushed {s.perch_push_s:.1f} s at thrust {s.perch_thrust}: ramp down and watch",
            )
            return
        self._command = self._push_command(s.perch_thrust)

    def _completion(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        fresh = d is not None and self._now_s - d.time_s <= s.completion_max_state_age_s
        if fresh:
            self._ramp_elapsed_s += dt_s
            self._z_ref_m = max(self._z_ref_m, d.z_m)
            drop_m = self._z_ref_m - d.z_m
            self._max_drop_m = max(self._max_drop_m, drop_m)
            if drop_m > s.drop_tolerance_m:
                self._attempt_failed(f"dropped {drop_m * 100:.1f} cm during ramp-down")
                return
            if d.vz_mps < -s.drop_speed_mps:
                self._attempt_failed(f"falling at {-d.vz_mps:.2f} m/s during ramp-down")
                return
        if self._ramp_elapsed_s >= s.ramp_down_s + s.attach_confirm_s:
            if self._deferred_land or self._deferred_hold:
                self._event(EventLevel.INFO, "perched: pending land/hold request dropped")
            self._enter(
                Phase.PERCHED,
                f"attached: no drop during ramp-down (max {self._max_drop_m * 100:.1f} cm)",
            )
            return
        frac = min(1.0, self._ramp_elapsed_s / s.ramp_down_s)
        thrust = s.perch_thrust + (s.ramp_down_end_thrust - s.perch_thrust) * frac
        self._command = self._push_command(thrust)

    def _attempt_failed(self, what: str) -> None:
        s = self.settings
        n, limit = self.attempt, s.max_perch_attempts
        elapsed_s = self._now_s - (self._perch_clock_s if self._perch_clock_s is not None else 0.0)
        if n >= limit:
            self._enter(Phase.LANDING, f"{what}: attempt {n}/{limit} failed, none left: land")
        elif elapsed_s >= s.perch_time_limit_s:
            self._enter(
                Phase.LANDING,
                f"{what}: attempt {n} failed and the perch time limit "
                f"{s.perch_time_limit_s:.0f} s passed: land",
            )
        elif self._deferred_land is not None:
            self._enter(Phase.LANDING, f"{what}: attempt {n} failed; {self._deferred_land}: land")
        else:
            d = self._last_drone
            goal = None
            if d is not None:
                top_m = self._z_ref_m if math.isfinite(self._z_ref_m) else d.z_m
                goal = np.array([d.x_m, d.y_m, top_m - s.retry_descend_m])
            self.attempt += 1
            text = (
                f"{what}: attempt {n}/{limit} failed, descend {s.retry_descend_m * 100:.0f} cm "
                "and retry"
            )
            if self._deferred_hold is not None:
                reason, self._deferred_hold = self._deferred_hold, None
                self._enter_hold(f"{text}; {reason}", from_phase=Phase.COMPLETION, goal_m=goal)
            else:
                self._enter(Phase.POSE_ESTIMATION, text, hover_goal_m=goal)

    def _hold(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        if self.time_in_phase_s >= s.hold_timeout_s:
            self._enter(Phase.LANDING, f"hold timed out after {s.hold_timeout_s:.0f} s: land")

    def _landing(self, d: records.DroneState | None, view: EstimateView, dt_s: float) -> None:
        s = self.settings
        down = d is not None and d.z_m - s.floor_height_m <= s.landed_height_m
        if self._landed.update(down, self._now_s, s.landed_settle_s):
            self._enter(Phase.LANDED, f"on the floor (z {d.z_m:.2f} m): motors off")
            return
        if self._now_s >= self._land_deadline_s:
            where = f"z {d.z_m:.2f} m" if d is not None else "no state"
            self._enter(Phase.LANDED, f"land time elapsed ({where}): motors off")
