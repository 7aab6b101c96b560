"""CRTP as the Crazyflie firmware speaks it: ports, channels, commands and packet layouts.

The simulated firmware decodes exactly the bytes cflib 0.1.34 sends (``cflib.crazyflie.*``) and
answers with the layouts the real firmware uses, so the same cflib code path drives a dry run
and a real flight. Values follow ``crazyflie-firmware`` (``crtp.h``, ``commander.h``,
``crtp_commander_generic.c``, ``crtp_commander_high_level.c``, ``log.c``, ``param_logic.c``,
``crtp_supervisor.c``, ``platformservice.c``); layouts are re-derived here, not copied.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from groundstation.errors import GroundStationError

#: Protocol version the simulated firmware reports (>= 12: supervisor port, param V2 misc).
PROTOCOL_VERSION = 12
FIRMWARE_VERSION = "2026.08"  # the release whose TOC names firmware_toc.py holds
DEVICE_TYPE_NAME = "cf2"
LINK_SOURCE_MAGIC = b"Bitcraze Crazyflie"
MAX_DATA_SIZE = 30
LOG_MAX_BLOCKS = 16
LOG_MAX_OPS = 128
LOG_MAX_PAYLOAD = 26  # 30 - block id - 3-byte timestamp

# errno values the firmware returns (newlib numbering, same as Linux for these).
ENOENT = 2
E2BIG = 7
ENOEXEC = 8
ENOMEM = 12
EEXIST = 17
EINVAL = 22


class Port(IntEnum):
    CONSOLE = 0x00
    PARAM = 0x02
    COMMANDER = 0x03
    MEM = 0x04
    LOGGING = 0x05
    LOCALIZATION = 0x06
    COMMANDER_GENERIC = 0x07
    SETPOINT_HL = 0x08
    SUPERVISOR = 0x09
    PLATFORM = 0x0D
    LINKCTRL = 0x0F


def make_header(port: int, channel: int) -> int:
    """CRTP header byte; bits 2-3 are set as in every packet the firmware sends."""
    return ((port & 0x0F) << 4) | 0x0C | (channel & 0x03)


def split_header(header: int) -> tuple[int, int]:
    return (header >> 4) & 0x0F, header & 0x03


#: The empty ack payload header (port 15, channel 3) that carries the RSSI byte.
NULL_HEADER = make_header(Port.LINKCTRL, 3)
NULL_RSSI_TAG = 0x01

# ---- link control (port 15) ----------------------------------------------------------------
LINK_ECHO = 0
LINK_SOURCE = 1
LINK_SINK = 2

# ---- platform (port 13) --------------------------------------------------------------------
PLATFORM_COMMAND = 0
PLATFORM_VERSION = 1
PLATFORM_APP = 2
PLATFORM_SET_CONT_WAVE = 0
PLATFORM_REQUEST_ARMING = 1
PLATFORM_REQUEST_CRASH_RECOVERY = 2
PLATFORM_USER_NOTIFICATION = 3
VERSION_GET_PROTOCOL = 0
VERSION_GET_FIRMWARE = 1
VERSION_GET_DEVICE_TYPE = 2

# ---- TOC (log port 5 and param port 2, channel 0) ------------------------------------------
TOC_CHANNEL = 0
TOC_ELEMENT_V1 = 0
TOC_INFO_V1 = 1
TOC_ITEM_V2 = 2
TOC_INFO_V2 = 3

# ---- logging (port 5) ----------------------------------------------------------------------
LOG_CH_SETTINGS = 1
LOG_CH_DATA = 2
LOG_CREATE_BLOCK = 0
LOG_APPEND_BLOCK = 1
LOG_DELETE_BLOCK = 2
LOG_START = 3
LOG_STOP = 4
LOG_RESET = 5
LOG_CREATE_BLOCK_V2 = 6
LOG_APPEND_BLOCK_V2 = 7

#: Log variable types (log.h): id -> (struct code, size).
LOG_TYPES: dict[int, tuple[str, int]] = {
    0x01: ("B", 1),  # uint8_t
    0x02: ("H", 2),  # uint16_t
    0x03: ("I", 4),  # uint32_t
    0x04: ("b", 1),  # int8_t
    0x05: ("h", 2),  # int16_t
    0x06: ("i", 4),  # int32_t
    0x07: ("f", 4),  # float
    0x08: ("e", 2),  # FP16
}
LOG_UINT8, LOG_UINT16, LOG_UINT32, LOG_INT8, LOG_INT16, LOG_INT32, LOG_FLOAT, LOG_FP16 = range(1, 9)

# ---- params (port 2) -----------------------------------------------------------------------
PARAM_CH_READ = 1
PARAM_CH_WRITE = 2
PARAM_CH_MISC = 3
MISC_SETBYNAME = 0
MISC_VALUE_UPDATED = 1
MISC_GET_EXTENDED_TYPE = 2
MISC_PERSISTENT_STORE = 3
MISC_PERSISTENT_GET_STATE = 4
MISC_PERSISTENT_CLEAR = 5
MISC_GET_DEFAULT_VALUE = 6
MISC_GET_EXTENDED_TYPE_V2 = 7
MISC_GET_DEFAULT_VALUE_V2 = 8
PARAM_EXTENDED_PERSISTENT = 1

#: Param type nibble (param.h): id -> struct code. 0x08 is the "unsigned" bit.
PARAM_TYPES: dict[int, str] = {
    0x00: "b",
    0x01: "h",
    0x02: "i",
    0x03: "q",
    0x08: "B",
    0x09: "H",
    0x0A: "I",
    0x0B: "Q",
    0x05: "e",
    0x06: "f",
    0x07: "d",
}
PARAM_INT8, PARAM_INT16, PARAM_INT32 = 0x00, 0x01, 0x02
PARAM_UINT8, PARAM_UINT16, PARAM_UINT32 = 0x08, 0x09, 0x0A
PARAM_FLOAT = 0x06
PARAM_FLAG_EXTENDED = 0x10
PARAM_FLAG_CORE = 0x20
PARAM_FLAG_RO = 0x40

# ---- memory (port 4) -----------------------------------------------------------------------
MEM_CH_INFO = 0
MEM_INFO_VER = 0
MEM_INFO_NBR = 1
MEM_INFO_DETAILS = 2

# ---- localization (port 6) -----------------------------------------------------------------
LOC_CH_POSITION = 0
LOC_CH_GENERIC = 1
LOC_CH_POSITION_PACKED = 2
LOC_EMERGENCY_STOP = 3
LOC_EMERGENCY_STOP_WATCHDOG = 4
LOC_EXT_POSE = 8
LOC_EXT_POSE_PACKED = 9
#: Packed external positions carry the last byte of each drone's radio address.
RADIO_ADDRESS_LAST_BYTE = 0xE7

# ---- supervisor (port 9) -------------------------------------------------------------------
SUPERVISOR_CH_INFO = 0
SUPERVISOR_CH_COMMAND = 1
SUP_CMD_ARM = 0x01
SUP_CMD_RECOVER = 0x02
SUP_CMD_EMERGENCY_STOP = 0x03
SUP_CMD_EMERGENCY_STOP_WATCHDOG = 0x04
SUP_INFO_GET_BITFIELD = 0x0C
SUP_RESPONSE = 0x80

# supervisor.info bits
SUP_BIT_CAN_BE_ARMED = 1 << 0
SUP_BIT_IS_ARMED = 1 << 1
SUP_BIT_AUTO_ARMED = 1 << 2
SUP_BIT_CAN_FLY = 1 << 3
SUP_BIT_IS_FLYING = 1 << 4
SUP_BIT_IS_TUMBLED = 1 << 5
SUP_BIT_IS_LOCKED = 1 << 6
SUP_BIT_IS_CRASHED = 1 << 7
SUP_BIT_HL_ACTIVE = 1 << 8
SUP_BIT_HL_FINISHED = 1 << 9
SUP_BIT_HL_DISABLED = 1 << 10

# ---- commanders ----------------------------------------------------------------------------
GENERIC_CH_SETPOINT = 0
GENERIC_CH_META = 1
META_NOTIFY_SETPOINT_STOP = 0

GENERIC_STOP = 0
GENERIC_VELOCITY_WORLD_LEGACY = 1
GENERIC_ZDISTANCE_LEGACY = 2
GENERIC_HOVER_LEGACY = 5
GENERIC_FULL_STATE = 6
GENERIC_POSITION = 7
GENERIC_VELOCITY_WORLD = 8
GENERIC_ZDISTANCE = 9
GENERIC_HOVER = 10
GENERIC_MANUAL = 11

HL_SET_GROUP_MASK = 0
HL_TAKEOFF = 1
HL_LAND = 2
HL_STOP = 3
HL_GO_TO = 4
HL_START_TRAJECTORY = 5
HL_DEFINE_TRAJECTORY = 6
HL_TAKEOFF_2 = 7
HL_LAND_2 = 8
HL_TAKEOFF_WITH_VELOCITY = 9
HL_LAND_WITH_VELOCITY = 10
HL_SPIRAL = 11
HL_GO_TO_2 = 12
HL_START_TRAJECTORY_2 = 13


class ProtocolError(GroundStationError, ValueError):
    """A packet whose layout does not match what its port/channel/command requires."""


def unpack(fmt: str, data: bytes, what: str) -> tuple[Any, ...]:
    """``struct.unpack`` of the leading bytes with an error naming the packet."""
    size = struct.calcsize(fmt)
    if len(data) < size:
        raise ProtocolError(f"{what}: expected {size} bytes, got {len(data)}")
    return struct.unpack(fmt, data[:size])


# ---- decoded commander packets -------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RpytPacket:
    """Legacy commander (port 3): the pitch field is the firmware's legacy sign (nose up +)."""

    roll_deg: float
    pitch_legacy_deg: float
    yaw_rate_dps: float
    thrust: int


def decode_rpyt(data: bytes) -> RpytPacket:
    roll, pitch, yaw_rate, thrust = unpack("<fffH", data, "legacy RPYT setpoint")
    return RpytPacket(roll, pitch, yaw_rate, thrust)


def encode_rpyt(
    roll_deg: float, pitch_legacy_deg: float, yaw_rate_dps: float, thrust: int
) -> bytes:
    return struct.pack("<fffH", roll_deg, pitch_legacy_deg, yaw_rate_dps, thrust)


def encode_position(x_m: float, y_m: float, z_m: float, yaw_deg: float) -> bytes:
    return struct.pack("<Bffff", GENERIC_POSITION, x_m, y_m, z_m, yaw_deg)


def encode_notify_stop(remain_valid_ms: int = 0) -> bytes:
    return struct.pack("<BI", META_NOTIFY_SETPOINT_STOP, remain_valid_ms)


def pack_toc_name(group: str, name: str) -> bytes:
    return group.encode("ascii") + b"\x00" + name.encode("ascii") + b"\x00"


def parse_toc_name(data: bytes) -> tuple[str, str]:
    parts = bytes(data).split(b"\x00")
    if len(parts) < 2:
        raise ProtocolError(f"malformed group/name {bytes(data)!r}")
    return parts[0].decode("ascii", "replace"), parts[1].decode("ascii", "replace")
