"""What the radio logs from the firmware and how a log block becomes a record.

Three log blocks:

- ``pose``: position and attitude of the state estimate (six floats, 24 of the 26 bytes a log
  packet carries), so the attitude a frame is corrected with is the one of that same position
  sample;
- ``velocity``: the estimate's velocity at the same rate (one DroneState per pose sample, with
  the newest velocity: it only feeds prediction, where one period of staleness does not matter),
  and the controller's thrust command ``controller.actuatorThrust`` (the planner measures the
  hover thrust from it, see docs/planner.md);
- ``status``: battery voltage, power state and the supervisor bitfield, at a lower rate.

Everything is fetched as stored (float), which every firmware and the simulator serve alike.

The firmware logs ``stateEstimate.pitch`` with the legacy "nose up is positive" sign; the
decoder flips it here, at the boundary, so everything above the radio is right-handed
(docs/frames.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from groundstation.records import BatteryState, DroneState, SupervisorState


@dataclass(frozen=True, slots=True)
class LogVariable:
    name: str
    fetch_as: str  # cflib type name ("float", "FP16", "uint16_t", ...)


POSE_VARIABLES: tuple[LogVariable, ...] = (
    LogVariable("stateEstimate.x", "float"),
    LogVariable("stateEstimate.y", "float"),
    LogVariable("stateEstimate.z", "float"),
    LogVariable("stateEstimate.roll", "float"),
    LogVariable("stateEstimate.pitch", "float"),
    LogVariable("stateEstimate.yaw", "float"),
)

VELOCITY_VARIABLES: tuple[LogVariable, ...] = (
    LogVariable("stateEstimate.vx", "float"),
    LogVariable("stateEstimate.vy", "float"),
    LogVariable("stateEstimate.vz", "float"),
    LogVariable("controller.actuatorThrust", "float"),
)

STATUS_VARIABLES: tuple[LogVariable, ...] = (
    LogVariable("pm.vbat", "float"),
    LogVariable("pm.state", "int8_t"),
    LogVariable("supervisor.info", "uint16_t"),
)

# Firmware pm.state values (src/hal/interface/pm.h: PMStates).
POWER_STATES: dict[int, str] = {
    0: "battery",
    1: "charging",
    2: "charged",
    3: "low_power",
    4: "shutdown",
}

# supervisor.info bits (firmware supervisor.c; the same order as cflib's Supervisor.STATES).
BIT_CAN_ARM = 0
BIT_ARMED = 1
BIT_AUTO_ARMED = 2
BIT_CAN_FLY = 3
BIT_FLYING = 4
BIT_TUMBLED = 5
BIT_LOCKED = 6
BIT_CRASHED = 7


def period_ms(rate_hz: float) -> int:
    """A log period cflib accepts: a multiple of 10 ms in [10, 2540]."""
    ms = round(1000.0 / rate_hz / 10.0) * 10
    return max(10, min(2540, ms))


def decode_velocity(data: Mapping[str, float]) -> tuple[float, float, float]:
    return (
        float(data["stateEstimate.vx"]),
        float(data["stateEstimate.vy"]),
        float(data["stateEstimate.vz"]),
    )


def decode_thrust(data: Mapping[str, float]) -> float | None:
    """The thrust command of a velocity sample (None if the block does not carry it)."""
    value = data.get("controller.actuatorThrust")
    return None if value is None else float(value)


def decode_pose(
    data: Mapping[str, float],
    time_s: float,
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    thrust_cmd: float | None = None,
) -> DroneState:
    """A DroneState from a pose sample and the newest velocity (and thrust) sample."""
    vx, vy, vz = velocity_mps
    return DroneState(
        time_s=time_s,
        x_m=float(data["stateEstimate.x"]),
        y_m=float(data["stateEstimate.y"]),
        z_m=float(data["stateEstimate.z"]),
        vx_mps=vx,
        vy_mps=vy,
        vz_mps=vz,
        roll_deg=float(data["stateEstimate.roll"]),
        pitch_deg=-float(data["stateEstimate.pitch"]),  # legacy firmware sign -> right-handed
        yaw_deg=float(data["stateEstimate.yaw"]),
        thrust_cmd=thrust_cmd,
    )


def decode_battery(data: Mapping[str, float], time_s: float, low_battery_v: float) -> BatteryState:
    voltage_v = float(data["pm.vbat"])
    code = int(data["pm.state"])
    power_state = POWER_STATES.get(code, f"unknown({code})")
    return BatteryState(
        time_s=time_s,
        voltage_v=voltage_v,
        power_state=power_state,
        low=power_state in ("low_power", "shutdown") or voltage_v < low_battery_v,
    )


def decode_supervisor(bits: int, time_s: float) -> SupervisorState:
    def bit(n: int) -> bool:
        return bool((bits >> n) & 1)

    return SupervisorState(
        time_s=time_s,
        can_arm=bit(BIT_CAN_ARM),
        armed=bit(BIT_ARMED),
        auto_armed=bit(BIT_AUTO_ARMED),
        can_fly=bit(BIT_CAN_FLY),
        flying=bit(BIT_FLYING),
        tumbled=bit(BIT_TUMBLED),
        locked=bit(BIT_LOCKED),
        crashed=bit(BIT_CRASHED),
    )


def decode_status(
    data: Mapping[str, float], time_s: float, low_battery_v: float
) -> tuple[BatteryState, SupervisorState]:
    return (
        decode_battery(data, time_s, low_battery_v),
        decode_supervisor(int(data["supervisor.info"]), time_s),
    )
