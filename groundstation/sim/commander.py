"""Setpoint sources of the simulated firmware: CRTP decoders, priorities and the HL planner.

Mirrors the firmware's commander: streaming CRTP setpoints (legacy RPYT on port 3, generic on
port 7) have a higher priority than the onboard high-level commander (port 8), so after
streaming the HL commander is ignored until ``notify-setpoint-stop`` relaxes the priority
(Bitcraze: "send notify_setpoint_stop after stop setpoints, then high-level commands work
again"). The HL commander, whenever it is not disabled, pushes a setpoint every 10 ms: a
trajectory point while flying or landing, a null setpoint (motors off) when idle. Those fresh
null setpoints are what keeps an idle, perched or landed drone out of the watchdog's way.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from groundstation.frames import wrap_deg
from groundstation.sim import protocol as P
from groundstation.sim.drone import ControlTarget, Estimate, Mode, null_target
from groundstation.sim.supervisor import WDT_TIMEOUT_S

PRIORITY_DISABLE = 0
PRIORITY_LOWEST = 1  # high-level commander ("onboard guidance")
PRIORITY_CRTP = 2
HL_PERIOD_S = 0.01  # RATE_HL_COMMANDER = 100 Hz


class RpytModes:
    """flightmode.stabModeRoll/Pitch/Yaw: 0 = rate, 1 = angle (firmware RPYType)."""

    RATE = 0
    ANGLE = 1

    def __init__(self) -> None:
        self.roll = self.ANGLE
        self.pitch = self.ANGLE
        self.yaw = self.RATE


class Commander:
    """Holds the current setpoint and its priority (commander.c)."""

    def __init__(self, hl: HighLevelPlanner):
        self.hl = hl
        self.priority = PRIORITY_DISABLE
        self.setpoint = null_target(0.0)
        self.thrust_locked = True
        self.rpyt_modes = RpytModes()
        self.min_thrust = 1000
        self.max_thrust = 60000

    def set_setpoint(self, target: ControlTarget, priority: int, now_s: float) -> bool:
        if priority < self.priority:
            return False
        target.timestamp_s = now_s
        self.setpoint = target
        self.priority = priority
        if priority > PRIORITY_LOWEST:
            self.hl.stop()  # preempted: the planner forgets its trajectory
        return True

    def notify_setpoints_stop(self, remain_valid_ms: int, now_s: float, est: Estimate) -> None:
        setback = min(WDT_TIMEOUT_S - remain_valid_ms / 1000.0, now_s)
        self.setpoint.timestamp_s = now_s - max(setback, 0.0)
        self.hl.tell_state(est)
        self.priority = PRIORITY_LOWEST

    def setpoint_age_s(self, now_s: float) -> float:
        return now_s - self.setpoint.timestamp_s

    # ---- CRTP decoders -----------------------------------------------------------------

    def decode_rpyt(self, data: bytes) -> ControlTarget:
        pk = P.decode_rpyt(data)
        if self.priority == PRIORITY_DISABLE:
            self.thrust_locked = True
        if pk.thrust == 0:
            self.thrust_locked = False
        raw = pk.thrust
        thrust = (
            0.0
            if (self.thrust_locked or raw < self.min_thrust)
            else float(min(raw, self.max_thrust))
        )
        t = ControlTarget(thrust=thrust, source="rpyt")
        _set_attitude(t, self.rpyt_modes, pk.roll_deg, -pk.pitch_legacy_deg)
        t.mode_yaw = Mode.VELOCITY
        t.yaw_rate_dps = pk.yaw_rate_dps
        return t

    def decode_generic(self, data: bytes) -> ControlTarget:
        if not data:
            raise P.ProtocolError("generic setpoint: empty packet")
        kind, body = data[0], bytes(data[1:])
        if kind == P.GENERIC_STOP:
            return null_target(source="stop")
        if kind == P.GENERIC_POSITION:
            x, y, z, yaw = P.unpack("<ffff", body, "position setpoint")
            return ControlTarget(
                mode_x=Mode.ABS,
                mode_y=Mode.ABS,
                mode_z=Mode.ABS,
                mode_yaw=Mode.ABS,
                x=x,
                y=y,
                z=z,
                yaw_deg=yaw,
                source="position",
            )
        if kind in (P.GENERIC_VELOCITY_WORLD, P.GENERIC_VELOCITY_WORLD_LEGACY):
            vx, vy, vz, rate = P.unpack("<ffff", body, "velocity setpoint")
            if kind == P.GENERIC_VELOCITY_WORLD_LEGACY:
                rate = -rate
            return ControlTarget(
                mode_x=Mode.VELOCITY,
                mode_y=Mode.VELOCITY,
                mode_z=Mode.VELOCITY,
                mode_yaw=Mode.VELOCITY,
                vx=vx,
                vy=vy,
                vz=vz,
                yaw_rate_dps=rate,
                source="velocity",
            )
        if kind in (P.GENERIC_ZDISTANCE, P.GENERIC_ZDISTANCE_LEGACY):
            roll, pitch, rate, z = P.unpack("<ffff", body, "z-distance setpoint")
            if kind == P.GENERIC_ZDISTANCE_LEGACY:
                rate = -rate
            return ControlTarget(
                mode_roll=Mode.ABS,
                mode_pitch=Mode.ABS,
                mode_z=Mode.ABS,
                mode_yaw=Mode.VELOCITY,
                roll_deg=roll,
                pitch_deg=-pitch,
                z=z,
                yaw_rate_dps=rate,
                source="zdistance",
            )
        if kind in (P.GENERIC_HOVER, P.GENERIC_HOVER_LEGACY):
            vx, vy, rate, z = P.unpack("<ffff", body, "hover setpoint")
            if kind == P.GENERIC_HOVER_LEGACY:
                rate = -rate
            t = ControlTarget(
                mode_x=Mode.VELOCITY,
                mode_y=Mode.VELOCITY,
                mode_z=Mode.ABS,
                mode_yaw=Mode.VELOCITY,
                vx=vx,
                vy=vy,
                z=z,
                yaw_rate_dps=rate,
                source="hover",
            )
            t.source = "hover-body"  # velocity in the body frame: rotated at control time
            return t
        if kind == P.GENERIC_FULL_STATE:
            v = P.unpack("<hhhhhhhhhIhhh", body, "full-state setpoint")
            from cflib.utils.encoding import decompress_quaternion

            qx, qy, qz, qw = decompress_quaternion(v[9])
            yaw = math.degrees(math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz)))
            return ControlTarget(
                mode_x=Mode.ABS,
                mode_y=Mode.ABS,
                mode_z=Mode.ABS,
                mode_yaw=Mode.ABS,
                x=v[0] / 1000,
                y=v[1] / 1000,
                z=v[2] / 1000,
                vx=v[3] / 1000,
                vy=v[4] / 1000,
                vz=v[5] / 1000,
                ax=v[6] / 1000,
                ay=v[7] / 1000,
                az=v[8] / 1000,
                yaw_deg=yaw,
                source="full-state",
            )
        if kind == P.GENERIC_MANUAL:
            roll, pitch, rate, thrust, is_rate = P.unpack("<fffHB", body, "manual setpoint")
            t = ControlTarget(thrust=float(min(thrust, self.max_thrust)), source="manual")
            modes = RpytModes()
            if is_rate:
                modes.roll = modes.pitch = RpytModes.RATE
            _set_attitude(t, modes, roll, -pitch)
            t.mode_yaw = Mode.VELOCITY
            t.yaw_rate_dps = rate
            return t
        raise P.ProtocolError(f"generic setpoint: unknown type {kind}")


def _set_attitude(t: ControlTarget, modes: RpytModes, roll_deg: float, pitch_deg: float) -> None:
    if modes.roll == RpytModes.RATE:
        t.mode_roll, t.roll_rate_dps = Mode.VELOCITY, roll_deg
    else:
        t.mode_roll, t.roll_deg = Mode.ABS, roll_deg
    if modes.pitch == RpytModes.RATE:
        t.mode_pitch, t.pitch_rate_dps = Mode.VELOCITY, pitch_deg
    else:
        t.mode_pitch, t.pitch_deg = Mode.ABS, pitch_deg


class PlannerState(enum.IntEnum):
    DISABLED = 0
    IDLE = 1  # "stopped": wants the motors off
    FLYING = 2
    LANDING = 3


@dataclass
class _Segment:
    t0_s: float
    duration_s: float
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    yaw0_deg: float
    yaw1_deg: float
    linear: bool = False

    def eval(
        self, t_s: float
    ) -> tuple[
        tuple[float, float, float],
        tuple[float, float, float],
        tuple[float, float, float],
        float,
        bool,
    ]:
        T = max(self.duration_s, 1e-3)
        tau = min(max((t_s - self.t0_s) / T, 0.0), 1.0)
        if self.linear:
            s, ds, dds = tau, (1.0 if tau < 1.0 else 0.0), 0.0
        else:
            # 7th-order rest-to-rest polynomial: zero velocity, acceleration and jerk at both ends.
            s = tau**4 * (35 - 84 * tau + 70 * tau**2 - 20 * tau**3)
            ds = tau**3 * (140 - 420 * tau + 420 * tau**2 - 140 * tau**3)
            dds = tau**2 * (420 - 1680 * tau + 2100 * tau**2 - 840 * tau**3)
        d = [b - a for a, b in zip(self.p0, self.p1)]
        pos = tuple(a + di * s for a, di in zip(self.p0, d))
        vel = tuple(di * ds / T for di in d)
        acc = tuple(di * dds / (T * T) for di in d)
        yaw = wrap_deg(self.yaw0_deg + wrap_deg(self.yaw1_deg - self.yaw0_deg) * s)
        return pos, vel, acc, yaw, tau >= 1.0  # type: ignore[return-value]


class HighLevelPlanner:
    """The onboard high-level commander: takeoff, land, go-to, stop (crtp_commander_high_level.c)."""

    def __init__(self) -> None:
        self.state = PlannerState.IDLE
        self.group_mask = 0
        self.pos = (0.0, 0.0, 0.0)
        self.yaw_deg = 0.0
        self.segment: _Segment | None = None
        self.takeoff_velocity_mps = 0.5
        self.landing_velocity_mps = 0.5
        self._last_push_s = -math.inf
        self.finished = False

    def in_group(self, mask: int) -> bool:
        return mask == 0 or (mask & self.group_mask) != 0

    def tell_state(self, est: Estimate) -> None:
        self.pos = (est.x, est.y, est.z)
        self.yaw_deg = est.yaw_deg

    def stop(self) -> None:
        self.state = PlannerState.IDLE
        self.segment = None

    def _current_goal(self, now_s: float) -> tuple[tuple[float, float, float], float]:
        if self.segment is not None and self.state in (PlannerState.FLYING, PlannerState.LANDING):
            pos, _, _, yaw, _ = self.segment.eval(now_s)
            return pos, yaw
        return self.pos, self.yaw_deg

    def _plan(self, now_s, p1, yaw1_deg, duration_s, state, linear=False) -> None:
        p0, yaw0 = self._current_goal(now_s)
        self.segment = _Segment(now_s, max(duration_s, 0.0), p0, p1, yaw0, yaw1_deg, linear)
        self.state = state
        self.finished = False

    def handle(self, data: bytes, now_s: float) -> int:
        """Decode one port-8 command; returns the firmware's result code."""
        if not data:
            return P.EINVAL
        cmd, body = data[0], bytes(data[1:])
        if cmd == P.HL_SET_GROUP_MASK:
            (self.group_mask,) = P.unpack("<B", body, "HL set group mask")
            return 0
        if cmd == P.HL_STOP:
            (mask,) = P.unpack("<B", body, "HL stop")
            if self.in_group(mask):
                self.stop()
            return 0
        if cmd in (P.HL_TAKEOFF_2, P.HL_LAND_2):
            mask, height, yaw_rad, use_current, duration = P.unpack(
                "<Bff?f", body, "HL takeoff/land"
            )
            return self._takeoff_or_land(
                cmd == P.HL_TAKEOFF_2, mask, height, yaw_rad, use_current, duration, now_s
            )
        if cmd in (P.HL_TAKEOFF_WITH_VELOCITY, P.HL_LAND_WITH_VELOCITY):
            mask, height, relative, yaw_rad, use_current, velocity = P.unpack(
                "<Bf?f?f", body, "HL takeoff/land with velocity"
            )
            takeoff = cmd == P.HL_TAKEOFF_WITH_VELOCITY
            z_now = self._current_goal(now_s)[0][2]
            if relative:
                height = z_now + height if takeoff else z_now - height
            if velocity <= 0:
                velocity = self.takeoff_velocity_mps if takeoff else self.landing_velocity_mps
            duration = abs(height - z_now) / velocity
            return self._takeoff_or_land(
                takeoff, mask, height, yaw_rad, use_current, duration, now_s
            )
        if cmd in (P.HL_GO_TO, P.HL_GO_TO_2):
            if cmd == P.HL_GO_TO:
                mask, relative, x, y, z, yaw_rad, duration = P.unpack("<BBfffff", body, "HL go to")
                linear = False
            else:
                mask, relative, linear, x, y, z, yaw_rad, duration = P.unpack(
                    "<BBBfffff", body, "HL go to 2"
                )
            if not self.in_group(mask):
                return 0
            goal, yaw_goal = (x, y, z), math.degrees(yaw_rad)
            if relative:
                cur, cur_yaw = self._current_goal(now_s)
                goal = (cur[0] + x, cur[1] + y, cur[2] + z)
                yaw_goal = cur_yaw + yaw_goal
            self._plan(now_s, goal, yaw_goal, duration, PlannerState.FLYING, bool(linear))
            return 0
        if cmd in (
            P.HL_START_TRAJECTORY,
            P.HL_START_TRAJECTORY_2,
            P.HL_DEFINE_TRAJECTORY,
            P.HL_SPIRAL,
        ):
            return P.ENOEXEC  # uploaded trajectories are not simulated
        return P.ENOEXEC

    def _takeoff_or_land(self, takeoff, mask, height, yaw_rad, use_current, duration, now_s) -> int:
        if not self.in_group(mask):
            return 0
        if takeoff and self.state != PlannerState.IDLE:
            return 1
        if not takeoff and self.state == PlannerState.LANDING:
            return 1
        cur, cur_yaw = self._current_goal(now_s)
        yaw = cur_yaw if use_current else math.degrees(yaw_rad)
        state = PlannerState.FLYING if takeoff else PlannerState.LANDING
        self._plan(now_s, (cur[0], cur[1], height), yaw, duration, state)
        return 0

    def hold(self, x: float, y: float, z: float, yaw_deg: float, now_s: float) -> None:
        """Start already hovering at a point (a finished takeoff): for worlds that boot flying."""
        self.pos, self.yaw_deg = (x, y, z), yaw_deg
        self.segment = _Segment(now_s, 0.0, (x, y, z), (x, y, z), yaw_deg, yaw_deg)
        self.state = PlannerState.FLYING
        self.finished = True

    def get_setpoint(self, now_s: float, est: Estimate) -> ControlTarget | None:
        """The setpoint to push this HL tick, or None when it pushes nothing."""
        if now_s - self._last_push_s < HL_PERIOD_S - 1e-9:
            return None
        self._last_push_s = now_s
        if self.state in (PlannerState.DISABLED, PlannerState.IDLE):
            self.tell_state(est)
            if self.state == PlannerState.IDLE:
                return null_target(source="hl-idle")
            return None
        assert self.segment is not None
        pos, vel, acc, yaw, done = self.segment.eval(now_s)
        self.finished = done
        if done and self.state == PlannerState.LANDING:
            self.state = PlannerState.IDLE
        self.pos, self.yaw_deg = pos, yaw
        return ControlTarget(
            mode_x=Mode.ABS,
            mode_y=Mode.ABS,
            mode_z=Mode.ABS,
            mode_yaw=Mode.ABS,
            x=pos[0],
            y=pos[1],
            z=pos[2],
            vx=vel[0],
            vy=vel[1],
            vz=vel[2],
            ax=acc[0],
            ay=acc[1],
            az=acc[2],
            yaw_deg=yaw,
            source="hl",
        )


def hl_reply(data: bytes, result: int) -> bytes:
    """The firmware answers every HL command with its first three bytes and the result."""
    head = bytes(data[:3]).ljust(3, b"\x00")
    return head + struct.pack("<B", result & 0xFF)
