"""A tiny kinematic world for planner tests: a point drone, a ceiling target, ideal estimates.

Not the project's simulator: just enough physics to close the loop around the pure planner.
Position setpoints are followed with a first-order lag (``tau_s = 0`` follows instantly),
attitude setpoints accelerate the drone vertically in proportion to thrust above hover, the
magnet attaches when the gear touches the ceiling within ``magnet_radius_m`` of the target centre
(and ``magnet_works``), and the estimate is the exact drone-to-target error from geometry
(``frames.true_error``), delivered at the camera rate with a fixed age, only while a marker would
be visible.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation import records
from groundstation.frames import Pose, PoseError, ceiling_target_pose, true_error, wrap_deg
from groundstation.planner import Phase, Planner, PlannerInputs

GRAVITY_MPS2 = 9.81
GEAR_B_M = np.array([0.0, 0.0, 0.035])


@dataclass
class World:
    ceiling_m: float = 2.0
    target_xy_m: tuple[float, float] = (0.0, 0.0)
    target_yaw_deg: float = 0.0
    pos_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_deg: float = 0.0
    vel_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tau_s: float = 0.0  # position-setpoint lag (0 = instant)
    frozen: bool = False  # the drone ignores commands (stuck, or a test holding it still)
    hover_thrust: float = 44000.0
    logs_thrust: bool = False  # the state carries thrust_cmd (hover_thrust while flying level)
    magnet_radius_m: float = 0.025
    magnet_works: bool | list[bool] = True  # per attempt when a list
    frame_rate_hz: float = 30.0
    estimate_age_s: float = 0.05
    large_range_m: float = 1.8  # large marker visible up to this gear-to-target distance
    large_min_m: float = 0.10  # ... and beyond this (it overfills the view when closer)
    small_range_m: float = 0.30
    half_fov_deg: float = 60.0
    visible: bool = True  # master switch: False hides the target
    battery_v: float = 3.9
    battery_low: bool = False
    crashed: bool = False
    link_ok: bool = True
    link_riding_out: bool = False  # the radio reconnects through an outage (with link_ok False)
    state_delay_s: float = 0.0  # age of the state estimate
    drone_state_missing: bool = False
    # Bookkeeping.
    now_s: float = 0.0
    attached: bool = False
    motors_on: bool = True
    mode: object = None
    land_start_s: float = 0.0
    land_start_z_m: float = 0.0
    contacts: int = 0
    _touching: bool = False
    _frame_index: int = 0
    _last_frame_s: float = -1.0
    _estimate: records.EstimateRecord | None = None
    commands: list[records.Command] = field(default_factory=list)

    # ---- geometry ----
    def target(self) -> Pose:
        return ceiling_target_pose(*self.target_xy_m, self.ceiling_m, self.target_yaw_deg)

    def drone_pose(self) -> Pose:
        x_m, y_m, z_m = (float(v) for v in self.pos_m)
        return Pose.from_xyz_rpy(x_m, y_m, z_m, 0.0, 0.0, self.yaw_deg)

    def truth(self) -> PoseError:
        return true_error(self.drone_pose(), self.target(), GEAR_B_M)

    def gear_z_m(self) -> float:
        return float(self.pos_m[2] + GEAR_B_M[2])

    def horizontal_miss_m(self) -> float:
        e = self.truth()
        return math.hypot(e.x_cm, e.y_cm) / 100.0

    def _stage(self) -> int | None:
        if not self.visible:
            return None
        e = self.truth()
        dist_m = e.z_cm / 100.0
        if dist_m <= 0:
            return None
        off_deg = math.degrees(math.atan2(e.horizontal_cm / 100.0, dist_m))
        if off_deg > self.half_fov_deg:
            return None
        large = self.large_min_m <= dist_m <= self.large_range_m
        small = dist_m <= self.small_range_m
        if large and small:
            return 2
        return 1 if large else (3 if small else None)

    def flying(self) -> bool:
        """The firmware's supervisor bit: motors running (here: commanded since the start, or
        started in the air). Standing on the floor before the first command it is False."""
        return self.motors_on and (bool(self.commands) or self.pos_m[2] > 0.0)

    # ---- inputs ----
    def _update_camera(self) -> None:
        period_s = 1.0 / self.frame_rate_hz
        if self.now_s - self._last_frame_s < period_s - 1e-9:
            return
        self._last_frame_s = self.now_s
        self._frame_index += 1
        stage = self._stage()
        capture_s = self.now_s - self.estimate_age_s
        if stage is None:
            self._estimate = None
            return
        tracks = {
            "large": records.TrackState(
                "large",
                records.TrackStatus.MEASURED if stage in (1, 2) else records.TrackStatus.LOST,
                None,
                None,
            ),
            "small": records.TrackState(
                "small",
                records.TrackStatus.MEASURED if stage in (2, 3) else records.TrackStatus.LOST,
                None,
                None,
            ),
        }
        self._estimate = records.EstimateRecord(
            frame_index=self._frame_index,
            capture_time_s=capture_s,
            stage=stage,
            tracks=tracks,
            merged=None,
        )

    def inputs(self) -> PlannerInputs:
        self._update_camera()
        est = self._estimate
        if est is not None:
            # The estimator predicts to now: an ideal one gives the true error of now.
            est = records.EstimateRecord(
                frame_index=est.frame_index,
                capture_time_s=est.capture_time_s,
                stage=est.stage,
                tracks=est.tracks,
                merged=self.truth(),
                predicted_to_s=self.now_s,
            )
        drone = None
        if not self.drone_state_missing:
            (x_m, y_m, z_m), (vx, vy, vz) = map(float, self.pos_m), map(float, self.vel_mps)
            thrust = None
            if self.logs_thrust:
                last = self.mode
                thrust = (
                    float(last.thrust)
                    if isinstance(last, records.AttitudeSetpoint)
                    else self.hover_thrust
                )
            drone = records.DroneState(
                self.now_s - self.state_delay_s,
                x_m,
                y_m,
                z_m,
                vx,
                vy,
                vz,
                0.0,
                0.0,
                self.yaw_deg,
                thrust_cmd=thrust,
            )
        battery = records.BatteryState(
            self.now_s,
            self.battery_v,
            "low_power" if self.battery_low else "battery",
            self.battery_low,
        )
        supervisor = records.SupervisorState(
            self.now_s, True, True, False, True, self.flying(), False, False, self.crashed
        )
        return PlannerInputs(
            self.now_s, drone, est, battery, supervisor, self.link_ok, self.link_riding_out
        )

    # ---- physics ----
    def _magnet_ok(self) -> bool:
        if isinstance(self.magnet_works, list):
            i = min(self.contacts, len(self.magnet_works)) - 1
            return self.magnet_works[max(i, 0)]
        return self.magnet_works

    def apply(self, command: records.Command | None, dt_s: float) -> None:
        """Advance the drone by ``dt_s`` under ``command`` (None = the previous one)."""
        if command is not None:
            self.commands.append(command)
            self.mode = command
            if isinstance(command, records.Land):
                self.land_start_s = self.now_s
                self.land_start_z_m = float(self.pos_m[2])
            elif isinstance(command, records.StopMotors):
                self.motors_on = False
        last = self.mode
        self.now_s += dt_s
        if self.frozen:
            self.vel_mps[:] = 0.0
            return
        if self.attached:
            self.vel_mps[:] = 0.0
            return
        if not self.motors_on:
            self._fall(dt_s)
            return
        if isinstance(last, records.PositionSetpoint):
            self._follow(np.array([last.x_m, last.y_m, last.z_m]), last.yaw_deg, dt_s)
        elif isinstance(last, records.AttitudeSetpoint):
            acc = GRAVITY_MPS2 * (last.thrust / self.hover_thrust - 1.0)
            self.vel_mps[2] += acc * dt_s
            self.pos_m += self.vel_mps * dt_s
            self._ceiling_contact()
        elif isinstance(last, records.Land):
            frac = min(1.0, (self.now_s - self.land_start_s) / last.duration_s)
            z = self.land_start_z_m + (last.height_m - self.land_start_z_m) * frac
            self.vel_mps[:] = 0.0
            self.vel_mps[2] = (z - self.pos_m[2]) / dt_s
            self.pos_m[2] = z
        if self.pos_m[2] < 0.0:  # the floor stops it (and its vertical speed)
            self.pos_m[2] = 0.0
            self.vel_mps[2] = max(self.vel_mps[2], 0.0)

    def _follow(self, sp_m: np.ndarray, sp_yaw_deg: float, dt_s: float) -> None:
        old = self.pos_m.copy()
        if self.tau_s <= 0:
            self.pos_m = sp_m.copy()
            self.yaw_deg = sp_yaw_deg
        else:
            k = 1.0 - math.exp(-dt_s / self.tau_s)
            self.pos_m = self.pos_m + (sp_m - self.pos_m) * k
            self.yaw_deg = wrap_deg(self.yaw_deg + wrap_deg(sp_yaw_deg - self.yaw_deg) * k)
        self.vel_mps = (self.pos_m - old) / dt_s
        self._ceiling_contact()

    def _ceiling_contact(self) -> None:
        if self.gear_z_m() < self.ceiling_m - 1e-9:
            self._touching = False
            return
        self.pos_m[2] = self.ceiling_m - GEAR_B_M[2]
        self.vel_mps[2] = min(self.vel_mps[2], 0.0)
        if not self._touching:
            self.contacts += 1  # one touch, however many ticks it lasts
        self._touching = True
        if self.horizontal_miss_m() <= self.magnet_radius_m and self._magnet_ok():
            self.attached = True
            self.vel_mps[:] = 0.0

    def _fall(self, dt_s: float) -> None:
        if self.pos_m[2] <= 0.0:
            self.vel_mps[:] = 0.0
            return
        self.vel_mps[2] -= GRAVITY_MPS2 * dt_s
        self.pos_m += self.vel_mps * dt_s
        if self.pos_m[2] <= 0.0:
            self.pos_m[2] = 0.0
            self.vel_mps[:] = 0.0


class DelayedNoisyWorld(World):
    """The estimate is the error of ``estimate_age_s`` ago plus noise; some frames are lost."""

    def __init__(
        self,
        *,
        seed: int,
        noise_cm: float,
        noise_deg: float,
        drop_rate: float,
        gust_mps: float = 0.0,
        wind_drift_mps: tuple[float, float] = (0.0, 0.0),
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.rng = np.random.default_rng(seed)
        self.noise_cm, self.noise_deg, self.drop_rate = noise_cm, noise_deg, drop_rate
        self.gust_mps = gust_mps
        self.wind_drift_mps = np.array(wind_drift_mps, dtype=float)
        self._gust = np.zeros(2)
        self.history: deque[tuple[float, PoseError]] = deque(maxlen=200)
        self._frame: tuple[int, float, int, PoseError] | None = None
        self._frame_count = 0
        self._next_frame_s = 0.0

    def apply(self, command: records.Command | None, dt_s: float) -> None:
        """As World.apply, plus a steady drift and a horizontal gust (Ornstein-Uhlenbeck with a
        1 s correlation time and ``gust_mps`` standard deviation)."""
        super().apply(command, dt_s)
        if not self.attached and not self.frozen and self.pos_m[2] > 0:
            if self.gust_mps > 0:
                self._gust += -self._gust * dt_s + self.gust_mps * np.sqrt(2 * dt_s) * (
                    self.rng.normal(size=2)
                )
            self.pos_m[:2] += (self._gust + self.wind_drift_mps) * dt_s

    def inputs(self) -> PlannerInputs:
        self.history.append((self.now_s, self.truth()))
        if self.now_s >= self._next_frame_s - 1e-9:
            self._next_frame_s = self.now_s + 1.0 / self.frame_rate_hz
            self._frame_count += 1
            stage = self._stage()
            capture_s = self.now_s - self.estimate_age_s
            past = min(self.history, key=lambda h: abs(h[0] - capture_s))[1]
            if stage is not None and self.rng.random() >= self.drop_rate:
                n = self.rng.normal(size=4)
                error = PoseError(
                    past.x_cm + self.noise_cm * n[0],
                    past.y_cm + self.noise_cm * n[1],
                    past.z_cm + self.noise_cm * n[2],
                    past.psi_deg + self.noise_deg * n[3],
                )
                self._frame = (self._frame_count, capture_s, stage, error)
        inp = super().inputs()
        est = None
        if self._frame is not None and self.now_s - self._frame[1] < 0.25:
            index, capture_s, stage, error = self._frame
            track = records.TrackState("large", records.TrackStatus.MEASURED, error, error)
            est = records.EstimateRecord(index, capture_s, stage, {"large": track}, error)
        return PlannerInputs(inp.now_s, inp.drone, est, inp.battery, inp.supervisor, inp.link_ok)


def fly(
    world: World,
    planner: Planner,
    until_s: float,
    stop_when: Callable[[Planner, World, records.PlannerTick], bool] | None = None,
) -> list[records.PlannerTick]:
    """Run the closed loop at the planner rate from ``world.now_s`` (start() if not started)."""
    dt_s = 1.0 / planner.settings.rate_hz
    ticks = []
    if planner.phase is None:
        tick = planner.start(world.inputs())
        ticks.append(tick)
        world.apply(tick.command, dt_s)
    end_s = world.now_s + until_s
    while world.now_s < end_s - 1e-9 and not planner.done:
        tick = planner.step(world.inputs())
        ticks.append(tick)
        world.apply(tick.command, dt_s)
        if stop_when is not None and stop_when(planner, world, tick):
            break
    if planner.done:  # one more tick so a terminal StopMotors is applied
        world.apply(None, dt_s)
    return ticks


def step(world: World, planner: Planner, n: int = 1) -> records.PlannerTick:
    """``n`` closed-loop ticks; returns the last."""
    dt_s = 1.0 / planner.settings.rate_hz
    tick = planner.step(world.inputs())
    world.apply(tick.command, dt_s)
    for _ in range(n - 1):
        tick = planner.step(world.inputs())
        world.apply(tick.command, dt_s)
    return tick


def run_until(
    world: World,
    planner: Planner,
    predicate: Callable[[Planner, World], bool],
    max_s: float = 120.0,
) -> list[records.PlannerTick]:
    """Closed-loop ticks until ``predicate(planner, world)``; returns the ticks (fails on timeout)."""
    dt_s = 1.0 / planner.settings.rate_hz
    ticks = []
    if planner.phase is None:
        tick = planner.start(world.inputs())
        ticks.append(tick)
        world.apply(tick.command, dt_s)
    end_s = world.now_s + max_s
    while not predicate(planner, world):
        if world.now_s >= end_s or planner.done:
            raise AssertionError(
                f"condition not reached in {max_s} s (phase {planner.phase}, t={world.now_s:.2f})"
            )
        tick = planner.step(world.inputs())
        ticks.append(tick)
        world.apply(tick.command, dt_s)
    return ticks


def in_phase(phase: Phase) -> Callable[[Planner, World], bool]:
    return lambda planner, world: planner.phase == phase
