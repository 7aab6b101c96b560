"""Reading run folders back: ``open_run(path) -> RunLog`` and ``list_runs(directory)``.

The reader never crashes on a log cut short: a process killed mid-write leaves at most one
partial last line per stream, which is skipped and reported in ``RunLog.truncated``; any other
undecodable line is skipped and reported in ``RunLog.problems``. A killed run has no
summary.json (``RunLog.summary is None``). The run's profile copy is at ``RunLog.profile_path``;
loading it is the composition layer's job (``groundstation.assembly.run_profile``): the logbook
knows no subsystem's settings.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.errors import GroundStationError
from groundstation.frames import PoseError
from groundstation.logbook import layout
from groundstation.logbook.codec import CodecError, decode, decode_as
from groundstation.logbook.settings import LogbookSettings
from groundstation.records import Frame

__all__ = [
    "LineProblem",
    "RunInfo",
    "RunLog",
    "RunNotFoundError",
    "default_directory",
    "find_run",
    "list_runs",
    "open_run",
    "resolve_run",
]


class RunNotFoundError(GroundStationError, FileNotFoundError):
    """No run folder by that name (the message lists where it looked)."""


@dataclass(frozen=True, slots=True)
class LineProblem:
    """One line that was skipped: which stream, which line (1-based) and why."""

    stream: str
    line: int
    reason: str
    size_bytes: int = 0


class RunLog:
    """One run folder, opened for reading. Streams are read lazily, on every iteration."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_dir():
            raise RunNotFoundError(f"{self.path}: not a run folder")
        self._problems: dict[tuple[str, int], LineProblem] = {}
        self.meta: dict[str, Any] = self._read_json(layout.META_FILE) or {}
        self.summary: dict[str, Any] | None = self._read_json(layout.SUMMARY_FILE)
        #: stream -> the partial last line that was skipped (a killed process).
        self.truncated: dict[str, LineProblem] = {}
        for stream in self.streams():
            cut = _partial_last_line(self.path / layout.stream_file(stream), stream)
            if cut is not None:
                self.truncated[stream] = cut

    # ---- metadata -------------------------------------------------------------------------

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def complete(self) -> bool:
        """True when the run closed normally (summary.json written)."""
        return self.summary is not None

    @property
    def simulated(self) -> bool:
        return bool(self.meta.get("simulated"))

    @property
    def profile_path(self) -> Path:
        """The copy of the profile the run flew with (it may be missing in a damaged run)."""
        return self.path / layout.PROFILE_FILE

    @property
    def problems(self) -> list[LineProblem]:
        """Lines skipped so far (truncated last lines included), in stream/line order."""
        merged = dict(self._problems)
        for stream, cut in self.truncated.items():
            merged[(stream, cut.line)] = cut
        return [merged[k] for k in sorted(merged)]

    def _read_json(self, name: str) -> dict[str, Any] | None:
        path = self.path / name
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            self._problems[(name, 0)] = LineProblem(name, 0, f"unreadable: {exc}")
            return None
        return data if isinstance(data, dict) else None

    # ---- streams --------------------------------------------------------------------------

    def streams(self) -> list[str]:
        """The JSONL streams present in this run, in the documented order."""
        return [s for s in layout.ALL_STREAMS if (self.path / layout.stream_file(s)).is_file()]

    def lines(self, stream: str) -> Iterator[dict[str, Any]]:
        """Raw JSON objects of one stream, skipping (and reporting) bad or partial lines."""
        path = self.path / layout.stream_file(stream)
        if not path.is_file():
            return
        cut = self.truncated.get(stream)
        with open(path, "rb") as fh:
            for number, raw in enumerate(fh, start=1):
                if cut is not None and number == cut.line:
                    return
                try:
                    data = json.loads(raw)
                except ValueError as exc:
                    self._problems[(stream, number)] = LineProblem(
                        stream, number, f"not JSON: {exc}", len(raw)
                    )
                    continue
                if not isinstance(data, dict):
                    self._problems[(stream, number)] = LineProblem(
                        stream, number, "not a JSON object", len(raw)
                    )
                    continue
                data["_line"] = number
                yield data

    def records(self, kind: str | type) -> Iterator[Any]:
        """Decoded records of a stream ("estimates", "telemetry", ...) or of one record type
        (``EstimateRecord`` or ``"EstimateRecord"``), in the order they were written."""
        stream, type_name = self._resolve_kind(kind)
        if stream == "frames":
            yield from self.frames()
            return
        for data in self.lines(stream):
            if type_name is not None and data.get("type") != type_name:
                continue
            number = data.pop("_line")
            try:
                yield decode(data)
            except CodecError as exc:
                self._problems[(stream, number)] = LineProblem(stream, number, str(exc))

    def _resolve_kind(self, kind: str | type) -> tuple[str, str | None]:
        if isinstance(kind, type):
            return layout.STREAM_OF.get(
                kind, "frames" if kind is Frame else layout.OTHER_STREAM
            ), kind.__name__
        if kind in layout.ALL_STREAMS:
            return kind, None
        for cls, stream in layout.STREAM_OF.items():
            if cls.__name__ == kind:
                return stream, kind
        if kind == "Frame":
            return "frames", "Frame"
        raise ValueError(
            f"unknown stream or record type {kind!r}; streams: {', '.join(layout.ALL_STREAMS)}"
        )

    def count(self, stream: str) -> int:
        """Whole lines in a stream (cheap: counts newlines, minus a truncated last line)."""
        path = self.path / layout.stream_file(stream)
        if not path.is_file():
            return 0
        n = 0
        with open(path, "rb") as fh:
            while chunk := fh.read(1 << 20):
                n += chunk.count(b"\n")
        size = path.stat().st_size
        if size and stream not in self.truncated and not _ends_with_newline(path):
            n += 1  # a whole last line that only lacks its newline
        return n

    # ---- frames ---------------------------------------------------------------------------

    @property
    def has_frames(self) -> bool:
        return (self.path / layout.FRAMES_INDEX).is_file()

    def frame_entries(self) -> Iterator[dict[str, Any]]:
        """frames.jsonl entries (index, capture time, file, truth) without loading images."""
        for data in self.lines("frames"):
            data.pop("_line", None)
            yield data

    def frames(self) -> Iterator[Frame]:
        """Recorded frames, decoded exactly as captured; unreadable files are skipped."""
        for number, entry in enumerate(self.frame_entries(), start=1):
            try:
                image = _load_image(self.path / entry["file"])
                truth = entry.get("truth")
                yield Frame(
                    image=image,
                    capture_time_s=float(entry["capture_time_s"]),
                    index=int(entry["index"]),
                    source=str(entry.get("source", "")),
                    truth=decode_as(PoseError, truth) if truth is not None else None,
                )
            except (KeyError, OSError, ValueError, CodecError) as exc:
                self._problems[("frames", number)] = LineProblem("frames", number, f"frame: {exc}")


def _load_image(path: Path) -> Any:
    import numpy as np

    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False)
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise OSError(f"{path}: missing or not a readable image")
    return image


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"


def _partial_last_line(path: Path, stream: str) -> LineProblem | None:
    """The last line if it is cut short (no newline and not parseable JSON), else None."""
    size = path.stat().st_size
    if size == 0 or _ends_with_newline(path):
        return None
    with open(path, "rb") as fh:
        # Walk back to the last newline; lines are small, so this reads a few kB at most.
        block = 1 << 14
        pos = size
        tail = b""
        while pos > 0:
            step = min(block, pos)
            pos -= step
            fh.seek(pos)
            tail = fh.read(step) + tail
            if b"\n" in tail:
                break
        cut_at = tail.rfind(b"\n")
        partial = tail[cut_at + 1 :]
        try:
            json.loads(partial)
            return None  # a whole record whose newline never made it
        except ValueError:
            pass
        fh.seek(0)
        newlines = 0
        while chunk := fh.read(1 << 20):
            newlines += chunk.count(b"\n")
    return LineProblem(
        stream, newlines + 1, "truncated last line (process stopped mid-write)", len(partial)
    )


# ---- finding runs --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RunInfo:
    """One line of ``groundstation logs list``."""

    name: str
    path: Path
    start_time: str | None
    profile_name: str | None
    simulated: bool | None
    outcome: str  # from summary.json, or "incomplete" when the run never closed
    duration_s: float | None
    frames_recorded: int | None


def default_directory() -> Path:
    """Where runs are written unless a profile says otherwise (the logbook section's default)."""
    return LogbookSettings().directory


def _is_run(path: Path) -> bool:
    return path.is_dir() and (path / layout.META_FILE).is_file()


def list_runs(directory: Path | str) -> list[RunInfo]:
    """Every run folder under ``directory``, oldest first (names sort by start time)."""
    root = Path(directory)
    if not root.is_dir():
        return []
    out = []
    for path in sorted(p for p in root.iterdir() if _is_run(p)):
        meta = _json_or_none(path / layout.META_FILE) or {}
        summary = _json_or_none(path / layout.SUMMARY_FILE)
        logbook = (summary or {}).get("logbook") or {}
        out.append(
            RunInfo(
                name=path.name,
                path=path,
                start_time=meta.get("start_time"),
                profile_name=meta.get("profile_name"),
                simulated=meta.get("simulated"),
                outcome=str(summary.get("outcome", "closed"))
                if summary is not None
                else "incomplete",
                duration_s=(summary or {}).get("duration_s"),
                frames_recorded=logbook.get("frames_recorded"),
            )
        )
    return out


def _json_or_none(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def resolve_run(run: str | Path, directory: Path | str | None = None) -> Path:
    """A run folder from a path, a name under ``directory``, a unique prefix or "latest".

    ``directory`` defaults to the logbook's default folder (``logbook.directory``, ``logs/``).
    """
    candidate = Path(run).expanduser()
    if _is_run(candidate):
        return candidate
    root = Path(directory) if directory is not None else default_directory()
    if _is_run(root / str(run)):
        return root / str(run)
    runs = [p for p in sorted(root.iterdir()) if _is_run(p)] if root.is_dir() else []
    if str(run) in ("latest", "last") and runs:
        return runs[-1]
    matches = [p for p in runs if p.name.startswith(str(run))]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        names = ", ".join(p.name for p in matches[:5])
        raise RunNotFoundError(f"{run!r} matches several runs in {root}: {names}")
    raise RunNotFoundError(
        f"no run {str(run)!r}: not a run folder and not found in {root}"
        + (f" (latest: {runs[-1].name})" if runs else " (no runs there)")
    )


def open_run(path: Path | str) -> RunLog:
    """Open a run folder for reading (never fails on truncated streams; see RunLog.truncated)."""
    return RunLog(Path(path))


def find_run(run: str | Path, directory: Path | str | None = None) -> RunLog:
    """Open the run a RUN argument names (see :func:`resolve_run`)."""
    return open_run(resolve_run(run, directory))
