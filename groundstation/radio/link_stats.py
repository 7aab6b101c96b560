"""Link statistics as cflib reports them, and the :class:`LinkState` record built from them.

The Crazyradio reports link quality (from the ack retry count) and uplink RSSI (from the ack
payload); cflib measures the ping round trip. USB and some simulated links report none of it:
the link quality then falls back to the share of expected pose packets received in the last
clock second.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from groundstation.radio.context import RadioContext
from groundstation.records import LinkState


class LinkStatistics:
    """The newest figures of the current link (cflib threads write, the loop reads)."""

    def __init__(self, ctx: RadioContext, pose_times_s: deque[float]) -> None:
        self._ctx = ctx
        self._pose_times_s = pose_times_s
        self.link_quality_pct: float | None = None
        self.uplink_rssi_dbm: float | None = None
        self.latency_ms: float | None = None

    def attach(self, cf: Any) -> None:
        """Listen to a new link's statistics (None until it reports; the sim may never)."""
        stats = cf.link_statistics
        stats.link_quality_updated.add_callback(self._on_link_quality)
        stats.uplink_rssi_updated.add_callback(self._on_uplink_rssi)
        stats.latency_updated.add_callback(self._on_latency)

    def _on_link_quality(self, value: float) -> None:
        self.link_quality_pct = float(value)

    def _on_uplink_rssi(self, value: float) -> None:
        # The Crazyradio reports RSSI as a positive number of -dBm.
        self.uplink_rssi_dbm = -abs(float(value))

    def _on_latency(self, value_ms: float) -> None:
        # cflib measures the ping round trip in wall milliseconds; report clock milliseconds.
        self.latency_ms = float(value_ms) * self._ctx.clock.scale

    def state(
        self, now_s: float, connected: bool, last_rx_s: float | None, setpoint_rate_hz: float
    ) -> LinkState:
        age_s = float("inf") if last_rx_s is None else max(0.0, now_s - last_rx_s)
        quality = self.link_quality_pct
        if quality is None:
            recent = sum(1 for t in self._pose_times_s if now_s - 1.0 < t <= now_s)
            quality = min(100.0, 100.0 * recent / self._ctx.settings.telemetry_rate_hz)
        return LinkState(
            time_s=now_s,
            connected=connected,
            link_quality_pct=quality,
            uplink_rssi_dbm=self.uplink_rssi_dbm,
            latency_ms=self.latency_ms,
            setpoint_rate_hz=setpoint_rate_hz,
            last_packet_age_s=age_s,
        )
