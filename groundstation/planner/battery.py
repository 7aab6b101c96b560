"""The low-battery rule: the firmware's low flag at once, or a voltage low for long enough.

Thrust sags the voltage, so a low reading must hold ``low_battery_debounce_s`` before it
lands the drone. A voltage that is not a number counts as low: telemetry that cannot be read
is no reason to fly on.
"""

from __future__ import annotations

from groundstation import records
from groundstation.planner.held import HeldFor
from groundstation.planner.settings import PlannerSettings


class BatteryWatch:
    __slots__ = ("held",)

    def __init__(self) -> None:
        self.held = HeldFor()

    def low(
        self, battery: records.BatteryState | None, now_s: float, s: PlannerSettings
    ) -> str | None:
        """The reason to land, or None."""
        if battery is None:
            self.held.reset()
            return None
        if battery.low:
            return f"low battery ({battery.power_state}, {battery.voltage_v:.2f} V)"
        threshold_v = s.low_battery_voltage_v
        below = threshold_v > 0 and not battery.voltage_v >= threshold_v
        if self.held.update(below, now_s, s.low_battery_debounce_s):
            return (
                f"low battery: {battery.voltage_v:.2f} V < {threshold_v} V "
                f"for {s.low_battery_debounce_s} s"
            )
        return None
