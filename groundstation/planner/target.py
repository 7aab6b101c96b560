"""Where the target is in W, low-passed over measured frames, and the integral on its error.

Each measured frame places the target at drone + R_WL e. The target is fixed, so averaging these
points removes measurement noise without adding lag to the control loop (the drone's own motion
cancels between its position and the error). Far below the target (1 m, hard camera noise) a
single frame is off by ~2 cm, the size of the alignment gate, so gates on the raw error keep
resetting; the average is off by a few millimetres. Both the average and the integral belong
to one sighting: a new search starts without them.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation import records
from groundstation.frames import PoseError, error_to_world_offset_m
from groundstation.planner.ramp import Vec3


class TargetTrack:
    __slots__ = ("bias_m", "time_s", "xy_m")

    def __init__(self) -> None:
        self.xy_m: Vec3 | None = None  # low-passed target position in W (x, y)
        self.time_s = -math.inf  # time of the last measured frame folded in
        self.bias_m: Vec3 = np.zeros(2)  # integral correction of the horizontal goal (W)

    def reset(self) -> None:
        """A new sighting starts without an old correction and without an old target."""
        self.bias_m[:] = 0.0
        self.xy_m = None

    def fold(
        self, e: PoseError, d: records.DroneState, now_s: float, tau_s: float, reset_s: float
    ) -> None:
        """Fold one measured frame in (``reset_s`` without one restarts the average)."""
        point = np.array([d.x_m, d.y_m]) + error_to_world_offset_m(e, d.yaw_deg)[:2]
        gap_s = now_s - self.time_s
        if self.xy_m is None or tau_s <= 0 or gap_s > reset_s:
            self.xy_m = point
        else:
            a = 1.0 - math.exp(-max(0.0, gap_s) / tau_s)
            self.xy_m = self.xy_m + a * (point - self.xy_m)
        self.time_s = now_s

    def horizontal_error(
        self, d: records.DroneState, e: PoseError, tau_s: float
    ) -> tuple[Vec3, float]:
        """The horizontal offset drone -> target in W (m) and its size (cm) that gates and goals
        act on: from the low-passed target when there is one, else from this tick's error."""
        if self.xy_m is not None and tau_s > 0:
            offset: Vec3 = self.xy_m - np.array([d.x_m, d.y_m])
        else:
            offset = error_to_world_offset_m(e, d.yaw_deg)[:2]
        return offset, float(np.hypot(*offset)) * 100.0

    def integrate(self, offset_m: Vec3, dt_s: float, gain_per_s: float, limit_cm: float) -> None:
        """Integral action on the horizontal error: the firmware's position loop settles off
        its setpoint in a steady wind, and without it the gear would stop short."""
        self.bias_m += gain_per_s * offset_m * dt_s
        norm_m = float(np.hypot(*self.bias_m))
        limit_m = limit_cm / 100.0
        if norm_m > limit_m:
            self.bias_m *= limit_m / norm_m
