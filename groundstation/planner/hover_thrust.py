"""The hover thrust, measured from the drone's own thrust log, and the push thrust it implies.

A real Crazyflie logs its controller's collective thrust command (``controller.actuatorThrust``,
0..65535). With the firmware's battery compensation (the default build) a command is a force:
``command / 65535 x THRUST_MAX`` per motor, whatever the battery's charge. So the command's
average over a steady hover, in free air, *is* the weight in command units, and a push of
``r x weight`` is ``r x hover command``: no mass, propeller or battery model is needed, and a
heavier payload or a different propeller set is measured, not assumed.

Only samples that say "weight" are averaged: position phases, vertical and horizontal speed
below ``hover_thrust_max_speed_mps`` (an accelerating drone's thrust is not its weight), and
the drone at least ``hover_thrust_min_gap_m`` below the ceiling (the ceiling effect lifts a
drone close to it, which lowers the command it needs). The average is an exponential one with
``hover_thrust_tau_s``: the firmware's z integral takes seconds to settle, and the thrust
command follows it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation import records
from groundstation.planner.settings import PlannerSettings


@dataclass(slots=True)
class HoverThrust:
    """Exponential average of the thrust command over steady free-air hover samples."""

    mean_cmd: float | None = None
    samples_s: float = 0.0  # time covered by accepted samples
    _last_time_s: float | None = None

    def observe(self, d: records.DroneState, settings: PlannerSettings) -> None:
        """Fold one state sample in (call only in position phases, with a fresh state)."""
        s = settings
        thrust = d.thrust_cmd
        if d.time_s == self._last_time_s:
            return  # the same sample seen again on the next tick
        dt_s = 0.0 if self._last_time_s is None else max(0.0, d.time_s - self._last_time_s)
        self._last_time_s = d.time_s
        if thrust is None or not math.isfinite(thrust) or not 0.0 < thrust <= 65535.0:
            return
        speed_mps = math.sqrt(d.vx_mps**2 + d.vy_mps**2 + d.vz_mps**2)
        if speed_mps > s.hover_thrust_max_speed_mps:
            return
        if s.ceiling_height_m - d.z_m < s.hover_thrust_min_gap_m:
            return
        dt_s = min(dt_s, 0.1)  # a gap in the log does not weigh one sample more
        if self.mean_cmd is None:
            self.mean_cmd = thrust
        else:
            k = 1.0 - math.exp(-dt_s / s.hover_thrust_tau_s) if s.hover_thrust_tau_s > 0 else 1.0
            self.mean_cmd += k * (thrust - self.mean_cmd)
        self.samples_s += dt_s

    def measured_cmd(self, settings: PlannerSettings) -> float | None:
        """The hover command once ``hover_thrust_min_s`` of steady samples were averaged."""
        if self.mean_cmd is None or self.samples_s < settings.hover_thrust_min_s:
            return None
        return self.mean_cmd


def push_thrust(hover_cmd: float | None, settings: PlannerSettings) -> tuple[float, str]:
    """The push's thrust command and a sentence saying where it came from.

    ``perch_thrust_ratio x hover command``, at most ``perch_thrust_max`` (the legacy RPYT
    commander's cap: the firmware clamps a larger command there anyway). Without a measured
    hover thrust (a firmware that does not log it), the fixed ``perch_thrust``.
    """
    s = settings
    if hover_cmd is None:
        return float(
            s.perch_thrust
        ), f"fixed perch_thrust {s.perch_thrust} (no hover thrust measured)"
    wanted = s.perch_thrust_ratio * hover_cmd
    thrust = min(wanted, float(s.perch_thrust_max))
    ratio = thrust / hover_cmd
    capped = " (capped)" if thrust < wanted else ""
    return thrust, (
        f"{thrust:.0f} = {ratio:.3f} x the measured hover thrust {hover_cmd:.0f}{capped}"
    )
