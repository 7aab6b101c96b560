"""A run's recorded frames as MP4, with the detections of each frame drawn on it."""

from __future__ import annotations

from pathlib import Path

import cv2

from groundstation.logbook.drawing import draw_detections
from groundstation.logbook.reader import RunLog
from groundstation.records import FrameDetections


def export_mp4(log: RunLog, path: Path, fps_hz: float) -> int:
    """Write the frames to ``path`` (mp4v) at ``fps_hz``; returns how many were written.
    Raises OSError when OpenCV cannot open a writer for ``path``."""
    detections = {d.frame_index: d for d in log.records(FrameDetections)}
    writer = None
    n = 0
    try:
        for frame in log.frames():
            canvas = draw_detections(frame.image, detections.get(frame.index))
            if writer is None:
                h, w = canvas.shape[:2]
                writer = cv2.VideoWriter(
                    str(path), cv2.VideoWriter.fourcc(*"mp4v"), float(fps_hz), (w, h)
                )
                if not writer.isOpened():
                    raise OSError(f"{path}: OpenCV cannot open an mp4v writer")
            writer.write(canvas)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n
