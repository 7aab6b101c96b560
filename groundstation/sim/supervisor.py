"""The firmware supervisor: arming, flying, level-out, locked and crashed, as the real one.

Written from the Crazyflie firmware's ``supervisor.c`` and ``supervisor_state_machine.c``
(release 2026.08); no code copied. It runs at **25 Hz** (``RATE_SUPERVISOR``) inside the
stabilizer loop; each update collects the conditions and takes the first matching transition
of the current state's table. What matters to a ground station:

- boot: not initialised -> pre-flight checks -> passed -> **auto-armed** (brushed Crazyflie
  2.1) -> arming (no RPM check on brushed motors) -> ready to fly; 30 s ready without flying
  disarms (pre-flight timeout) and the auto-arm cycles it back;
- ready -> flying when a motor runs; flying -> landed after 2 s without a running motor ->
  reset 3 s later (or when disarmed) -> pre-flight checks -> re-armed;
- **no setpoint for 500 ms while flying: level out** (the stabilizer then flies roll/pitch 0,
  yaw rate 0 and keeps z: the controller's PIDs re-initialise on that mode change, so the
  thrust falls back towards ``thrustBase`` and the drone sinks); setpoints resume -> flying;
- **no setpoint for 2 s, or an emergency stop, while flying or levelled out: free fall ->
  Locked** (motors off, every setpoint ignored) until a reboot; a tumble while levelled out
  also locks;
- disarming while flying -> reset (motors off), not locked;
- emergency stop from the supervisor port, the localization port, ``stabilizer.stop`` or a
  missed emergency-stop watchdog (1 s) locks from any pre-flight or ready state;
- tumbled (accelerometer z below 0.5 g for 1 s, below -0.2 g for 0.1 s; free fall resets the
  clock) while flying -> **Crashed** until a crash-recovery request while upright.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from groundstation.sim import protocol as P
from groundstation.sim import toc_entries as T
from groundstation.sim.schedule import lasted
from groundstation.sim.toc import LogVar, ParamVar

RATE_HZ = 25  # RATE_SUPERVISOR
WDT_WARNING_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_TIMEOUT_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
IS_FLYING_HYSTERESIS_S = 2.0  # IS_FLYING_HYSTERESIS_THRESHOLD
LANDING_TIMEOUT_S = 3.0  # LANDING_TIMEOUT_MS
PREFLIGHT_TIMEOUT_S = 30.0  # PREFLIGHT_TIMEOUT_MS
SPINUP_TIMEOUT_S = 2.0  # ARMING_SPINUP_TIMEOUT_MS
TUMBLE_TILT_ACC_Z_G = 0.5  # 60 degrees when stationary
TUMBLE_TILT_TIME_S = 1.0
TUMBLE_UPSIDE_DOWN_ACC_Z_G = -0.2
TUMBLE_UPSIDE_DOWN_TIME_S = 0.1
FREE_FALL_G = 0.1  # every accelerometer axis below this: falling, not tumbling
EMERGENCY_STOP_WATCHDOG_S = 1.0


class State(enum.IntEnum):
    """``supervisorState_t`` (2026.08 numbering)."""

    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    LANDED = 6
    RESET = 7
    WARNING_LEVEL_OUT = 8
    EXCEPT_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


@dataclass(frozen=True, slots=True)
class Conditions:
    armed: bool = False
    is_flying: bool = False
    is_tumbled: bool = False
    wdt_warning: bool = False
    wdt_timeout: bool = False
    emergency_stop: bool = False
    is_crashed: bool = False
    preflight_timeout: bool = False
    landing_timeout: bool = False
    rpm_at_arming_valid: bool = True  # brushed motors: no RPM check, always valid
    spinup_timeout: bool = False
    deck_fault: bool = False  # no decks in the simulator
    motors_not_responding: bool = False


#: States in which the stabilizer may drive the motors (``supervisorAreMotorsAllowedToRun``).
MOTORS_ALLOWED = (
    State.ARMING,
    State.READY_TO_FLY,
    State.FLYING,
    State.WARNING_LEVEL_OUT,
    State.LANDED,
)
#: States in which setpoints are executed (``supervisorCanFly``).
CAN_FLY = (State.READY_TO_FLY, State.FLYING, State.WARNING_LEVEL_OUT, State.LANDED)
#: States that keep the arming (every other one disarms on entry).
KEEPS_ARMING = MOTORS_ALLOWED


def next_state(state: State, c: Conditions) -> State:
    """One step of the transition tables (first matching transition wins)."""
    if state == State.NOT_INITIALIZED:
        return State.PRE_FLIGHT_CHECKS_NOT_PASSED
    if state == State.PRE_FLIGHT_CHECKS_NOT_PASSED:
        if c.emergency_stop:
            return State.EXCEPT_FREE_FALL
        if not (c.is_tumbled or c.deck_fault):
            return State.PRE_FLIGHT_CHECKS_PASSED
        return state
    if state == State.PRE_FLIGHT_CHECKS_PASSED:
        if c.emergency_stop:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled or c.deck_fault:
            return State.PRE_FLIGHT_CHECKS_NOT_PASSED
        if c.armed and not c.is_tumbled:
            return State.ARMING
        return state
    if state == State.ARMING:
        if c.emergency_stop:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled or c.spinup_timeout or not c.armed:
            return State.PRE_FLIGHT_CHECKS_NOT_PASSED
        if c.rpm_at_arming_valid:
            return State.READY_TO_FLY
        return state
    if state == State.READY_TO_FLY:
        if c.emergency_stop or c.motors_not_responding:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled or c.preflight_timeout or c.deck_fault or not c.armed:
            return State.PRE_FLIGHT_CHECKS_NOT_PASSED
        if c.is_flying:
            return State.FLYING
        return state
    if state == State.FLYING:
        if c.wdt_timeout or c.emergency_stop or c.deck_fault or c.motors_not_responding:
            return State.EXCEPT_FREE_FALL
        if c.is_tumbled:
            return State.CRASHED
        if not c.armed:
            return State.RESET
        if c.wdt_warning:
            return State.WARNING_LEVEL_OUT
        if not c.is_flying:
            return State.LANDED
        return state
    if state == State.LANDED:
        if c.landing_timeout or not c.armed:
            return State.RESET
        if c.motors_not_responding:
            return State.EXCEPT_FREE_FALL
        if c.is_flying:
            return State.FLYING
        return state
    if state == State.RESET:
        return State.PRE_FLIGHT_CHECKS_NOT_PASSED
    if state == State.WARNING_LEVEL_OUT:
        if c.wdt_timeout or c.is_tumbled or c.emergency_stop or c.deck_fault:
            return State.EXCEPT_FREE_FALL
        if c.motors_not_responding:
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
    """Supervisor memory + the update the stabilizer loop runs at :data:`RATE_HZ`."""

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
        self.preflight_timeout_s = PREFLIGHT_TIMEOUT_S
        self.landing_timeout_s = LANDING_TIMEOUT_S
        self.spinup_timeout_s = SPINUP_TIMEOUT_S
        self.crash_detect_g = 0.0  # supervisor.crashDetectGs: 0 = off (firmware default)
        self.acc_norm_g = 1.0
        self.info_dump_requested = 0
        self._tumble_start_s: float | None = None
        self._latest_thrust_s: float | None = None
        self._latest_landing_s: float | None = None
        self._latest_arming_s: float | None = None
        self._arming_start_s: float | None = None
        self.latest_conditions = Conditions()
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
        acc_g: tuple[float, float, float],
    ) -> State:
        """One 25 Hz update. ``acc_g`` is the accelerometer (body frame, g)."""
        if motors_running:
            self._latest_thrust_s = now_s
        is_flying = (
            self._latest_thrust_s is not None
            and now_s - self._latest_thrust_s < IS_FLYING_HYSTERESIS_S
        )
        tumbled = self._tumble_check(now_s, acc_g)
        estop = self.emergency_stop_requested or self.param_emergency_stop
        if self.estop_watchdog_last_s is not None:
            estop = estop or lasted(now_s, self.estop_watchdog_last_s, EMERGENCY_STOP_WATCHDOG_S)
        c = Conditions(
            armed=self.armed,
            is_flying=is_flying,
            is_tumbled=tumbled and self.tumble_check_enabled,
            wdt_warning=setpoint_age_s > WDT_WARNING_S,
            wdt_timeout=setpoint_age_s > WDT_TIMEOUT_S,
            emergency_stop=estop,
            is_crashed=self.is_crashed,
            preflight_timeout=self.state == State.READY_TO_FLY
            and self._latest_arming_s is not None
            and now_s - self._latest_arming_s > self.preflight_timeout_s,
            landing_timeout=self._latest_landing_s is not None
            and now_s - self._latest_landing_s > self.landing_timeout_s,
            spinup_timeout=self.state == State.ARMING
            and self._arming_start_s is not None
            and now_s - self._arming_start_s > self.spinup_timeout_s,
        )
        new = next_state(self.state, c)
        if new != self.state:
            previous, self.state = self.state, new
            self.transitions.append((now_s, previous, new))
            self._post_transition(now_s)
        self.latest_conditions = c
        self.is_tumbled = c.is_tumbled
        return self.state

    def _tumble_check(self, now_s: float, acc_g: tuple[float, float, float]) -> bool:
        ax, ay, az = acc_g
        self.acc_norm_g = (ax * ax + ay * ay + az * az) ** 0.5
        if self.crash_detect_g > 0.0 and abs(self.acc_norm_g - 1.0) > self.crash_detect_g:
            return True
        if abs(ax) < FREE_FALL_G and abs(ay) < FREE_FALL_G and abs(az) < FREE_FALL_G:
            self._tumble_start_s = None  # free fall is a valid flight mode
        if az < TUMBLE_TILT_ACC_Z_G:
            if self._tumble_start_s is None:
                self._tumble_start_s = now_s
            held = now_s - self._tumble_start_s
            if az < TUMBLE_UPSIDE_DOWN_ACC_Z_G and held > TUMBLE_UPSIDE_DOWN_TIME_S:
                return True
            return held > TUMBLE_TILT_TIME_S
        self._tumble_start_s = None
        return False

    def _post_transition(self, now_s: float) -> None:
        new = self.state
        self._arming_start_s = now_s if new == State.ARMING else None
        if new == State.READY_TO_FLY:
            self._latest_arming_s = now_s
        if new == State.LANDED:
            self._latest_landing_s = now_s
        if new == State.CRASHED:
            self.is_crashed = True
        if new not in KEEPS_ARMING:
            self.armed = False
        if self.auto_arm and new == State.PRE_FLIGHT_CHECKS_PASSED:
            self.armed = True

    # ---- outputs --------------------------------------------------------------------------

    @property
    def motors_allowed(self) -> bool:
        return self.state in MOTORS_ALLOWED

    @property
    def can_fly(self) -> bool:
        return self.state in CAN_FLY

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
        if self.can_fly:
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

    # ---- TOC hook ---------------------------------------------------------------------

    def toc_params(self) -> list[ParamVar]:
        """``stabilizer.stop`` and the ``supervisor.*`` parameters (2026.08)."""

        def ms(name: str, attr: str) -> ParamVar:
            return T.param(
                "supervisor",
                name,
                P.PARAM_UINT16,
                lambda: round(getattr(self, attr) * 1000.0),
                lambda v: setattr(self, attr, (int(v) & 0xFFFF) / 1000.0),
                persistent=True,
            )

        return [
            T.param(
                "stabilizer",
                "stop",
                P.PARAM_UINT8,
                lambda: float(self.param_emergency_stop),
                lambda v: setattr(self, "param_emergency_stop", bool(int(v))),
            ),
            T.param(
                "supervisor",
                "infdmp",
                P.PARAM_UINT8,
                lambda: float(self.info_dump_requested),
                lambda v: setattr(self, "info_dump_requested", int(v)),
            ),
            ms("prefltTimeout", "preflight_timeout_s"),
            ms("landedTimeout", "landing_timeout_s"),
            T.param(
                "supervisor",
                "tmblChckEn",
                P.PARAM_UINT8,
                lambda: float(self.tumble_check_enabled),
                lambda v: setattr(self, "tumble_check_enabled", bool(int(v))),
                persistent=True,
            ),
            ms("spinupTimeout", "spinup_timeout_s"),
            T.float_param("supervisor", "crashDetectGs", self, "crash_detect_g"),
        ]

    def toc_log_vars(self) -> list[LogVar]:
        """``sys.*`` and ``supervisor.accNorm`` (``supervisor.info`` needs the high-level
        commander's state: the firmware module binds it)."""
        return [
            T.log("sys", "canfly", P.LOG_UINT8, lambda: float(self.can_fly)),
            T.log("sys", "isFlying", P.LOG_UINT8, lambda: float(self.is_flying)),
            T.log("sys", "isTumbled", P.LOG_UINT8, lambda: float(self.is_tumbled)),
            T.float_log("supervisor", "accNorm", self, "acc_norm_g"),
        ]
