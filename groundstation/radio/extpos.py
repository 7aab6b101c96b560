"""The extpos facet: the drone's pose from an external system (cflib's ``cf.extpos``).

A motion-capture system measures the drone better than its own sensors; the firmware's
estimator fuses what the ground station forwards (``locSrv`` external position and pose).
Sending is fire-and-forget, like cflib's: a pose is worth nothing once the next one exists, so
a pose that finds the link down is not queued but counted as not sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from groundstation.radio.connection import Connection
from groundstation.radio.context import RadioContext


class ExternalPose:
    """``radio.extpos``: ``radio.extpos.send(position_m, quaternion_xyzw)``."""

    def __init__(self, ctx: RadioContext, connection: Connection) -> None:
        self._ctx = ctx
        self._connection = connection
        self.sent = 0  # poses handed to cflib
        self.not_sent = 0  # poses dropped: no usable link, or not finite

    def send(
        self, position_m: Sequence[float], quaternion_xyzw: Sequence[float] | None = None
    ) -> bool:
        """Forward one external position (and attitude, when given) to the drone's estimator;
        False when it was not sent (link not usable, or a non-finite number)."""
        values = [*position_m, *(quaternion_xyzw or ())]
        health = self._connection.health
        session = self._connection.session
        if session is None or not health.can_send or not all(math.isfinite(v) for v in values):
            self.not_sent += 1
            return False
        x, y, z = (float(v) for v in position_m)
        if quaternion_xyzw is None:
            session.cf.extpos.send_extpos(x, y, z)
        else:
            qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
            session.cf.extpos.send_extpose(x, y, z, qx, qy, qz, qw)
        self.sent += 1
        return True
