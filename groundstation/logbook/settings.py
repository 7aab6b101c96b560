"""Profile section owned by the logbook."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from groundstation.strict import StrictModel


class LogbookSettings(StrictModel):
    directory: Path = Field(Path("logs"), description="Relative to the working directory.")
    enabled: bool = True
    record_video: bool = Field(False, description="Also write the camera video with detections.")
