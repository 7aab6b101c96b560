"""Reading run folders back: ``open_run(path) -> RunLog`` and ``list_runs(directory)``.

The reader never crashes on a log cut short: a process killed mid-write leaves at most one
partial last line per stream, which is skipped and reported in ``RunLog.truncated``; any other
undecodable line is skipped and reported in ``RunLog.problems``. A killed run has no
summary.json (``RunLog.summary is None``).

Nor on a hostile one: every line goes through the codec's checked decoder (wrong types,
overflowing numbers, non-finite times and deep nesting are skipped and counted like a
truncated line), meta.json and summary.json through the models of ``run_files`` (an invalid
one is reported in ``RunLog.problems`` and read as absent), and every file the reader opens,
or a log names (``calibration_file``, a frame's ``file``), must resolve inside the run folder
(``RunLog.inside``); a refused one is a problem naming the file and the key. The run's profile copy is at ``RunLog.profile_path``;
loading it is the composition layer's job (``groundstation.assembly.run_profile``): the logbook
knows no subsystem's settings.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from groundstation.errors import GroundStationError
from groundstation.logbook import layout
from groundstation.logbook.codec import CodecError, check_nesting, decode, decode_as, loads
from groundstation.logbook.run_files import (
    ContainmentError,
    FrameEntry,
    RunMeta,
    RunSummary,
    inside,
    validation_reason,
)
from groundstation.logbook.settings import LogbookSettings
from groundstation.records import Frame

__all__ = [
    "ContainmentError",
    "FrameEntry",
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
        self.meta: dict[str, Any] = self._read_json(layout.META_FILE, RunMeta) or {}
        self.summary: dict[str, Any] | None = self._read_json(layout.SUMMARY_FILE, RunSummary)
        #: stream -> the partial last line that was skipped (a killed process).
        self.truncated: dict[str, LineProblem] = {}
        self._stream_paths: dict[str, Path] = {}
        for stream in layout.ALL_STREAMS:
            name = layout.stream_file(stream)
            if not (self.path / name).is_file():
                continue
            try:
                self._stream_paths[stream] = self.inside(name, name)
            except ContainmentError as exc:
                self._problems[(stream, 0)] = LineProblem(stream, 0, str(exc))
        for stream, stream_path in self._stream_paths.items():
            cut = _partial_last_line(stream_path, stream)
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
    def unreadable(self) -> str | None:
        """Why meta.json or summary.json was refused (None when both read, or are absent)."""
        for name in (layout.META_FILE, layout.SUMMARY_FILE):
            if (found := self._problems.get((name, 0))) is not None:
                return found.reason
        return None

    @property
    def frames_refused(self) -> int:
        """frames.jsonl entries skipped so far (bad line, file outside the run, missing or
        unreadable image), not counting a truncated last line."""
        cut = self.truncated.get("frames")
        return sum(
            1
            for (stream, line) in self._problems
            if stream == "frames" and line > 0 and (cut is None or line != cut.line)
        )

    def inside(self, name: object, key: str) -> Path:
        """A file of this run (``name`` relative to the folder), resolved and checked to stay
        inside it (ContainmentError otherwise; ``key`` names where the name came from)."""
        return inside(self.path, name, key)

    def attachment(self, key: str) -> Path | None:
        """The file meta.json's ``key`` names (e.g. ``calibration_file``), inside the run, or
        None when unset, missing or refused (a refusal is recorded in ``problems``)."""
        name = self.meta.get(key)
        if name is None:
            return None
        try:
            path = self.inside(name, f"{layout.META_FILE} {key}")
        except ContainmentError as exc:
            self._problems[(layout.META_FILE, 1)] = LineProblem(layout.META_FILE, 1, str(exc))
            return None
        return path if path.is_file() else None

    @property
    def problems(self) -> list[LineProblem]:
        """Lines skipped so far (truncated last lines included), in stream/line order."""
        merged = dict(self._problems)
        for stream, cut in self.truncated.items():
            merged[(stream, cut.line)] = cut
        return [merged[k] for k in sorted(merged)]

    def _read_json(self, name: str, model: type[BaseModel]) -> dict[str, Any] | None:
        if not (self.path / name).exists():
            return None
        try:
            return read_checked_json(self.inside(name, name), model)
        except (ContainmentError, CodecError) as exc:
            self._problems[(name, 0)] = LineProblem(name, 0, str(exc))
            return None

    # ---- streams --------------------------------------------------------------------------

    def streams(self) -> list[str]:
        """The JSONL streams present in this run, in the documented order."""
        return list(self._stream_paths)

    def lines(self, stream: str) -> Iterator[dict[str, Any]]:
        """Raw JSON objects of one stream, skipping (and reporting) bad or partial lines."""
        path = self._stream_paths.get(stream)
        if path is None:
            return
        cut = self.truncated.get(stream)
        with open(path, "rb") as fh:
            for number, raw in enumerate(fh, start=1):
                if cut is not None and number == cut.line:
                    return
                try:
                    data = loads(raw)
                except CodecError as exc:
                    self._problems[(stream, number)] = LineProblem(
                        stream, number, str(exc), len(raw)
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
        path = self._stream_paths.get(stream)
        if path is None:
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
        return "frames" in self._stream_paths

    def _frame_entries(self) -> Iterator[tuple[int, FrameEntry]]:
        for data in self.lines("frames"):
            number = data.pop("_line")
            data.pop("path", None)  # set by the reader, never taken from the log
            try:
                entry: FrameEntry = decode_as(FrameEntry, data)
                path = self.inside(entry.file, f"{layout.FRAMES_INDEX} line {number} file")
            except (CodecError, ContainmentError) as exc:
                self._problems[("frames", number)] = LineProblem("frames", number, str(exc))
                continue
            yield number, replace(entry, path=path)

    def frame_entries(self) -> Iterator[FrameEntry]:
        """frames.jsonl entries (index, capture time, file, truth) without loading images;
        entries of the wrong shape or naming a file outside the run are skipped and counted."""
        for _, entry in self._frame_entries():
            yield entry

    def frame_files(self) -> Iterator[FrameEntry]:
        """Entries whose file is there (inside the run); a missing one is skipped and counted."""
        for number, entry in self._frame_entries():
            if entry.path is None or not entry.path.is_file():
                self._problems[("frames", number)] = LineProblem(
                    "frames", number, f"{layout.FRAMES_INDEX} file {entry.file!r}: missing"
                )
                continue
            yield entry

    def frames(self) -> Iterator[Frame]:
        """Recorded frames, decoded exactly as captured; unreadable files are skipped."""
        for number, entry in self._frame_entries():
            try:
                image = _load_image(entry.path or self.path / entry.file)
            except (OSError, ValueError) as exc:
                self._problems[("frames", number)] = LineProblem("frames", number, f"frame: {exc}")
                continue
            yield Frame(
                image=image,
                capture_time_s=entry.capture_time_s,
                index=entry.index,
                source=entry.source,
                truth=entry.truth,
            )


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
            loads(partial)
            return None  # a whole record whose newline never made it
        except CodecError:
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
    outcome: str  # from summary.json, "incomplete" when the run never closed, or "unreadable"
    duration_s: float | None
    frames_recorded: int | None
    #: Why the run could not be read (meta.json or summary.json refused), else None.
    problem: str | None = None


def default_directory() -> Path:
    """Where runs are written unless a profile says otherwise (the logbook section's default)."""
    return LogbookSettings().directory


def _is_run(path: Path) -> bool:
    return path.is_dir() and (path / layout.META_FILE).is_file()


def list_runs(directory: Path | str) -> list[RunInfo]:
    """Every run folder under ``directory``, oldest first (names sort by start time).

    A run whose meta.json or summary.json is refused (wrong types, not JSON, outside the
    folder) is listed with outcome "unreadable" and the reason: it never hides the others."""
    root = Path(directory)
    if not root.is_dir():
        return []
    out = []
    for path in sorted(p for p in root.iterdir() if _is_run(p)):
        meta: dict[str, Any] = {}
        summary: dict[str, Any] | None = None
        problem = None
        try:
            meta = read_checked_json(inside(path, layout.META_FILE, layout.META_FILE), RunMeta)
            if (path / layout.SUMMARY_FILE).exists():
                summary = read_checked_json(
                    inside(path, layout.SUMMARY_FILE, layout.SUMMARY_FILE), RunSummary
                )
        except (ContainmentError, CodecError) as exc:
            problem = str(exc)
        logbook = (summary or {}).get("logbook") or {}
        if problem is not None:
            outcome = "unreadable"
        elif summary is None:
            outcome = "incomplete"
        else:
            outcome = str(summary.get("outcome") or "closed")
        out.append(
            RunInfo(
                name=path.name,
                path=path,
                start_time=meta.get("start_time"),
                profile_name=meta.get("profile_name"),
                simulated=meta.get("simulated"),
                outcome=outcome,
                duration_s=(summary or {}).get("duration_s"),
                frames_recorded=logbook.get("frames_recorded"),
                problem=problem,
            )
        )
    return out


def read_checked_json(path: Path, model: type[BaseModel]) -> dict[str, Any]:
    """A JSON object file validated by ``model`` (CodecError naming the file and the key)."""
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise CodecError(f"{path.name}: unreadable: {exc}") from None
    try:
        data = check_nesting(loads(text))
    except CodecError as exc:
        raise CodecError(f"{path.name}: {exc}") from None
    if not isinstance(data, dict):
        raise CodecError(f"{path.name}: expected a JSON object, got {type(data).__name__}")
    try:
        model.model_validate(data)
    except ValidationError as exc:
        raise CodecError(f"{path.name}: {validation_reason(exc)}") from None
    return data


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
