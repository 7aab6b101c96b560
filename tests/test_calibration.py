"""Lens models and calibration files: OpenCV/ROS formats, both lens models, clear errors."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from groundstation.profile import PROFILES_DIR, load_profile
from groundstation.vision.calibration import (
    CalibrationError,
    CameraCalibration,
    load_calibration,
    save_calibration,
)

SHIPPED = PROFILES_DIR / "calibration" / "fpv_wide_640x480.yaml"
SHIPPED_RATIONAL = PROFILES_DIR / "calibration" / "fpv_wide_640x480_rational.yaml"
K = np.array([[336.9, 0.0, 321.6], [0.0, 337.5, 237.1], [0.0, 0.0, 1.0]])


def _lenses():
    return {
        "plumb_bob": CameraCalibration(K, np.array([-0.28, 0.07, 1e-3, -6e-4, -0.006]), 640, 480),
        "rational": load_calibration(SHIPPED_RATIONAL),
        "thin_prism": CameraCalibration(
            K,
            np.array([-0.25, 0.05, 8e-4, -4e-4, 0.0, 0.01, 0.0, 0.0, 1e-3, -5e-4, 6e-4, 2e-4]),
            640,
            480,
        ),
        "fisheye": load_calibration(SHIPPED),
    }


def _points_in_view(rng, n=500):
    p = rng.uniform(-1.0, 1.0, (n, 3))
    p[:, 2] = rng.uniform(0.8, 3.0, n)
    return p


@pytest.mark.parametrize("name", ["plumb_bob", "rational", "thin_prism", "fisheye"])
def test_projection_matches_opencv(name):
    cal = _lenses()[name]
    pts = _points_in_view(np.random.default_rng(1))
    ours = cal.project_points(pts)
    if cal.is_fisheye:
        ref, _ = cv2.fisheye.projectPoints(
            pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.camera_matrix, cal.dist_coeffs
        )
    else:
        ref, _ = cv2.projectPoints(
            pts, np.zeros(3), np.zeros(3), cal.camera_matrix, cal.dist_coeffs
        )
    ok = np.isfinite(ours[:, 0])
    assert ok.mean() > 0.8
    np.testing.assert_allclose(ours[ok], ref.reshape(-1, 2)[ok], atol=1e-6)


@pytest.mark.parametrize("name", ["plumb_bob", "rational", "thin_prism", "fisheye"])
def test_undistort_inverts_projection_over_the_whole_image(name):
    cal = _lenses()[name]
    rng = np.random.default_rng(2)
    px = np.column_stack([rng.uniform(-0.5, 639.5, 2000), rng.uniform(-0.5, 479.5, 2000)])
    xy = cal.undistort_points(px)
    ok = np.isfinite(xy[:, 0])
    if name != "plumb_bob":  # five coefficients fold back before the corners of a 110 deg lens
        assert ok.all()
    assert ok.mean() > 0.9
    np.testing.assert_allclose(cal.project_normalized(xy[ok]), px[ok], atol=1e-6)


def test_undistort_agrees_with_opencv_where_opencv_converges():
    cal = _lenses()["plumb_bob"]
    px = np.array([[320.0, 240.0], [400.0, 300.0], [250.0, 180.0], [500.0, 260.0]])
    ref = cv2.undistortPoints(
        px.reshape(-1, 1, 2),
        cal.camera_matrix,
        cal.dist_coeffs,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12),
    ).reshape(-1, 2)
    np.testing.assert_allclose(cal.undistort_points(px), ref, atol=1e-7)


def test_shipped_lens_is_a_110_degree_barrel_lens_in_both_models():
    fish, rational = load_calibration(SHIPPED), load_calibration(SHIPPED_RATIONAL)
    assert fish.model == "fisheye" and rational.model == "pinhole"
    for cal in (fish, rational):
        assert (cal.width_px, cal.height_px) == (640, 480)
        assert cal.horizontal_fov_deg == pytest.approx(110.0, abs=1.0)
        assert cal.diagonal_fov_deg > 130.0
    # Barrel: the image border is reached at a wider angle than an ideal pinhole would give.
    pinhole_fov = np.degrees(2 * np.arctan(320.0 / fish.fx))
    assert fish.horizontal_fov_deg > pinhole_fov + 10
    # The two files describe the same lens.
    u, v = np.meshgrid(np.linspace(0, 639, 33), np.linspace(0, 479, 25))
    rays = fish.undistort_points(np.column_stack([u.ravel(), v.ravel()]))
    pts = np.column_stack([rays, np.ones(len(rays))])
    assert np.abs(rational.project_points(pts) - fish.project_points(pts)).max() < 0.05


def test_default_profile_points_at_the_shipped_lens():
    assert load_profile().calibration_path == SHIPPED.resolve()


def test_points_the_lens_cannot_image_are_nan_not_folded_back():
    cal = _lenses()["plumb_bob"]
    behind = cal.project_points(np.array([[0.1, 0.0, -1.0]]))
    assert np.isnan(behind).all()
    # 70 deg off axis: past where k1..k3 fold (67 deg); OpenCV puts it back inside the image.
    far = np.array([[np.tan(np.radians(70.0)), 0.0, 1.0]])
    ref, _ = cv2.projectPoints(far, np.zeros(3), np.zeros(3), cal.camera_matrix, cal.dist_coeffs)
    assert 0 <= ref.ravel()[0] < 640
    assert np.isnan(cal.project_points(far)).all()
    assert np.isfinite(_lenses()["fisheye"].project_points(np.array([[0.2, 0.1, 1.0]]))).all()


def test_frame_of_another_size_is_an_error_naming_file_and_sizes():
    cal = load_calibration(SHIPPED)
    cal.check_frame(np.zeros((480, 640), np.uint8))
    cal.check_frame(np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(CalibrationError) as info:
        cal.check_frame(np.zeros((720, 1280), np.uint8))
    msg = str(info.value)
    assert str(SHIPPED) in msg and "1280x720" in msg and "640x480" in msg


def test_scaled_calibration_projects_to_scaled_pixels():
    cal = load_calibration(SHIPPED)
    half = cal.scaled(0.5)
    assert half.size == (320, 240)
    pts = _points_in_view(np.random.default_rng(3), 50)
    np.testing.assert_allclose(
        half.project_points(pts), (cal.project_points(pts) + 0.5) * 0.5 - 0.5, atol=1e-9
    )
    with pytest.raises(CalibrationError, match="whole pixels"):
        cal.scaled(0.33)


def test_pixel_grid_is_the_undistorted_pixel_centres():
    cal = _lenses()["rational"]
    grid, valid = cal.pixel_grid_normalized()
    assert grid.shape == (480, 640, 2) and valid.all()
    for u, v in [(0, 0), (639, 479), (320, 17)]:
        np.testing.assert_allclose(
            grid[v, u], cal.undistort_points(np.array([[u, v]]))[0], atol=1e-6
        )
    grid2, _ = cal.pixel_grid_normalized(2)
    assert grid2.shape == (960, 1280, 2)
    # Sub-pixel centres of pixel (0, 0) straddle it: u = -0.25 and +0.25.
    np.testing.assert_allclose(
        grid2[0, 0], cal.undistort_points(np.array([[-0.25, -0.25]]))[0], atol=1e-6
    )


@pytest.mark.parametrize("name", ["plumb_bob", "thin_prism", "fisheye"])
def test_opencv_yaml_round_trip(tmp_path, name):
    cal = _lenses()[name]
    path = save_calibration(cal, tmp_path / "cam.yaml")
    back = load_calibration(path)
    assert back.model == cal.model and back.size == cal.size and back.source == path
    np.testing.assert_array_equal(back.camera_matrix, cal.camera_matrix)
    np.testing.assert_array_equal(back.dist_coeffs, cal.dist_coeffs)
    # OpenCV itself reads what we wrote.
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), cal.camera_matrix)
    assert int(fs.getNode("image_width").real()) == cal.width_px
    fs.release()


OPENCV_SAMPLE = """%YAML:1.0
---
calibration_time: "Sat 12 Apr 2025 10:03:11 CEST"
nr_of_frames: 25
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 25.
fix_aspect_ratio: 1.
flags: 2
fisheye_model: {fisheye}
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 3.1e+02, 0., 3.2e+02, 0., 3.1e+02, 2.4e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: {n}
   cols: 1
   dt: d
   data: [ {dist} ]
avg_reprojection_error: 2.8e-01
per_view_reprojection_errors: !!opencv-matrix
   rows: 2
   cols: 1
   dt: f
   data: [ 2.5e-01, 3.1e-01 ]
"""


def test_reads_the_opencv_calibration_sample_output(tmp_path):
    path = tmp_path / "out_camera_data.yml"
    path.write_text(OPENCV_SAMPLE.format(fisheye=0, n=5, dist="-0.3, 0.09, 0.001, -0.0005, -0.01"))
    cal = load_calibration(path)
    assert cal.model == "pinhole" and cal.size == (640, 480)
    assert cal.fx == 310.0 and cal.dist_coeffs.tolist() == [-0.3, 0.09, 0.001, -0.0005, -0.01]
    path.write_text(OPENCV_SAMPLE.format(fisheye=1, n=4, dist="0.01, -0.002, 0.0005, 0."))
    assert load_calibration(path).model == "fisheye"


ROS_YAML = """image_width: 640
image_height: 480
camera_name: fpv
camera_matrix:
  rows: 3
  cols: 3
  data: [310.5, 0, 318.2, 0, 311.0, 241.7, 0, 0, 1]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: {n}
  data: [{dist}]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [300, 0, 320, 0, 0, 301, 240, 0, 0, 0, 1, 0]
"""


@pytest.mark.parametrize(
    "model,dist,expected",
    [
        ("plumb_bob", "-0.3, 0.09, 0.001, -0.0005, -0.01", "pinhole"),
        ("rational_polynomial", "0.7, 0.07, 0, 0, 0.0006, 1.04, 0.22, 0.007", "pinhole"),
        ("equidistant", "0.01, -0.002, 0.0005, 0.0", "fisheye"),
    ],
)
def test_reads_ros_camera_calibration_yaml(tmp_path, model, dist, expected):
    path = tmp_path / "ost.yaml"
    path.write_text(ROS_YAML.format(model=model, n=len(dist.split(",")), dist=dist))
    cal = load_calibration(path)
    assert cal.model == expected and cal.size == (640, 480)
    np.testing.assert_allclose(cal.camera_matrix, [[310.5, 0, 318.2], [0, 311.0, 241.7], [0, 0, 1]])
    np.testing.assert_allclose(cal.dist_coeffs, [float(v) for v in dist.split(",")])


def _broken(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "edit,key",
    [
        (lambda t: t.replace("camera_matrix:", "camera_matrx:"), "camera_matrix"),
        (lambda t: t.replace("distortion_coefficients:", "distortion:"), "distortion_coefficients"),
        (lambda t: t.replace("image_width: 640\n", ""), "image_width"),
        (lambda t: t.replace("image_height: 480\n", ""), "image_height"),
        (
            lambda t: t.replace(
                "rows: 3\n  cols: 3\n  data: [310.5, 0, 318.2, 0, 311.0, 241.7, 0, 0, 1]",
                "rows: 2\n  cols: 2\n  data: [310.5, 0, 0, 311]",
            ),
            "camera_matrix",
        ),
        (
            lambda t: t.replace("distortion_model: plumb_bob", "distortion_model: kannala"),
            "distortion_model",
        ),
        (lambda t: t.replace("image_width: 640", "image_width: wide"), "image_width"),
        (
            lambda t: t.replace(
                "data: [310.5, 0, 318.2, 0, 311.0, 241.7, 0, 0, 1]",
                "data: [310.5, 0, 318.2, 0, 311.0, 241.7, 0, 0]",
            ),
            "camera_matrix",
        ),
    ],
)
def test_bad_files_name_the_file_and_key(tmp_path, edit, key):
    text = ROS_YAML.format(model="plumb_bob", n=5, dist="-0.3, 0.09, 0.001, -0.0005, -0.01")
    path = _broken(tmp_path, edit(text))
    with pytest.raises(CalibrationError) as info:
        load_calibration(path)
    msg = str(info.value)
    assert str(path) in msg and key in msg


def test_bad_values_and_unreadable_files(tmp_path):
    text = ROS_YAML.format(model="equidistant", n=5, dist="0.1, 0, 0, 0, 0")
    with pytest.raises(CalibrationError, match="fisheye model takes 4"):
        load_calibration(_broken(tmp_path, text))
    text = ROS_YAML.format(model="plumb_bob", n=5, dist="-0.3, 0.09, 0.001, -0.0005, -0.01")
    with pytest.raises(CalibrationError, match="fx, fy > 0"):
        load_calibration(_broken(tmp_path, text.replace("310.5", "-310.5")))
    with pytest.raises(CalibrationError, match="not found"):
        load_calibration(tmp_path / "missing.yaml")
    with pytest.raises(CalibrationError, match="not a readable"):
        load_calibration(_broken(tmp_path, "camera_matrix: [1, 2\n"))
    with pytest.raises(CalibrationError, match="fold back"):
        CameraCalibration(K, np.array([-500.0, 0, 0, 0, 0]), 640, 480)


def test_fisheye_wider_than_180_degrees():
    cal = CameraCalibration(
        np.array([[150.0, 0, 319.5], [0, 150.0, 239.5], [0, 0, 1]]),
        np.zeros(4),
        640,
        480,
        "fisheye",
    )
    # Equidistant: the angle off axis is the distorted radius over f.
    assert cal.horizontal_fov_deg == pytest.approx(np.degrees(2 * 320.0 / 150.0), abs=1e-6)
    behind = np.array([[1.0, 0.0, -0.2]])  # 101 deg off axis: imaged by this lens
    px = cal.project_points(behind)
    assert np.isfinite(px).all()
    np.testing.assert_allclose(
        cal.pixel_rays(px)[0], behind[0] / np.linalg.norm(behind[0]), atol=1e-9
    )
    assert np.isnan(cal.undistort_points(px)).all()  # but it has no normalised coordinates
    _, valid = cal.pixel_grid_normalized()
    assert 0.3 < valid.mean() < 0.9 and valid[240, 320] and not valid[0, 0]
