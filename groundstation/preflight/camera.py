"""Camera rows: frames at the profile's rate and size, exposure on the target, latency, target.

Frames are gathered first (rate and latency are measured on an idle consumer), then a few of
them go through the flight's own perception, so the target row reads the distance the
pipeline would.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import numpy as np

from groundstation.clock import Clock
from groundstation.preflight.bounded import DeadlineExceeded, call_bounded
from groundstation.preflight.report import CheckRow
from groundstation.records import Frame, FrameDetections
from groundstation.video.source import FrameSource
from groundstation.vision.calibration import CameraCalibration
from groundstation.vision.image import to_gray
from groundstation.vision.perception import Perception
from groundstation.vocabulary import CheckStatus

#: Grey levels counted as clipped (8-bit): crushed black and blown-out white.
CLIP_LOW, CLIP_HIGH = 2, 253
CLIPPED_WARN, CLIPPED_FAIL = 0.01, 0.05
RATE_WARN, RATE_FAIL = 0.9, 0.6  # fraction of the profile's frame rate
LATENCY_WARN_S, LATENCY_FAIL_S = 0.1, 0.25
#: At most this many of the gathered frames go through perception.
TARGET_FRAMES = 12

CAMERA_ROWS = ("camera", "exposure", "camera latency", "target")


@dataclass
class Gathered:
    frames: list[Frame] = field(default_factory=list)
    ages_s: list[float] = field(default_factory=list)
    window_s: float = 0.0


async def gather_frames(
    source: FrameSource, clock: Clock, window_s: float, open_timeout_s: float
) -> Gathered:
    """Start ``source`` (bounded), keep every frame for ``window_s`` clock seconds, stop it."""
    source.slot.bind(asyncio.get_running_loop())
    await call_bounded(source.start, open_timeout_s, f"opening {source.name}")
    got = Gathered()
    try:
        start_s = clock.now()
        last = 0
        # A source that stops delivering must not hold the row: wall-bounded by the window.
        wall_budget_s = window_s / clock.scale + open_timeout_s
        try:
            async with asyncio.timeout(wall_budget_s):
                while clock.now() - start_s < window_s:
                    frame = await source.next_frame(last)
                    got.ages_s.append(clock.now() - frame.capture_time_s)
                    got.frames.append(frame)
                    last = frame.index
        except TimeoutError:
            pass  # the rows say how few frames came
        except EOFError:
            pass  # a replay that ended: the rows judge what it gave
        got.window_s = clock.now() - start_s
    finally:
        try:
            await call_bounded(source.stop, 3.0, f"closing {source.name}")
        except DeadlineExceeded:
            pass  # a capture thread stuck in the driver: a daemon, abandoned
    return got


def camera_row(got: Gathered, rate_hz: float, calibration: CameraCalibration | None) -> CheckRow:
    frames = got.frames
    if not frames:
        return CheckRow(
            "camera",
            CheckStatus.FAIL,
            f"no frame in {got.window_s:.1f} s",
            "is the FPV receiver on and its channel matched to the camera's?",
        )
    h, w = frames[-1].image.shape[:2]
    times = [f.capture_time_s for f in frames]
    span_s = times[-1] - times[0]
    measured_hz = (len(frames) - 1) / span_s if span_s > 0 else 0.0
    value = f"{measured_hz:.1f} Hz of {rate_hz:g} Hz, {w}x{h} px, {len(frames)} frames"
    if calibration is not None and (w, h) != (calibration.width_px, calibration.height_px):
        return CheckRow(
            "camera",
            CheckStatus.FAIL,
            value,
            f"the calibration is for {calibration.width_px}x{calibration.height_px} px: set the "
            "grabber to that size or recalibrate at this one (groundstation calibrate)",
        )
    ratio = measured_hz / rate_hz
    if ratio < RATE_FAIL:
        status, detail = CheckStatus.FAIL, "far below camera.frame_rate_hz: check the grabber"
    elif ratio < RATE_WARN:
        status, detail = CheckStatus.WARN, "below camera.frame_rate_hz (USB bandwidth, CPU load?)"
    else:
        status, detail = CheckStatus.PASS, ""
    return CheckRow("camera", status, value, detail)


def latency_row(got: Gathered) -> CheckRow:
    if not got.ages_s:
        return CheckRow.skipped("camera latency", "no frames")
    p50_ms = float(np.median(got.ages_s)) * 1e3
    p95_ms = float(np.percentile(got.ages_s, 95)) * 1e3
    value = f"frame age p50 {p50_ms:.0f} ms, p95 {p95_ms:.0f} ms"
    if p50_ms > LATENCY_FAIL_S * 1e3:
        return CheckRow("camera latency", CheckStatus.FAIL, value, "frames arrive too late")
    if p50_ms > LATENCY_WARN_S * 1e3:
        return CheckRow("camera latency", CheckStatus.WARN, value, "frames arrive late")
    return CheckRow("camera latency", CheckStatus.PASS, value)


def clipped_fraction(gray: np.ndarray) -> float:
    return float(np.mean((gray <= CLIP_LOW) | (gray >= CLIP_HIGH)))


def target_region(gray: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
    h, w = gray.shape[:2]
    x0, y0 = np.floor(corners_px.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int)
    return gray[max(0, y0) : min(h, y1 + 1), max(0, x0) : min(w, x1 + 1)]


async def detect(perception: Perception, frames: list[Frame]) -> list[FrameDetections]:
    step = max(1, len(frames) // TARGET_FRAMES)
    picked = frames[::step][:TARGET_FRAMES]
    return [await asyncio.to_thread(perception.process, f) for f in picked]


def exposure_row(frames: list[Frame], detections: list[FrameDetections]) -> CheckRow:
    by_index = {f.index: f for f in frames}
    clipped: list[float] = []
    means: list[float] = []
    for det in detections:
        if not det.measurements:
            continue
        biggest = max(det.measurements, key=lambda m: float(np.ptp(m.corners_px[:, 0])))
        region = target_region(to_gray(by_index[det.frame_index].image), biggest.corners_px)
        if region.size:
            clipped.append(clipped_fraction(region))
            means.append(float(region.mean()))
    if not clipped:
        if not frames:
            return CheckRow.skipped("exposure", "no frames")
        gray = to_gray(frames[-1].image)
        value = f"{clipped_fraction(gray):.1%} clipped over the whole frame, mean {gray.mean():.0f}"
        return CheckRow(
            "exposure", CheckStatus.WARN, value, "target not seen: exposure judged on the frame"
        )
    worst = max(clipped)
    value = f"{worst:.1%} clipped on the target, mean level {np.mean(means):.0f}"
    if worst >= CLIPPED_FAIL:
        status, detail = CheckStatus.FAIL, "the target is clipped: lower the exposure or the light"
    elif worst >= CLIPPED_WARN:
        status, detail = CheckStatus.WARN, "some clipping on the target"
    else:
        status, detail = CheckStatus.PASS, ""
    return CheckRow("exposure", status, value, detail)


def target_row(detections: list[FrameDetections], marker_names: tuple[str, ...]) -> CheckRow:
    if not detections:
        return CheckRow.skipped("target", "no frames")
    n = len(detections)
    seen = {name: 0 for name in marker_names}
    distances_cm: list[float] = []
    for det in detections:
        by_marker = det.by_marker()
        for name in seen:
            if name in by_marker:
                seen[name] += 1
        if by_marker:
            m = by_marker.get(marker_names[0]) or next(iter(by_marker.values()))
            distances_cm.append(float(m.error.z_cm))
    counts = ", ".join(f"{name} {k}/{n}" for name, k in seen.items())
    if not distances_cm:
        return CheckRow(
            "target",
            CheckStatus.WARN,
            f"not detected ({counts} frames)",
            "hold the printed target in view of the camera and run the check again",
        )
    value = f"{counts} frames, {float(np.median(distances_cm)):.1f} cm above the gear"
    if len(distances_cm) < n / 2:
        return CheckRow("target", CheckStatus.WARN, value, "detected in under half the frames")
    return CheckRow("target", CheckStatus.PASS, value)


async def camera_rows(
    source: FrameSource | None,
    clock: Clock,
    perception: Perception | None,
    calibration: CameraCalibration | None,
    *,
    rate_hz: float,
    window_s: float,
    open_timeout_s: float,
    marker_names: tuple[str, ...],
    unavailable: str = "",
) -> list[CheckRow]:
    """The four camera rows; ``source`` None (with why in ``unavailable``) fails the first."""
    started = time.monotonic()
    if source is None:
        rows = [CheckRow("camera", CheckStatus.FAIL, "no camera", unavailable)]
        return rows + [CheckRow.skipped(n, "no camera") for n in CAMERA_ROWS[1:]]
    try:
        got = await gather_frames(source, clock, window_s, open_timeout_s)
    except (DeadlineExceeded, OSError, RuntimeError) as exc:
        rows = [CheckRow("camera", CheckStatus.FAIL, "cannot open", str(exc))]
        return rows + [CheckRow.skipped(n, "no camera") for n in CAMERA_ROWS[1:]]
    cam = camera_row(got, rate_hz, calibration)
    rows = [cam, latency_row(got)]
    if perception is None or cam.status is CheckStatus.FAIL:
        why = "no calibration" if perception is None else "camera failed"
        if not got.frames:
            why = "no frames"
        rows[1:1] = [CheckRow.skipped("exposure", why)]
        rows.append(CheckRow.skipped("target", why))
    else:
        detections = await detect(perception, got.frames)
        rows[1:1] = [exposure_row(got.frames, detections)]
        rows.append(target_row(detections, marker_names))
    elapsed = time.monotonic() - started
    return [_timed(r, elapsed) for r in rows]


def _timed(row: CheckRow, elapsed_s: float) -> CheckRow:
    return CheckRow(row.name, row.status, row.value, row.detail, elapsed_s)
