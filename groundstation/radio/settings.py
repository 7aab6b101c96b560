"""Profile section owned by the radio."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from groundstation.strict import StrictModel


class RadioSettings(StrictModel):
    uri: str = Field("radio://0/80/2M/E7E7E7E7E7", description="cflib URI; sim:// for dry runs.")
    setpoint_rate_hz: float = Field(50.0, ge=10, le=200)
    telemetry_rate_hz: float = Field(50.0, ge=1, le=100)
    toc_cache_dir: Path = Field(Path("~/.cache/groundstation/toc"))
    link_timeout_s: float = Field(0.5, gt=0, le=1.0, description="No packet for this long = lost.")
    command_timeout_s: float = Field(2.0, gt=0)
