"""Profile section owned by the dashboard: warning thresholds. (No textual import here.)"""

from __future__ import annotations

from pydantic import Field

from groundstation.strict import StrictModel


class DashboardSettings(StrictModel):
    warn_link_quality_pct: float = Field(80.0, ge=0, le=100)
    warn_latency_ms: float = Field(60.0, gt=0)
    warn_battery_v: float = Field(3.45, gt=0)
    warn_frame_age_s: float = Field(0.2, gt=0)
    warn_setpoint_rate_fraction: float = Field(0.8, gt=0, le=1)
