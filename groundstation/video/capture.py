"""Real frame sources: a V4L2/USB capture device (the FPV receiver), a video file, an image folder.

All of them are :class:`~groundstation.video.source.FrameSource` subclasses: they grab on their
own thread, keep only the newest frame and stamp each frame's capture time on the pipeline
clock. Replays (file, folder) either pace themselves on the clock (``realtime=True``: a slow
consumer drops frames, exactly as with a live camera) or run in lock step (``realtime=False``:
the next frame is produced only once the consumer took the previous one, so an offline replay
sees every frame and runs as fast as it can).

``open_source(spec, clock)`` picks one from a profile's ``camera.source`` string.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
from pathlib import Path

import cv2
import numpy as np

from groundstation.clock import Clock
from groundstation.video.source import FrameSource, FrameSourceError

VIDEO_SUFFIXES = frozenset(
    {".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mjpeg", ".mjpg", ".h264", ".mpg", ".ts"}
)
IMAGE_SUFFIXES = frozenset(
    {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".npy"}
)
#: Sidecar files a folder replay reads capture times from (first found wins).
SIDECAR_CSV = "timestamps.csv"  # header "file,capture_time_s"
SIDECAR_JSONL = "frames.jsonl"  # the logbook's frame index (one JSON object per frame)

# How often a blocked capture thread re-checks whether it was asked to stop (wall seconds).
_POLL_S = 0.1


class DeviceSource(FrameSource):
    """A live capture device through OpenCV (V4L2 on Linux): index ``0`` or ``/dev/video0``.

    The capture time is the clock when ``read`` returned, minus ``latency_s`` (the known delay of
    the camera, the analogue link and the grabber, if measured). The driver's queue is set to one
    buffer so a frame is never seconds old.
    """

    def __init__(
        self,
        device: str | int,
        width_px: int = 640,
        height_px: int = 480,
        fps_hz: float = 30.0,
        clock: Clock | None = None,
        *,
        latency_s: float = 0.0,
        max_failures: int = 30,
        backend: int | None = None,
    ):
        super().__init__(clock)
        if isinstance(device, str) and device.strip().isdigit():
            device = int(device.strip())
        self.device = device
        self.width_px = int(width_px)
        self.height_px = int(height_px)
        self.fps_hz = float(fps_hz)
        self.latency_s = float(latency_s)
        self.max_failures = int(max_failures)
        self.backend = backend
        self.name = f"device:{device}"
        self._cap: cv2.VideoCapture | None = None
        self._failures = 0
        self.actual_width_px: int | None = None
        self.actual_height_px: int | None = None
        self.actual_fps_hz: float | None = None

    def _describe(self) -> str:
        return f"camera {self.device!r}"

    def _open(self) -> None:
        device = self.device
        if isinstance(device, str) and device.startswith("/dev/") and not Path(device).exists():
            raise FrameSourceError(
                f"{self._describe()}: no such device (is the receiver plugged in?)"
            )
        backend = self.backend
        if isinstance(device, str) and device.startswith("/dev/"):
            # OpenCV's V4L2 backend opens by index only: /dev/video2 (or a by-id symlink to it)
            # becomes index 2.
            match = re.fullmatch(r"/dev/video(\d+)", os.path.realpath(device))
            if match:
                device = int(match.group(1))
        if backend is None:
            linux = sys.platform.startswith("linux")
            backend = cv2.CAP_V4L2 if linux and isinstance(device, int) else cv2.CAP_ANY
        cap = cv2.VideoCapture(device, backend)
        if not cap.isOpened():
            cap.release()
            raise FrameSourceError(
                f"{self._describe()}: cannot open it (busy in another program, or no permission: "
                "add the user to the 'video' group)"
            )
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height_px)
        cap.set(cv2.CAP_PROP_FPS, self.fps_hz)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self.actual_width_px = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.actual_height_px = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.actual_fps_hz = float(cap.get(cv2.CAP_PROP_FPS))
        self._cap = cap
        self._failures = 0

    def _grab(self) -> tuple[np.ndarray, float] | None:
        assert self._cap is not None
        while not self._stop.is_set():
            ok, image = self._cap.read()
            if ok and image is not None:
                self._failures = 0
                return image, self.clock.now() - self.latency_s
            self._failures += 1
            self.frames_missed += 1
            if self._failures >= self.max_failures:
                raise FrameSourceError(
                    f"{self._describe()}: {self._failures} reads in a row failed (unplugged?)"
                )
            self.clock.sleep_blocking(1.0 / max(self.fps_hz, 1.0))
        return None

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class _ReplaySource(FrameSource):
    """Shared pacing of file and folder replays on the clock."""

    def __init__(self, clock: Clock | None, realtime: bool):
        super().__init__(clock)
        self.realtime = realtime
        self._t0_clock_s: float | None = None
        self._produced = 0

    def _pace(self, offset_s: float) -> float | None:
        """Capture time (clock) of a frame ``offset_s`` into the replay; None if stopped."""
        if self._t0_clock_s is None:
            self._t0_clock_s = self.clock.now()
        capture_s = self._t0_clock_s + offset_s
        if self.realtime:
            while not self._stop.is_set():
                wait_s = capture_s - self.clock.now()
                if wait_s <= 0:
                    break
                self.clock.sleep_blocking(min(wait_s, _POLL_S * self.clock.scale))
        else:
            # Lock step: the previous frame must have been taken before the next is produced.
            while not self._stop.is_set():
                if self.slot.wait_taken(self._produced, _POLL_S):
                    break
        if self._stop.is_set():
            return None
        self._produced += 1
        return capture_s


class FileSource(_ReplaySource):
    """A video file, replayed at its own frame rate on the clock (or in lock step)."""

    def __init__(
        self,
        path: str | Path,
        realtime: bool = True,
        clock: Clock | None = None,
        *,
        fps_hz: float | None = None,
    ):
        super().__init__(clock, realtime)
        self.path = Path(path).expanduser()
        self.name = f"file:{self.path.name}"
        self._fps_override = fps_hz
        self.fps_hz: float = fps_hz or 0.0
        self.frame_count: int | None = None
        self._cap: cv2.VideoCapture | None = None
        self._n = 0

    def _open(self) -> None:
        if not self.path.is_file():
            raise FrameSourceError(f"video file {self.path}: does not exist")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise FrameSourceError(
                f"video file {self.path}: OpenCV cannot open it (unknown container or codec)"
            )
        fps = self._fps_override or float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if not math.isfinite(fps) or fps <= 0:
            fps = 30.0
        self.fps_hz = fps
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.frame_count = count if count > 0 else None
        self._cap = cap
        self._n = 0

    def _grab(self) -> tuple[np.ndarray, float] | None:
        assert self._cap is not None
        ok, image = self._cap.read()
        if not ok or image is None:
            if self._n == 0:
                raise FrameSourceError(f"video file {self.path}: no frame could be decoded")
            return None  # end of the file
        capture_s = self._pace(self._n / self.fps_hz)
        if capture_s is None:
            return None
        self._n += 1
        return image, capture_s

    def _close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class FolderSource(_ReplaySource):
    """A folder of images in name order, e.g. a logbook run's recorded frames.

    Capture times come from a sidecar when there is one: ``timestamps.csv`` (``file,
    capture_time_s``) in the folder, or the logbook's ``frames.jsonl`` in the folder or its parent
    (so both a run folder and its ``frames/`` folder replay). The recorded spacing is kept and
    shifted onto the clock (``keep_recorded_times=True`` keeps the recorded values themselves).
    Without a sidecar, frames are spaced at ``fps_hz``.
    """

    def __init__(
        self,
        path: str | Path,
        realtime: bool = True,
        clock: Clock | None = None,
        *,
        fps_hz: float = 30.0,
        keep_recorded_times: bool = False,
    ):
        super().__init__(clock, realtime)
        if fps_hz <= 0:
            raise ValueError(f"fps_hz must be > 0, got {fps_hz}")
        self.path = Path(path).expanduser()
        self.name = f"folder:{self.path.name}"
        self.fps_hz = float(fps_hz)
        self.keep_recorded_times = keep_recorded_times
        self.files: list[Path] = []
        self.recorded_times_s: list[float] | None = None
        self.sidecar: Path | None = None
        self._i = 0

    def _open(self) -> None:
        if not self.path.is_dir():
            raise FrameSourceError(f"image folder {self.path}: does not exist or is not a folder")
        listed = self._from_sidecar()
        if listed is None:
            self.files = sorted(
                p for p in self.path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
            )
            self.recorded_times_s = None
        if not self.files:
            raise FrameSourceError(
                f"image folder {self.path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})"
            )
        self._i = 0

    def _from_sidecar(self) -> list[Path] | None:
        csv_path = self.path / SIDECAR_CSV
        if csv_path.is_file():
            rows = self._read_csv(csv_path)
            base = self.path
        else:
            jsonl = next(
                (
                    p
                    for p in (self.path / SIDECAR_JSONL, self.path.parent / SIDECAR_JSONL)
                    if p.is_file()
                ),
                None,
            )
            if jsonl is None:
                return None
            csv_path = jsonl
            rows = self._read_jsonl(jsonl)
            base = jsonl.parent
        rows.sort(key=lambda r: r[1])
        files = [(base / name) for name, _ in rows]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise FrameSourceError(
                f"image folder {self.path}: {csv_path.name} lists {len(missing)} missing file(s), "
                f"first {missing[0]}"
            )
        self.files = files
        self.recorded_times_s = [t for _, t in rows]
        self.sidecar = csv_path
        return files

    @staticmethod
    def _read_csv(path: Path) -> list[tuple[str, float]]:
        rows: list[tuple[str, float]] = []
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or not {"file", "capture_time_s"} <= set(
                reader.fieldnames
            ):
                raise FrameSourceError(f"{path}: needs a header 'file,capture_time_s'")
            for n, row in enumerate(reader, start=2):
                try:
                    rows.append((row["file"], float(row["capture_time_s"])))
                except (TypeError, ValueError) as exc:
                    raise FrameSourceError(f"{path}:{n}: bad row {row!r}: {exc}") from exc
        return rows

    @staticmethod
    def _read_jsonl(path: Path) -> list[tuple[str, float]]:
        rows: list[tuple[str, float]] = []
        with open(path, encoding="utf-8") as fh:
            for n, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                try:
                    entry = json.loads(line)
                    rows.append((str(entry["file"]), float(entry["capture_time_s"])))
                except (ValueError, KeyError, TypeError) as exc:
                    raise FrameSourceError(f"{path}:{n}: bad frame entry: {exc}") from exc
        return rows

    def _load(self, path: Path) -> np.ndarray:
        if path.suffix.lower() == ".npy":
            try:
                array: np.ndarray = np.load(path, allow_pickle=False)
                return array
            except (OSError, ValueError) as exc:
                raise FrameSourceError(f"image {path}: cannot be read: {exc}") from exc
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FrameSourceError(f"image {path}: cannot be read (not an image?)")
        return image

    def _grab(self) -> tuple[np.ndarray, float] | None:
        if self._i >= len(self.files):
            return None
        i = self._i
        if self.recorded_times_s is not None:
            offset_s = self.recorded_times_s[i] - self.recorded_times_s[0]
        else:
            offset_s = i / self.fps_hz
        image = self._load(self.files[i])
        capture_s = self._pace(offset_s)
        if capture_s is None:
            return None
        self._i += 1
        if self.keep_recorded_times and self.recorded_times_s is not None:
            capture_s = self.recorded_times_s[i]
        return image, capture_s


def open_source(spec: str, clock: Clock | None = None, **options: object) -> FrameSource:
    """A source for a profile's ``camera.source``: ``"0"``, ``"/dev/video0"``, a file, a folder.

    ``"sim"`` is not opened here: the simulator builds its camera from its world.
    Options go to the chosen class (e.g. ``width_px`` for a device, ``realtime`` for replays).
    """
    text = str(spec).strip()
    if not text:
        raise FrameSourceError(
            "camera source is empty: give a device index, /dev/video path, "
            "video file or image folder"
        )
    if text == "sim":
        raise FrameSourceError(
            "camera source 'sim' is the simulated camera: it is created by the simulator "
            "(groundstation.sim) from its world, not by open_source"
        )
    if text.isdigit():
        return DeviceSource(int(text), clock=clock, **options)  # type: ignore[arg-type]
    if text.startswith("/dev/"):
        return DeviceSource(text, clock=clock, **options)  # type: ignore[arg-type]
    path = Path(text).expanduser()
    if path.is_dir() or text.endswith(("/", "\\")):
        return FolderSource(path, clock=clock, **options)  # type: ignore[arg-type]
    if path.suffix.lower() in VIDEO_SUFFIXES or path.is_file():
        return FileSource(path, clock=clock, **options)  # type: ignore[arg-type]
    raise FrameSourceError(
        f"camera source {text!r}: not a device index, /dev/video path, existing video file or "
        "image folder"
    )
