"""RunWriter: one folder per run, every record appended as one JSON line as it comes.

The writer is a bus subscriber (``subscribe(bus)`` asks for a non-coalescing subscription, so
it sees every record) and never sits in the control loop: ``publish`` only appends to its queue.
``write`` is cheap and synchronous (encode + one buffered ``write`` that is flushed at the
newline; no fsync until ``close``), so a killed process leaves every stream readable up to its
last whole line. Camera frames are PNG-encoded on a worker thread (OpenCV releases the GIL);
when that thread falls behind, frames are dropped from the log, counted, never queued without
bound. Which frames are kept is chosen when the frame's detections arrive (``FrameSelector``):
every frame with a measurement (exact replay) and one in ``keep_empty_frames_every`` of the
others by default. See docs/logs.md for the folder layout and every line's shape.
"""

from __future__ import annotations

import asyncio
import copy
import dataclasses
import json
import logging
import os
import platform
import queue
import shutil
import threading
import time
from collections import Counter
from collections.abc import Callable
from datetime import datetime
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, Self, TextIO

import tomli_w

from groundstation.errors import GroundStationError
from groundstation.logbook import layout
from groundstation.logbook.codec import encode, encode_value
from groundstation.logbook.drawing import draw_detections
from groundstation.logbook.profile_copy import ProfileCopy
from groundstation.records import Frame, FrameDetections

if TYPE_CHECKING:
    import numpy as np

    from groundstation.bus import Subscription, TelemetryBus

log = logging.getLogger(__name__)

__all__ = ["FrameSelector", "LogbookError", "RunWriter", "dump_line"]

#: Records handled between two yields to the event loop while draining a backlog.
_YIELD_EVERY_RECORDS = 256


class LogbookError(GroundStationError, RuntimeError):
    """A run folder that cannot be created or a writer used out of order."""


def dump_line(data: dict[str, Any]) -> str:
    """One JSONL line (compact; NaN/inf as Python's json writes them)."""
    return json.dumps(data, separators=(",", ":"), ensure_ascii=False) + "\n"


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _versions() -> dict[str, str | None]:
    def version(dist: str) -> str | None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    return {
        "groundstation": version("crazyflie-perching-groundstation"),
        "python": platform.python_version(),
        "numpy": version("numpy"),
        "opencv": version("opencv-python-headless") or version("opencv-python"),
        "cflib": version("cflib"),
        "platform": platform.platform(),
    }


class FrameSelector:
    """Which camera frames go into the log, decided when vision's result for a frame arrives.

    WHY frames are chosen after vision: a frame in which vision accepted no marker moves the
    vision stage's state (tracks, misses) the same way whatever the image showed, so replay can
    stand in a blank frame for it and stay exact; a frame with a measurement cannot be stood in
    for. A lossless frame of the simulator's noisy camera is about 130 kB (the noise itself is
    about 3 bits per pixel, which no lossless codec gets under: ``benchmarks/frame_storage.py``),
    so leaving out frames that carry nothing is what makes a log small.

    ``held`` frames wait (a few at most: vision publishes a frame's detections right after it)
    until their detections say whether to keep them; frames whose detections never come (the
    run was stopped in between, or a caller writes frames alone) are kept.
    """

    #: Frames held while waiting for their detections; older ones are kept (written) unjudged.
    MAX_HELD = 8

    def __init__(self, keep_empty_every: int = 1, keep_detected_every: int = 1):
        if keep_empty_every < 1 or keep_detected_every < 1:
            raise ValueError("keep_*_every must be >= 1")
        self.keep_empty_every = int(keep_empty_every)
        self.keep_detected_every = int(keep_detected_every)
        self._held: dict[int, Frame] = {}
        self.empty_seen = 0
        self.detected_seen = 0
        self.skipped_empty = 0
        self.skipped_detected = 0

    @property
    def keeps_all(self) -> bool:
        return self.keep_empty_every == 1 and self.keep_detected_every == 1

    def frame(self, frame: Frame) -> list[Frame]:
        """A frame arrived: the frames to write now (none while it waits for its detections)."""
        if self.keeps_all:
            return [frame]
        self._held[frame.index] = frame
        out: list[Frame] = []
        while len(self._held) > self.MAX_HELD:
            out.append(self._held.pop(next(iter(self._held))))
        return out

    def detections(self, detections: FrameDetections) -> list[Frame]:
        """Vision's result for a frame: that frame if it is kept (and earlier unjudged ones)."""
        if self.keeps_all:
            return []
        out: list[Frame] = []
        for index in [i for i in self._held if i < detections.frame_index]:
            out.append(self._held.pop(index))  # never judged: keep, replay may need it
        frame = self._held.pop(detections.frame_index, None)
        if detections.measurements:
            self.detected_seen += 1
            keep = (self.detected_seen - 1) % self.keep_detected_every == 0
            self.skipped_detected += frame is not None and not keep
        else:
            self.empty_seen += 1
            keep = (self.empty_seen - 1) % self.keep_empty_every == 0
            self.skipped_empty += frame is not None and not keep
        if frame is not None and keep:
            out.append(frame)
        return out

    def flush(self) -> list[Frame]:
        """Frames still waiting at the end of the run: all kept."""
        out = list(self._held.values())
        self._held.clear()
        return out


class RunWriter:
    """Writes one run folder under ``directory`` (normally ``profile.logbook.directory``).

    ``profile`` is the :class:`ProfileCopy` the composition layer made of the run's profile.
    Usage in the pipeline::

        writer = RunWriter(directory, profile_copy, meta=meta, record_frames=True)
        writer.open()
        sub = writer.subscribe(bus)            # before the first publish
        task = tg.create_task(writer.run(sub)) # ends when the bus/subscription closes
        ...
        writer.close(summary.as_dict())        # after the task has finished
    """

    def __init__(
        self,
        directory: Path,
        profile: ProfileCopy,
        *,
        meta: dict[str, Any],
        record_frames: bool,
        record_video: bool | None = None,
        run_name: str | None = None,
        store_frame: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        self.directory = Path(directory)
        self.profile = profile
        self.meta_in = dict(meta)
        self.record_frames = record_frames
        self.record_video = profile.logbook.record_video if record_video is None else record_video
        self.run_name = run_name
        #: What a frame's image is stored as (vision's grey conversion; None: as captured).
        self.store_frame = store_frame
        self.path: Path | None = None
        self.meta: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        self.frames_seen = 0
        self.frames_dropped = 0
        self.write_errors = 0
        self.first_error: str | None = None
        self._streams: dict[str, TextIO] = {}
        self._sink: _FrameSink | None = None
        settings = profile.logbook
        self.selector = FrameSelector(
            settings.keep_empty_frames_every if record_frames else 1,
            settings.keep_detected_frames_every if record_frames else 1,
        )
        self._subscription: Subscription | None = None
        self._closed = False
        #: Frames queued for the encoder whose detections have not been written yet.
        self._queued_frames: set[int] = set()

    # ---- lifecycle ------------------------------------------------------------------------

    def open(self, **meta: Any) -> Path:
        """Create the run folder, copy profile and calibration, write meta.json (with ``meta``
        known only at the start, e.g. the pipeline clock's ``clock_start_s``)."""
        self.meta_in.update(meta)
        if self.path is not None:
            raise LogbookError(f"run already open at {self.path}")
        started = datetime.now().astimezone()
        start_unix_s = time.time()
        base = self.run_name or f"{started:%Y-%m-%d_%H%M%S}_{layout.safe_name(self.profile.name)}"
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            path = self.directory / base
            n = 1
            while True:
                try:
                    path.mkdir()
                    break
                except FileExistsError:
                    n += 1
                    path = self.directory / f"{base}-{n}"
        except OSError as exc:
            raise LogbookError(
                f"cannot create a run folder in {self.directory} (logbook.directory): {exc}"
            ) from exc
        self.path = path
        calibration = self._copy_calibration(path)
        self._write_profile(path, calibration)
        self.meta = {
            "format_version": layout.FORMAT_VERSION,
            "run": path.name,
            "start_time": started.isoformat(timespec="milliseconds"),
            "start_time_unix_s": start_unix_s,
            "profile_name": self.profile.name,
            "calibration_file": calibration,
            "calibration_source": str(self.profile.calibration_path),
            "record_frames": self.record_frames,
            "record_video": self.record_video,
            "versions": _versions(),
            **self.meta_in,
        }
        _atomic_write_text(
            path / layout.META_FILE, json.dumps(self.meta, indent=2, default=str) + "\n"
        )
        for stream in layout.CORE_STREAMS:
            self._open_stream(stream)
        if self.meta.get("simulated"):
            self._open_stream("truth")
        if self.record_frames or self.record_video:
            settings = self.profile.logbook
            self._sink = _FrameSink(
                path,
                record_frames=self.record_frames,
                record_video=self.record_video,
                png_level=settings.png_compression_level,
                max_frames=settings.frame_queue_max_frames,
                video_fps=self.profile.frame_rate_hz,
                store_frame=self.store_frame,
            )
            self._sink.start()
        return path

    def update_meta(self, **meta: Any) -> None:
        """Add keys to meta.json (rewritten atomically: a reader sees the old or the new)."""
        if self.path is None:
            raise LogbookError("RunWriter.update_meta before open()")
        self.meta.update(meta)
        try:
            _atomic_write_text(
                self.path / layout.META_FILE, json.dumps(self.meta, indent=2, default=str) + "\n"
            )
        except OSError as exc:
            self._error(f"meta.json: {exc}")

    def _copy_calibration(self, path: Path) -> str | None:
        source = self.profile.calibration_path
        if not source.is_file():
            log.warning("calibration %s not found; not copied into the run folder", source)
            return None
        name = layout.CALIBRATION_STEM + (source.suffix or ".yaml")
        shutil.copyfile(source, path / name)
        return name

    def _write_profile(self, path: Path, calibration: str | None) -> None:
        data = copy.deepcopy(dict(self.profile.data))
        # The copy must load on its own: point it at the copied calibration (or the original).
        data.setdefault("camera", {})["calibration"] = calibration or str(
            self.profile.calibration_path
        )
        header = (
            f"# Profile used by this run ({self.profile.name!r}), as it was in effect at the\n"
            f"# start (command-line overrides applied); camera.calibration points at the copy.\n"
        )
        _atomic_write_text(path / layout.PROFILE_FILE, header + tomli_w.dumps(data))

    def _open_stream(self, stream: str) -> TextIO:
        assert self.path is not None
        # Open for the whole run (closed in close()), so no context manager.
        fh = open(self.path / layout.stream_file(stream), "a", encoding="utf-8", buffering=1)  # noqa: SIM115
        self._streams[stream] = fh
        return fh

    def subscribe(self, bus: TelemetryBus) -> Subscription:
        """A subscription that queues every record (no coalescing), bounded by the profile.

        Subscribe before the first publish; ``close`` writes whatever it still holds."""
        self._subscription = bus.subscribe(
            coalesce=False, max_events=self.profile.logbook.bus_queue_max_records
        )
        return self._subscription

    async def run(self, subscription: Subscription) -> None:
        """Write every record of ``subscription`` until it is closed (or this task cancelled).

        On cancellation the records already queued are still written, so the log ends with the
        last thing published. Yields to the loop every few hundred records of a backlog.
        """
        self._subscription = subscription
        handled = 0
        try:
            async for record in subscription:
                self.write(record)
                handled += 1
                if handled % _YIELD_EVERY_RECORDS == 0:
                    await asyncio.sleep(0)
        finally:
            while (record := subscription.get_nowait()) is not None:
                self.write(record)

    def write(self, record: Any) -> None:
        """Append one record to its stream. Never raises on I/O trouble: the flight goes on,
        the error is counted and reported in summary.json."""
        if self.path is None or self._closed:
            raise LogbookError("RunWriter.write before open() or after close()")
        try:
            if type(record) is Frame:
                self._write_frame(record)
                return
            if type(record) is FrameDetections:
                record = self._judge(record)
            stream = layout.STREAM_OF.get(type(record), layout.OTHER_STREAM)
            line = dump_line(encode(record))
            fh = self._streams.get(stream) or self._open_stream(stream)
            fh.write(line)
            self.counts[stream] += 1
        except (OSError, ValueError, TypeError) as exc:
            self._error(f"{type(record).__name__}: {exc}")

    def _judge(self, detections: FrameDetections) -> FrameDetections:
        """Write or leave out the frame ``detections`` belong to; the record to log for it.

        Vision's state after the frame is logged only when the frame has a measurement and its
        image is not in the log (left out by the selector, dropped on a full queue, or never
        handed to the writer): replay restores it there instead of reproducing it, and stays
        exact.
        """
        index = detections.frame_index
        for frame in self.selector.detections(detections):
            self._offer_frame(frame)
        if self._sink is not None and self.record_video:
            self._sink.offer(detections)
        image_logged = index in self._queued_frames
        self._queued_frames = {i for i in self._queued_frames if i > index}
        if detections.vision_state is None:
            return detections
        if self.record_frames and detections.measurements and not image_logged:
            return detections
        return dataclasses.replace(detections, vision_state=None)

    def _write_frame(self, frame: Frame) -> None:
        self.frames_seen += 1
        if self.record_video and self._sink is not None:
            self._sink.offer_preview(frame)
        for kept in self.selector.frame(frame):
            self._offer_frame(kept)

    def _offer_frame(self, frame: Frame) -> None:
        if not self.record_frames:
            return
        if self._sink is None:
            return
        if self._sink.offer(frame):
            self._queued_frames.add(frame.index)
        else:
            self.frames_dropped += 1

    def _error(self, message: str) -> None:
        self.write_errors += 1
        if self.first_error is None:
            self.first_error = message
            log.warning("logbook %s: %s (further errors only counted)", self.path, message)

    def stats(self) -> dict[str, Any]:
        sink = self._sink
        return {
            "records": dict(sorted(self.counts.items())),
            "frames_seen": self.frames_seen,
            "frames_recorded": sink.frames_written if sink else 0,
            "frames_dropped": self.frames_dropped + (sink.errors if sink else 0),
            # Left out by choice (FrameSelector), not lost: replay stands in for the empty ones.
            "frames_skipped_empty": self.selector.skipped_empty,
            "frames_skipped_detected": self.selector.skipped_detected,
            "keep_empty_frames_every": self.selector.keep_empty_every,
            "keep_detected_frames_every": self.selector.keep_detected_every,
            "preview_frames": sink.preview_frames if sink else 0,
            "bus_dropped": self._subscription.dropped if self._subscription else 0,
            "write_errors": self.write_errors + (sink.errors if sink else 0),
            "first_error": self.first_error or (sink.first_error if sink else None),
        }

    def close(self, summary: dict[str, Any] | None = None) -> Path:
        """Write what the subscription still holds, finish frames, write summary.json (with the
        logbook's own counts), fsync, close."""
        if self.path is None:
            raise LogbookError("RunWriter.close before open()")
        if self._closed:
            return self.path
        sub = self._subscription
        if sub is not None:  # records published after run() ended (the safe exit's events)
            while (record := sub.get_nowait()) is not None:
                self.write(record)
            sub.close()
        for frame in self.selector.flush():
            self._offer_frame(frame)
        if self._sink is not None:
            self._sink.stop()
        self._closed = True
        for fh in self._streams.values():
            try:
                fh.flush()
                os.fsync(fh.fileno())
            except (OSError, ValueError) as exc:  # ValueError: the handle was already closed
                self._error(f"fsync {fh.name}: {exc}")
            finally:
                fh.close()
        self._streams.clear()
        out = dict(summary or {})
        out.setdefault("run", self.path.name)
        out["logbook"] = self.stats()
        _atomic_write_text(
            self.path / layout.SUMMARY_FILE, json.dumps(out, indent=2, default=str) + "\n"
        )
        try:
            dir_fd = os.open(self.path, os.O_RDONLY)
            try:
                os.fsync(dir_fd)
            finally:
                os.close(dir_fd)
        except OSError:
            pass  # not every filesystem fsyncs directories
        return self.path

    def __enter__(self) -> Self:
        if self.path is None:
            self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object
    ) -> None:
        if not self._closed and self.path is not None:
            self.close({"outcome": "error", "reason": repr(exc)} if exc is not None else {})


class _Preview:
    """A frame queued for the preview video only."""

    __slots__ = ("frame",)

    def __init__(self, frame: Frame):
        self.frame = frame


class _FrameSink:
    """Encodes frames (PNG, lossless) and the optional preview video on one worker thread."""

    def __init__(
        self,
        path: Path,
        *,
        record_frames: bool,
        record_video: bool,
        png_level: int,
        max_frames: int,
        video_fps: float,
        store_frame: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        self.path = path
        self.store_frame = store_frame
        self.record_frames = record_frames
        self.record_video = record_video
        self.png_level = png_level
        self.video_fps = video_fps
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=max_frames)
        self._thread = threading.Thread(target=self._run, name="logbook-frames", daemon=True)
        self._index: TextIO | None = None
        self._video: Any = None
        self._pending: dict[int, Any] = {}
        self.frames_written = 0
        self.preview_frames = 0
        self.errors = 0
        self.first_error: str | None = None

    def start(self) -> None:
        if self.record_frames:
            (self.path / layout.FRAMES_DIR).mkdir(exist_ok=True)
            # Open for the whole run (closed when the thread ends), so no context manager.
            self._index = open(  # noqa: SIM115
                self.path / layout.FRAMES_INDEX, "a", encoding="utf-8", buffering=1
            )
        self._thread.start()

    def offer(self, item: Frame | FrameDetections | _Preview) -> bool:
        try:
            self._queue.put_nowait(item)
            return True
        except queue.Full:
            return False

    def offer_preview(self, frame: Frame) -> None:
        """A frame for preview.mp4 only (every frame, whether it is recorded or not)."""
        self.offer(_Preview(frame))

    def stop(self) -> None:
        self._queue.put(None)
        self._thread.join()
        if self._index is not None:
            self._index.flush()
            os.fsync(self._index.fileno())
            self._index.close()
        if self._video is not None:
            self._video.release()

    def _run(self) -> None:
        import cv2

        self._cv2 = cv2
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                if type(item) is _Preview:
                    self._pending[item.frame.index] = item.frame.image
                    while len(self._pending) > 16:
                        self._pending.pop(next(iter(self._pending)))
                elif type(item) is Frame:
                    if self.record_frames:
                        self._save(item)
                else:
                    self._preview(item)
            except Exception as exc:  # noqa: BLE001 - keep the thread alive: one bad frame is one lost frame
                self.errors += 1
                if self.first_error is None:
                    self.first_error = f"frame: {exc!r}"
                    log.warning("logbook frames %s: %r", self.path, exc)

    def _save(self, frame: Frame) -> None:
        cv2 = self._cv2
        image = frame.image
        if self.store_frame is not None:
            try:
                image = self.store_frame(image)
            except Exception:  # noqa: BLE001 - a frame vision cannot take either: keep it as it is
                image = frame.image
        if image.dtype.kind == "u" and image.itemsize <= 2 and image.ndim in (2, 3):
            rel = layout.frame_file(frame.index, ".png")
            ok, buf = cv2.imencode(
                ".png",
                image,
                [
                    cv2.IMWRITE_PNG_COMPRESSION,
                    self.png_level,
                    cv2.IMWRITE_PNG_STRATEGY,
                    cv2.IMWRITE_PNG_STRATEGY_RLE,
                ],
            )
            if not ok:
                raise ValueError(f"PNG encoding failed for frame {frame.index}")
            data = buf.tobytes()
        else:  # float or exotic images: numpy's own lossless format
            import io

            import numpy as np

            rel = layout.frame_file(frame.index, ".npy")
            out = io.BytesIO()
            np.save(out, image, allow_pickle=False)
            data = out.getvalue()
        target = self.path / rel
        tmp = target.with_name(target.name + ".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, target)  # a killed run never leaves a half PNG under the final name
        entry = {
            "type": "Frame",
            "index": frame.index,
            "capture_time_s": frame.capture_time_s,
            "source": frame.source,
            "truth": encode_value(frame.truth),
            "file": rel,
            "shape": list(image.shape),
            "dtype": str(image.dtype),
        }
        assert self._index is not None
        self._index.write(dump_line(entry))
        self.frames_written += 1

    def _preview(self, detections: FrameDetections) -> None:
        image = self._pending.pop(detections.frame_index, None)
        for index in [i for i in self._pending if i < detections.frame_index]:
            del self._pending[index]  # frames vision skipped never get drawn
        if image is None:
            return
        canvas = draw_detections(image, detections)
        if self._video is None:
            cv2 = self._cv2
            height, width = canvas.shape[:2]
            self._video = cv2.VideoWriter(
                str(self.path / layout.PREVIEW_FILE),
                cv2.VideoWriter_fourcc(*"mp4v"),
                float(self.video_fps),
                (width, height),
            )
            if not self._video.isOpened():
                self._video = None
                self.record_video = False
                raise OSError("cannot open an mp4 writer (mp4v) for preview.mp4")
        self._video.write(canvas)
        self.preview_frames += 1
