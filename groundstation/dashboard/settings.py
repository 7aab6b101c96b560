"""Profile section owned by the dashboard: warning thresholds and refresh timing.

No textual import here: the profile imports this module, and the core must load without the UI.
Each threshold says which way it trips: ``warn_*_below`` turns a figure to the warning style when
it drops under the value, ``warn_*_above`` when it rises past it.
"""

from __future__ import annotations

from pydantic import Field

from groundstation.strict import StrictModel


class DashboardSettings(StrictModel):
    warn_link_quality_pct: float = Field(
        80.0, ge=0, le=100, description="Link quality (% of packets acknowledged) below this warns."
    )
    warn_uplink_rssi_dbm: float = Field(
        -85.0, le=0, description="Uplink RSSI (dBm) below this warns (weak signal)."
    )
    warn_latency_ms: float = Field(
        60.0, gt=0, description="Round-trip radio latency (ms) above this warns."
    )
    warn_packet_age_s: float = Field(
        0.5, gt=0, description="Time since the last packet from the drone (s) above this warns."
    )
    warn_battery_v: float = Field(3.45, gt=0, description="Battery voltage (V) below this warns.")
    warn_frame_age_s: float = Field(
        0.2, gt=0, description="Age of the newest processed camera frame (s) above this warns."
    )
    warn_setpoint_rate_fraction: float = Field(
        0.8,
        gt=0,
        le=1,
        description="Achieved setpoint rate below this fraction of planner.rate_hz warns.",
    )
    warn_camera_rate_fraction: float = Field(
        0.7,
        gt=0,
        le=1,
        description="Camera frame rate below this fraction of camera.frame_rate_hz warns.",
    )
    warn_detection_rate_pct: float = Field(
        50.0,
        ge=0,
        le=100,
        description="Share of processed frames with a detected marker (%) below this warns "
        "while the planner expects to see the target.",
    )
    refresh_rate_hz: float = Field(
        10.0, gt=0, le=60, description="How often the widgets redraw from the newest records."
    )
    slow_refresh_hz: float = Field(
        2.0,
        gt=0,
        le=60,
        description="Figures that are only read (link values, time in phase) repaint at this rate; "
        "a new phase or a figure crossing a threshold repaints at once.",
    )
    rate_window_s: float = Field(
        2.0, gt=0, description="Window over which camera and detection rates are measured (s)."
    )
    history_s: float = Field(20.0, gt=0, description="Length of the error history sparklines (s).")
    plot_span_cm: tuple[float, ...] = Field(
        (5.0, 10.0, 25.0, 50.0, 100.0, 200.0),
        min_length=1,
        description="Half-widths (cm) the top-down plot picks from: the smallest that shows the gear.",
    )
    plot_ring_cm: float = Field(
        2.0, gt=0, description="Radius of the ring drawn around the target on the plot (cm)."
    )
    freeze_gc: bool = Field(
        True,
        description="At start-up, move every object alive (modules, Textual's widgets and styles) "
        "out of the garbage collector's reach (gc.freeze): a full collection otherwise walks them "
        "all and stalls the shared event loop for ~100 ms, planner ticks included.",
    )
    event_log_lines: int = Field(500, ge=10, description="Lines the event log keeps.")
