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

from cflib.utils.encoding import decompress_quaternion

from groundstation.frames import wrap_deg
from groundstation.sim import protocol as P
from groundstation.sim import trajectory as tr
from groundstation.sim.drone import ControlTarget, Estimate, Mode, null_target
from groundstation.sim.memory import TRAJECTORY_MEMORY_SIZE
from groundstation.sim.schedule import lasted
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


TRAJECTORY_LOCATION_MEM = 1
TRAJECTORY_TYPE_POLY4D = 0
TRAJECTORY_TYPE_COMPRESSED = 1
NUM_TRAJECTORY_DEFINITIONS = 31
EBUSY = 16


@dataclass(frozen=True)
class TrajectoryDefinition:
    location: int
    kind: int
    offset: int
    n_pieces: int


class HighLevelPlanner:
    """The onboard high-level commander (crtp_commander_high_level.c, planner.c).

    Take-off, land, go-to (smooth or linear), stop, uploaded trajectories (poly4d and
    compressed; ``define_trajectory`` then ``start_trajectory``, relative, reversed, time
    scaled) and the group mask. Positions are in the estimate frame W, yaw in radians inside,
    as the firmware. While the supervisor does not allow flight the commander is blocked:
    every motion command answers EBUSY and a running trajectory stops.
    """

    def __init__(self, memory: bytearray | None = None) -> None:
        self.state = PlannerState.IDLE
        self.group_mask = 0
        self.pos: tr.Vec = (0.0, 0.0, 0.0)
        self.vel: tr.Vec = (0.0, 0.0, 0.0)
        self.yaw_rad = 0.0
        self.trajectory: tr.Trajectory | None = None
        self.memory = memory if memory is not None else bytearray(tr_memory_size())
        self.definitions: dict[int, TrajectoryDefinition] = {}
        self.takeoff_velocity_mps = 0.5
        self.landing_velocity_mps = 0.5
        self.blocked = False
        self._last_push_s = -math.inf
        self._now_s = 0.0

    # ---- state -----------------------------------------------------------------------------

    @property
    def yaw_deg(self) -> float:
        return wrap_deg(math.degrees(self.yaw_rad))

    @property
    def finished(self) -> bool:
        return self.trajectory is None or self.trajectory.finished(self._now_s)

    def in_group(self, mask: int) -> bool:
        return mask == 0 or (mask & self.group_mask) != 0

    def tell_state(self, est: Estimate) -> None:
        self.pos = (est.x, est.y, est.z)
        self.vel = (est.vx, est.vy, est.vz)
        self.yaw_rad = math.radians(est.yaw_deg)

    def stop(self) -> None:
        self.state = PlannerState.IDLE

    def block(self, blocked: bool) -> None:
        """crtpCommanderBlock: the supervisor forbids flight (locked, crashed, not armed...)."""
        if (
            blocked
            and not self.blocked
            and self.state
            not in (
                PlannerState.DISABLED,
                PlannerState.IDLE,
            )
        ):
            self.stop()
        self.blocked = blocked

    def _current_goal(self, now_s: float) -> tr.TrajEval | None:
        if self.state == PlannerState.LANDING and self.finished_at(now_s):
            self.state = PlannerState.IDLE
            assert self.trajectory is not None
            return self.trajectory.eval(now_s)
        if self.state in (PlannerState.FLYING, PlannerState.LANDING):
            assert self.trajectory is not None
            return self.trajectory.eval(now_s)
        return None

    def finished_at(self, now_s: float) -> bool:
        return self.trajectory is None or self.trajectory.finished(now_s)

    def _last_setpoint(self) -> tr.TrajEval:
        return tr.at_rest(self.pos, self.yaw_rad, self.vel)

    # ---- commands ----------------------------------------------------------------------------

    def handle(self, data: bytes, now_s: float) -> int:
        """Decode one port-8 command; returns the firmware's result code."""
        if not data:
            return P.EINVAL
        self._now_s = now_s
        cmd, body = data[0], bytes(data[1:])
        if cmd == P.HL_SET_GROUP_MASK:
            (self.group_mask,) = P.unpack("<B", body, "HL set group mask")
            return 0
        if cmd == P.HL_STOP:
            (mask,) = P.unpack("<B", body, "HL stop")
            if self.in_group(mask):
                self.stop()
            return 0
        if cmd == P.HL_DEFINE_TRAJECTORY:
            tid, location, kind, offset, n_pieces = P.unpack("<BBBIB", body, "HL define trajectory")
            if tid >= NUM_TRAJECTORY_DEFINITIONS:
                return P.ENOEXEC
            self.definitions[tid] = TrajectoryDefinition(location, kind, offset, n_pieces)
            return 0
        if cmd not in _MOTION_COMMANDS:
            return P.ENOEXEC
        if self.blocked:
            return EBUSY
        if cmd in (P.HL_TAKEOFF, P.HL_LAND):
            mask, height, duration = P.unpack("<Bff", body, "HL takeoff/land (v1)")
            return self._takeoff_or_land(cmd == P.HL_TAKEOFF, mask, height, 0.0, duration, now_s)
        if cmd in (P.HL_TAKEOFF_2, P.HL_LAND_2):
            mask, height, yaw_rad, use_current, duration = P.unpack(
                "<Bff?f", body, "HL takeoff/land"
            )
            yaw = self.yaw_rad if use_current else yaw_rad
            return self._takeoff_or_land(cmd == P.HL_TAKEOFF_2, mask, height, yaw, duration, now_s)
        if cmd in (P.HL_TAKEOFF_WITH_VELOCITY, P.HL_LAND_WITH_VELOCITY):
            mask, height, relative, yaw_rad, use_current, velocity = P.unpack(
                "<Bf?f?f", body, "HL takeoff/land with velocity"
            )
            takeoff = cmd == P.HL_TAKEOFF_WITH_VELOCITY
            if not self.in_group(mask):
                return 0
            z_now = self.pos[2]
            if relative:
                height = z_now + height if takeoff else z_now - height
            if velocity <= 0:
                velocity = self.takeoff_velocity_mps if takeoff else self.landing_velocity_mps
            yaw = self.yaw_rad if use_current else yaw_rad
            duration = abs(height - z_now) / velocity
            return self._takeoff_or_land(takeoff, mask, height, yaw, duration, now_s)
        if cmd in (P.HL_GO_TO, P.HL_GO_TO_2):
            if cmd == P.HL_GO_TO:
                mask, relative, x, y, z, yaw_rad, duration = P.unpack("<BBfffff", body, "HL go to")
                linear = False
            else:
                mask, relative, linear, x, y, z, yaw_rad, duration = P.unpack(
                    "<BBBfffff", body, "HL go to 2"
                )
            if self.in_group(mask):
                self._go_to(bool(relative), bool(linear), (x, y, z), yaw_rad, duration, now_s)
            return 0
        if cmd in (P.HL_START_TRAJECTORY, P.HL_START_TRAJECTORY_2):
            if cmd == P.HL_START_TRAJECTORY:
                mask, relative, reversed_, tid, timescale = P.unpack(
                    "<BBBBf", body, "HL start trajectory"
                )
                relative_yaw = False
            else:
                mask, relative, relative_yaw, reversed_, tid, timescale = P.unpack(
                    "<BBBBBf", body, "HL start trajectory 2"
                )
            if not self.in_group(mask):
                return 0
            return self._start_trajectory(
                tid, bool(relative), bool(relative_yaw), bool(reversed_), timescale, now_s
            )
        if cmd == P.HL_SPIRAL:
            mask, sideways, clockwise, angle, r0, rf, ascent, duration = P.unpack(
                "<BBBfffff", body, "HL spiral"
            )
            if not self.in_group(mask):
                return 0
            if not duration > 0 or not all(map(math.isfinite, (angle, r0, rf, ascent))):
                return P.EINVAL  # the firmware would divide by it and fly NaN setpoints
            start = tr.at_rest(self.pos, self.yaw_rad)  # the spiral sets its own velocity
            self.trajectory = tr.plan_spiral(
                now_s,
                start,
                sideways=bool(sideways),
                clockwise=bool(clockwise),
                angle_rad=angle,
                radius0_m=r0,
                radius_f_m=rf,
                ascent_m=ascent,
                duration_s=duration,
            )
            self.state = PlannerState.FLYING
            return 0
        return P.ENOEXEC

    def _takeoff_or_land(
        self,
        takeoff: bool,
        mask: int,
        height: float,
        yaw_rad: float,
        duration: float,
        now_s: float,
    ) -> int:
        if not self.in_group(mask):
            return 0
        if takeoff and self.state != PlannerState.IDLE:
            return 1
        if not takeoff and self.state == PlannerState.LANDING:
            return 1
        # From the last known setpoint (or the estimate while idle), at rest.
        start = tr.at_rest(self.pos, self.yaw_rad)
        goal = (self.pos[0], self.pos[1], height)
        self.trajectory = tr.plan_to(now_s, duration, start, goal, yaw_rad)
        self.state = PlannerState.FLYING if takeoff else PlannerState.LANDING
        return 0

    def _go_to(
        self,
        relative: bool,
        linear: bool,
        goal: tr.Vec,
        yaw_rad: float,
        duration: float,
        now_s: float,
    ) -> None:
        current = self._current_goal(now_s)
        if current is None or self.state in (PlannerState.DISABLED, PlannerState.IDLE):
            current = self._last_setpoint()
        if relative:
            goal = (goal[0] + current.pos[0], goal[1] + current.pos[1], goal[2] + current.pos[2])
            yaw_rad += current.yaw_rad
        if linear and duration > 0:
            vel: tr.Vec = (
                (goal[0] - current.pos[0]) / duration,
                (goal[1] - current.pos[1]) / duration,
                (goal[2] - current.pos[2]) / duration,
            )
            yaw0 = (current.yaw_rad + math.pi) % (2 * math.pi) - math.pi
            dyaw = (yaw_rad - yaw0 + math.pi) % (2 * math.pi) - math.pi
            start = tr.TrajEval(current.pos, vel, (0.0, 0.0, 0.0), yaw0, dyaw / duration)
            self.trajectory = tr.plan_to(
                now_s, duration, start, goal, yaw_rad, vel, dyaw / duration
            )
        else:
            self.trajectory = tr.plan_to(now_s, duration, current, goal, yaw_rad)
        self.state = PlannerState.FLYING

    def _start_trajectory(
        self,
        tid: int,
        relative: bool,
        relative_yaw: bool,
        reversed_: bool,
        timescale: float,
        now_s: float,
    ) -> int:
        d = self.definitions.get(tid)
        if d is None or d.location != TRAJECTORY_LOCATION_MEM:
            return 0  # the firmware ignores an undefined id (and answers 0)
        if d.kind == TRAJECTORY_TYPE_POLY4D:
            pieces = []
            for i in range(d.n_pieces):
                start = d.offset + i * tr.POLY4D_SIZE
                if start + tr.POLY4D_SIZE > len(self.memory):
                    break
                pieces.append(tr.Piece.unpack(bytes(self.memory[start : start + tr.POLY4D_SIZE])))
            if not pieces:
                return 0
            traj = tr.Piecewise(pieces, now_s, timescale, reversed_)
            if relative:
                traj.start_relative(self.pos, self.yaw_rad if relative_yaw else None)
            self.trajectory = traj
        elif d.kind == TRAJECTORY_TYPE_COMPRESSED:
            if timescale != 1.0 or reversed_:
                return P.ENOEXEC
            if d.offset + 8 > len(self.memory):
                return 0
            compressed = tr.Compressed(bytes(self.memory), d.offset, now_s)
            if relative:
                compressed.start_relative(self.pos)
            self.trajectory = compressed
        else:
            return 0
        self.state = PlannerState.FLYING
        return 0

    def hold(self, x: float, y: float, z: float, yaw_deg: float, now_s: float) -> None:
        """Start already hovering at a point (a finished takeoff): for worlds that boot flying."""
        self.pos, self.vel, self.yaw_rad = (x, y, z), (0.0, 0.0, 0.0), math.radians(yaw_deg)
        self.trajectory = tr.plan_to(now_s, 0.0, self._last_setpoint(), self.pos, self.yaw_rad)
        self.state = PlannerState.FLYING

    # ---- the 100 Hz push -------------------------------------------------------------------

    def get_setpoint(self, now_s: float, est: Estimate) -> ControlTarget | None:
        """The setpoint to push this HL tick, or None when it pushes nothing."""
        if not lasted(now_s, self._last_push_s, HL_PERIOD_S):
            return None
        self._last_push_s = now_s
        self._now_s = now_s
        ev = self._current_goal(now_s)
        if self.state in (PlannerState.DISABLED, PlannerState.IDLE) or ev is None:
            self.tell_state(est)
            if self.state == PlannerState.IDLE:
                return null_target(source="hl-idle")
            return None
        self.pos, self.vel, self.yaw_rad = ev.pos, ev.vel, ev.yaw_rad
        return ControlTarget(
            mode_x=Mode.ABS,
            mode_y=Mode.ABS,
            mode_z=Mode.ABS,
            mode_yaw=Mode.ABS,
            x=ev.pos[0],
            y=ev.pos[1],
            z=ev.pos[2],
            vx=ev.vel[0],
            vy=ev.vel[1],
            vz=ev.vel[2],
            ax=ev.acc[0],
            ay=ev.acc[1],
            az=ev.acc[2],
            yaw_deg=ev.yaw_deg,
            source="hl",
        )


_MOTION_COMMANDS = {
    P.HL_TAKEOFF,
    P.HL_LAND,
    P.HL_TAKEOFF_2,
    P.HL_LAND_2,
    P.HL_TAKEOFF_WITH_VELOCITY,
    P.HL_LAND_WITH_VELOCITY,
    P.HL_GO_TO,
    P.HL_GO_TO_2,
    P.HL_SPIRAL,
    P.HL_START_TRAJECTORY,
    P.HL_START_TRAJECTORY_2,
}


def tr_memory_size() -> int:
    return TRAJECTORY_MEMORY_SIZE


def hl_reply(data: bytes, result: int) -> bytes:
    """The firmware answers every HL command with its first three bytes and the result."""
    head = bytes(data[:3]).ljust(3, b"\x00")
    return head + struct.pack("<B", result & 0xFF)
