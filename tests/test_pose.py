"""Marker pose and the drone-to-target error: known rendered poses in, known errors out."""

from __future__ import annotations

import asyncio
import math

import cv2
import numpy as np
import pytest
from perception_kit import FISHEYE, STANDARD, drone_at, frame, heading_diff_deg, profile, truth

from groundstation import records
from groundstation.assembly import build_perception
from groundstation.frames import CameraMount, rot_x
from groundstation.vision.calibration import CalibrationError, CameraCalibration, load_calibration
from groundstation.vision.detect import quad_side_px
from groundstation.vision.lens import Lens
from groundstation.vision.pose import PoseRejected, expected_target_normal_c, solve_marker_pose
from groundstation.vision.target import make_marker

# (e_x, e_y, e_z, e_psi, roll, pitch): Table I positions, headings across +-180, tilted drones.
POSES = [
    (0.0, 0.0, 24.0, 0.0, 0.0, 0.0),
    (4.0, 6.0, 16.0, 30.0, 0.0, 0.0),
    (5.0, -7.0, 11.0, -15.0, 0.0, 0.0),
    (-6.0, -3.0, 18.0, 125.0, 0.0, 0.0),
    (0.0, 0.0, 30.0, 179.5, 0.0, 0.0),
    (0.0, 0.0, 30.0, -179.5, 0.0, 0.0),
    (2.0, -3.0, 24.0, -165.0, 6.0, -4.0),
    (10.0, -5.0, 60.0, -90.0, -5.0, 7.0),
    (-15.0, 20.0, 100.0, 175.0, 4.0, 3.0),
]


def _tolerance_cm(e) -> float:
    return max(0.3, 0.005 * math.sqrt(e.x_cm**2 + e.y_cm**2 + e.z_cm**2))


@pytest.fixture(scope="module", params=[FISHEYE, STANDARD], ids=["fisheye", "standard"])
def lens_path(request):
    return request.param


#: From these cells up a marker alone meets the per-frame goal; below, it is weighed by its
#: covariance (the pose gate, ``min_pose_cell_px``, lets it through from 1.5 px).
ACCURATE_CELL_PX = 2.5


@pytest.mark.parametrize("pose", POSES, ids=lambda p: f"{p[:4]}-att{p[4:]}")
def test_rendered_pose_gives_true_error(pose, lens_path):
    """Every marker is right within the per-frame goal or, below 2.5 px cells, within three of
    its own sigmas (and those sigmas are small enough to count); the inverse-variance blend of
    all markers, what the filters and the merge make of them, meets the per-frame goal."""
    perception = build_perception(profile(), load_calibration(lens_path))
    drone = drone_at(*pose)
    expected = truth(drone)
    detections = perception.process(frame(drone, calibration_path=lens_path), pose[4], pose[5])
    assert detections.measurements, f"nothing detected at {pose}: {perception.last_problems}"
    assert detections.truth == expected
    tol = _tolerance_cm(expected)
    want = np.array([expected.x_cm, expected.y_cm, expected.z_cm])
    weights, weighted = np.zeros(3), np.zeros(3)
    cells = {spec.name: spec.cells for spec in perception.target.markers}
    for m in detections.measurements:
        e = m.error
        got = np.array([e.x_cm, e.y_cm, e.z_cm])
        assert m.covariance is not None, m.marker
        sigma = np.sqrt(np.diag(m.covariance))
        cell_px = quad_side_px(m.corners_px) / cells[m.marker]
        if cell_px >= ACCURATE_CELL_PX:
            assert np.all(np.abs(got - want) <= tol), (m.marker, cell_px, e, expected)
            assert abs(heading_diff_deg(e.psi_deg, expected.psi_deg)) <= 1.5, (m.marker, e)
            assert m.vision_tilt_deg < 5.0
        else:
            # Honest and still useful: within 3 sigma, and sigma small enough to weigh in.
            assert np.all(sigma[:3] < 2.5), (m.marker, cell_px, sigma)
            assert np.all(np.abs(got - want) <= np.maximum(tol, 3 * sigma[:3])), (
                m.marker,
                cell_px,
                e,
                expected,
                sigma,
            )
            psi_bound = max(1.5, 3 * float(sigma[3]))
            assert abs(heading_diff_deg(e.psi_deg, expected.psi_deg)) <= psi_bound, (m.marker, e)
        weights += 1.0 / sigma[:3] ** 2
        weighted += got / sigma[:3] ** 2
        assert -180.0 < e.psi_deg <= 180.0
        assert m.reprojection_error_px < 0.5
        assert m.capture_time_s == detections.capture_time_s
        assert m.corners_px.shape == (4, 2) and m.rvec.shape == (3,) and m.tvec_m.shape == (3,)
    blend = weighted / weights
    assert np.all(np.abs(blend - want) <= tol), (blend, expected)


def test_up_comes_from_the_attitude_not_from_the_marker_tilt():
    """A rolled drone: with its attitude the error is right; assumed level it is off by ~z*tan(roll)."""
    perception = build_perception(profile())
    drone = drone_at(3.0, -2.0, 40.0, 50.0, roll_deg=10.0)
    expected = truth(drone)
    f = frame(drone)
    right = perception.process(f, 10.0, 0.0).by_marker()["large"].error
    perception.reset()
    wrong = perception.process(f, 0.0, 0.0).by_marker()["large"].error
    assert abs(right.y_cm - expected.y_cm) < 0.3
    # Positive roll lowers the right side: assumed level, the target seems ~z tan(10 deg) to the side.
    assert abs(wrong.y_cm - expected.y_cm) > 0.8 * 40.0 * math.tan(math.radians(10.0))


def test_frame_size_mismatch_is_an_error_naming_both_sizes():
    perception = build_perception(profile())
    small = records.Frame(np.zeros((240, 320), np.uint8), 0.0, 0)
    with pytest.raises(CalibrationError, match=r"320x240.*640x480"):
        perception.process(small)


def test_colour_frames_are_accepted():
    perception = build_perception(profile())
    f = frame(drone_at(0.0, 0.0, 40.0, 10.0))
    colour = records.Frame(cv2.cvtColor(f.image, cv2.COLOR_GRAY2BGR), f.capture_time_s, f.index)
    assert perception.process(colour).by_marker()["large"]


async def test_process_is_safe_from_worker_threads():
    perception = build_perception(profile())
    frames = [frame(drone_at(1.0 * k, 0.0, 50.0, 5.0 * k), index=k) for k in range(6)]
    results = await asyncio.gather(*(asyncio.to_thread(perception.process, f) for f in frames))
    for f, r in zip(frames, results):
        assert r.frame_index == f.index
        large = r.by_marker()["large"]
        assert abs(large.error.x_cm - f.truth.x_cm) < 0.3


# ---- the IPPE ambiguity and the gate -----------------------------------------------------


def _square_corners(lens: Lens, marker, r_cm: np.ndarray, t_cm: np.ndarray) -> np.ndarray:
    return lens.project_points(marker.local_object_points_m() @ r_cm.T + t_cm)


def test_ambiguity_is_resolved_by_the_expected_facing():
    """A small marker off-axis: reprojection alone often picks the mirrored IPPE pose."""
    lens = Lens(load_calibration(FISHEYE))
    marker = make_marker("small", "DICT_ARUCO_ORIGINAL", 5, 0.025)
    down = expected_target_normal_c(CameraMount.default())
    r_true = np.diag([1.0, -1.0, -1.0]) @ rot_x(math.radians(4.0))  # facing the camera, 4 deg off
    t_true = np.array([0.2, 0.1, 0.45])
    n_true = r_true[:, 2]
    ray = t_true / np.linalg.norm(t_true)
    n_mirror = 2.0 * (n_true @ ray) * ray - n_true  # the other pose: normal mirrored about the ray
    clean = _square_corners(lens, marker, r_true, t_true)
    rng = np.random.default_rng(3)

    def mirrored(pose) -> bool:
        n = pose.rotation[:, 2]
        return float(n @ n_mirror) > float(n @ n_true)

    wrong_without = wrong_with = 0
    for _ in range(60):
        corners = clean + rng.normal(0.0, 0.15, clean.shape)
        wrong_without += mirrored(
            solve_marker_pose(corners, marker.local_object_points_m(), lens, None, 5.0)
        )
        wrong_with += mirrored(
            solve_marker_pose(corners, marker.local_object_points_m(), lens, down, 5.0)
        )
    assert wrong_without > 5
    assert wrong_with == 0


def test_gate_rejects_inconsistent_corners_and_markers_facing_away():
    lens = Lens(load_calibration(FISHEYE))
    marker = make_marker("large", "DICT_4X4_1000", 997, 0.15)
    down = expected_target_normal_c(CameraMount.default())
    r = np.diag([1.0, -1.0, -1.0])
    corners = _square_corners(lens, marker, r, np.array([0.0, 0.0, 0.8]))
    ok = solve_marker_pose(corners, marker.local_object_points_m(), lens, down, 2.0, 40.0)
    assert ok.reprojection_error_px < 0.01 and ok.tvec_m[2] > 0
    skewed = corners.copy()
    skewed[2] += (15.0, 15.0)  # no square projects to this quad (best fit ~6 px RMS)
    with pytest.raises(PoseRejected, match="reprojection error"):
        solve_marker_pose(skewed, marker.local_object_points_m(), lens, down, 2.0, 40.0)
    tilted = r @ rot_x(math.radians(60.0))  # a marker seen at 60 deg from the expected facing
    corners = _square_corners(lens, marker, tilted, np.array([0.0, 0.0, 0.8]))
    with pytest.raises(PoseRejected, match="max_tilt_from_up_deg"):
        solve_marker_pose(corners, marker.local_object_points_m(), lens, down, 2.0, 40.0)


# ---- the fast lens mappings agree with the calibration's reference model -----------------


@pytest.mark.parametrize(
    "coeffs",
    [
        None,
        [-0.3, 0.1, 0.001, -0.002, -0.02],
        [0.2, 0.05, 0.001, -0.002, 0.01, 0.3, 0.05, 0.001, 0.001, -0.0005, 0.0008, 0.0002],
    ],
    ids=["files", "plumb_bob_tangential", "thin_prism"],
)
def test_lens_matches_calibration_and_opencv(coeffs):
    if coeffs is None:
        cals = [load_calibration(FISHEYE), load_calibration(STANDARD)]
    else:
        k = load_calibration(STANDARD).camera_matrix
        cals = [CameraCalibration(k, coeffs, 640, 480, "pinhole")]
    px = np.random.default_rng(0).uniform([-0.5, -0.5], [639.5, 479.5], (2000, 2))
    for cal in cals:
        lens = Lens(cal)
        ref = cal.undistort_points(px)
        got = lens.undistort(px)
        ok = np.isfinite(ref).all(axis=1)
        assert np.array_equal(np.isfinite(got).all(axis=1), ok)
        assert np.abs(got[ok] - ref[ok]).max() < 1e-9
        back = lens.project(got[ok])
        assert np.abs(back - px[ok]).max() < 1e-6
        pts = np.column_stack([got[ok], np.ones(ok.sum())]).reshape(-1, 1, 3)
        zero = np.zeros(3)
        project = cv2.fisheye.projectPoints if cal.is_fisheye else cv2.projectPoints
        cv_px, _ = project(pts, zero, zero, cal.camera_matrix, cal.dist_coeffs)
        assert np.abs(cv_px.reshape(-1, 2) - back).max() < 1e-6


def test_compiled_ippe_gives_opencvs_two_poses():
    """The per-frame IPPE-square (compiled) returns the same two poses as OpenCV's, from
    fronto-parallel to steeply tilted markers, with and without corner noise."""
    from groundstation.frames import rpy_to_matrix
    from groundstation.vision.pose import _ippe_square

    rng = np.random.default_rng(3)
    half = 0.075
    obj = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]], float)
    checked = 0
    for trial in range(400):
        r = rpy_to_matrix(*rng.uniform([-60, -60, -180], [60, 60, 180])) @ np.diag(
            [1.0, -1.0, -1.0]
        )
        t = rng.uniform([-0.5, -0.4, 0.1], [0.5, 0.4, 2.0])
        p = obj @ r.T + t
        if (p[:, 2] < 0.02).any():
            continue
        xy = p[:, :2] / p[:, 2:3] + rng.normal(0.0, 1e-3 if trial % 2 else 0.0, (4, 2))
        n, rots, ts = _ippe_square(obj, np.ascontiguousarray(xy))
        m, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj, xy.reshape(4, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        assert n == m == 2
        theirs = [(cv2.Rodrigues(rv)[0], tv.ravel()) for rv, tv in zip(rvecs, tvecs)]
        for i in range(2):
            assert (
                min(np.abs(rots[i] - rr).max() + np.abs(ts[i] - tt).max() for rr, tt in theirs)
                < 1e-7
            )
            assert (
                np.allclose(rots[i] @ rots[i].T, np.eye(3), atol=1e-9)
                and np.linalg.det(rots[i]) > 0
            )
        checked += 1
    assert checked > 300
    assert _ippe_square(obj[[0, 1, 3, 2]], np.zeros((4, 2)))[0] == -1  # not the square layout


def test_pose_covariance_is_the_first_order_propagation_of_the_corner_noise():
    """The compiled covariance against a numpy reference built independently: central
    differences of the normalised projection in (omega, t) and of the lens's pixel scale."""
    from groundstation.vision.pose import MarkerPose, pose_covariance

    lens = Lens(load_calibration(FISHEYE))
    h = 0.075
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    rng = np.random.default_rng(3)
    for _ in range(20):
        rvec = rng.uniform(-0.4, 0.4, 3)
        rot = cv2.Rodrigues(rvec)[0]
        tvec = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.2, 1.5)])

        def normalised(omega, t, rot=rot):
            p = obj @ (cv2.Rodrigues(omega)[0] @ rot).T + t
            return (p[:, :2] / p[:, 2:]).ravel()

        x0 = np.zeros(6)
        xy = normalised(x0[:3], tvec).reshape(-1, 2)
        jac = np.empty((8, 6))
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = 1e-6
            hi = normalised(dx[:3], tvec + dx[3:])
            lo = normalised(-dx[:3], tvec - dx[3:])
            jac[:, j] = (hi - lo) / 2e-6
        px_per_n = np.empty(4)
        for i in range(4):
            p0 = lens.project(xy[i : i + 1])[0]
            sx = np.linalg.norm(lens.project(xy[i : i + 1] + [1e-5, 0])[0] - p0) / 1e-5
            sy = np.linalg.norm(lens.project(xy[i : i + 1] + [0, 1e-5])[0] - p0) / 1e-5
            px_per_n[i] = 0.5 * (sx + sy)
        weights = np.repeat((px_per_n / 0.4) ** 2, 2)  # 0.4 px per corner
        reference = np.linalg.inv(jac.T @ (weights[:, None] * jac))
        pose = MarkerPose(rvec, tvec, rot, 0.0, 0.0, 0.0)
        cov = pose_covariance(pose, obj, xy, 0.4, lens)
        assert cov.shape == (6, 6) and np.allclose(cov, cov.T)
        assert np.allclose(cov, reference, rtol=2e-3, atol=1e-4 * np.abs(reference).max())
    # A corner the lens cannot map: no covariance, not a made-up one.
    bad = np.array([[np.nan, 0.0], [0.1, 0.0], [0.1, 0.1], [0.0, 0.1]])
    assert np.isnan(pose_covariance(pose, obj, bad, 0.4, lens)).all()


def test_rotation_log_is_opencvs_rodrigues_at_every_angle_even_near_180_deg():
    """The compiled log map against cv2.Rodrigues: random rotations, near identity and near
    180 deg (where an up-looking camera sees the ceiling target), and exactly 180 deg."""
    from groundstation.frames import rvec_to_matrix
    from groundstation.vision.pose import rotation_log

    rng = np.random.default_rng(11)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            rng.uniform(0.0, math.pi, 100),
            rng.uniform(0.0, 1e-5, 50),
            math.pi - rng.uniform(0.0, 1e-2, 100),
            math.pi - rng.uniform(0.0, 1e-7, 49),
            [math.pi],
        ]
    )
    for axis, angle in zip(axes, angles):
        rot = cv2.Rodrigues(axis * angle)[0]
        got = rotation_log(np.ascontiguousarray(rot))
        # The same rotation, to rounding.
        assert np.allclose(rvec_to_matrix(got), rot, atol=1e-12)
        assert np.linalg.norm(got) <= math.pi + 1e-12
        # Away from both ends OpenCV's vector (within 1e-5 rad of 0 it returns zero, and
        # at 180 deg the sign of the axis is a convention).
        if 1e-4 < angle < math.pi - 1e-4:
            assert np.allclose(got, cv2.Rodrigues(rot)[0].ravel(), atol=1e-9)
    assert np.array_equal(rotation_log(np.eye(3)), np.zeros(3))


def test_marker_error_terms_are_frames_conversion_and_its_jacobian():
    """The compiled error, tilt and error covariance against the reference in ``frames``:
    the error and tilt from ``frames.error_from_camera_pose`` / ``vision_tilt_deg``; the
    covariance from central differences of ``frames.error_from_camera_pose`` in (omega, t)
    (R <- exp(omega) R) applied to the pose's covariance."""
    from groundstation.frames import (
        error_from_camera_pose,
        target_origin_in_camera,
        vision_tilt_deg,
    )
    from groundstation.vision.error_terms import level_from_camera, marker_error_terms
    from groundstation.vision.pose import MarkerPose, pose_covariance

    lens = Lens(load_calibration(FISHEYE))
    h = 0.0125
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    offset = np.array([0.004, -0.006, 0.0])
    gear = np.array([0.01, -0.02, -0.03])
    mount = CameraMount.from_tilt((2.0, -3.0, 90.0), (0.012, 0.004, 0.02))
    rng = np.random.default_rng(5)
    for _ in range(30):
        # A ceiling target seen from below: R_CT about 180 deg, headings all round.
        rot = cv2.Rodrigues(np.array([math.pi, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, 3))[0]
        rot = rot @ cv2.Rodrigues(np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)]))[0]
        tvec = np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.2, 1.5)])
        roll, pitch = rng.uniform(-8, 8, 2)
        p = obj @ rot.T + tvec
        xy = np.ascontiguousarray(p[:, :2] / p[:, 2:])
        r_lc = level_from_camera(mount, roll, pitch)
        # Perception's expected facing, gravity-down in C, is R_LC's third row negated.
        assert np.allclose(-r_lc[2], expected_target_normal_c(mount, roll, pitch), atol=1e-15)
        gear_c = np.ascontiguousarray(mount.rotation_bc.T @ (gear - mount.position_b_m))

        def error(omega, t, rot=rot, roll=roll, pitch=pitch):
            r = cv2.Rodrigues(omega)[0] @ rot
            e = error_from_camera_pose(
                r, target_origin_in_camera(r, t, offset), mount, gear, roll, pitch
            )
            return e.as_array()

        err, tilt, cov = marker_error_terms(
            obj, rot, tvec, xy, 0.3, lens.k, lens.d, lens.r_max, lens.fisheye, offset, r_lc, gear_c
        )
        assert np.allclose(err, error(np.zeros(3), tvec), atol=1e-10)
        assert tilt == pytest.approx(vision_tilt_deg(rot, mount, roll, pitch), abs=1e-9)
        jac = np.empty((4, 6))
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = 1e-6
            diff = error(dx[:3], tvec + dx[3:]) - error(-dx[:3], tvec - dx[3:])
            diff[3] = (diff[3] + 180.0) % 360.0 - 180.0
            jac[:, j] = diff / 2e-6
        cov6 = pose_covariance(
            MarkerPose(np.zeros(3), tvec, rot, 0.0, 0.0, 0.0), obj, xy, 0.3, lens
        )
        reference = jac @ cov6 @ jac.T
        assert np.allclose(cov, cov.T)
        assert np.allclose(cov, reference, rtol=1e-4, atol=1e-6 * np.abs(reference).max())
    # A corner the lens cannot map: no covariance (NaN), the error still converted.
    bad = xy.copy()
    bad[0] = np.nan
    err, _, cov = marker_error_terms(
        obj, rot, tvec, bad, 0.3, lens.k, lens.d, lens.r_max, lens.fisheye, offset, r_lc, gear_c
    )
    assert np.isnan(cov).all() and np.isfinite(err).all()


def test_small_inverse_matches_numpy_and_refuses_a_singular_matrix():
    from groundstation.vision.small_linalg import invert_small

    rng = np.random.default_rng(5)
    for n in (2, 3, 6):
        a = rng.normal(size=(n, n))
        a = a @ a.T + 0.1 * np.eye(n)
        assert np.allclose(invert_small(a), np.linalg.inv(a), rtol=1e-9, atol=1e-12)
    swap = np.array([[0.0, 2.0], [3.0, 0.0]])  # needs the pivot
    assert np.allclose(invert_small(swap), np.linalg.inv(swap))
    assert np.isnan(invert_small(np.ones((3, 3)))).all()


def test_the_in_place_inverse_writes_the_inverse_and_reports_a_singular_matrix():
    """``invert_into`` (the code reader's, allocating nothing) agrees with numpy, including
    symmetric positive definite blocks whose first column is not led by its diagonal."""
    from groundstation.vision.small_linalg import invert_into

    rng = np.random.default_rng(6)
    for n in (1, 4, 7):
        a = rng.normal(size=(n, n))
        a = a @ a.T + 0.05 * np.eye(n)
        out = np.full((n, n), np.nan)
        assert invert_into(a.copy(), out)
        assert np.allclose(out, np.linalg.inv(a), rtol=1e-9, atol=1e-12)
    spd = np.array([[1.0, 2.0], [2.0, 5.0]])  # pivots on the off-diagonal 2
    out = np.empty((2, 2))
    assert invert_into(spd.copy(), out)
    assert np.allclose(out, np.linalg.inv(spd))
    assert not invert_into(np.ones((3, 3)), np.empty((3, 3)))
