"""What the logbook keeps of the profile a run flew with.

The composition layer (``groundstation.assembly``) hands this over; the logbook never loads or
validates a profile itself, so it depends on no subsystem's settings but its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.logbook.settings import LogbookSettings


@dataclass(frozen=True)
class ProfileCopy:
    """The profile as data to write into the run folder, and the few values the writer uses."""

    name: str
    #: The whole profile as JSON-like data (written as the run's ``profile.toml``).
    data: Mapping[str, Any]
    #: The calibration file the profile names (copied into the run folder).
    calibration_path: Path
    #: The profile's ``[logbook]`` section.
    logbook: LogbookSettings
    #: The camera's frame rate (the preview video's rate).
    frame_rate_hz: float
