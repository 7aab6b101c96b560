"""Frames: known poses in, known errors out (docs/frames.md)."""

import math

import numpy as np
import pytest

from groundstation import frames as f


@pytest.mark.parametrize(
    "angle, wrapped",
    [(0, 0), (180, 180), (-180, 180), (181, -179), (-181, 179), (540, 180), (359, -1), (-720, 0)],
)
def test_wrap_deg(angle, wrapped):
    assert f.wrap_deg(angle) == pytest.approx(wrapped)
    assert f.wrap_deg_array(np.array([angle]))[0] == pytest.approx(wrapped)


def test_blend_across_180_stays_on_the_short_arc():
    assert f.blend_angles_deg(179.0, -179.0, 0.5) == pytest.approx(180.0)
    assert f.blend_angles_deg(170.0, -170.0, 0.25) == pytest.approx(-175.0)


def test_rpy_roundtrip_and_signs():
    r = f.rpy_to_matrix(10, -20, 135)
    assert f.matrix_to_rpy(r) == pytest.approx((10, -20, 135))
    # Positive pitch lowers the nose: body x gets a negative world z component.
    assert f.rpy_to_matrix(0, 10, 0)[2, 0] < 0
    # Positive roll lowers the right side: body -y (right) points down.
    assert (f.rpy_to_matrix(10, 0, 0) @ np.array([0, -1, 0]))[2] < 0


def test_rvec_roundtrip():
    for rvec in ([0.1, -0.2, 0.3], [math.pi - 1e-3, 0, 0], [0, 0, 0]):
        r = f.rvec_to_matrix(np.array(rvec))
        np.testing.assert_allclose(f.rvec_to_matrix(f.matrix_to_rvec(r)), r, atol=1e-6)


def test_default_mount_axes():
    r = f.R_BC_DEFAULT
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0])  # x_C = y_B
    np.testing.assert_allclose(r @ [0, 1, 0], [-1, 0, 0])  # y_C = -x_B
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, 1])  # z_C = z_B


GEAR = np.array([0.0, 0.0, 0.035])
MOUNT = f.CameraMount.from_tilt((0, 0, 0), (0.01, 0.0, 0.02))


def _camera_error(drone, target, roll=None, pitch=None):
    r_ct, t_ct = f.target_in_camera(drone, target, MOUNT)
    rr, pp, _ = f.matrix_to_rpy(drone.rotation)
    return f.error_from_camera_pose(
        r_ct, t_ct, MOUNT, GEAR, rr if roll is None else roll, pp if pitch is None else pitch
    )


@pytest.mark.parametrize("yaw", [175, -165, 125, -90, 30, -15, 5, 1, 180, -179.5])
@pytest.mark.parametrize("xyz_cm", [(0, 0, 24), (4, 6, 16), (5, -7, 11), (-10, 11, 7)])
def test_camera_pose_gives_known_error(xyz_cm, yaw):
    """Drone at yaw 0 under a target of heading `yaw`: error equals the placed offset."""
    target = f.ceiling_target_pose(0.3, -0.2, 2.0, yaw)
    gear_w = np.array([0.3, -0.2, 2.0]) - np.array(xyz_cm) / 100.0
    drone = f.Pose(gear_w - GEAR, np.eye(3))
    e = _camera_error(drone, target)
    assert (e.x_cm, e.y_cm, e.z_cm) == pytest.approx(xyz_cm, abs=1e-9)
    assert f.wrap_deg(e.psi_deg - yaw) == pytest.approx(0, abs=1e-9)
    np.testing.assert_allclose(
        e.as_array(), f.true_error(drone, target, GEAR).as_array(), atol=1e-9
    )


def test_error_is_in_the_level_frame_of_a_yawed_drone():
    # Drone yawed +90 (nose along +y_W); target 10 cm along +y_W is straight ahead: e_x = +10.
    target = f.ceiling_target_pose(0.0, 0.10, 1.0, 90.0)
    drone = f.Pose.from_xyz_rpy(0, 0, 1.0 - 0.20 - 0.035, 0, 0, 90)
    e = _camera_error(drone, target)
    assert (e.x_cm, e.y_cm, e.z_cm) == pytest.approx((10, 0, 20), abs=1e-9)
    assert e.psi_deg == pytest.approx(0, abs=1e-9)
    np.testing.assert_allclose(f.error_to_world_offset_m(e, 90.0), [0, 0.10, 0.20], atol=1e-12)


@pytest.mark.parametrize("roll, pitch", [(8, 0), (0, -8), (5, 7), (-10, 10)])
def test_tilted_drone_uses_attitude_for_up(roll, pitch):
    target = f.ceiling_target_pose(0.05, 0.02, 1.5, 40.0)
    drone = f.Pose.from_xyz_rpy(0.0, 0.0, 1.2, roll, pitch, 20.0)
    truth = f.true_error(drone, target, GEAR)
    e = _camera_error(drone, target)
    np.testing.assert_allclose(e.as_array(), truth.as_array(), atol=1e-9)
    # Ignoring the attitude moves the horizontal error by centimetres at 30 cm.
    level = _camera_error(drone, target, roll=0.0, pitch=0.0)
    assert math.hypot(level.x_cm - truth.x_cm, level.y_cm - truth.y_cm) > 2.0


def test_vision_tilt_diagnostic():
    target = f.ceiling_target_pose(0, 0, 1.0, 0)
    drone = f.Pose.from_xyz_rpy(0, 0, 0.7, 6, 0, 0)
    r_ct, _ = f.target_in_camera(drone, target, MOUNT)
    assert f.vision_tilt_deg(r_ct, MOUNT, 6, 0) == pytest.approx(0, abs=1e-6)
    assert f.vision_tilt_deg(r_ct, MOUNT, 0, 0) == pytest.approx(6, abs=1e-6)


def test_marker_offset_moves_to_target_origin():
    r = f.rpy_to_matrix(0, 0, 30)
    t = np.array([0.1, 0.2, 0.5])
    offset = np.array([0.05, 0.0, 0.0])
    np.testing.assert_allclose(f.target_origin_in_camera(r, t, offset), t - r @ offset)
