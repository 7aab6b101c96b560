"""The radio: cflib's Crazyflie with an asyncio face (see docs/radio.md)."""

from groundstation.radio.errors import (
    ArmRejected,
    CommandTimeout,
    ConnectionFailed,
    FirmwareLocked,
    LinkLost,
    LogConfigError,
    NotConnected,
    ParamError,
    RadioError,
)
from groundstation.radio.radio import Radio, RadioStats
from groundstation.radio.settings import RadioSettings

__all__ = [
    "ArmRejected",
    "CommandTimeout",
    "ConnectionFailed",
    "FirmwareLocked",
    "LinkLost",
    "LogConfigError",
    "NotConnected",
    "ParamError",
    "Radio",
    "RadioError",
    "RadioSettings",
    "RadioStats",
]
