"""Names shared by the writer and the reader: which record goes to which file of a run folder.

Kept in one place so that the writer, the reader, the MCAP export, ``fit-weights`` and
docs/logs.md agree. Changing a name here changes the on-disk format: bump ``FORMAT_VERSION``.
"""

from __future__ import annotations

import re

from groundstation import records

#: Written into meta.json; a reader refuses nothing but reports a newer version.
FORMAT_VERSION = 1

META_FILE = "meta.json"
SUMMARY_FILE = "summary.json"
PROFILE_FILE = "profile.toml"
CALIBRATION_STEM = "calibration"
FRAMES_DIR = "frames"
FRAMES_INDEX = "frames.jsonl"
PREVIEW_FILE = "preview.mp4"

#: Record type -> stream (file ``<stream>.jsonl``). Anything else goes to ``other``.
STREAM_OF: dict[type, str] = {
    records.FrameDetections: "detections",
    records.EstimateRecord: "estimates",
    records.PlannerTick: "planner",
    records.PhaseChange: "phases",
    records.DroneState: "telemetry",
    records.BatteryState: "telemetry",
    records.SupervisorState: "telemetry",
    records.LinkState: "telemetry",
    records.Event: "events",
    records.SimTruth: "truth",
}
OTHER_STREAM = "other"

#: Streams created at open even if nothing is written to them (truth only in simulation).
CORE_STREAMS = ("detections", "estimates", "planner", "phases", "telemetry", "events")

#: Every JSONL stream the reader knows, in the order ``logs show`` lists them.
ALL_STREAMS = (*CORE_STREAMS, "truth", OTHER_STREAM, "frames")


def stream_file(stream: str) -> str:
    return FRAMES_INDEX if stream == "frames" else f"{stream}.jsonl"


def frame_file(index: int, extension: str = ".png") -> str:
    """Path of one recorded frame inside the run folder (POSIX separators, as in frames.jsonl)."""
    return f"{FRAMES_DIR}/{index:07d}{extension}"


def safe_name(text: str) -> str:
    """A profile name made safe for a folder name (letters, digits, '-', '_', '.')."""
    cleaned = re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-.")
    return cleaned or "profile"


def time_of(record: object) -> float | None:
    """The pipeline-clock time a record is about (capture time for camera-derived records)."""
    for name in ("capture_time_s", "time_s"):
        value = getattr(record, name, None)
        if isinstance(value, (int, float)):
            return float(value)
    return None
