"""What every motion-capture source yields: frames of rigid-body poses on the flight's clock."""

from __future__ import annotations

import math
from collections.abc import AsyncGenerator
from dataclasses import dataclass
from typing import Protocol

from groundstation.errors import GroundStationError


class MocapError(GroundStationError, RuntimeError):
    """The motion-capture system cannot be used (the message says which and why)."""


@dataclass(frozen=True, slots=True)
class BodyPose:
    """One rigid body in W: position (m) and attitude as a quaternion (x, y, z, w)."""

    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]

    @property
    def finite(self) -> bool:
        return all(math.isfinite(v) for v in (*self.position_m, *self.quaternion_xyzw))


@dataclass(frozen=True, slots=True)
class MocapFrame:
    """The bodies one capture saw, at the clock time of the capture."""

    time_s: float
    bodies: dict[str, BodyPose]


class MocapSource(Protocol):
    """A motion-capture system: ``async for frame in source.frames()``, then ``aclose()``."""

    @property
    def name(self) -> str:
        """What it is, for events and errors (e.g. "qualisys at 192.168.5.21")."""
        ...

    def frames(self) -> AsyncGenerator[MocapFrame, None]:
        """Frames as they arrive; a slow reader gets the newest (none queue up)."""
        ...

    async def aclose(self) -> None: ...
