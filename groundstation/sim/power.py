"""From the controller's command to rotor thrust: mixer, battery compensation, cap and motors.

Written from the structure and published constants of the Crazyflie firmware's
``power_distribution_quadrotor.c``, ``motors.c`` (``motorsCompensateBatteryVoltage``),
``stabilizer.c`` (battery-voltage low-pass) and ``platform_defaults_cf2.h`` (release 2026.08);
no code copied.

- **Mixer** (legacy, X configuration): ``m = thrust -+ roll/2 +- pitch/2 +- yaw`` per motor
  (M1 front-right, M2 back-right, M3 back-left, M4 front-left; M1/M3 turn counter-clockwise).
- **Battery compensation** (on by default for a Crazyflie 2.1 with 2.1+ propellers): the
  command is read as a *thrust* per motor, ``cmd / 65535 x THRUST_MAX``; below ``THRUST_MIN``
  the motor is off; otherwise the propeller's cubic voltage-to-thrust fit is inverted for the
  motor voltage, and the PWM ratio is that voltage over the low-passed battery voltage. So a
  command means the same force at any charge, and 65535 is ``4 x THRUST_MAX`` (0.48 N with
  2.1+ propellers: thrust/weight 1.17 for 42 g), until the battery cannot deliver it.
- **Cap**: if a motor's ratio exceeds 65535, *all* motors are lowered by the excess (attitude
  authority wins over thrust), and none goes below the idle thrust.
- **Motors**: each rotor's thrust follows the propeller's curve at ``V = ratio x V_battery``
  with a first-order lag; the real battery voltage (sagging under load) sets what comes out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from groundstation.sim import protocol as P
from groundstation.sim import toc_entries as T
from groundstation.sim.toc import LogVar, ParamVar

UINT16_MAX = 65535
N_MOTORS = 4
SUPPLY_FILTER_PER_TICK = 0.01  # stabilizer.c: b = 0.01 at the 1 kHz loop
SUPPLY_VOLTAGE_START_V = 4.2
COMPENSATION_MIN_SUPPLY_V = 2.0  # below this the firmware switches the motors off


@dataclass(slots=True)
class ControlCommand:
    """``control_t`` in legacy mode: int16 roll/pitch/yaw commands and a float thrust."""

    roll: int = 0
    pitch: int = 0
    yaw: int = 0
    thrust: float = 0.0


@dataclass(frozen=True)
class Propeller:
    """Per-motor thrust (N) of motor voltage V: ``c0 + c1 V + c2 V^2 + c3 V^3``."""

    name: str
    c0: float
    c1: float
    c2: float
    c3: float
    thrust_min_n: float  # THRUST_MIN: below this the compensation turns the motor off
    thrust_max_n: float  # THRUST_MAX: what a 65535 command means
    thrust_to_torque_m: float  # THRUST2TORQUE: yaw torque per newton of thrust

    def thrust_n(self, motor_v: float) -> float:
        v = motor_v
        f = self.c0 + v * (self.c1 + v * (self.c2 + v * self.c3))
        return max(0.0, f)

    def voltage_for(self, thrust_n: float) -> float:
        """The motor voltage that gives ``thrust_n`` (real root of the cubic, Cardano)."""
        a, b, c, d = self.c3, self.c2, self.c1, self.c0 - thrust_n
        p = -b / (3.0 * a)
        q = p * p * p + (b * c - 3.0 * a * d) / (6.0 * a * a)
        r = c / (3.0 * a)
        s = math.sqrt(q * q + (r - p * p) ** 3)
        return math.cbrt(q + s) + math.cbrt(q - s) + p


#: Published fits (platform_defaults_cf2.h, CONFIG_ENABLE_THRUST_BAT_COMPENSATED).
PROPELLERS: dict[str, Propeller] = {
    "cf21-plus": Propeller(
        "2.1+ propellers",
        -0.02476537915958403,
        0.06523793527519485,
        -0.026792504967750107,
        0.006776789303971145,
        0.012817578393224994,
        0.12,
        0.0069928948992470565,
    ),
    "thrust-upgrade": Propeller(
        "thrust upgrade kit",
        0.006728127583707208,
        0.01011557616217668,
        0.010263198062061085,
        0.0028358638322392503,
        0.01922636758983749,
        0.18,
        0.0051648627905205285,
    ),
    "legacy": Propeller(
        "legacy propellers",
        -0.014830744918356092,
        0.04724465241828281,
        -0.01847364358025878,
        0.005960923942142,
        0.012817578393224994,
        0.12,
        0.007350862856566459,
    ),
}


def mix_legacy(c: ControlCommand) -> tuple[int, int, int, int]:
    """``powerDistributionLegacy``: uncapped per-motor commands (int32, may exceed 65535)."""
    r = int(c.roll / 2.0)  # int16_t r = roll / 2.0f truncates toward zero
    p = int(c.pitch / 2.0)
    t, y = c.thrust, c.yaw
    return (int(t - r + p + y), int(t - r - p - y), int(t + r - p + y), int(t + r + p - y))


class PowerDistribution:
    """Mixer -> battery compensation -> cap -> PWM ratios, plus the motor-test override."""

    def __init__(self, propeller: Propeller, compensated: bool = True):
        self.prop = propeller
        self.compensated = compensated
        self.supply_v = SUPPLY_VOLTAGE_START_V
        self.idle_thrust = 0.0  # powerDist.idleThrust: ignored without required arming
        self.uncapped = [0, 0, 0, 0]  # motor.m1req..m4req (after compensation)
        self.pwm = [0, 0, 0, 0]  # motor.m1..m4
        self.capped = False
        self.cap_events = 0
        self.override_mode = 0  # motorPowerSet.enable
        self.override_pwm = [0, 0, 0, 0]  # motorPowerSet.m1..m4

    def compensate(self, command: float) -> float:
        """``motorsCompensateBatteryVoltage`` for one motor at the filtered supply voltage."""
        if not self.compensated:
            return command
        if self.supply_v < COMPENSATION_MIN_SUPPLY_V:
            return 0.0
        thrust = command / UINT16_MAX * self.prop.thrust_max_n
        if thrust < self.prop.thrust_min_n:
            return 0.0
        return UINT16_MAX * self.prop.voltage_for(thrust) / self.supply_v

    def filter_supply(self, battery_v: float, ticks: int) -> None:
        """The stabilizer's low-pass on the measured battery voltage, ``ticks`` 1 kHz ticks."""
        b = 1.0 - (1.0 - SUPPLY_FILTER_PER_TICK) ** ticks
        self.supply_v += b * (battery_v - self.supply_v)

    def run(self, c: ControlCommand) -> list[int]:
        """One stabilizer output: the four PWM ratios (0..65535) sent to the motors."""
        mixed = mix_legacy(c)
        comp = [int(self.compensate(m)) for m in mixed]
        self.uncapped = comp
        highest = max(comp)
        reduction = highest - UINT16_MAX if highest > UINT16_MAX else 0
        self.capped = reduction > 0
        if self.capped:
            self.cap_events += 1
        idle = self.idle_thrust_effective
        pwm = [0, 0, 0, 0]
        for i in range(N_MOTORS):
            v = comp[i] - reduction
            pwm[i] = int(idle) if v < idle else min(int(v), UINT16_MAX)
        self.pwm = self.apply_override(pwm)
        return self.pwm

    def stop(self) -> list[int]:
        """``motorsStop``: the supervisor does not allow the motors to run."""
        self.pwm = [0, 0, 0, 0]
        return self.pwm

    @property
    def idle_thrust_effective(self) -> float:
        return 0.0  # CONFIG_MOTORS_REQUIRE_ARMING is off on a brushed Crazyflie 2.1: always 0

    def apply_override(self, pwm: list[int]) -> list[int]:
        """``motorsSetRatio`` with ``motorPowerSet.enable`` (1: each motor its own value,
        2: all at m1, 3: all at m1 with battery compensation)."""
        mode = self.override_mode
        if mode == 1:
            return [int(v) for v in self.override_pwm]
        if mode == 2:
            return [int(self.override_pwm[0])] * N_MOTORS
        if mode == 3:
            v = min(int(self.compensate(self.override_pwm[0])), UINT16_MAX)
            return [v] * N_MOTORS
        return pwm

    # ---- TOC hook -------------------------------------------------------------------

    def toc_params(self) -> list[ParamVar]:
        """``motorPowerSet.*`` (the motor test override) and ``powerDist.idleThrust``."""
        entries = [
            T.param(
                "motorPowerSet",
                "enable",
                P.PARAM_UINT8,
                lambda: float(self.override_mode),
                lambda v: setattr(self, "override_mode", int(v)),
            )
        ]
        for i in range(N_MOTORS):
            entries.append(
                T.param(
                    "motorPowerSet",
                    f"m{i + 1}",
                    P.PARAM_UINT16,
                    self._override_getter(i),
                    self._override_setter(i),
                )
            )
        entries.append(
            T.param(
                "powerDist",
                "idleThrust",
                P.PARAM_UINT32,
                lambda: self.idle_thrust,
                lambda v: setattr(self, "idle_thrust", float(v)),
                persistent=True,
            )
        )
        return entries

    def _override_getter(self, i: int) -> Callable[[], float]:
        return lambda: float(self.override_pwm[i])

    def _override_setter(self, i: int) -> Callable[[float], None]:
        def set_pwm(v: float) -> None:
            self.override_pwm[i] = int(v) & 0xFFFF

        return set_pwm

    def toc_log_vars(self) -> list[LogVar]:
        """``motor.m1..m4`` (PWM after the cap), ``motor.m1req..m4req`` (before it)."""
        out = [T.log("motor", f"m{i + 1}", P.LOG_UINT16, self._pwm_getter(i)) for i in range(4)]
        out += [T.log("motor", f"m{i + 1}req", P.LOG_INT32, self._req_getter(i)) for i in range(4)]
        return out

    def _pwm_getter(self, i: int) -> Callable[[], float]:
        return lambda: float(self.pwm[i])

    def _req_getter(self, i: int) -> Callable[[], float]:
        return lambda: float(self.uncapped[i])


class Motors:
    """Four brushed motors with propellers: thrust follows the curve at PWM x V_battery."""

    def __init__(self, propeller: Propeller, time_constant_s: float):
        self.prop = propeller
        self.tau_s = time_constant_s
        self.force_n = [0.0, 0.0, 0.0, 0.0]
        self._alpha_dt = -1.0
        self._alpha = 0.0

    def step(self, pwm: list[int], battery_v: float, dt: float) -> list[float]:
        if dt != self._alpha_dt:
            self._alpha_dt = dt
            self._alpha = 1.0 - math.exp(-dt / self.tau_s)
        a, f, prop = self._alpha, self.force_n, self.prop
        scale = battery_v / UINT16_MAX
        for i in range(N_MOTORS):
            target = prop.thrust_n(pwm[i] * scale) if pwm[i] > 0 else 0.0
            fi = f[i] + (target - f[i]) * a
            f[i] = fi if fi > 1e-7 else 0.0
        return f

    def stop_now(self) -> None:
        self.force_n = [0.0, 0.0, 0.0, 0.0]

    def set_all(self, force_n: float) -> None:
        self.force_n = [force_n] * N_MOTORS
