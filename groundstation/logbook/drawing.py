"""Detections drawn on a camera image, for the preview video and the MP4 export."""

from __future__ import annotations

import numpy as np

from groundstation.records import FrameDetections

#: BGR outline colour per marker name (others cycle through the spare ones).
_COLOURS = {"large": (0, 200, 0), "small": (0, 140, 255)}
_SPARE = [(255, 80, 80), (200, 0, 200), (0, 220, 220)]


def draw_detections(image: np.ndarray, detections: FrameDetections | None) -> np.ndarray:
    """A BGR uint8 copy of ``image`` with each marker's outline, name and error drawn."""
    import cv2

    canvas = image
    if canvas.dtype != np.uint8:
        canvas = cv2.normalize(canvas, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if canvas.ndim == 2:
        canvas = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    else:
        canvas = canvas.copy()
    if detections is None:
        return canvas
    for n, m in enumerate(detections.measurements):
        colour = _COLOURS.get(m.marker, _SPARE[n % len(_SPARE)])
        corners = np.asarray(m.corners_px, dtype=np.float64).reshape(-1, 2)
        if len(corners) and np.isfinite(corners).all() and np.abs(corners).max() < 1e6:
            pts = np.round(corners).astype(np.int32).reshape(-1, 1, 2)  # a log's corners: drawn
            cv2.polylines(canvas, [pts], True, colour, 2, cv2.LINE_AA)  # only when they fit
            cv2.circle(canvas, tuple(int(v) for v in pts[0, 0]), 4, colour, -1, cv2.LINE_AA)
        e = m.error
        label = (
            f"{m.marker}: x {e.x_cm:+.1f} y {e.y_cm:+.1f} z {e.z_cm:+.1f} cm  psi {e.psi_deg:+.1f}"
        )
        _label(canvas, label, (8, 42 + 22 * n), colour)
    _label(
        canvas,
        f"frame {detections.frame_index}  t {detections.capture_time_s:.3f} s",
        (8, 20),
        (255, 255, 255),
    )
    return canvas


def _label(
    canvas: np.ndarray, text: str, origin: tuple[int, int], colour: tuple[int, int, int]
) -> None:
    """Text on a dark box at a fixed place: readable on any background, after video coding."""
    import cv2

    font, scale, thickness = cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1
    (w, h), base = cv2.getTextSize(text, font, scale, thickness)
    x, y = origin
    cv2.rectangle(canvas, (x - 4, y - h - 5), (x + w + 4, y + base + 3), (0, 0, 0), -1)
    cv2.putText(canvas, text, (x, y), font, scale, colour, thickness, cv2.LINE_AA)
