"""The onboard state estimate: truth seen through motion capture or a flow deck.

With ``estimator = "mocap"`` the estimate's frame W is the room and the error is small white
noise. With ``"flow"`` the Kalman filter starts at zero where the drone boots, heading along its
nose (as the real flow deck does), and the horizontal position and yaw random-walk away from
truth. The controller only ever sees this estimate, so drift moves the real drone.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.frames import wrap_deg
from groundstation.sim.drone import DroneBody, Estimate
from groundstation.sim.settings import SimSettings


class NormalStream:
    """Standard normal draws handed out one at a time from blocks (cheap in a hot loop)."""

    def __init__(self, rng: np.random.Generator, block: int = 4096):
        self._rng = rng
        self._block = block
        self._buf = rng.standard_normal(block).tolist()
        self._i = 0

    def next(self) -> float:
        if self._i >= self._block:
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


class OnboardEstimator:
    def __init__(self, settings: SimSettings, rng: np.random.Generator):
        noise = settings.estimate_noise()
        self.position_noise_m = noise["position_noise_m"]
        self.velocity_noise_mps = noise["velocity_noise_mps"]
        self.attitude_noise_deg = noise["attitude_noise_deg"]
        self.drift_m_per_sqrt_s = noise["drift_m_per_sqrt_s"]
        self.yaw_drift_deg_per_sqrt_s = noise["yaw_drift_deg_per_sqrt_s"]
        self.relative_to_boot = settings.estimator == "flow"
        self._n = NormalStream(rng)
        self.origin = (0.0, 0.0, 0.0)  # room x, y, yaw_deg of the estimate frame
        self.drift = [0.0, 0.0, 0.0]  # x, y (m), yaw (deg)
        self.estimate = Estimate()

    def reset(self, body: DroneBody) -> None:
        """kalman.resetEstimation: zero the drift; a flow estimate restarts at the drone."""
        if self.relative_to_boot:
            self.origin = (body.x, body.y, body.yaw_deg)
        self.drift = [0.0, 0.0, 0.0]

    def to_estimate_frame(self, x: float, y: float, yaw_deg: float) -> tuple[float, float, float]:
        ox, oy, oyaw = self.origin
        c, s = math.cos(math.radians(oyaw)), math.sin(math.radians(oyaw))
        dx, dy = x - ox, y - oy
        return c * dx + s * dy, -s * dx + c * dy, wrap_deg(yaw_deg - oyaw)

    def to_room_frame(self, x: float, y: float, yaw_deg: float) -> tuple[float, float, float]:
        """Inverse of :meth:`to_estimate_frame` (without drift)."""
        ox, oy, oyaw = self.origin
        c, s = math.cos(math.radians(oyaw)), math.sin(math.radians(oyaw))
        return ox + c * x - s * y, oy + s * x + c * y, wrap_deg(yaw_deg + oyaw)

    def update(self, body: DroneBody, dt: float) -> Estimate:
        n = self._n.next
        if self.drift_m_per_sqrt_s > 0:
            k = self.drift_m_per_sqrt_s * math.sqrt(dt)
            self.drift[0] += k * n()
            self.drift[1] += k * n()
        if self.yaw_drift_deg_per_sqrt_s > 0:
            self.drift[2] += self.yaw_drift_deg_per_sqrt_s * math.sqrt(dt) * n()
        x, y, yaw = self.to_estimate_frame(body.x, body.y, body.yaw_deg)
        oyaw = math.radians(self.origin[2])
        c, s = math.cos(oyaw), math.sin(oyaw)
        vx, vy = c * body.vx + s * body.vy, -s * body.vx + c * body.vy
        pn, vn, an = self.position_noise_m, self.velocity_noise_mps, self.attitude_noise_deg
        e = self.estimate
        e.x = x + self.drift[0] + pn * n()
        e.y = y + self.drift[1] + pn * n()
        e.z = body.z + pn * n()
        e.vx = vx + vn * n()
        e.vy = vy + vn * n()
        e.vz = body.vz + vn * n()
        e.roll_deg = body.roll_deg + an * n()
        e.pitch_deg = body.pitch_deg + an * n()
        e.yaw_deg = wrap_deg(yaw + self.drift[2] + an * n())
        return e
