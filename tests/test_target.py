"""The nested target: marker geometry in T, its printed image and layout checks."""

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from groundstation.vision.settings import (
    ARUCO_DICTIONARIES,
    ARUCO_DICTIONARY_SIZES,
    MarkerSettings,
    TargetSettings,
)
from groundstation.vision.target import (
    NestedTarget,
    TargetError,
    aruco_dictionary,
    make_marker,
    marker_cells,
)


def test_default_target_is_the_papers():
    t = NestedTarget.default()
    assert [m.name for m in t.markers] == ["large", "small"]
    assert (t.large.dictionary, t.large.id, t.large.side_length_m) == ("DICT_4X4_1000", 997, 0.150)
    assert (t.small.dictionary, t.small.id, t.small.side_length_m) == (
        "DICT_ARUCO_ORIGINAL",
        5,
        0.025,
    )
    assert t.large.cells == 6 and t.small.cells == 7
    t.check_layout()


def test_object_points_are_ippe_square_order_in_T():
    m = make_marker("m", "DICT_4X4_50", 3, 0.1, (0.02, -0.01, 0.0))
    tl, tr, br, bl = m.object_points_m
    np.testing.assert_allclose(tl, [0.02 - 0.05, -0.01 + 0.05, 0.0])
    np.testing.assert_allclose(tr - tl, [0.1, 0.0, 0.0])  # x_T toward the right edge
    np.testing.assert_allclose(tr - br, [0.0, 0.1, 0.0])  # y_T toward the top edge
    np.testing.assert_allclose(bl - tl, [0.0, -0.1, 0.0])
    np.testing.assert_allclose(
        m.local_object_points_m(),
        [[-0.05, 0.05, 0], [0.05, 0.05, 0], [0.05, -0.05, 0], [-0.05, -0.05, 0]],
    )


def test_printed_texture_detects_with_corners_where_the_object_points_say():
    t = NestedTarget.default()
    ppm = 3000.0
    tex = t.texture(ppm)
    x0, _x1, _y0, y1 = t.extent_m()
    assert tex.dtype == np.uint8 and tex.shape == t.texture_shape(ppm)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    for m in t.markers:
        corners, ids, _ = cv2.aruco.ArucoDetector(m.aruco_dictionary(), params).detectMarkers(tex)
        assert ids is not None and m.id in ids.ravel(), m.name
        found = corners[list(ids.ravel()).index(m.id)].reshape(4, 2)
        # Texture pixel (col, row) centre <-> x = x0 + (col + 0.5)/ppm, y = y1 - (row + 0.5)/ppm.
        expected = np.column_stack(
            [(m.object_points_m[:, 0] - x0) * ppm - 0.5, (y1 - m.object_points_m[:, 1]) * ppm - 0.5]
        )
        np.testing.assert_allclose(found, expected, atol=1.0)


@pytest.mark.parametrize("ppm", [1000.0, 2345.6, 16384.0])
def test_texture_is_exact_area_coverage_with_a_white_quiet_zone(ppm):
    t = NestedTarget.default()
    frac = t.paper_fraction(ppm)
    ink_m2 = (1.0 - frac.astype(np.float64)).sum() / ppm**2
    # The small marker lies on white cells of the large one, so the inks simply add up.
    expected = sum((~m.cells_white).sum() * m.cell_m**2 for m in t.markers)
    assert ink_m2 == pytest.approx(expected, rel=1e-4)
    quiet = int(np.floor(t.quiet_zone_m * ppm)) - 1
    tex = t.texture(ppm)
    for border in (tex[:quiet], tex[-quiet:], tex[:, :quiet], tex[:, -quiet:]):
        assert border.min() == 255


def test_small_marker_on_black_cells_is_rejected_naming_both_markers():
    settings = TargetSettings(
        markers=[
            MarkerSettings(name="large", dictionary="DICT_4X4_1000", id=0, side_length_m=0.15),
            MarkerSettings(
                name="small", dictionary="DICT_ARUCO_ORIGINAL", id=5, side_length_m=0.025
            ),
        ]
    )
    assert not marker_cells("DICT_4X4_1000", 0)[2:4, 2:4].all()
    with pytest.raises(TargetError) as info:
        NestedTarget.from_settings(settings).check_layout()
    msg = str(info.value)
    assert "'small'" in msg and "'large'" in msg and "black cells" in msg


def test_small_marker_off_the_large_one_is_rejected():
    settings = TargetSettings(
        markers=[
            MarkerSettings(name="large", dictionary="DICT_4X4_1000", id=997, side_length_m=0.15),
            MarkerSettings(
                name="small",
                dictionary="DICT_ARUCO_ORIGINAL",
                id=5,
                side_length_m=0.025,
                offset_m=(0.07, 0.0, 0.0),
            ),
        ]
    )
    with pytest.raises(TargetError, match="does not fit inside"):
        NestedTarget.from_settings(settings).check_layout()


def test_bad_dictionary_or_id_names_the_marker():
    with pytest.raises(TargetError, match="marker 'big'.*unknown ArUco dictionary 'DICT_4X4_1001'"):
        make_marker("big", "DICT_4X4_1001", 1, 0.1)
    # The paper says DICT_4X4_100, which has no id 997.
    with pytest.raises(
        TargetError, match=r"marker 'large': id 997 is not in DICT_4X4_100 \(ids 0..99\)"
    ):
        make_marker("large", "DICT_4X4_100", 997, 0.15)
    with pytest.raises(ValidationError, match="id 997 is not in DICT_4X4_100"):
        MarkerSettings(name="large", dictionary="DICT_4X4_100", id=997, side_length_m=0.15)
    with pytest.raises(ValidationError, match="both DICT_4X4_50 id 1"):
        TargetSettings(
            markers=[
                MarkerSettings(name="a", dictionary="DICT_4X4_50", id=1, side_length_m=0.1),
                MarkerSettings(name="b", dictionary="DICT_4X4_50", id=1, side_length_m=0.02),
            ]
        )
    with pytest.raises(TargetError, match="unknown ArUco dictionary"):
        aruco_dictionary("NOT_A_DICT")


def test_dictionary_size_table_matches_opencv():
    for name in ARUCO_DICTIONARIES:
        assert aruco_dictionary(name).bytesList.shape[0] == ARUCO_DICTIONARY_SIZES[name], name
