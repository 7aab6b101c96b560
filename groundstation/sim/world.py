"""SimWorld: one simulated room with one simulated Crazyflie, stepped in clock time.

The world owns the truth (``DroneModel``), the firmware that flies it (``SimFirmware``), the
radio link to it (``SimLink``), the wind and the onboard estimate. ``start()`` runs physics on a
daemon thread that follows ``clock.now()`` in fixed substeps (``physics_step_s``) and sleeps in
between, so a ``ScaledClock(k)`` runs the same world k times faster and an idle world costs
almost nothing. Tests that do not need cflib step it synchronously with ``advance()``.

Ground truth for the pipeline: ``truth()`` (a ``records.SimTruth``), ``attached``, ``crashed``,
``attach_error_cm`` (gear-to-target horizontal error when the magnet caught) and
``pose_at(t)`` (the camera renders from it).
"""

from __future__ import annotations

import bisect
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.clock import Clock, MonotonicClock
from groundstation.frames import (
    CameraMount,
    Pose,
    PoseError,
    ceiling_target_pose,
    rpy_to_matrix,
    true_error,
)
from groundstation.records import SimTruth
from groundstation.sim.drone import Battery, DroneModel
from groundstation.sim.estimator import NormalStream, OnboardEstimator
from groundstation.sim.faults import SimLink
from groundstation.sim.firmware import SimFirmware
from groundstation.sim.floor import Touchdown
from groundstation.sim.memory import NonVolatile
from groundstation.sim.protocol import make_header
from groundstation.sim.registry import unregister_world
from groundstation.sim.settings import SimSettings

log = logging.getLogger(__name__)

HISTORY_S = 2.0
MAX_STEPS_PER_BATCH = 100
IDLE_STEPS = 2  # physics steps per wake-up when nothing arrives (keeps an idle world cheap)


@dataclass(frozen=True)
class SimGeometry:
    """Where things sit on the drone: the perch gear contact point and the camera mount (B)."""

    gear_b_m: np.ndarray
    mount: CameraMount

    @classmethod
    def default(cls) -> SimGeometry:
        return cls(
            np.array([0.0, 0.0, 0.035]), CameraMount.from_tilt((0.0, 0.0, 0.0), (0.0, 0.0, 0.02))
        )

    @classmethod
    def from_profile(cls, profile: Any) -> SimGeometry:
        mount = CameraMount.from_tilt(
            tuple(profile.camera.mount.tilt_rpy_deg), tuple(profile.camera.mount.position_m)
        )
        return cls(np.asarray(profile.gear.position_m, float), mount)


@dataclass
class WorldStats:
    steps: int = 0
    lag_skips: int = 0
    lag_skipped_s: float = 0.0  # clock time jumped over without simulating it
    lag_skipped_flying_s: float = 0.0  # of which with the motors running
    busy_wall_s: float = 0.0  # wall time spent stepping
    started_wall_s: float | None = None
    started_sim_s: float | None = None
    events: list[tuple[float, str]] = field(default_factory=list)

    def max_real_time_factor(self, step_s: float) -> float:
        """Simulated seconds one wall second of stepping could produce (CPU-bound ceiling)."""
        return self.steps * step_s / self.busy_wall_s if self.busy_wall_s > 0 else math.inf


class Wind:
    """Steady wind plus Ornstein-Uhlenbeck gusts per axis (seeded)."""

    def __init__(self, s: SimSettings, normals: NormalStream):
        self.mean = list(s.wind_mean_mps)
        self.gust_std_mps = s.wind_gust_std_mps
        self.tau_s = s.wind_gust_time_constant_s
        self.v = list(self.mean)
        self._n = normals

    def step(self, dt: float) -> tuple[float, float, float]:
        if self.gust_std_mps <= 0:
            self.v = list(self.mean)
        else:
            a = dt / self.tau_s
            k = self.gust_std_mps * math.sqrt(2.0 * a)
            for i in range(3):
                scale = 0.3 if i == 2 else 1.0  # gusts are mostly horizontal indoors
                self.v[i] += -(self.v[i] - self.mean[i]) * a + scale * k * self._n.next()
        return self.v[0], self.v[1], self.v[2]


#: CPython hands the GIL between busy threads every 5 ms of wall time by default.
_WALL_SWITCH_S = 0.005


def _scale_thread_switching(scale: float) -> None:
    """Keep thread hand-overs as frequent in clock time as on the wall.

    The physics thread is busy; cflib's threads and the setpoint sender wait for the GIL up to
    one switch interval. On a clock running ``scale`` times the wall, 5 ms of wall is
    ``5 * scale`` ms of simulated time, a whole 50 Hz setpoint period at scale 4: the simulated
    drone would see a sparser stream than the real one does. Only ever shortened.
    """
    if scale > 1.0:
        sys.setswitchinterval(min(sys.getswitchinterval(), _WALL_SWITCH_S / scale))


class SimWorld:
    """One room, one drone. Thread-safe for readers, fault injection and placement."""

    def __init__(
        self,
        settings: SimSettings | None = None,
        geometry: SimGeometry | None = None,
        clock: Clock | None = None,
        seed: int | None = None,
        name: str | None = None,
    ):
        self.settings = settings or SimSettings()
        self.geometry = geometry or SimGeometry.default()
        self.clock = clock or MonotonicClock()
        self.seed = self.settings.seed if seed is None else seed
        self.name = name
        #: The settings a ``sim://NAME?...`` URI created this world with (None: built in code).
        self.uri_settings: SimSettings | None = None
        s = self.settings
        seeds = np.random.SeedSequence(self.seed).spawn(4)
        self._rng_estimate = np.random.default_rng(seeds[0])
        self._rng_wind = np.random.default_rng(seeds[1])
        self.link = SimLink(self.clock, s, np.random.default_rng(seeds[2]))
        self.rng_camera = np.random.default_rng(seeds[3])
        self.target_pose: Pose = ceiling_target_pose(
            s.target_position_m[0], s.target_position_m[1], s.ceiling_height_m, s.target_yaw_deg
        )
        self.drone = DroneModel(s, self.geometry.gear_b_m, s.target_position_m, s.ceiling_height_m)
        self.wind = Wind(s, NormalStream(self._rng_wind))
        self.stats = WorldStats()
        #: EEPROM and stored parameters: they survive ``reboot()``, as on the real board.
        self.nonvolatile = NonVolatile()
        self.time_s = self.clock.now()
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._hist_t: list[float] = []
        self._hist_x: list[tuple[float, ...]] = []
        self._booted = False
        self._boot(first=True)

    @classmethod
    def from_profile(
        cls, profile: Any, clock: Clock | None = None, seed: int | None = None
    ) -> SimWorld:
        return cls(profile.sim, SimGeometry.from_profile(profile), clock=clock, seed=seed)

    # ---- boot / reboot --------------------------------------------------------------------

    def _boot(self, first: bool) -> None:
        s = self.settings
        if first:
            x, y, z = s.start_position_m
            if s.start_flying and z > 0:
                self.drone.hover_at(x, y, z, s.start_yaw_deg)
            else:
                self.drone.place(x, y, z, s.start_yaw_deg)
            self.battery = Battery(s)
        self.estimator = OnboardEstimator(s, self._rng_estimate, self.time_s)
        self.estimator.reset(self.drone.body)
        if s.start_flying and not self.drone.body.on_floor:
            self.estimator.seed(self.drone.body)
        if self._booted:  # a reboot: the room's mocap keeps streaming
            self.estimator.time_s = self.time_s
            self.estimator.start_feed(self.time_s)
        self.firmware = SimFirmware(
            s,
            self.drone,
            self.estimator,
            self.battery,
            send=self.link.send_down,
            boot_time_s=self.time_s,
            rssi=lambda: abs(self.link.rssi_dbm),
            connected=lambda: self.link.attached and self.link.is_up(),
            nonvolatile=self.nonvolatile,
        )
        if first and s.start_flying and s.start_position_m[2] > 0:
            self.firmware.boot_hovering(self.time_s)

    def reboot(self, outage_s: float = 1.0) -> None:
        """Power-cycle the Crazyflie: motors stop at once, firmware state (locked, crashed,
        log blocks, parameters) resets, and the radio is silent while it boots."""
        with self._lock:
            b = self.drone.body
            b.thrust_n = b.thrust_cmd = 0.0
            b.broken = b.broken and b.crashed
            self._boot(first=False)
            self.firmware.print_boot_banner()  # lost unless a client listens (as on the drone)
            self._event("rebooted")
        if outage_s > 0:
            self.link.start_outage(outage_s)

    def place(self, x_m: float, y_m: float, z_m: float = 0.0, yaw_deg: float = 0.0) -> None:
        """Pick the drone up and put it down at rest (clears a crash; does not reboot)."""
        with self._lock:
            self.drone.place(x_m, y_m, z_m, yaw_deg)
            self._event(f"placed at ({x_m:.2f}, {y_m:.2f}, {z_m:.2f}) yaw {yaw_deg:.0f}")

    def send_crtp(self, port: int, channel: int, data: bytes) -> None:
        """Hand a CRTP packet straight to the firmware, bypassing the radio (scripted tests)."""
        with self._lock:
            self.firmware.handle(make_header(port, channel), bytes(data), self.time_s)

    def mocap_outage(self, duration_s: float) -> None:
        """Break the room's motion-capture feed for ``duration_s`` (the estimate drifts)."""
        with self._lock:
            self.estimator.mocap_outage(duration_s)
            self._event(f"mocap feed lost for {duration_s:.1f} s")

    def set_wind(
        self, mean_mps: tuple[float, float, float] | None = None, gust_std_mps: float | None = None
    ) -> None:
        with self._lock:
            if mean_mps is not None:
                self.wind.mean = list(mean_mps)
            if gust_std_mps is not None:
                self.wind.gust_std_mps = float(gust_std_mps)

    # ---- stepping -------------------------------------------------------------------------

    def _event(self, text: str) -> None:
        self.stats.events.append((self.time_s, text))
        log.info("sim world %s: %s", self.name or "", text)

    @property
    def time_s(self) -> float:
        """The world's clock time (s), at the end of the last physics step."""
        return self._time_s

    @time_s.setter
    def time_s(self, value_s: float) -> None:
        # Steps count from here: t = origin + n * dt rounds once, where summing dt would drift
        # with the count and the clock's magnitude (sim/schedule.py).
        self._time_s = self._time_origin_s = value_s
        self._steps_since_origin = 0

    def _step(self, dt: float) -> None:
        self._steps_since_origin += 1
        t = self._time_origin_s + self._steps_since_origin * dt
        self._time_s = t
        fw = self.firmware
        for header, data in self.link.pop_up(t):
            fw.handle(header, data, t)
        body = self.drone.body
        wind = self.wind.step(dt)
        self.estimator.update(body, dt, t)
        pwm = fw.tick(t, dt)
        battery = self.battery
        events = self.drone.step(pwm, wind, dt, battery.voltage_v, fw.stabilizer.control.thrust)
        battery.step(body.motor_force_n, dt, t)
        self.link.tick(t)
        self._hist_t.append(t)
        self._hist_x.append((body.x, body.y, body.z, body.roll_deg, body.pitch_deg, body.yaw_deg))
        if len(self._hist_t) > 2 * HISTORY_S / dt:
            cut = len(self._hist_t) // 2
            del self._hist_t[:cut]
            del self._hist_x[:cut]
        self.stats.steps += 1
        if events.attached:
            self._event(f"perched, gear {self.drone.attach_error_cm:.1f} cm from the target centre")
        if events.detached:
            self._event("fell off the magnet")
        if events.crashed:
            self._event(f"crashed: {events.crashed}")
        if events.touchdown is not None and events.touchdown.outcome != Touchdown.LANDED:
            self._event(events.touchdown.description)

    def advance(self, duration_s: float) -> None:
        """Step synchronously by ``duration_s`` of simulated time (world not running)."""
        if self._thread is not None:
            raise RuntimeError("SimWorld.advance() while the world thread runs; stop() it first")
        dt = self.settings.physics_step_s
        n = round(duration_s / dt)
        t0 = time.perf_counter()
        with self._lock:
            if not self._booted:
                self._booted = True
                self.link.schedule_from_settings(self.time_s)
                self.estimator.time_s = self.time_s
                self.estimator.start_feed(self.time_s)
            for _ in range(n):
                self._step(dt)
        self.stats.busy_wall_s += time.perf_counter() - t0

    def start(self) -> None:
        """Run physics on a thread that follows the clock (idempotent)."""
        if self._thread is not None:
            return
        with self._lock:
            now = self.clock.now()
            if not self._booted:
                self._booted = True
                self.time_s = now
                self.firmware.boot_time_s = now
                self.link.schedule_from_settings(now)
                self.estimator.time_s = now
                self.estimator.start_feed(now)
                if self.settings.start_flying and self.settings.start_position_m[2] > 0:
                    self.firmware.boot_hovering(now)
            elif now > self.time_s:
                self.time_s = now  # time stood still while stopped
        self.stats.started_wall_s = time.monotonic()
        self.stats.started_sim_s = self.time_s
        _scale_thread_switching(getattr(self.clock, "scale", 1.0))
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"sim-world-{self.name or ''}", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        self.link.uplink.wake()
        self.link.downlink.wake()

    @property
    def running(self) -> bool:
        return self._thread is not None

    def _run(self) -> None:
        dt = self.settings.physics_step_s
        scale = max(float(getattr(self.clock, "scale", 1.0)), 1e-9)
        try:
            while not self._stop.is_set():
                now = self.clock.now()
                if now - self.time_s > self.settings.max_lag_s:
                    with self._lock:
                        skipped_s = now - dt - self.time_s
                        self.stats.lag_skipped_s += skipped_s
                        if self.drone.body.thrust_cmd > 0:
                            self.stats.lag_skipped_flying_s += skipped_s
                        self.time_s = now - dt
                    self.stats.lag_skips += 1
                t0 = time.perf_counter()
                n = 0
                while self.time_s + dt <= now and n < 10 * MAX_STEPS_PER_BATCH:
                    with self._lock:
                        for _ in range(MAX_STEPS_PER_BATCH):
                            if self.time_s + dt > now:
                                break
                            self._step(dt)
                            n += 1
                self.stats.busy_wall_s += time.perf_counter() - t0
                # Sleep a couple of steps, but wake at once when cflib sends something so
                # requests are answered within a step of their arrival.
                wake_at = self.time_s + IDLE_STEPS * dt
                due = self.link.uplink.next_due_s()
                if due is not None:
                    wake_at = min(wake_at, max(due, self.time_s + dt))
                wait_clock_s = wake_at - self.clock.now()
                if wait_clock_s > 0 and not self._stop.is_set():
                    self.link.uplink.wait_for_put(max(wait_clock_s / scale, 2e-4))
        except Exception:  # a physics bug must be loud, not a silently frozen drone
            log.exception("sim world thread crashed")
            raise

    # ---- truth ------------------------------------------------------------------------------

    @property
    def attached(self) -> bool:
        return self.drone.body.attached

    @property
    def crashed(self) -> bool:
        return self.drone.body.crashed

    @property
    def attach_error_cm(self) -> float | None:
        return self.drone.attach_error_cm

    @property
    def crash_reason(self) -> str | None:
        return self.drone.crash_reason

    def truth(self) -> SimTruth:
        with self._lock:
            b = self.drone.body
            t, state = self.time_s, (b.x, b.y, b.z, b.roll_deg, b.pitch_deg, b.yaw_deg)
            attached, crashed = b.attached, b.crashed
        pose = Pose(np.array(state[:3]), rpy_to_matrix(*state[3:]))
        error = true_error(pose, self.target_pose, self.geometry.gear_b_m)
        return SimTruth(t, *state, error=error, attached=attached, crashed=crashed)

    def pose_at(self, t_s: float) -> Pose:
        """True drone pose at clock time ``t_s`` (interpolated; clamped to the kept history)."""
        with self._lock:
            times, states = self._hist_t, self._hist_x
            state: tuple[float, ...]
            if not times:
                b = self.drone.body
                state = (b.x, b.y, b.z, b.roll_deg, b.pitch_deg, b.yaw_deg)
            else:
                i = bisect.bisect_left(times, t_s)
                if i <= 0:
                    state = states[0]
                elif i >= len(times):
                    state = states[-1]
                else:
                    t0, t1 = times[i - 1], times[i]
                    w = (t_s - t0) / (t1 - t0) if t1 > t0 else 1.0
                    a, b2 = states[i - 1], states[i]
                    yaw = a[5] + w * ((b2[5] - a[5] + 180.0) % 360.0 - 180.0)
                    state = tuple(a[k] + w * (b2[k] - a[k]) for k in range(5)) + (yaw,)
        return Pose(np.array(state[:3], float), rpy_to_matrix(*state[3:]))

    def true_error_at(self, t_s: float) -> PoseError:
        return true_error(self.pose_at(t_s), self.target_pose, self.geometry.gear_b_m)

    def close(self) -> None:
        self.stop()
        unregister_world(self)
