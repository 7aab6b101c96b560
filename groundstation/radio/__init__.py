"""The radio: cflib's Crazyflie with an asyncio face, as facets over one link (docs/radio.md)."""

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
from groundstation.radio.interface import RadioInterface
from groundstation.radio.link_health import LinkStatus, LossReport
from groundstation.radio.modes import CommanderMode
from groundstation.radio.radio import Radio, RadioStats
from groundstation.radio.settings import RadioSettings

__all__ = [
    "ArmRejected",
    "CommandTimeout",
    "CommanderMode",
    "ConnectionFailed",
    "FirmwareLocked",
    "LinkLost",
    "LinkStatus",
    "LogConfigError",
    "LossReport",
    "NotConnected",
    "ParamError",
    "Radio",
    "RadioError",
    "RadioInterface",
    "RadioSettings",
    "RadioStats",
]
