"""The firmware's default controller (``stabilizer.controller = 1``, PID), as it runs onboard.

Written from the structure and default values of the Crazyflie firmware's
``controller_pid.c``, ``position_controller_pid.c``, ``attitude_pid_controller.c`` and
``platform_defaults_cf2.h`` (release 2026.08); no code copied. The cascade:

- **position PID at 100 Hz** (body-yaw-aligned x, y and world z) -> velocity demand, clamped
  to ``xVelMax/yVelMax/zVelMax`` x 1.1 (z never below 0.5 x 1.1);
- **velocity PID at 100 Hz** -> roll/pitch demand (clamped to ``rLimit/pLimit``) and thrust
  ``= thrustBase + 1000 x PID`` (never below ``thrustMin``, clamped to 0..65535). Velocity
  setpoints given with a position are *not* fed forward: in ABS mode the position PID's output
  replaces them. The vz integral has the firmware's 5000 limit, so it winds up;
- **attitude PID at 500 Hz** (roll, legacy pitch, yaw with wrap-around) -> rate demand;
- **rate PID at 500 Hz** on the gyro -> int16 roll/pitch/yaw commands for the power
  distribution;
- every PID is re-initialised (integrals zeroed) when the setpoint's *mode* changes (a
  level-out, an RPYT packet after position setpoints, a hover setpoint after a position one)
  and when the thrust is zero.

Angles follow the firmware internally (legacy pitch: nose up positive); the public inputs are
the simulator's right-handed ``ControlTarget`` and ``Estimate`` (docs/frames.md) and are
converted at the boundary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation.sim import protocol as P
from groundstation.sim import toc_entries as T
from groundstation.sim.drone import ControlTarget, Estimate, Mode
from groundstation.sim.pid import Pid
from groundstation.sim.power import ControlCommand
from groundstation.sim.toc import LogVar, ParamVar

MAIN_LOOP_HZ = 1000  # RATE_MAIN_LOOP: the stabilizer's tick
ATTITUDE_HZ = 500  # ATTITUDE_RATE
POSITION_HZ = 100  # POSITION_RATE
ATTITUDE_DT_S = 1.0 / ATTITUDE_HZ
POSITION_DT_S = 1.0 / POSITION_HZ
THRUST_SCALE = 1000.0
UINT16_MAX = 65535
INT16_MAX = 32767


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float
    kff: float = 0.0
    i_limit: float = 5000.0  # DEFAULT_PID_INTEGRATION_LIMIT unless the firmware sets one


@dataclass(frozen=True)
class PidDefaults:
    """``platform_defaults_cf2.h`` / ``platform_defaults.h`` (2026.08) for the PID controller."""

    roll_rate: PidGains = PidGains(250.0, 500.0, 2.5, i_limit=33.3)
    pitch_rate: PidGains = PidGains(250.0, 500.0, 2.5, i_limit=33.3)
    yaw_rate: PidGains = PidGains(120.0, 16.7, 0.0, i_limit=166.7)
    roll: PidGains = PidGains(6.0, 3.0, 0.0, i_limit=20.0)
    pitch: PidGains = PidGains(6.0, 3.0, 0.0, i_limit=20.0)
    yaw: PidGains = PidGains(6.0, 1.0, 0.35, i_limit=360.0)
    vel_x: PidGains = PidGains(25.0, 1.0, 0.0)
    vel_y: PidGains = PidGains(25.0, 1.0, 0.0)
    vel_z: PidGains = PidGains(25.0, 15.0, 0.0)
    pos_x: PidGains = PidGains(2.0, 0.0, 0.0)
    pos_y: PidGains = PidGains(2.0, 0.0, 0.0)
    pos_z: PidGains = PidGains(2.0, 0.5, 0.0)
    roll_limit_deg: float = 20.0  # PID_VEL_ROLL_MAX
    pitch_limit_deg: float = 20.0  # PID_VEL_PITCH_MAX
    thrust_base: float = 36000.0  # PID_VEL_THRUST_BASE
    thrust_min: float = 20000.0  # PID_VEL_THRUST_MIN
    x_vel_max_mps: float = 1.0  # PID_POS_VEL_X_MAX
    y_vel_max_mps: float = 1.0
    z_vel_max_mps: float = 1.0
    limit_overhead: float = 1.10  # rpLimitOverhead and velMaxOverhead
    position_filter: bool = True  # PID_POS_XY/Z_FILT_ENABLE
    position_filter_cutoff_hz: float = 20.0
    velocity_filter: bool = True  # PID_VEL_XY/Z_FILT_ENABLE
    velocity_filter_cutoff_hz: float = 20.0
    attitude_filter: bool = False  # ATTITUDE_LPF_ENABLE
    attitude_filter_cutoff_hz: float = 15.0
    rate_filter: bool = False  # ATTITUDE_RATE_LPF_ENABLE
    rate_filter_cutoff_hz: float = 30.0
    yaw_max_delta_deg: float = 0.0  # YAW_MAX_DELTA: 0 = unlimited


DEFAULTS = PidDefaults()


def _pid(g: PidGains, hz: float, filt: bool, cutoff_hz: float) -> Pid:
    return Pid(
        g.kp,
        g.ki,
        g.kd,
        g.kff,
        1.0 / hz,
        sample_hz=hz,
        cutoff_hz=cutoff_hz,
        filter_enabled=filt,
        i_limit=g.i_limit,
    )


def _cap_angle(a: float) -> float:
    while a > 180.0:
        a -= 360.0
    while a < -180.0:
        a += 360.0
    return a


def _sat_int16(v: float) -> int:
    if v > INT16_MAX:
        return INT16_MAX
    if v < -INT16_MAX:
        return -INT16_MAX
    return int(v)  # C's float -> int16 conversion truncates toward zero


_NO_MODE = (Mode.DISABLE,) * 7


class PidController:
    """``controllerPid``: call :meth:`update` once per stabilizer tick that the caller runs."""

    def __init__(self, d: PidDefaults = DEFAULTS):
        p, v = d.position_filter, d.velocity_filter
        pc, vc = d.position_filter_cutoff_hz, d.velocity_filter_cutoff_hz
        self.pid_x = _pid(d.pos_x, POSITION_HZ, p, pc)
        self.pid_y = _pid(d.pos_y, POSITION_HZ, p, pc)
        self.pid_z = _pid(d.pos_z, POSITION_HZ, p, pc)
        self.pid_vx = _pid(d.vel_x, POSITION_HZ, v, vc)
        self.pid_vy = _pid(d.vel_y, POSITION_HZ, v, vc)
        self.pid_vz = _pid(d.vel_z, POSITION_HZ, v, vc)
        a, ac = d.attitude_filter, d.attitude_filter_cutoff_hz
        self.pid_roll = _pid(d.roll, ATTITUDE_HZ, a, ac)
        self.pid_pitch = _pid(d.pitch, ATTITUDE_HZ, a, ac)
        self.pid_yaw = _pid(d.yaw, ATTITUDE_HZ, a, ac)
        r, rc = d.rate_filter, d.rate_filter_cutoff_hz
        self.pid_roll_rate = _pid(d.roll_rate, ATTITUDE_HZ, r, rc)
        self.pid_pitch_rate = _pid(d.pitch_rate, ATTITUDE_HZ, r, rc)
        self.pid_yaw_rate = _pid(d.yaw_rate, ATTITUDE_HZ, r, rc)
        self.roll_limit_deg = d.roll_limit_deg
        self.pitch_limit_deg = d.pitch_limit_deg
        self.x_vel_max_mps = d.x_vel_max_mps
        self.y_vel_max_mps = d.y_vel_max_mps
        self.z_vel_max_mps = d.z_vel_max_mps
        self.overhead = d.limit_overhead
        self.thrust_base = d.thrust_base
        self.thrust_min = d.thrust_min
        self.yaw_max_delta_deg = d.yaw_max_delta_deg
        self.attitude_filter = d.attitude_filter
        self.rate_filter = d.rate_filter
        # controller state (attitudeDesired, rateDesired, actuatorThrust) - firmware frames
        self.roll_des = self.pitch_des = self.yaw_des = 0.0
        self.roll_rate_des = self.pitch_rate_des = self.yaw_rate_des = 0.0
        self.actuator_thrust = 0.0
        self._prev_mode: tuple[Mode, ...] = _NO_MODE
        self._prev_sp: ControlTarget | None = None
        self.reinitialisations = 0
        self.out = ControlCommand()
        # logged intermediates (controller.*, posCtl.*)
        self.cmd_roll = self.cmd_pitch = self.cmd_yaw = self.cmd_thrust = 0.0
        self.r_roll = self.r_pitch = self.r_yaw = self.accel_z = 0.0
        self.body_x = self.body_y = self.body_vx = self.body_vy = 0.0

    # ---- resets -----------------------------------------------------------------------

    def reinitialise(self, est: Estimate) -> None:
        """``controllerPidReinitialize``: all PIDs and filters reset at the current state."""
        self.reinitialisations += 1
        for pid, actual in (
            (self.pid_x, est.x),
            (self.pid_y, est.y),
            (self.pid_z, est.z),
            (self.pid_vx, 0.0),
            (self.pid_vy, 0.0),
            (self.pid_vz, 0.0),
        ):
            pid.reset(actual)
            pid.reset_filter()
        self.pid_roll.reset(est.roll_deg)
        self.pid_pitch.reset(-est.pitch_deg)
        self.pid_yaw.reset(est.yaw_deg)
        for pid in (self.pid_roll_rate, self.pid_pitch_rate, self.pid_yaw_rate):
            pid.reset(0.0)
        self.roll_des = est.roll_deg
        self.pitch_des = -est.pitch_deg

    def preset_hover(self, target: ControlTarget, est: Estimate, hover_thrust: float) -> None:
        """Start as if already flying ``target``'s mode in hover (a world that boots flying):
        the z velocity integral holds ``hover_thrust``, as after a real takeoff."""
        self._prev_mode = _mode_of(target)
        self._prev_sp = None
        self.reinitialise(est)
        self.yaw_des = est.yaw_deg
        self.pid_vz.integ = (hover_thrust - self.thrust_base) / THRUST_SCALE / self.pid_vz.ki
        self.actuator_thrust = hover_thrust

    # ---- the loop ---------------------------------------------------------------------

    def update(
        self,
        sp: ControlTarget,
        est: Estimate,
        gyro_dps: tuple[float, float, float],
        acc_z_g: float,
        tick: int,
    ) -> ControlCommand:
        """One stabilizer tick (1 kHz numbering): attitude runs on even ticks, position on
        every tenth. Returns the legacy control (unchanged on ticks where nothing runs)."""
        if sp is not self._prev_sp:  # a new setpoint object: has its mode changed?
            self._prev_sp = sp
            mode = _mode_of(sp)
            if mode != self._prev_mode:
                self._prev_mode = mode
                self.reinitialise(est)
        run_attitude = tick % (MAIN_LOOP_HZ // ATTITUDE_HZ) == 0
        out = self.out
        if run_attitude:
            if sp.mode_yaw == Mode.VELOCITY:
                self.yaw_des = _cap_angle(self.yaw_des + sp.yaw_rate_dps * ATTITUDE_DT_S)
                lim = self.yaw_max_delta_deg
                if lim != 0.0:
                    delta = _cap_angle(self.yaw_des - est.yaw_deg)
                    if delta > lim:
                        self.yaw_des = est.yaw_deg + lim
                    elif delta < -lim:
                        self.yaw_des = est.yaw_deg - lim
            elif sp.mode_yaw == Mode.ABS or sp.mode_quat == Mode.ABS:
                self.yaw_des = sp.yaw_deg
            self.yaw_des = _cap_angle(self.yaw_des)
        if tick % (MAIN_LOOP_HZ // POSITION_HZ) == 0:
            self._position(sp, est)
        if run_attitude:
            if sp.mode_z == Mode.DISABLE:
                self.actuator_thrust = sp.thrust
            if sp.mode_x == Mode.DISABLE or sp.mode_y == Mode.DISABLE:
                self.roll_des = sp.roll_deg
                self.pitch_des = -sp.pitch_deg
            roll_legacy, pitch_legacy = est.roll_deg, -est.pitch_deg
            self.pid_roll.desired = self.roll_des
            self.roll_rate_des = self.pid_roll.update(roll_legacy)
            self.pid_pitch.desired = self.pitch_des
            self.pitch_rate_des = self.pid_pitch.update(pitch_legacy)
            self.pid_yaw.desired = self.yaw_des
            self.yaw_rate_des = self.pid_yaw.update(est.yaw_deg, True)
            if sp.mode_roll == Mode.VELOCITY:
                self.roll_rate_des = sp.roll_rate_dps
            if sp.mode_pitch == Mode.VELOCITY:
                self.pitch_rate_des = -sp.pitch_rate_dps
            gx, gy, gz = gyro_dps
            self.pid_roll_rate.desired = self.roll_rate_des
            out.roll = _sat_int16(self.pid_roll_rate.update(gx))
            self.pid_pitch_rate.desired = self.pitch_rate_des
            out.pitch = _sat_int16(self.pid_pitch_rate.update(-gy))
            self.pid_yaw_rate.desired = self.yaw_rate_des
            out.yaw = -_sat_int16(self.pid_yaw_rate.update(gz))
            self.cmd_thrust = out.thrust
            self.cmd_roll, self.cmd_pitch, self.cmd_yaw = out.roll, out.pitch, out.yaw
            self.r_roll, self.r_pitch, self.r_yaw = (
                math.radians(gx),
                -math.radians(gy),
                math.radians(gz),
            )
            self.accel_z = acc_z_g
        out.thrust = self.actuator_thrust
        if out.thrust == 0.0:
            out.roll = out.pitch = out.yaw = 0
            self.cmd_thrust = self.cmd_roll = self.cmd_pitch = self.cmd_yaw = 0.0
            self.reinitialise(est)
            self.yaw_des = est.yaw_deg
        return out

    def _position(self, sp: ControlTarget, est: Estimate) -> None:
        """``positionController`` + ``velocityController`` (100 Hz)."""
        oh = self.overhead
        self.pid_x.output_limit = self.x_vel_max_mps * oh
        self.pid_y.output_limit = self.y_vel_max_mps * oh
        self.pid_z.output_limit = max(self.z_vel_max_mps, 0.5) * oh
        yaw = math.radians(est.yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        self.body_x = est.x * c + est.y * s
        self.body_y = -est.x * s + est.y * c
        body_frame = sp.velocity_body or sp.source == "hover-body"
        vx_sp, vy_sp, vz_sp = sp.vx, sp.vy, sp.vz
        if sp.mode_x == Mode.ABS:
            self.pid_x.desired = sp.x * c + sp.y * s
            vx_sp = self.pid_x.update(self.body_x)
        elif not body_frame:
            vx_sp = sp.vx * c + sp.vy * s
        if sp.mode_y == Mode.ABS:
            self.pid_y.desired = -sp.x * s + sp.y * c
            vy_sp = self.pid_y.update(self.body_y)
        elif not body_frame:
            vy_sp = sp.vy * c - sp.vx * s
        if sp.mode_z == Mode.ABS:
            self.pid_z.desired = sp.z
            vz_sp = self.pid_z.update(est.z)
        # velocityController
        self.pid_vx.output_limit = self.pitch_limit_deg * oh
        self.pid_vy.output_limit = self.roll_limit_deg * oh
        self.pid_vz.output_limit = UINT16_MAX / 2 / THRUST_SCALE
        self.body_vx = est.vx * c + est.vy * s
        self.body_vy = -est.vx * s + est.vy * c
        self.pid_vx.desired = vx_sp
        pitch = -self.pid_vx.update(self.body_vx)
        self.pid_vy.desired = vy_sp
        roll = -self.pid_vy.update(self.body_vy)
        rl, pl = self.roll_limit_deg, self.pitch_limit_deg
        self.roll_des = -rl if roll < -rl else (min(roll, rl))
        self.pitch_des = -pl if pitch < -pl else (min(pitch, pl))
        self.pid_vz.desired = vz_sp
        thrust = self.pid_vz.update(est.vz) * THRUST_SCALE + self.thrust_base
        thrust = max(thrust, self.thrust_min)
        self.actuator_thrust = 0.0 if thrust < 0.0 else min(thrust, float(UINT16_MAX))

    # ---- TOC hook ---------------------------------------------------------------------

    def toc_params(self) -> list[ParamVar]:
        """The controller's parameters with their 2026.08 names (persistent, like the
        firmware's), read and written straight into the live PIDs."""
        out: list[ParamVar] = []
        vel = (("vx", self.pid_vx), ("vy", self.pid_vy), ("vz", self.pid_vz))
        for axis, pid in vel:
            for suffix, attr in (("Kp", "kp"), ("Ki", "ki"), ("Kd", "kd"), ("KFF", "kff")):
                out.append(T.float_param("velCtlPid", f"{axis}{suffix}", pid, attr))
        pos = (("x", self.pid_x), ("y", self.pid_y), ("z", self.pid_z))
        for axis, pid in pos:
            for suffix, attr in (("Kp", "kp"), ("Ki", "ki"), ("Kd", "kd"), ("Kff", "kff")):
                out.append(T.float_param("posCtlPid", f"{axis}{suffix}", pid, attr))
        out += [
            T.uint16_param("posCtlPid", "thrustBase", self, "thrust_base"),
            T.uint16_param("posCtlPid", "thrustMin", self, "thrust_min"),
            T.float_param("posCtlPid", "rLimit", self, "roll_limit_deg"),
            T.float_param("posCtlPid", "pLimit", self, "pitch_limit_deg"),
            T.float_param("posCtlPid", "xVelMax", self, "x_vel_max_mps"),
            T.float_param("posCtlPid", "yVelMax", self, "y_vel_max_mps"),
            T.float_param("posCtlPid", "zVelMax", self, "z_vel_max_mps"),
        ]
        for group, pids in (
            ("pid_attitude", (self.pid_roll, self.pid_pitch, self.pid_yaw)),
            ("pid_rate", (self.pid_roll_rate, self.pid_pitch_rate, self.pid_yaw_rate)),
        ):
            for axis, pid in zip(("roll", "pitch", "yaw"), pids):
                for suffix in ("kp", "ki", "kd", "kff"):
                    out.append(T.float_param(group, f"{axis}_{suffix}", pid, suffix))
            # Filter switches and cut-offs are read once at boot by the firmware: stored only.
            if group == "pid_attitude":
                out += [
                    T.float_param(group, "yawMaxDelta", self, "yaw_max_delta_deg"),
                    T.stored_param(group, "attFiltEn", P.PARAM_INT8, float(self.attitude_filter)),
                    T.stored_param(group, "attFiltCut", P.PARAM_FLOAT, pids[0].cutoff_hz),
                ]
            else:
                out += [
                    T.stored_param(group, "rateFiltEn", P.PARAM_INT8, float(self.rate_filter)),
                    T.stored_param(group, "omxFiltCut", P.PARAM_FLOAT, pids[0].cutoff_hz),
                    T.stored_param(group, "omyFiltCut", P.PARAM_FLOAT, pids[1].cutoff_hz),
                    T.stored_param(group, "omzFiltCut", P.PARAM_FLOAT, pids[2].cutoff_hz),
                ]
        return out

    def toc_log_vars(self) -> list[LogVar]:
        """``controller.*``, ``posCtl.*``, ``pid_attitude.*`` and ``pid_rate.*`` log variables."""
        f = T.float_log
        out = [
            f("controller", "cmd_thrust", self, "cmd_thrust"),
            f("controller", "cmd_roll", self, "cmd_roll"),
            f("controller", "cmd_pitch", self, "cmd_pitch"),
            f("controller", "cmd_yaw", self, "cmd_yaw"),
            f("controller", "r_roll", self, "r_roll"),
            f("controller", "r_pitch", self, "r_pitch"),
            f("controller", "r_yaw", self, "r_yaw"),
            f("controller", "accelz", self, "accel_z"),
            f("controller", "actuatorThrust", self, "actuator_thrust"),
            f("controller", "roll", self, "roll_des"),
            f("controller", "pitch", self, "pitch_des"),
            f("controller", "yaw", self, "yaw_des"),
            f("controller", "rollRate", self, "roll_rate_des"),
            f("controller", "pitchRate", self, "pitch_rate_des"),
            f("controller", "yawRate", self, "yaw_rate_des"),
        ]
        for name, pid in (
            ("targetVX", self.pid_vx),
            ("targetVY", self.pid_vy),
            ("targetVZ", self.pid_vz),
            ("targetX", self.pid_x),
            ("targetY", self.pid_y),
            ("targetZ", self.pid_z),
        ):
            out.append(f("posCtl", name, pid, "desired"))
        out += [
            f("posCtl", "bodyVX", self, "body_vx"),
            f("posCtl", "bodyVY", self, "body_vy"),
            f("posCtl", "bodyX", self, "body_x"),
            f("posCtl", "bodyY", self, "body_y"),
        ]
        for axis, pid in (
            ("X", self.pid_x),
            ("Y", self.pid_y),
            ("Z", self.pid_z),
            ("VX", self.pid_vx),
            ("VY", self.pid_vy),
            ("VZ", self.pid_vz),
        ):
            for suffix, attr in (("p", "out_p"), ("i", "out_i"), ("d", "out_d"), ("ff", "out_ff")):
                out.append(f("posCtl", f"{axis}{suffix}", pid, attr))
        for group, pids in (
            ("pid_attitude", (self.pid_roll, self.pid_pitch, self.pid_yaw)),
            ("pid_rate", (self.pid_roll_rate, self.pid_pitch_rate, self.pid_yaw_rate)),
        ):
            for axis, pid in zip(("roll", "pitch", "yaw"), pids):
                for suffix, attr in (
                    ("outP", "out_p"),
                    ("outI", "out_i"),
                    ("outD", "out_d"),
                    ("outFF", "out_ff"),
                ):
                    out.append(f(group, f"{axis}_{suffix}", pid, attr))
        return out


def _mode_of(sp: ControlTarget) -> tuple[Mode, ...]:
    return (
        sp.mode_x,
        sp.mode_y,
        sp.mode_z,
        sp.mode_roll,
        sp.mode_pitch,
        sp.mode_yaw,
        sp.mode_quat,
    )
