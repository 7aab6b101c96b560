"""Frames of every array type: converted by a stated rule, or refused with a typed error."""

from __future__ import annotations

import numpy as np
import pytest
from perception_kit import drone_at, frame, make_perception

from groundstation import records
from groundstation.errors import GroundStationError
from groundstation.vision.calibration import CalibrationError
from groundstation.vision.image import FrameFormatError, single_field, to_gray

LEVELS = np.array([[0, 17, 128], [200, 254, 255]], np.uint8)


@pytest.mark.parametrize(
    "image",
    [
        LEVELS.astype(np.int32),
        LEVELS.astype(np.int64),
        LEVELS.astype(np.int16),
        LEVELS.astype(np.float32),  # 0-255 floats
        LEVELS.astype(np.float64) / 255.0,  # 0-1 floats
        LEVELS.astype(np.uint16) * 257,  # 16-bit full range
        LEVELS[:, :, None],  # (H, W, 1)
        np.dstack([LEVELS] * 3),  # BGR of a grey image
        np.dstack([LEVELS] * 3 + [np.full_like(LEVELS, 255)]),  # BGRA
    ],
    ids=["int32", "int64", "int16", "float 0-255", "float 0-1", "uint16", "HxWx1", "BGR", "BGRA"],
)
def test_supported_types_keep_their_grey_levels(image):
    gray = to_gray(image)
    assert gray.dtype == np.uint8 and gray.shape == LEVELS.shape
    assert np.abs(gray.astype(int) - LEVELS.astype(int)).max() <= 1


def test_bool_is_black_and_white_and_wide_integers_in_16_bit_range_are_16_bit():
    assert to_gray(LEVELS > 100).tolist() == [[0, 0, 255], [255, 255, 255]]
    wide = (LEVELS.astype(np.int32) * 257).astype(np.int32)  # values past 255, within 16 bits
    assert np.abs(to_gray(wide).astype(int) - LEVELS.astype(int)).max() <= 1


@pytest.mark.parametrize(
    ("image", "words"),
    [
        (np.zeros((4, 5, 2), np.uint8), ["2 channels", "uint8", "(4, 5, 2)"]),
        (np.zeros((4, 5, 5), np.uint8), ["5 channels"]),
        (np.zeros((2, 4, 5, 3), np.uint8), ["(2, 4, 5, 3)"]),
        (np.full((3, 3), -4, np.int32), ["int32", "-4..-4"]),
        (np.full((3, 3), 70000, np.int64), ["int64", "70000"]),
        (np.array([[0.5, np.nan]]), ["float64", "NaN"]),
        (np.zeros((3, 3), np.complex64), ["complex64"]),
        (np.zeros((0, 3), np.uint8), ["empty"]),
    ],
)
def test_unsupported_frames_raise_a_typed_error_naming_dtype_and_shape(image, words):
    with pytest.raises(FrameFormatError) as exc:
        to_gray(image)
    assert isinstance(exc.value, GroundStationError) and isinstance(exc.value, CalibrationError)
    for w in words:
        assert w in str(exc.value)


def test_perception_takes_a_float_frame_like_the_8_bit_one_and_refuses_two_channels():
    perception = make_perception()
    f = frame(drone_at(0.0, 0.0, 50.0, 10.0))
    as_float = records.Frame(f.image.astype(np.float64) / 255.0, f.capture_time_s, f.index)
    a = perception.process(f).by_marker()["large"].error
    perception.reset()
    b = perception.process(as_float).by_marker()["large"].error
    assert abs(a.z_cm - b.z_cm) < 0.05
    two = records.Frame(np.dstack([f.image, f.image]), f.capture_time_s, f.index)
    with pytest.raises(FrameFormatError, match="2 channels"):
        perception.process(two)


def test_single_field_keeps_the_geometry_of_its_lines():
    rows = np.repeat((np.arange(10) * 20).astype(np.uint8)[:, None], 4, axis=1)
    top = single_field(rows, "top_field")
    bottom = single_field(rows, "bottom_field")
    assert (top[0::2] == rows[0::2]).all() and (bottom[1::2] == rows[1::2]).all()
    # The other field's lines are the mean of the neighbours: a linear ramp is unchanged.
    assert (top[:-1] == rows[:-1]).all() and (bottom[1:] == rows[1:]).all()
    assert single_field(rows, "progressive") is rows
    with pytest.raises(ValueError, match="interlace"):
        single_field(rows, "odd")
