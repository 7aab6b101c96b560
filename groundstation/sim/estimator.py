"""The onboard state estimate: what the Crazyflie's Kalman filter believes, not the truth.

``estimator = "mocap"``: the estimate frame W is the room. Position and velocity come from a
per-axis Kalman filter as the firmware runs it at 100 Hz: the accelerometer (with a bias drawn
at boot and white noise) predicts, external positions correct (``extPosStdDev``, the
``locSrv.extPosStdDev`` parameter). External positions come from the room's motion-capture
system (``extpos_source = "world"``: a mocap bridge feeding the drone at ``mocap_rate_hz``
with ``mocap_latency_ms`` and ``mocap_noise_m``; ``mocap_outages_s`` or
``world.mocap_outage()`` break the feed) and from the radio (cflib's ``cf.extpos``, the
localization port), fused the same way. Without them the estimate drifts on the accelerometer
bias and its variance grows, exactly what makes a real drone with a broken mocap feed wander
and what ``cflib.utils.reset_estimator`` waits on. A measurement is fused when it arrives,
as the firmware does: its age shows as lag.

``"flow"``: the Kalman filter starts at zero where the drone boots, heading along its nose (as
the real flow deck does), and the horizontal position and yaw random-walk away from truth.

``reset()`` is ``kalman.resetEstimation``: the estimate restarts at ``kalman.initialX/Y/Z``
and ``initialYaw`` (radians), with a large variance. The controller only ever sees this
estimate, so drift moves the real drone.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from groundstation.frames import wrap_deg
from groundstation.sim.drone import DroneBody, Estimate
from groundstation.sim.schedule import Periodic, reached
from groundstation.sim.settings import SimSettings

PREDICT_PERIOD_S = 0.01  # the Kalman filter's prediction rate (100 Hz)
RESET_STD_POSITION_M = (
    100.0  # initial position std after a reset (kalman_core: stdDevInitialPosition_xy)
)
RESET_STD_VELOCITY_MPS = 0.01
MAX_POSITION_M = 100.0  # kalman.maxPos: beyond it the filter resets itself
#: The filter's process noise on acceleration (kalman_core: procNoiseAcc_xy, procNoiseAcc_z).
PROCESS_NOISE_ACC_MPS2 = (0.5, 0.5, 1.0)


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
        v: float = self._buf[self._i]
        self._i += 1
        return v


@dataclass
class Axis:
    """One axis of the position/velocity Kalman filter (state p, v; covariance P)."""

    p: float = 0.0
    v: float = 0.0
    pp: float = RESET_STD_POSITION_M**2
    pv: float = 0.0
    vv: float = RESET_STD_VELOCITY_MPS**2

    def reset(self, p: float) -> None:
        self.p, self.v = p, 0.0
        self.pp, self.pv, self.vv = RESET_STD_POSITION_M**2, 0.0, RESET_STD_VELOCITY_MPS**2

    def predict(self, acc: float, dt: float, acc_var: float) -> None:
        self.p += self.v * dt + 0.5 * acc * dt * dt
        self.v += acc * dt
        # P <- F P F' + G q G', F = [[1, dt], [0, 1]], G = [dt^2/2, dt]
        pp = self.pp + 2 * dt * self.pv + dt * dt * self.vv + acc_var * dt**4 / 4
        pv = self.pv + dt * self.vv + acc_var * dt**3 / 2
        vv = self.vv + acc_var * dt * dt
        self.pp, self.pv, self.vv = pp, pv, vv

    def correct(self, z: float, r: float) -> None:
        s = self.pp + r
        kp, kv = self.pp / s, self.pv / s
        innovation = z - self.p
        self.p += kp * innovation
        self.v += kv * innovation
        self.pp, self.pv, self.vv = (
            (1 - kp) * self.pp,
            (1 - kp) * self.pv,
            self.vv - kv * self.pv,
        )


class OnboardEstimator:
    def __init__(self, settings: SimSettings, rng: np.random.Generator, now_s: float = 0.0):
        s = settings
        noise = s.estimate_noise()
        self.position_noise_m = noise["position_noise_m"]
        self.velocity_noise_mps = noise["velocity_noise_mps"]
        self.attitude_noise_deg = noise["attitude_noise_deg"]
        self.drift_m_per_sqrt_s = noise["drift_m_per_sqrt_s"]
        self.yaw_drift_deg_per_sqrt_s = noise["yaw_drift_deg_per_sqrt_s"]
        self.relative_to_boot = s.estimator == "flow"
        self.fused = s.estimator == "mocap"
        self._n = NormalStream(rng)
        self.origin = (0.0, 0.0, 0.0)  # room x, y, yaw_deg of the estimate frame
        self.drift = [0.0, 0.0, 0.0]  # x, y (m), yaw (deg)
        self.estimate = Estimate()
        # Kalman filter (mocap)
        self.axes = [Axis(), Axis(), Axis()]
        self.acc_noise_mps2 = s.imu_accel_noise_mps2
        bias = rng.standard_normal(3) * s.imu_accel_bias_mps2
        self.acc_bias_mps2 = (float(bias[0]), float(bias[1]), float(bias[2]) / 3.0)
        self.ext_std_m = 0.01  # locSrv.extPosStdDev
        self.time_s = now_s  # the clock's reading: schedules fall due the same wherever it started
        self._next_predict_s: float | None = None  # None: the first predict spans one step
        self._acc_sum = [0.0, 0.0, 0.0]
        self._acc_n = 0
        # the room's mocap feed
        self.feed_world = self.fused and s.extpos_source == "world"
        self.feed_period_s = 1.0 / s.mocap_rate_hz
        self.feed_latency_s = s.mocap_latency_ms / 1000.0
        self.feed_noise_m = s.mocap_noise_m
        self.feed_outages: list[tuple[float, float]] = [
            (a, a + d) for a, d in s.mocap_outages_s
        ]  # relative to start_feed()
        self._feed_t0: float | None = None
        self._feed_schedule: Periodic | None = None
        self._in_flight: deque[tuple[float, tuple[float, float, float]]] = deque()
        self.initial = (0.0, 0.0, 0.0, 0.0)  # kalman.initialX/Y/Z (m), initialYaw (rad)
        self.last_external: tuple[float, float, float] | None = None
        self.last_external_quat: tuple[float, float, float, float] | None = None
        self.last_external_s: float | None = None
        self.external_count = 0
        self.resets = 0

    # ---- frames ----------------------------------------------------------------------------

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

    # ---- inputs -------------------------------------------------------------------------------

    def reset(self, body: DroneBody) -> None:
        """kalman.resetEstimation: restart at kalman.initial*; a flow estimate restarts at the
        drone (the initial pose then says where that is)."""
        ix, iy, iz, iyaw = self.initial
        self.resets += 1
        if self.relative_to_boot:
            # The estimate frame is placed so the drone reads (ix, iy) heading iyaw.
            yaw_room = body.yaw_deg - math.degrees(iyaw)
            c, s = math.cos(math.radians(yaw_room)), math.sin(math.radians(yaw_room))
            self.origin = (body.x - (c * ix - s * iy), body.y - (s * ix + c * iy), yaw_room)
            self.drift = [0.0, 0.0, 0.0]
            return
        self.drift = [0.0, 0.0, 0.0]
        for axis, p in zip(self.axes, (ix, iy, iz)):
            axis.reset(p)
        if not self.fused:
            return
        # A mocap world's estimate frame is the room; the initial yaw only seeds the
        # attitude, which the (simulated) attitude filter corrects at once.

    def seed(self, body: DroneBody) -> None:
        """Start converged on the truth (a world that boots already flying)."""
        for axis, p, v in zip(self.axes, (body.x, body.y, body.z), (body.vx, body.vy, body.vz)):
            axis.reset(p)
            axis.v = v
            axis.pp = self.ext_std_m**2
        self.update(body, 1e-3)

    def start_feed(self, now_s: float) -> None:
        """The room's mocap system starts streaming (when the world starts)."""
        self._feed_t0 = now_s
        self._feed_schedule = Periodic(self.feed_period_s, now_s)

    def mocap_outage(self, duration_s: float) -> None:
        """Break the room's mocap feed for ``duration_s`` from now (a runtime fault)."""
        self.feed_outages.append(
            (
                self.time_s - (self._feed_t0 or 0.0),
                self.time_s - (self._feed_t0 or 0.0) + duration_s,
            )
        )

    def external_position(self, x: float, y: float, z: float, std_m: float | None = None) -> None:
        """An external position measurement (the localization port, or the room's feed)."""
        if not all(math.isfinite(v) for v in (x, y, z)):
            return  # the firmware's outlier checks would drop it; a NaN must never poison P
        self.last_external = (x, y, z)
        self.last_external_s = self.time_s
        self.external_count += 1
        if not self.fused:
            return
        r = (self.ext_std_m if std_m is None else std_m) ** 2
        for axis, value in zip(self.axes, (x, y, z)):
            axis.correct(value, r)

    def external_pose(
        self, x: float, y: float, z: float, quat: tuple[float, float, float, float]
    ) -> None:
        self.last_external_quat = quat
        self.external_position(x, y, z)

    # ---- the update -------------------------------------------------------------------------

    def update(self, body: DroneBody, dt: float, now_s: float | None = None) -> Estimate:
        """One physics step of ``dt`` ending at ``now_s`` (the world's time; None: ``dt`` on)."""
        self.time_s = self.time_s + dt if now_s is None else now_s
        n = self._n.next
        e = self.estimate
        an = self.attitude_noise_deg
        if self.fused:
            self._update_fused(body, dt)
            e.roll_deg = body.roll_deg + an * n()
            e.pitch_deg = body.pitch_deg + an * n()
            e.yaw_deg = wrap_deg(body.yaw_deg + an * n())
            return e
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
        pn, vn = self.position_noise_m, self.velocity_noise_mps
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

    def _update_fused(self, body: DroneBody, dt: float) -> None:
        t = self.time_s
        self._acc_sum[0] += body.ax
        self._acc_sum[1] += body.ay
        self._acc_sum[2] += body.az
        self._acc_n += 1
        if self._next_predict_s is None or reached(t, self._next_predict_s):
            span = dt if self._next_predict_s is None else PREDICT_PERIOD_S
            self._next_predict_s = t + PREDICT_PERIOD_S
            n = self._n.next
            k = 1.0 / max(self._acc_n, 1)
            noise = self.acc_noise_mps2
            for i, axis in enumerate(self.axes):
                acc = self._acc_sum[i] * k + self.acc_bias_mps2[i] + noise * n()
                axis.predict(acc, span, PROCESS_NOISE_ACC_MPS2[i] ** 2)
                if abs(axis.p) > MAX_POSITION_M:  # the filter gives up and restarts
                    axis.reset(0.0)
            self._acc_sum = [0.0, 0.0, 0.0]
            self._acc_n = 0
        if self.feed_world and self._feed_t0 is not None:
            self._feed(body, t)
        e = self.estimate
        e.x, e.y, e.z = self.axes[0].p, self.axes[1].p, self.axes[2].p
        e.vx, e.vy, e.vz = self.axes[0].v, self.axes[1].v, self.axes[2].v

    def _feed(self, body: DroneBody, t: float) -> None:
        if self._feed_schedule is not None and self._feed_schedule.take(t):
            rel = t - (self._feed_t0 or 0.0)
            if not any(a <= rel < b for a, b in self.feed_outages):
                n = self._n.next
                fn = self.feed_noise_m
                sample = (body.x + fn * n(), body.y + fn * n(), body.z + fn * n())
                self._in_flight.append((t + self.feed_latency_s, sample))
        while self._in_flight and reached(t, self._in_flight[0][0]):
            _, (x, y, z) = self._in_flight.popleft()
            self.external_position(x, y, z)

    # ---- what the log variables show ---------------------------------------------------------

    def variance(self, axis: int) -> float:
        """kalman.varPX/PY/PZ (m^2): the filter's position variance (a fixed figure for flow)."""
        if self.fused:
            return self.axes[axis].pp
        return self.position_noise_m**2
