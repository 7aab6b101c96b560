"""The checked shapes of a run folder's own files: meta.json, summary.json, frames.jsonl lines,
and the one rule for every path a log names.

A run folder is outside input (copied, edited, or crafted), so a reader takes nothing from it
on trust: meta.json and summary.json are validated by the pydantic models below (strict types,
finite numbers; keys the readers do not use are kept as they are), a frames.jsonl line by the
codec (:class:`FrameEntry`), and every file a reader opens goes through :func:`inside`, which
resolves the path (symlinks included) and refuses it unless it stays inside the run folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from groundstation.errors import GroundStationError
from groundstation.frames import PoseError

__all__ = [
    "ContainmentError",
    "FrameEntry",
    "RunMeta",
    "RunSummary",
    "inside",
    "validation_reason",
]


class ContainmentError(GroundStationError, ValueError):
    """A path named by a log (or a file of the run) that resolves outside its run folder."""


def inside(root: Path, name: object, key: str) -> Path:
    """``root / name`` resolved (symlinks followed), refused unless it stays inside ``root``.

    ``key`` says where the name came from (``meta.json calibration_file``, ``frames.jsonl
    file``...), for the message."""
    if not isinstance(name, str) or not name:
        raise ContainmentError(f"{key} = {name!r:.60}: expected a file name inside the run folder")
    base = root.resolve()
    try:
        target = (base / name).resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # a symlink loop, a NUL byte
        raise ContainmentError(f"{key} = {name!r:.60}: cannot be resolved ({exc})") from None
    if not target.is_relative_to(base):
        raise ContainmentError(
            f"{key} = {name!r:.80} resolves to {target}, outside the run folder {base}: refused"
        )
    return target


class _CheckedFile(BaseModel):
    """Strict types (no coercion from strings), finite floats; other keys kept unchecked."""

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False)


class RunMeta(_CheckedFile):
    """meta.json: every key optional (older logs lack some)."""

    format_version: int | None = None
    run: str | None = None
    start_time: str | None = None
    start_time_unix_s: float | None = None
    profile_name: str | None = None
    calibration_file: str | None = None
    calibration_source: str | None = None
    record_frames: bool | None = None
    record_video: bool | None = None
    versions: dict[str, str | None] | None = None
    uri: str | None = None
    simulated: bool | None = None
    seed: int | None = None
    time_scale: float | None = None
    clock_start_s: float | None = None


class LogbookCounts(_CheckedFile):
    frames_recorded: int | None = None
    frames_dropped: int | None = None
    bus_dropped: int | None = None
    write_errors: int | None = None
    records: dict[str, int] | None = None


class RunSummary(_CheckedFile):
    """summary.json: the keys ``logs list``, ``logs show`` and ``plot`` read."""

    outcome: str | None = None
    reason: str | None = None
    final_error_cm: float | None = None
    time_to_perch_s: float | None = None
    attempts: int | None = None
    frames_seen: int | None = None
    frames_dropped: int | None = None
    frames_processed: int | None = None
    setpoint_rate_hz: float | None = None
    duration_s: float | None = None
    logbook: LogbookCounts | None = None


def validation_reason(exc: ValidationError) -> str:
    """The first problems of a pydantic error as ``key: message`` (dotted keys)."""
    parts = []
    for err in exc.errors()[:3]:
        key = ".".join(str(p) for p in err["loc"]) or "(top level)"
        parts.append(f"{key}: {err['msg']} (got {err.get('input')!r:.40})")
    more = len(exc.errors()) - len(parts)
    return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")


@dataclass(frozen=True, slots=True)
class FrameEntry:
    """One frames.jsonl line: a recorded frame's index, capture time and file (in the run)."""

    index: int
    capture_time_s: float
    file: str
    source: str = ""
    truth: PoseError | None = None
    shape: tuple[int, ...] = ()
    dtype: str = ""
    #: The file, resolved and checked to be inside the run folder (set by the reader).
    path: Path | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "capture_time_s": self.capture_time_s,
            "file": self.file,
            "source": self.source,
            "truth": None if self.truth is None else self.truth.as_dict(),
        }
