"""A 1S LiPo under a quadrotor's load: charge, open-circuit voltage, sag, and the pm states.

Each motor draws ``motor_current_at_max_thrust_a x (F / THRUST_MAX)^1.5`` (rotor power grows
with thrust^1.5), the electronics ``idle_current_a``; the terminal voltage is the open-circuit
voltage of the remaining charge minus current x internal resistance. That loaded voltage is what
``pm.vbat`` reads and what the motors get, so a climb or a saturated yaw step on a low battery
sags the voltage and costs thrust. The power manager's rules (``pm_stm32f4.c``): low power
after 5 s below ``pm.lowVoltage``, shutdown after 5 s below ``pm.criticalLowVoltage``.
"""

from __future__ import annotations

from groundstation.sim.power import PROPELLERS
from groundstation.sim.schedule import lasted
from groundstation.sim.settings import SimSettings

LOW_VOLTAGE_DURATION_S = 5.0  # DEFAULT_BAT_LOW_DURATION_TO_TRIGGER_SEC


class Battery:
    # (state of charge, open-circuit volts) for a small LiPo under light load.
    _OCV = ((0.0, 3.0), (0.05, 3.3), (0.15, 3.55), (0.5, 3.75), (0.8, 3.95), (1.0, 4.15))

    def __init__(self, s: SimSettings):
        self.s = s
        self.thrust_max_n = PROPELLERS[s.propellers].thrust_max_n
        self.charge = s.battery_start_fraction
        self.current_a = s.idle_current_a
        self.voltage_v = self.open_circuit_v() - self.current_a * s.battery_internal_resistance_ohm
        self._low_since_s: float | None = None
        self._critical_since_s: float | None = None
        self.low_voltage_v = s.low_voltage_v
        self.critical_voltage_v = s.critical_voltage_v
        self.state = 0  # pm.state: 0 battery, 3 low power, 4 shutdown

    def open_circuit_v(self) -> float:
        c = self.charge
        for (c0, v0), (c1, v1) in zip(self._OCV, self._OCV[1:]):
            if c <= c1:
                return v0 + (v1 - v0) * (c - c0) / (c1 - c0)
        return self._OCV[-1][1]

    def motor_current_a(self, motor_force_n: list[float]) -> float:
        k = self.s.motor_current_at_max_thrust_a
        fmax = self.thrust_max_n
        return sum(k * float((f / fmax) ** 1.5) for f in motor_force_n if f > 0.0)

    def step(self, motor_force_n: list[float], dt: float, now_s: float) -> None:
        s = self.s
        self.current_a = s.idle_current_a + self.motor_current_a(motor_force_n)
        self.charge = max(0.0, self.charge - self.current_a * dt / 3.6 / s.battery_capacity_mah)
        self.voltage_v = self.open_circuit_v() - self.current_a * s.battery_internal_resistance_ohm
        # The firmware wants a voltage to stay low for a while: sag spikes under load are not
        # "low" (pm: 5 s), and a critical battery shuts the system down after 5 s as well.
        if self.voltage_v < self.critical_voltage_v:
            if self._critical_since_s is None:
                self._critical_since_s = now_s
        else:
            self._critical_since_s = None
        if self.voltage_v < self.low_voltage_v:
            if self._low_since_s is None:
                self._low_since_s = now_s
        elif self.state != 4:
            self._low_since_s = None
        if self._critical_since_s is not None and lasted(
            now_s, self._critical_since_s, LOW_VOLTAGE_DURATION_S
        ):
            self.state = 4
        elif (
            self._low_since_s is not None
            and lasted(now_s, self._low_since_s, LOW_VOLTAGE_DURATION_S)
            and self.state != 4
        ):
            self.state = 3

    @property
    def level_pct(self) -> int:
        return round(100 * self.charge)
