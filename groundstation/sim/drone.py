"""The simulated Crazyflie's body: controller response, rotors, battery and contacts.

This is deliberately a *response* model, not a copy of the firmware's PID cascade: the position
loop turns errors into a velocity demand limited like ``posCtlPid.xyVelMax/zVelMax``, the
velocity loop into an acceleration demand, which becomes a tilt (limited like rLimit/pLimit)
and a thrust; attitude and rotors follow with first-order lags. The time constants live in
``SimSettings`` so the closed-loop behaviour can be matched to flight logs.

Physics runs in the room frame (the target's frame); the controller only ever sees the
onboard estimate, in the estimate's frame, exactly like the firmware. Plain floats are used in
the hot path because the step runs 500 times per simulated second.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.frames import Pose, rpy_to_matrix, wrap_deg
from groundstation.sim.floor import Impact, Touchdown, floor_impact, tilt_deg
from groundstation.sim.settings import SimSettings

G_MPS2 = 9.81
THRUST_MIN_POSITION = 20000  # posCtlPid.thrustMin: the position controller never goes lower


class Mode(enum.IntEnum):
    """Per-axis setpoint mode (stab_mode_t)."""

    DISABLE = 0
    ABS = 1
    VELOCITY = 2


@dataclass(slots=True)
class ControlTarget:
    """The firmware's setpoint_t, reduced to what the controller reads (estimate frame).

    Angles are right-handed degrees (docs/frames.md); the legacy pitch sign is undone by the
    packet decoders. ``thrust`` is the raw 0..65535 command used when z is disabled.
    """

    mode_x: Mode = Mode.DISABLE
    mode_y: Mode = Mode.DISABLE
    mode_z: Mode = Mode.DISABLE
    mode_roll: Mode = Mode.DISABLE
    mode_pitch: Mode = Mode.DISABLE
    mode_yaw: Mode = Mode.DISABLE
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    az: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    roll_rate_dps: float = 0.0
    pitch_rate_dps: float = 0.0
    yaw_rate_dps: float = 0.0
    thrust: float = 0.0
    timestamp_s: float = 0.0
    source: str = "null"

    @property
    def is_null(self) -> bool:
        return (
            self.mode_x == Mode.DISABLE
            and self.mode_y == Mode.DISABLE
            and self.mode_z == Mode.DISABLE
            and self.thrust <= 0.0
        )

    def copy(self) -> ControlTarget:
        return dataclasses.replace(self)


def null_target(timestamp_s: float = 0.0, source: str = "null") -> ControlTarget:
    return ControlTarget(timestamp_s=timestamp_s, source=source)


@dataclass(slots=True)
class Estimate:
    """What the onboard estimator reports (estimate frame, metres, right-handed degrees)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0


@dataclass(slots=True)
class ControlOutput:
    roll_deg: float
    pitch_deg: float
    yaw_rate_dps: float
    thrust: float  # 0..65535; 0 = motors off


class Controller:
    """Position/velocity/attitude response of the onboard controller (see module docstring)."""

    def __init__(self, settings: SimSettings):
        self.s = settings
        self.velocity_max_xy_mps = settings.velocity_max_xy_mps
        self.velocity_max_z_mps = settings.velocity_max_z_mps
        self.position_tau_xy_s = settings.position_time_constant_xy_s
        self.position_tau_z_s = settings.position_time_constant_z_s
        self.reset()

    def reset(self) -> None:
        self.z_integral_m = 0.0
        self.yaw_des_deg: float | None = None
        self.roll_des_deg = 0.0
        self.pitch_des_deg = 0.0
        self._last_yaw_mode = Mode.DISABLE

    def update(self, t: ControlTarget, est: Estimate, dt: float) -> ControlOutput:
        s = self.s
        if t.is_null:
            self.reset()
            return ControlOutput(0.0, 0.0, 0.0, 0.0)

        # -- horizontal ------------------------------------------------------------------
        if t.mode_x != Mode.DISABLE or t.mode_y != Mode.DISABLE:
            vmax = self.velocity_max_xy_mps
            yaw = math.radians(est.yaw_deg)
            c, sn = math.cos(yaw), math.sin(yaw)
            tvx, tvy = t.vx, t.vy
            if t.source == "hover-body":  # hover setpoints give velocity in the body frame
                tvx, tvy = c * t.vx - sn * t.vy, sn * t.vx + c * t.vy
            if t.mode_x == Mode.ABS:
                vx_des = _clamp((t.x - est.x) / self.position_tau_xy_s + tvx, vmax)
            else:
                vx_des = tvx if t.mode_x == Mode.VELOCITY else 0.0
            if t.mode_y == Mode.ABS:
                vy_des = _clamp((t.y - est.y) / self.position_tau_xy_s + tvy, vmax)
            else:
                vy_des = tvy if t.mode_y == Mode.VELOCITY else 0.0
            ax = (vx_des - est.vx) / s.velocity_time_constant_xy_s + t.ax
            ay = (vy_des - est.vy) / s.velocity_time_constant_xy_s + t.ay
            a_fwd = c * ax + sn * ay
            a_left = -sn * ax + c * ay
            lim = s.tilt_limit_deg
            pitch_des = _clamp(math.degrees(math.atan2(a_fwd, G_MPS2)), lim)
            roll_des = _clamp(-math.degrees(math.atan2(a_left, G_MPS2)), lim)
            self.roll_des_deg, self.pitch_des_deg = roll_des, pitch_des
        else:
            if t.mode_roll == Mode.VELOCITY:
                self.roll_des_deg = _clamp(self.roll_des_deg + t.roll_rate_dps * dt, 60.0)
            else:
                self.roll_des_deg = t.roll_deg
            if t.mode_pitch == Mode.VELOCITY:
                self.pitch_des_deg = _clamp(self.pitch_des_deg + t.pitch_rate_dps * dt, 60.0)
            else:
                self.pitch_des_deg = t.pitch_deg
            roll_des, pitch_des = self.roll_des_deg, self.pitch_des_deg

        # -- yaw -------------------------------------------------------------------------
        if self.yaw_des_deg is None or (
            t.mode_yaw == Mode.VELOCITY and self._last_yaw_mode != Mode.VELOCITY
        ):
            self.yaw_des_deg = est.yaw_deg
        feedforward = 0.0
        if t.mode_yaw == Mode.ABS:
            self.yaw_des_deg = t.yaw_deg
        elif t.mode_yaw == Mode.VELOCITY:
            self.yaw_des_deg = wrap_deg(self.yaw_des_deg + t.yaw_rate_dps * dt)
            feedforward = t.yaw_rate_dps
        self._last_yaw_mode = t.mode_yaw
        yaw_err = wrap_deg(self.yaw_des_deg - est.yaw_deg)
        yaw_rate = _clamp(yaw_err / s.yaw_time_constant_s + feedforward, s.yaw_rate_max_dps)

        # -- vertical --------------------------------------------------------------------
        if t.mode_z != Mode.DISABLE:
            if t.mode_z == Mode.ABS:
                vz_des = (t.z - est.z) / self.position_tau_z_s + t.vz
            else:
                vz_des = t.vz
            vz_des = _clamp(vz_des, self.velocity_max_z_mps)
            err = vz_des - est.vz
            self.z_integral_m = _clamp(self.z_integral_m + err * dt, 0.5)
            az = (
                err / s.velocity_time_constant_z_s
                + s.z_integral_gain_per_s2 * self.z_integral_m
                + t.az
            )
            tilt = math.cos(math.radians(est.roll_deg)) * math.cos(math.radians(est.pitch_deg))
            force = s.mass_kg * (G_MPS2 + az) / max(tilt, 0.5)
            thrust = force / newton_per_thrust(s)
            thrust = min(max(thrust, THRUST_MIN_POSITION), s.thrust_max)
        else:
            self.z_integral_m = 0.0
            thrust = min(max(t.thrust, 0.0), s.thrust_max)
        return ControlOutput(roll_des, pitch_des, yaw_rate, thrust)


def newton_per_thrust(s: SimSettings) -> float:
    """Force per unit of the 0..65535 thrust command (linear map through hover)."""
    return s.mass_kg * G_MPS2 / s.hover_thrust


def _clamp(value: float, limit: float) -> float:
    return -limit if value < -limit else min(value, limit)


def ceiling_effect_factor(distance_m: float, s: SimSettings) -> float:
    """T / T_free for rotors ``distance_m`` below a ceiling (grows as the gap closes)."""
    k = s.ceiling_effect_coefficient
    if k <= 0:
        return 1.0
    d = max(distance_m, 1e-4)
    denom = 1.0 - (s.rotor_radius_m / d) ** 2 / k
    if denom <= 1.0 / s.ceiling_effect_max_factor:
        return s.ceiling_effect_max_factor
    return min(1.0 / denom, s.ceiling_effect_max_factor)


class Battery:
    """A 1S LiPo: charge drains with motor current; the voltage sags with it."""

    # (state of charge, open-circuit volts) for a small LiPo under light load.
    _OCV = ((0.0, 3.0), (0.05, 3.3), (0.15, 3.55), (0.5, 3.75), (0.8, 3.95), (1.0, 4.15))

    def __init__(self, s: SimSettings):
        self.s = s
        self.charge = s.battery_start_fraction
        self.current_a = s.idle_current_a
        self.voltage_v = self.open_circuit_v()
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

    def step(self, thrust_force_n: float, hover_force_n: float, dt: float, now_s: float) -> None:
        ratio = max(thrust_force_n, 0.0) / hover_force_n
        self.current_a = self.s.idle_current_a + self.s.hover_current_a * ratio**1.5
        self.charge = max(
            0.0, self.charge - self.current_a * dt / 3.6 / self.s.battery_capacity_mah
        )
        self.voltage_v = (
            self.open_circuit_v() - self.current_a * self.s.battery_internal_resistance_ohm
        )
        # The firmware wants a voltage to stay low for a while: sag spikes under load are not
        # "low" (pm: 5 s), and a critical battery shuts the system down after 5 s as well.
        if self.voltage_v < self.critical_voltage_v:
            self._critical_since_s = (
                now_s if self._critical_since_s is None else self._critical_since_s
            )
        else:
            self._critical_since_s = None
        if self.voltage_v < self.low_voltage_v:
            self._low_since_s = now_s if self._low_since_s is None else self._low_since_s
        elif self.state != 4:
            self._low_since_s = None
        if self._critical_since_s is not None and now_s - self._critical_since_s >= 5.0:
            self.state = 4
        elif self._low_since_s is not None and now_s - self._low_since_s >= 5.0 and self.state != 4:
            self.state = 3

    @property
    def level_pct(self) -> int:
        return round(100 * self.charge)


@dataclass(slots=True)
class ContactEvents:
    """What happened at the surfaces during the last step (consumed by the world)."""

    attached: bool = False
    detached: bool = False
    crashed: str | None = None
    touchdown: Impact | None = None


@dataclass
class DroneBody:
    """Truth state in the room frame."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    yaw_rate_dps: float = 0.0
    roll_rate_dps: float = 0.0
    pitch_rate_dps: float = 0.0
    thrust_n: float = 0.0
    thrust_cmd: float = 0.0
    ax: float = 0.0
    ay: float = 0.0
    az: float = 0.0
    on_floor: bool = True
    on_ceiling: bool = False
    attached: bool = False
    crashed: bool = False
    broken: bool = False  # props hit something: no more thrust until reset
    ceiling_factor: float = 1.0
    extra: dict[str, Any] = field(default_factory=dict)

    def pose(self) -> Pose:
        return Pose(
            np.array([self.x, self.y, self.z]),
            rpy_to_matrix(self.roll_deg, self.pitch_deg, self.yaw_deg),
        )


class DroneModel:
    """Integrates the body one fixed step at a time; knows the floor, ceiling and magnet."""

    def __init__(
        self,
        s: SimSettings,
        gear_b_m: np.ndarray,
        target_xy_m: tuple[float, float],
        ceiling_z_m: float,
    ):
        self.s = s
        self.gear_b = [float(v) for v in np.asarray(gear_b_m, float).reshape(3)]
        self.target_xy = (float(target_xy_m[0]), float(target_xy_m[1]))
        self.ceiling_z = float(ceiling_z_m)
        self.body = DroneBody()
        self.attach_error_cm: float | None = None
        self.crash_reason: str | None = None
        self._npt = newton_per_thrust(s)
        self.weight_n = s.mass_kg * G_MPS2

    # ---- geometry helpers --------------------------------------------------------------

    def _body_z(self) -> tuple[float, float, float]:
        b = self.body
        r, p, y = math.radians(b.roll_deg), math.radians(b.pitch_deg), math.radians(b.yaw_deg)
        cr, sr, cp, sp, cy, sy = (
            math.cos(r),
            math.sin(r),
            math.cos(p),
            math.sin(p),
            math.cos(y),
            math.sin(y),
        )
        return (cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr)

    def gear_world(self) -> tuple[float, float, float]:
        rot = rpy_to_matrix(self.body.roll_deg, self.body.pitch_deg, self.body.yaw_deg)
        g = rot @ np.array(self.gear_b)
        return (self.body.x + g[0], self.body.y + g[1], self.body.z + g[2])

    def gear_target_error_m(self) -> float:
        gx, gy, _ = self.gear_world()
        return math.hypot(gx - self.target_xy[0], gy - self.target_xy[1])

    def tilt_acc_z_g(self) -> float:
        """Body-z specific force in g, as the accelerometer reads it (tumble detection)."""
        b = self.body
        zx, zy, zz = self._body_z()
        return (b.ax * zx + b.ay * zy + (b.az + G_MPS2) * zz) / G_MPS2

    def specific_force_g(self) -> float:
        b = self.body
        return math.sqrt(b.ax**2 + b.ay**2 + (b.az + G_MPS2) ** 2) / G_MPS2

    # ---- placement -----------------------------------------------------------------------

    def place(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        """Put the drone somewhere at rest (as a person would), clearing any crash."""
        self.body = DroneBody(x=x, y=y, z=max(0.0, z), yaw_deg=yaw_deg, on_floor=z <= 0.0)
        self.attach_error_cm = None
        self.crash_reason = None

    def hover_at(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        self.place(x, y, z, yaw_deg)
        self.body.on_floor = False
        self.body.thrust_n = self.weight_n
        self.body.thrust_cmd = self.s.hover_thrust

    def detach(self) -> None:
        self.body.attached = False

    # ---- the step ------------------------------------------------------------------------

    def step(
        self, cmd: ControlOutput, wind: tuple[float, float, float], dt: float
    ) -> ContactEvents:
        s, b = self.s, self.body
        events = ContactEvents()
        if b.crashed:
            b.thrust_n = b.thrust_cmd = 0.0
            b.vx = b.vy = b.vz = b.ax = b.ay = b.az = 0.0
            b.yaw_rate_dps = 0.0
            return events

        thrust_cmd = 0.0 if b.broken else cmd.thrust
        b.thrust_cmd = thrust_cmd
        target_force = thrust_cmd * self._npt
        b.thrust_n += (target_force - b.thrust_n) * (1.0 - math.exp(-dt / s.motor_time_constant_s))
        if thrust_cmd <= 0.0 and b.thrust_n < 1e-4:
            b.thrust_n = 0.0

        # Attitude and yaw follow their demands (the inner loops are fast and stiff).
        if not (b.attached or b.on_floor):
            a_att = 1.0 - math.exp(-dt / s.attitude_time_constant_s)
            new_roll = b.roll_deg + (cmd.roll_deg - b.roll_deg) * a_att
            new_pitch = b.pitch_deg + (cmd.pitch_deg - b.pitch_deg) * a_att
            if b.thrust_n <= 0.0:  # no authority: a falling drone keeps its attitude
                new_roll, new_pitch = b.roll_deg, b.pitch_deg
            b.roll_rate_dps = (new_roll - b.roll_deg) / dt
            b.pitch_rate_dps = (new_pitch - b.pitch_deg) / dt
            b.roll_deg, b.pitch_deg = new_roll, new_pitch
            a_yaw = 1.0 - math.exp(-dt / 0.04)
            target_rate = cmd.yaw_rate_dps if b.thrust_n > 0.2 * self.weight_n else 0.0
            b.yaw_rate_dps += (target_rate - b.yaw_rate_dps) * a_yaw
            b.yaw_deg = wrap_deg(b.yaw_deg + b.yaw_rate_dps * dt)
        else:
            b.roll_rate_dps = b.pitch_rate_dps = 0.0
            b.yaw_rate_dps = 0.0

        # Forces.
        rotor_gap = self.ceiling_z - (b.z + s.rotor_plane_height_b_m)
        b.ceiling_factor = ceiling_effect_factor(rotor_gap, s)
        thrust = b.thrust_n * b.ceiling_factor
        zx, zy, zz = self._body_z()
        drag = s.linear_drag_per_s * s.mass_kg
        fx = thrust * zx + drag * (wind[0] - b.vx)
        fy = thrust * zy + drag * (wind[1] - b.vy)
        fz = thrust * zz + drag * (wind[2] - b.vz) - self.weight_n

        if b.attached:
            # Hanging on the magnet: it holds while the net pull-off force stays below it.
            pull_off = -fz
            if pull_off > s.magnet_force_n:
                b.attached = False
                events.detached = True
            else:
                b.vx = b.vy = b.vz = 0.0
                b.ax = b.ay = b.az = 0.0
                return events

        b.ax, b.ay, b.az = fx / s.mass_kg, fy / s.mass_kg, fz / s.mass_kg
        b.vx += b.ax * dt
        b.vy += b.ay * dt
        b.vz += b.az * dt
        b.x += b.vx * dt
        b.y += b.vy * dt
        b.z += b.vz * dt

        self._floor_contact(events, fz)
        self._ceiling_contact(events, thrust * zz)
        return events

    def _floor_contact(self, events: ContactEvents, fz: float) -> None:
        s, b = self.s, self.body
        if b.z > 0.0:
            b.on_floor = False
            return
        impact = -b.vz
        b.z = 0.0
        if not b.on_floor:  # touchdown: what it does is sim/floor.py's rule
            hit = floor_impact(
                impact, math.hypot(b.vx, b.vy), tilt_deg(b.roll_deg, b.pitch_deg), b.broken, s
            )
            if hit.outcome == Touchdown.CRASHED:
                reason = hit.description
                if self.crash_reason is not None:
                    reason = f"{self.crash_reason}, then {reason}"
                self._crash(events, reason)
                return
            events.touchdown = hit
            if hit.outcome == Touchdown.TIPPED_OVER:
                b.on_floor = True
                b.vx = b.vy = b.vz = b.ax = b.ay = b.az = 0.0
                b.roll_deg, b.pitch_deg = 90.0, 0.0  # on its side: tumbled, not broken
                return
        if b.roll_deg == 90.0 and b.on_floor:  # lying on its side stays there
            b.vx = b.vy = b.vz = b.az = 0.0
            return
        b.on_floor = True
        b.vz = 0.0
        b.az = 0.0
        # Feet on the floor: level, no sliding, no spinning.
        b.vx *= 0.5
        b.vy *= 0.5
        b.roll_deg = b.pitch_deg = 0.0

    def _ceiling_contact(self, events: ContactEvents, upward_thrust_n: float) -> None:
        s, b = self.s, self.body
        gx, gy, gz = self.gear_world()
        if gz < self.ceiling_z:
            b.on_ceiling = False
            return
        impact = b.vz
        b.z -= gz - self.ceiling_z
        error_m = math.hypot(gx - self.target_xy[0], gy - self.target_xy[1])
        if impact > s.ceiling_crash_speed_mps:
            # Props hit the ceiling: no more thrust; it tumbles down and the floor ends it.
            self.crash_reason = f"hit the ceiling at {impact:.2f} m/s"
            b.broken = True
            b.thrust_n = 0.0
            b.vz = -0.2
            b.roll_deg = 45.0
            return
        pushing = upward_thrust_n >= s.capture_min_thrust_ratio * self.weight_n
        if error_m <= s.magnet_capture_radius_m and pushing:
            b.attached = True
            b.on_ceiling = True
            b.vx = b.vy = b.vz = 0.0
            b.ax = b.ay = b.az = 0.0
            b.roll_deg = b.pitch_deg = 0.0  # the gear pad sits flat on the magnet
            b.z -= self.gear_world()[2] - self.ceiling_z
            self.attach_error_cm = error_m * 100.0
            events.attached = True
            return
        # Pressed against bare ceiling: no vertical motion upward, friction sideways.
        b.on_ceiling = True
        b.vz = min(b.vz, 0.0)
        b.vx *= 0.9
        b.vy *= 0.9

    def _crash(self, events: ContactEvents, reason: str) -> None:
        b = self.body
        events.crashed = reason
        self.crash_reason = reason
        b.crashed = True
        b.broken = True
        b.attached = False
        b.vx = b.vy = b.vz = 0.0
        b.thrust_n = 0.0
        # It ends up on its side: the accelerometer's z axis is horizontal -> "tumbled".
        b.roll_deg = 90.0
        b.pitch_deg = 0.0
