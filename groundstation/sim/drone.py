"""The simulated Crazyflie's body: a rigid body on four rotors, with its floor, ceiling and magnet.

Physics runs in the room frame (the target's frame) at the physics step (500 Hz by default):
quaternion attitude and body rates under Euler's equations, four rotors at ``arm_length_m`` on
the diagonals (M1 front-right and M3 back-left turn counter-clockwise, M2 and M4 clockwise),
each rotor's thrust from the propeller curve at PWM x battery voltage with a first-order lag
(``sim/power.py``), a per-rotor ceiling effect, linear air drag against the wind, and the
contacts (floor, bare ceiling, magnet). The firmware's controller (``sim/controller.py``) only
ever sees the onboard estimate and the gyro, exactly like the real one.

The setpoint vocabulary the commander hands to the controller (``ControlTarget``, ``Mode``,
``Estimate``) lives here too. Plain floats are used in the hot path.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.frames import Pose, rpy_to_matrix, wrap_deg
from groundstation.sim.airframe import Airframe
from groundstation.sim.battery import Battery
from groundstation.sim.floor import Impact, Touchdown, floor_impact, tilt_deg
from groundstation.sim.power import Motors
from groundstation.sim.settings import SimSettings

__all__ = [
    "Battery",  # re-exported: it used to live here
    "ContactEvents",
    "ControlOutput",
    "ControlTarget",
    "DroneBody",
    "DroneModel",
    "Estimate",
    "Mode",
    "ceiling_effect_factor",
    "null_target",
]

G_MPS2 = 9.81
FAR_FROM_CEILING_M = 0.3  # beyond this the rotors' ceiling effects differ by < 0.05 %


class Mode(enum.IntEnum):
    """Per-axis setpoint mode (stab_mode_t)."""

    DISABLE = 0
    ABS = 1
    VELOCITY = 2


@dataclass(slots=True)
class ControlTarget:
    """The firmware's setpoint_t, reduced to what the controller reads (estimate frame).

    Angles and rates are right-handed degrees (docs/frames.md): the legacy pitch sign is undone
    by the packet decoders, and ``yaw_rate_dps`` is the firmware's ``attitudeRate.yaw``
    (positive turns left). ``thrust`` is the 0..65535 command used when z is disabled; with
    quaternion attitude (``mode_quat``) the yaw is given in ``yaw_deg``.
    """

    mode_x: Mode = Mode.DISABLE
    mode_y: Mode = Mode.DISABLE
    mode_z: Mode = Mode.DISABLE
    mode_roll: Mode = Mode.DISABLE
    mode_pitch: Mode = Mode.DISABLE
    mode_yaw: Mode = Mode.DISABLE
    mode_quat: Mode = Mode.DISABLE  # full-state setpoints give the attitude as a quaternion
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
    velocity_body: bool = False  # hover setpoints: vx, vy in the body-yaw frame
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
    """What the controller asked for, in the simulator's frames (for logs and tests)."""

    roll_deg: float
    pitch_deg: float
    yaw_rate_dps: float
    thrust: float  # 0..65535 thrust command; 0 = motors off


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


@dataclass(slots=True)
class ContactEvents:
    """What happened at the surfaces during the last step (consumed by the world)."""

    attached: bool = False
    detached: bool = False
    crashed: str | None = None
    touchdown: Impact | None = None


@dataclass
class DroneBody:
    """Truth state in the room frame.

    The attitude is the quaternion ``q`` (w, x, y, z; ``R_WB``) and the body rates ``w_*``
    (rad/s); ``roll_deg``/``pitch_deg``/``yaw_deg`` and ``*_rate_dps`` are kept in step with
    them for readers. ``ax``, ``ay``, ``az`` are the room-frame acceleration of the last step.
    """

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
    qw: float = 1.0
    qx: float = 0.0
    qy: float = 0.0
    qz: float = 0.0
    wx: float = 0.0
    wy: float = 0.0
    wz: float = 0.0
    motor_force_n: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    motor_pwm: list[int] = field(default_factory=lambda: [0, 0, 0, 0])
    thrust_n: float = 0.0  # sum of the rotors' free-air thrust
    thrust_cmd: float = 0.0  # the controller's thrust command (0..65535)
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

    @property
    def on_side(self) -> bool:
        """Tipped over on the floor (sim/floor.py): it lies there until picked up."""
        return self.on_floor and self.roll_deg == 90.0

    @property
    def motors_running(self) -> bool:
        return any(p > 0 for p in self.motor_pwm)

    def set_rpy(self, roll_deg: float, pitch_deg: float, yaw_deg: float) -> None:
        """Set the attitude from Z-Y-X Euler angles (docs/frames.md)."""
        r, p, y = (math.radians(a) / 2.0 for a in (roll_deg, pitch_deg, yaw_deg))
        cr, sr, cp, sp, cy, sy = (
            math.cos(r),
            math.sin(r),
            math.cos(p),
            math.sin(p),
            math.cos(y),
            math.sin(y),
        )
        self.qw = cr * cp * cy + sr * sp * sy
        self.qx = sr * cp * cy - cr * sp * sy
        self.qy = cr * sp * cy + sr * cp * sy
        self.qz = cr * cp * sy - sr * sp * cy
        self.roll_deg, self.pitch_deg, self.yaw_deg = roll_deg, pitch_deg, wrap_deg(yaw_deg)

    def set_rates(self, wx: float, wy: float, wz: float) -> None:
        self.wx, self.wy, self.wz = wx, wy, wz
        self.roll_rate_dps = math.degrees(wx)
        self.pitch_rate_dps = math.degrees(wy)
        self.yaw_rate_dps = math.degrees(wz)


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
        self.airframe = Airframe.from_settings(s)
        self.gear_b = [float(v) for v in np.asarray(gear_b_m, float).reshape(3)]
        self.target_xy = (float(target_xy_m[0]), float(target_xy_m[1]))
        self.ceiling_z = float(ceiling_z_m)
        self.body = DroneBody()
        self.motors = Motors(self.airframe.propeller, s.motor_time_constant_s)
        self.attach_error_cm: float | None = None
        self.crash_reason: str | None = None
        self.weight_n = self.airframe.weight_n
        arm = s.arm_length_m / math.sqrt(2.0)
        # (x, y) of M1..M4 in B and the sign of each rotor's reaction torque about z_B
        self._rotors = ((arm, -arm, -1.0), (-arm, -arm, 1.0), (-arm, arm, -1.0), (arm, arm, 1.0))
        self._inertia = self.airframe.inertia_kg_m2
        self._k_yaw = self.airframe.propeller.thrust_to_torque_m
        self._rot_key: tuple[float, float, float, float] | None = None
        self._rot: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

    # ---- geometry helpers --------------------------------------------------------------

    def _rotation(self) -> tuple[float, ...]:
        """R_WB row-major from the quaternion (cached: several readers per step)."""
        b = self.body
        w, x, y, z = b.qw, b.qx, b.qy, b.qz
        key = (w, x, y, z)
        if key == self._rot_key:
            return self._rot
        self._rot_key = key
        self._rot = (
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        )
        return self._rot

    def _body_z(self) -> tuple[float, float, float]:
        r = self._rotation()
        return r[2], r[5], r[8]

    def gear_world(self) -> tuple[float, float, float]:
        r = self._rotation()
        gx, gy, gz = self.gear_b
        b = self.body
        return (
            b.x + r[0] * gx + r[1] * gy + r[2] * gz,
            b.y + r[3] * gx + r[4] * gy + r[5] * gz,
            b.z + r[6] * gx + r[7] * gy + r[8] * gz,
        )

    def gear_target_error_m(self) -> float:
        gx, gy, _ = self.gear_world()
        return math.hypot(gx - self.target_xy[0], gy - self.target_xy[1])

    def accelerometer_g(self) -> tuple[float, float, float]:
        """Specific force in the body frame (g), as the IMU reads it."""
        b = self.body
        r = self._rotation()
        fx, fy, fz = b.ax / G_MPS2, b.ay / G_MPS2, b.az / G_MPS2 + 1.0
        return (
            r[0] * fx + r[3] * fy + r[6] * fz,
            r[1] * fx + r[4] * fy + r[7] * fz,
            r[2] * fx + r[5] * fy + r[8] * fz,
        )

    def gyro_dps(self) -> tuple[float, float, float]:
        b = self.body
        return b.roll_rate_dps, b.pitch_rate_dps, b.yaw_rate_dps

    def tilt_acc_z_g(self) -> float:
        """Body-z specific force in g, as the accelerometer reads it (tumble detection)."""
        return self.accelerometer_g()[2]

    def specific_force_g(self) -> float:
        b = self.body
        return math.sqrt(b.ax**2 + b.ay**2 + (b.az + G_MPS2) ** 2) / G_MPS2

    # ---- placement -----------------------------------------------------------------------

    def place(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        """Put the drone somewhere at rest (as a person would), clearing any crash."""
        self.body = DroneBody(x=x, y=y, z=max(0.0, z), on_floor=z <= 0.0)
        self.body.set_rpy(0.0, 0.0, yaw_deg)
        self.motors.stop_now()
        self.attach_error_cm = None
        self.crash_reason = None

    def hover_at(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        """Put the drone in the air with its rotors already carrying its weight."""
        self.place(x, y, z, yaw_deg)
        self.body.on_floor = False
        self.motors.set_all(self.weight_n / 4.0)
        self.body.motor_force_n = list(self.motors.force_n)
        self.body.thrust_n = self.weight_n
        self.body.thrust_cmd = self.airframe.hover_command

    def detach(self) -> None:
        self.body.attached = False

    # ---- the step ------------------------------------------------------------------------

    def step(
        self,
        pwm: list[int],
        wind: tuple[float, float, float],
        dt: float,
        battery_v: float,
        thrust_cmd: float = 0.0,
    ) -> ContactEvents:
        s, b = self.s, self.body
        events = ContactEvents()
        if b.crashed:
            self.motors.stop_now()
            b.motor_force_n = list(self.motors.force_n)
            b.motor_pwm = [0, 0, 0, 0]
            b.thrust_n = b.thrust_cmd = 0.0
            b.vx = b.vy = b.vz = b.ax = b.ay = b.az = 0.0
            b.set_rates(0.0, 0.0, 0.0)
            return events

        b.motor_pwm = [0, 0, 0, 0] if b.broken else list(pwm)
        b.thrust_cmd = 0.0 if b.broken else thrust_cmd
        forces = self.motors.step(b.motor_pwm, battery_v, dt)
        b.motor_force_n = forces
        b.thrust_n = forces[0] + forces[1] + forces[2] + forces[3]

        # Rotor thrust with the ceiling effect of each rotor's own gap; torques in B.
        r = self._rotation()
        r20, r21, r22 = r[6], r[7], r[8]
        hz = s.rotor_plane_height_b_m
        thrust = tau_x = tau_y = tau_z = 0.0
        k_yaw = self._k_yaw
        centre_gap = self.ceiling_z - (b.z + r22 * hz)
        if centre_gap > FAR_FROM_CEILING_M:
            # Far below it the rotors share one (tiny) ceiling effect: no torque from it.
            k = ceiling_effect_factor(centre_gap, s)
            for (mx, my, spin), f in zip(self._rotors, forces):
                thrust += f
                tau_x += my * f
                tau_y -= mx * f
                tau_z += spin * k_yaw * f
            tau_x *= k
            tau_y *= k
            thrust *= k
            b.ceiling_factor = k
        else:
            factor_sum = 0.0
            for (mx, my, spin), f in zip(self._rotors, forces):
                gap = self.ceiling_z - (b.z + r20 * mx + r21 * my + r22 * hz)
                k = ceiling_effect_factor(gap, s)
                fi = f * k
                factor_sum += k
                thrust += fi
                tau_x += my * fi
                tau_y -= mx * fi
                tau_z += spin * k_yaw * f
            b.ceiling_factor = factor_sum / 4.0
        drag = s.linear_drag_per_s * s.mass_kg
        fx = thrust * r[2] + drag * (wind[0] - b.vx)
        fy = thrust * r[5] + drag * (wind[1] - b.vy)
        fz = thrust * r22 + drag * (wind[2] - b.vz) - self.weight_n

        if b.attached:
            # Hanging on the magnet: it holds while the net pull-off force stays below it.
            pull_off = -fz
            if pull_off > s.magnet_force_n:
                b.attached = False
                events.detached = True
            else:
                b.vx = b.vy = b.vz = 0.0
                b.ax = b.ay = b.az = 0.0
                b.set_rates(0.0, 0.0, 0.0)
                return events

        if b.on_floor and (fz <= 0.0 or b.on_side):
            # Resting on the floor (on its feet: level), still, whatever the rotors do below
            # lift-off; on its side it stays there.
            b.vx = b.vy = b.vz = b.ax = b.ay = b.az = 0.0
            b.set_rates(0.0, 0.0, 0.0)
            if not b.on_side and (b.roll_deg != 0.0 or b.pitch_deg != 0.0):
                b.set_rpy(0.0, 0.0, b.yaw_deg)
            return events

        m = s.mass_kg
        b.ax, b.ay, b.az = fx / m, fy / m, fz / m
        b.vx += b.ax * dt
        b.vy += b.ay * dt
        b.vz += b.az * dt
        b.x += b.vx * dt
        b.y += b.vy * dt
        b.z += b.vz * dt
        self._rotate(tau_x, tau_y, tau_z, dt)

        self._floor_contact(events, fz)
        self._ceiling_contact(events, thrust * r22)
        return events

    def _rotate(self, tau_x: float, tau_y: float, tau_z: float, dt: float) -> None:
        """Euler's equations for the body rates, then the quaternion (renormalised)."""
        b = self.body
        ix, iy, iz = self._inertia
        wx, wy, wz = b.wx, b.wy, b.wz
        wx += (tau_x - (iz - iy) * wy * wz) / ix * dt
        wy += (tau_y - (ix - iz) * wz * wx) / iy * dt
        wz += (tau_z - (iy - ix) * wx * wy) / iz * dt
        h = 0.5 * dt
        qw, qx, qy, qz = b.qw, b.qx, b.qy, b.qz
        nw = qw - h * (qx * wx + qy * wy + qz * wz)
        nx = qx + h * (qw * wx + qy * wz - qz * wy)
        ny = qy + h * (qw * wy - qx * wz + qz * wx)
        nz = qz + h * (qw * wz + qx * wy - qy * wx)
        n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        b.qw, b.qx, b.qy, b.qz = nw * n, nx * n, ny * n, nz * n
        b.set_rates(wx, wy, wz)
        self._update_euler()

    def _update_euler(self) -> None:
        b = self.body
        w, x, y, z = b.qw, b.qx, b.qy, b.qz
        sp = 2.0 * (w * y - x * z)
        b.pitch_deg = math.degrees(math.asin(-1.0 if sp < -1.0 else (min(sp, 1.0))))
        b.roll_deg = math.degrees(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))
        b.yaw_deg = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))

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
                b.set_rates(0.0, 0.0, 0.0)
                b.set_rpy(90.0, 0.0, b.yaw_deg)  # on its side: tumbled, not broken
                return
        if b.on_side:  # lying on its side stays there
            b.vx = b.vy = b.vz = b.az = 0.0
            return
        b.on_floor = True
        b.vz = 0.0
        b.az = 0.0
        # Feet on the floor: level, no sliding, no spinning.
        b.vx *= 0.5
        b.vy *= 0.5
        b.set_rates(0.0, 0.0, 0.0)
        b.set_rpy(0.0, 0.0, b.yaw_deg)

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
            self.motors.stop_now()
            b.thrust_n = 0.0
            b.vz = -0.2
            b.set_rpy(45.0, b.pitch_deg, b.yaw_deg)
            return
        pushing = upward_thrust_n >= s.capture_min_thrust_ratio * self.weight_n
        if error_m <= s.magnet_capture_radius_m and pushing:
            b.attached = True
            b.on_ceiling = True
            b.vx = b.vy = b.vz = 0.0
            b.ax = b.ay = b.az = 0.0
            b.set_rates(0.0, 0.0, 0.0)
            b.set_rpy(0.0, 0.0, b.yaw_deg)  # the gear pad sits flat on the magnet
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
        self.motors.stop_now()
        b.thrust_n = 0.0
        b.set_rates(0.0, 0.0, 0.0)
        # It ends up on its side: the accelerometer's z axis is horizontal -> "tumbled".
        b.set_rpy(90.0, 0.0, b.yaw_deg)
