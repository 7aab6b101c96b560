"""Profile section owned by the logbook."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from groundstation.strict import StrictModel


class LogbookSettings(StrictModel):
    directory: Path = Field(
        Path("logs"),
        description="Where run folders are written; relative to the working directory.",
    )
    enabled: bool = Field(True, description="Write a run folder for every flight and dry run.")
    record_frames: bool = Field(
        True,
        description="Keep every camera frame losslessly (PNG) so `groundstation replay` "
        "reproduces the estimates exactly.",
    )
    frame_color: Literal["grey", "as_captured"] = Field(
        "grey",
        description="How frames are stored: `grey` is the grey image vision works on (replay "
        "from it is exact; a colour camera's frames take a third of the space), `as_captured` "
        "keeps the camera's colour.",
    )
    record_video: bool = Field(
        False, description="Also write preview.mp4: the camera video with the detections drawn."
    )
    keep_empty_frames_every: int = Field(
        5,
        ge=1,
        description="Keep one in N frames in which vision found no marker (1: all). Replay stays "
        "exact: a frame without a measurement leaves vision in the same state whatever it "
        "showed, so replay stands in a blank frame for the ones not kept.",
    )
    keep_detected_frames_every: int = Field(
        8,
        ge=1,
        description="Keep one in N frames in which vision found a marker (1: all). Replay stays "
        "exact: with each frame left out the log keeps vision's state after it, which replay "
        "restores. 8 keeps 3.75 frames/s of a 30 Hz camera.",
    )
    png_compression_level: int = Field(
        1, ge=0, le=9, description="zlib level of recorded frames: 1 is fast, 9 is small."
    )
    frame_queue_max_frames: int = Field(
        120,
        ge=1,
        description="Frames waiting for the encoder thread; beyond this a frame is dropped "
        "from the log (counted), never from the flight.",
    )
    bus_queue_max_records: int = Field(
        200_000,
        ge=1,
        description="Records the logger's bus subscription may hold before the oldest is "
        "dropped (counted in summary.json).",
    )
