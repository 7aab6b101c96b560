"""Frames of any common array type turned into the 8-bit grey image the detector works on.

WHY a module of its own: a frame source, a script or a replayed log can hand over any numpy
array, and a wrong guess is silent (an ``int32`` frame of 0-255 levels scaled by 2**31 is
black, and no marker is ever found). Each type is therefore either converted by a stated rule
or refused with a :class:`FrameFormatError` that names the dtype and shape:

* ``uint8``: as is. ``bool``: False black, True white.
* ``uint16``: the full 16-bit range (``>> 8``, rounded).
* other integers (``int8`` .. ``int64``, ``uint32``, ``uint64``): grey levels 0-255; a frame
  whose values reach past 255 but stay within 0-65535 is taken as 16-bit; negative values or
  values past 65535 are refused (no range to map them from).
* floats: 0-1 if every value is within [0, 1], else 0-255 (clipped); NaN or inf refused.
* shapes: (H, W) grey, (H, W, 1), (H, W, 3) BGR, (H, W, 4) BGRA (OpenCV's channel order).
  Two channels (grey + alpha? a complex pair?) and any other layout are refused.
"""

from __future__ import annotations

import cv2
import numpy as np

from groundstation.vision.calibration import CalibrationError

__all__ = ["FrameFormatError", "to_gray"]


class FrameFormatError(CalibrationError):
    """A frame whose array type or layout the pipeline cannot take (names dtype and shape).

    A ``CalibrationError`` because, like a size mismatch, it means the frames do not fit the
    configured camera; callers that report those already report this.
    """


def _describe(img: np.ndarray) -> str:
    return f"dtype {img.dtype}, shape {tuple(img.shape)}"


def _levels_u8(img: np.ndarray) -> np.ndarray:
    """One channel or a stack of channels, any supported dtype, to uint8 levels."""
    kind = img.dtype.kind
    if img.dtype == np.uint8:
        return img
    if kind == "b":
        return img.astype(np.uint8) * np.uint8(255)
    if img.dtype == np.uint16:
        return ((img.astype(np.uint32) + 128) >> 8).clip(0, 255).astype(np.uint8)
    if kind in "iu":
        lo, hi = int(img.min()), int(img.max())
        if lo < 0 or hi > 65535:
            raise FrameFormatError(
                f"frame of {_describe(img)} has values {lo}..{hi}: integer frames must hold "
                "grey levels 0-255 (or 16-bit levels 0-65535)"
            )
        if hi <= 255:
            return img.astype(np.uint8)
        return ((img.astype(np.uint32) + 128) >> 8).clip(0, 255).astype(np.uint8)
    if kind == "f":
        f = img.astype(np.float32, copy=False)
        finite = np.isfinite(f)
        if not finite.all():
            raise FrameFormatError(
                f"frame of {_describe(img)} has {int(f.size - finite.sum())} NaN or infinite "
                "pixel(s)"
            )
        f_lo, f_hi = float(f.min()), float(f.max())
        scale = 255.0 if f_lo >= 0.0 and f_hi <= 1.0 else 1.0
        out: np.ndarray = np.clip(f * scale + 0.5, 0.0, 255.0).astype(np.uint8)
        return out
    raise FrameFormatError(
        f"frame of {_describe(img)}: the pipeline takes unsigned/signed integer, bool or float "
        "images"
    )


def to_gray(image: np.ndarray) -> np.ndarray:
    """The frame as a C-contiguous (H, W) uint8 grey image (rules in the module docstring)."""
    img = np.asarray(image)
    if img.size == 0:
        raise FrameFormatError(f"empty frame ({_describe(img)})")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] not in (3, 4):
        raise FrameFormatError(
            f"frame of {_describe(img)}: {img.shape[2]} channels; the pipeline takes grey "
            "(H, W) or (H, W, 1), BGR (H, W, 3) or BGRA (H, W, 4) frames"
        )
    if img.ndim not in (2, 3):
        raise FrameFormatError(
            f"frame of {_describe(img)}: expected a grey (H, W) or colour (H, W, 3|4) image"
        )
    img = _levels_u8(img)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(np.ascontiguousarray(img), code)
    return np.ascontiguousarray(img)


#: Interlaced-video handling (``camera.interlace`` in the profile).
INTERLACE_MODES = ("progressive", "top_field", "bottom_field")


def single_field(gray: np.ndarray, field: str) -> np.ndarray:
    """One field of an interlaced frame, its missing lines filled by the mean of their
    neighbours, at the frame's full size and geometry.

    WHY: an analog FPV camera sends 50 or 60 fields per second, each carrying every other
    line, captured 1/50-1/60 s apart; a moving drone's two fields disagree by pixels
    (combing), which the edge fit would average into a wrong corner. One field is one
    instant: half the vertical resolution, but every edge where it was. Row ``2i`` (top) or
    ``2i + 1`` (bottom) of the output is row ``i`` of the field, so the calibration's pixel
    geometry is unchanged.
    """
    if field == "progressive":
        return gray
    if field not in INTERLACE_MODES:
        raise ValueError(f"interlace {field!r}: expected one of {', '.join(INTERLACE_MODES)}")
    h = gray.shape[0]
    first = 0 if field == "top_field" else 1
    rows = gray[first::2].astype(np.uint16)
    out = np.empty_like(gray)
    out[first::2] = gray[first::2]
    between = ((rows[:-1] + rows[1:] + 1) >> 1).astype(np.uint8)
    other = 1 - first
    # Lines of the other field: between two field lines, or the nearest one at the edges.
    targets = np.arange(other, h, 2)
    for_interp = (targets - first) // 2  # index of the field line just above
    inside = (targets > first) & (for_interp < len(between))
    out[targets[inside]] = between[for_interp[inside]]
    out[targets[~inside]] = gray[first::2][np.clip(for_interp[~inside], 0, len(rows) - 1)]
    return out
