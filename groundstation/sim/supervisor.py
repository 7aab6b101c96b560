"""The firmware supervisor: arming, flying, level-out, locked and crashed, as the real one.

The state machine follows ``supervisor_state_machine.c`` (firmware 2024+): transitions are taken
in table order from conditions evaluated each update. The consequences that matter to a ground
station are all here: a commander watchdog warning (no setpoint for 500 ms) levels the drone out
and holds height, a watchdog timeout (2 s) or an emergency stop while flying ends in *Locked*
(reboot required), a tumble while flying ends in *Crashed* (crash recovery when upright), and a
landing (no thrust for 2 s) disarms and re-arms (auto-arm on a brushed Crazyflie 2.1).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from groundstation.sim import protocol as P

WDT_WARNING_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_TIMEOUT_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
IS_FLYING_HYSTERESIS_S = 2.0
LANDING_TIMEOUT_S = 3.0
TUMBLE_TILT_ACC_Z_G = 0.5  # 60 degrees when stationary
TUMBLE_TILT_TIME_S = 1.0
TUMBLE_UPSIDE_DOWN_ACC_Z_G = -0.2
TUMBLE_UPSIDE_DOWN_TIME_S = 0.1
FREE_FALL_G = 0.1
EMERGENCY_STOP_WATCHDOG_S = 1.0


class State(enum.IntEnum):
    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    READY_TO_FLY = 3
    FLYING = 4
    LANDED = 5
    RESET = 6
    WARNING_LEVEL_OUT = 7
    EXCEPT_FREE_FALL = 8
    LOCKED = 9
    CRASHED = 10


@dataclass(frozen=True, slots=True)
class Conditions:
    armed: bool
    is_flying: bool
    is_tumbled: bool
    wdt_warning: bool
    wdt_timeout: bool
    emergency_stop: bool
    is_crashed: bool
    landing_timeout: bool


MOTORS_ALLOWED = (State.READY_TO_FLY, State.FLYING, State.WARNING_LEVEL_OUT, State.LANDED)


def next_state(state: State, c: Conditions) -> State:
    """One step of the transition tables (first matching transition wins)."""
    if state == State.NOT_INITIALIZED:
        return State.PRE_FLIGHT_CHECKS_NOT_PASSED
    if state == State.PRE_FLIGHT_CHECKS_NOT_PASSED:
        if c.emergency_stop:
            return State.EXCEPT_FREE_FALL
        if not c.is_tumbled:
            return State.PRE_FLIGHT_CHECKS_PASSED
        return state
    if state == State.PRE_FLIGHT_CHECKS_PASSED:
        if c.emergency_stop:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled:
            return State.PRE_FLIGHT_CHECKS_NOT_PASSED
        if c.armed:
            return State.READY_TO_FLY
        return state
    if state == State.READY_TO_FLY:
        if c.emergency_stop:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled or not c.armed:
            return State.PRE_FLIGHT_CHECKS_NOT_PASSED
        if c.is_flying:
            return State.FLYING
        return state
    if state == State.FLYING:
        if c.wdt_timeout or c.emergency_stop or not c.armed:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled:
            return State.CRASHED
        if c.wdt_warning:
            return State.WARNING_LEVEL_OUT
        if not c.is_flying:
            return State.LANDED
        return state
    if state == State.LANDED:
        if c.landing_timeout:
            return State.RESET
        if c.is_flying:
            return State.FLYING
        return state
    if state == State.RESET:
        return State.PRE_FLIGHT_CHECKS_NOT_PASSED
    if state == State.WARNING_LEVEL_OUT:
        if c.wdt_timeout or c.is_tumbled or c.emergency_stop or not c.armed:
            return State.EXCEPT_FREE_FALL
        if not c.wdt_warning and not c.wdt_timeout:
            return State.FLYING
        return state
    if state == State.EXCEPT_FREE_FALL:
        return State.LOCKED
    if state == State.LOCKED:
        return state
    if state == State.CRASHED:
        if not c.is_crashed and not c.is_tumbled:
            return State.PRE_FLIGHT_CHECKS_NOT_PASSED
        if c.emergency_stop:
            return State.LOCKED
        return state
    raise ValueError(f"unknown supervisor state {state!r}")


class Supervisor:
    """Supervisor memory + the update the stabilizer loop runs (call ``update`` at ~100 Hz)."""

    def __init__(self, auto_arm: bool = True):
        self.auto_arm = auto_arm
        self.state = State.NOT_INITIALIZED
        self.armed = False
        self.is_crashed = False
        self.is_tumbled = False
        self.tumble_check_enabled = True
        self.emergency_stop_requested = False
        self.param_emergency_stop = False
        self.estop_watchdog_last_s: float | None = None
        self._tumble_start_s: float | None = None
        self._latest_thrust_s: float | None = None
        self._landing_s: float | None = None
        self.transitions: list[tuple[float, State, State]] = []

    # ---- requests (CRTP) ----------------------------------------------------------------

    def can_arm(self) -> bool:
        return self.state == State.PRE_FLIGHT_CHECKS_PASSED

    def request_arming(self, do_arm: bool) -> bool:
        if do_arm == self.armed:
            return True
        if do_arm and not self.can_arm():
            return False
        self.armed = do_arm
        return True

    def request_crash_recovery(self) -> bool:
        if not self.is_crashed:
            return True
        if not self.is_tumbled:
            self.is_crashed = False
            return True
        return False

    def request_emergency_stop(self) -> None:
        self.emergency_stop_requested = True

    def notify_emergency_stop_watchdog(self, now_s: float) -> None:
        self.estop_watchdog_last_s = now_s

    # ---- the update -----------------------------------------------------------------------

    def update(
        self,
        now_s: float,
        setpoint_age_s: float,
        motors_running: bool,
        acc_z_g: float,
        specific_force_g: float,
    ) -> State:
        if motors_running:
            self._latest_thrust_s = now_s
        is_flying = (
            self._latest_thrust_s is not None
            and now_s - self._latest_thrust_s < IS_FLYING_HYSTERESIS_S
        )
        tumbled = self._tumble_check(now_s, acc_z_g, specific_force_g)
        estop = self.emergency_stop_requested or self.param_emergency_stop
        if self.estop_watchdog_last_s is not None:
            estop = estop or now_s > self.estop_watchdog_last_s + EMERGENCY_STOP_WATCHDOG_S
        c = Conditions(
            armed=self.armed,
            is_flying=is_flying,
            is_tumbled=tumbled and self.tumble_check_enabled,
            wdt_warning=setpoint_age_s > WDT_WARNING_S,
            wdt_timeout=setpoint_age_s > WDT_TIMEOUT_S,
            emergency_stop=estop,
            is_crashed=self.is_crashed,
            landing_timeout=self._landing_s is not None
            and now_s - self._landing_s > LANDING_TIMEOUT_S,
        )
        self.is_tumbled = c.is_tumbled
        new = next_state(self.state, c)
        if new != self.state:
            previous, self.state = self.state, new
            self.transitions.append((now_s, previous, new))
            self._post_transition(now_s)
        return self.state

    def _tumble_check(self, now_s: float, acc_z_g: float, specific_force_g: float) -> bool:
        if specific_force_g < FREE_FALL_G:  # free fall is a valid flight mode
            self._tumble_start_s = None
        if acc_z_g < TUMBLE_TILT_ACC_Z_G:
            if self._tumble_start_s is None:
                self._tumble_start_s = now_s
            held = now_s - self._tumble_start_s
            if acc_z_g < TUMBLE_UPSIDE_DOWN_ACC_Z_G and held > TUMBLE_UPSIDE_DOWN_TIME_S:
                return True
            return held > TUMBLE_TILT_TIME_S
        self._tumble_start_s = None
        return False

    def _post_transition(self, now_s: float) -> None:
        new = self.state
        self._landing_s = now_s if new == State.LANDED else None
        if new == State.CRASHED:
            self.is_crashed = True
        if new not in MOTORS_ALLOWED:
            self.armed = False
        if self.auto_arm and new == State.PRE_FLIGHT_CHECKS_PASSED:
            self.armed = True

    # ---- outputs --------------------------------------------------------------------------

    @property
    def motors_allowed(self) -> bool:
        return self.state in MOTORS_ALLOWED

    @property
    def is_flying(self) -> bool:
        return self.state in (State.FLYING, State.WARNING_LEVEL_OUT)

    @property
    def locked(self) -> bool:
        return self.state == State.LOCKED

    def info_bitfield(self, hl_active: bool, hl_finished: bool, hl_disabled: bool) -> int:
        bits = 0
        if self.can_arm():
            bits |= P.SUP_BIT_CAN_BE_ARMED
        if self.armed:
            bits |= P.SUP_BIT_IS_ARMED
        if self.auto_arm:
            bits |= P.SUP_BIT_AUTO_ARMED
        if self.motors_allowed:
            bits |= P.SUP_BIT_CAN_FLY
        if self.is_flying:
            bits |= P.SUP_BIT_IS_FLYING
        if self.is_tumbled:
            bits |= P.SUP_BIT_IS_TUMBLED
        if self.locked:
            bits |= P.SUP_BIT_IS_LOCKED
        if self.is_crashed:
            bits |= P.SUP_BIT_IS_CRASHED
        if hl_active:
            bits |= P.SUP_BIT_HL_ACTIVE
        if hl_finished:
            bits |= P.SUP_BIT_HL_FINISHED
        if hl_disabled:
            bits |= P.SUP_BIT_HL_DISABLED
        return bits
