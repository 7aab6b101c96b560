"""The synthetic camera agrees with the lens model, applies distortion, noise, blur and exposure."""

import math

import cv2
import numpy as np
import pytest

from groundstation.frames import CameraMount, Pose, ceiling_target_pose
from groundstation.profile import PROFILES_DIR
from groundstation.vision.calibration import load_calibration
from groundstation.vision.render import SyntheticCamera, motion_blur_kernel
from groundstation.vision.target import NestedTarget, make_marker

CAL_DIR = PROFILES_DIR / "calibration"
LENSES = ["fpv_wide_640x480.yaml", "fpv_wide_640x480_rational.yaml"]
CEILING = ceiling_target_pose(0.0, 0.0, 1.0, 30.0)
#: x_T along x_W: with the default mount the marker's edges run along the image axes.
ALIGNED = ceiling_target_pose(0.0, 0.0, 1.0, 0.0)
POSES = [
    (0.0, 0.0, 0.55, 0.0, 0.0, 0.0),
    (0.1, 0.05, 0.6, 5.0, -3.0, 40.0),
    (0.3, -0.2, 0.4, 10.0, 5.0, 120.0),
    (-0.25, 0.3, 0.3, -8.0, 4.0, -60.0),
]


@pytest.fixture(scope="module", params=LENSES)
def camera(request):
    cal = load_calibration(CAL_DIR / request.param)
    return SyntheticCamera(
        cal, NestedTarget.default(), CameraMount.from_tilt((0, 0, 0), (0, 0, 0.02))
    )


def _detector(dictionary):
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 3
    params.cornerRefinementMinAccuracy = 0.001
    params.cornerRefinementMaxIterations = 100
    return cv2.aruco.ArucoDetector(dictionary, params)


def _edge_positions_px(camera, img, r, t, a_t, b_t, fractions):
    """Where the image's ink-to-paper edge is along the outward normal at points of edge a->b.

    Integrates the normalised profile across the edge (exact for any symmetric blur), and
    returns the signed offset (px) of the measured edge from the lens model's projection.
    """
    cal = camera.calibration
    tangent = (b_t - a_t) / np.linalg.norm(b_t - a_t)
    outward = np.array([-tangent[1], tangent[0], 0.0])  # left of TL->TR is +y_T: outside
    out = []
    for s in fractions:
        q = a_t + s * (b_t - a_t)
        pc = cal.project_points(np.array([q, q + 1e-4 * outward]) @ r.T + t)
        e = pc[0]
        d = (pc[1] - pc[0]) / np.linalg.norm(pc[1] - pc[0])
        ts = np.arange(-3.0, 3.0001, 0.02)
        pts = (e[None] + ts[:, None] * d[None]).astype(np.float32)
        prof = cv2.remap(
            img, pts[:, None, 0].copy(), pts[:, None, 1].copy(), cv2.INTER_LINEAR
        ).ravel()
        f = (prof - camera.black_level) / (camera.white_level - camera.black_level)
        out.append(3.0 - np.trapezoid(f, ts))
    return np.array(out)


@pytest.mark.parametrize("pose", POSES)
def test_rendered_marker_corners_are_where_the_lens_model_projects_them(camera, pose):
    drone = Pose.from_xyz_rpy(*pose)
    img = camera.render(drone, CEILING, noise_sigma=0.0)
    truth = camera.marker_corners_px(drone, CEILING)
    r, t = camera.target_in_camera(drone, CEILING)
    large = camera.target.large
    np.testing.assert_allclose(
        truth["large"], camera.calibration.project_points(large.object_points_m @ r.T + t)
    )
    corners, ids, _ = _detector(large.aruco_dictionary()).detectMarkers(img)
    assert ids is not None and large.id in ids.ravel()
    found = corners[list(ids.ravel()).index(large.id)].reshape(4, 2)
    err = found - truth["large"]
    assert np.abs(err).max() < 0.6
    assert np.abs(err.mean(axis=0)).max() < 0.15


def test_edges_are_unbiased_against_the_lens_model(camera):
    edge_means, points = [], []
    for pose in POSES:
        for target in (CEILING, ALIGNED):  # oblique and pixel-aligned edges
            drone = Pose.from_xyz_rpy(*pose)
            r, t = camera.target_in_camera(drone, target)
            img = camera.render_ideal(r, t)
            pts = camera.target.large.object_points_m
            for i in range(4):
                e = _edge_positions_px(
                    camera, img, r, t, pts[i], pts[(i + 1) % 4], np.linspace(0.15, 0.85, 12)
                )
                edge_means.append(e.mean())
                points.append(e)
    points = np.concatenate(points)
    assert np.abs(edge_means).max() < 0.05  # no edge is shifted: corners are unbiased
    assert np.sqrt(np.mean(points**2)) < 0.05
    assert np.abs(points).max() < 0.15


def test_distortion_bends_a_straight_edge_near_the_border(camera):
    # A 40 cm board ahead of the drone: its far edge runs along the top of the image.
    board = NestedTarget([make_marker("board", "DICT_4X4_50", 1, 0.40)], quiet_zone_m=0.05)
    camera = SyntheticCamera(camera.calibration, board, camera.mount)
    drone = Pose.from_xyz_rpy(-0.2, 0.0, 0.5, 0.0, 0.0, 0.0)
    assert camera.marker_views(drone, ALIGNED)["board"].fully_inside
    r, t = camera.target_in_camera(drone, ALIGNED)
    pts = board.large.object_points_m
    tops = camera.calibration.project_points(pts @ r.T + t)[:, 1]
    a, b = sorted(np.argsort(tops)[:2])  # the marker edge closest to the image top
    if (a, b) == (0, 3):
        a, b = 3, 0
    s = np.linspace(0.0, 1.0, 21)
    curve = camera.calibration.project_points((pts[a] + s[:, None] * (pts[b] - pts[a])) @ r.T + t)
    assert curve[:, 1].min() < 20  # near the border
    chord = curve[0] + s[:, None] * (curve[-1] - curve[0])
    normal = np.array([-(curve[-1] - curve[0])[1], (curve[-1] - curve[0])[0]])
    sagitta = np.abs((curve - chord) @ normal / np.linalg.norm(normal)).max()
    assert sagitta > 5.0  # the lens bends this straight edge by several pixels
    img = camera.render_ideal(r, t)
    offsets = _edge_positions_px(camera, img, r, t, pts[a], pts[b], np.linspace(0.1, 0.9, 9))
    assert np.abs(offsets).max() < 0.15  # and the rendered edge follows the bent curve


def test_frames_are_deterministic_for_a_seeded_generator(camera):
    drone = Pose.from_xyz_rpy(*POSES[1])
    a = camera.render(drone, CEILING, rng=np.random.default_rng(7))
    b = camera.render(drone, CEILING, rng=np.random.default_rng(7))
    c = camera.render(drone, CEILING, rng=np.random.default_rng(8))
    assert a.shape == (480, 640) and a.dtype == np.uint8
    camera.calibration.check_frame(a)
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    # The camera's own generator is seeded too: two cameras give the same sequence.
    twin = SyntheticCamera(camera.calibration, camera.target, camera.mount, seed=3)
    other = SyntheticCamera(camera.calibration, camera.target, camera.mount, seed=3)
    np.testing.assert_array_equal(twin.render(drone, CEILING), other.render(drone, CEILING))


def test_marker_outside_the_field_of_view_is_reported(camera):
    # Far to the side and low: the target is beyond the 110 deg field of view.
    drone = Pose.from_xyz_rpy(2.0, 0.0, 0.8, 0.0, 0.0, 0.0)
    views = camera.marker_views(drone, CEILING)
    assert not views["large"].fully_inside and not views["small"].fully_inside
    img = camera.render(drone, CEILING, noise_sigma=0.0)
    assert img.min() == img.max() == round(camera.ceiling_level)
    # Partly in view: the large marker is cut by the top border, the small one is whole.
    drone = Pose.from_xyz_rpy(-0.2, 0.0, 0.7, 0.0, 0.0, 0.0)
    views = camera.marker_views(drone, ALIGNED)
    corners = views["large"].corners_px
    assert not views["large"].fully_inside and views["small"].fully_inside
    assert np.any(np.isnan(corners)) or np.any(corners[:, 1] < -0.5)
    # Above the ceiling the camera sees the back of the sheet: nothing is facing it.
    drone = Pose.from_xyz_rpy(0.0, 0.0, 1.5, 0.0, 0.0, 0.0)
    views = camera.marker_views(drone, CEILING)
    assert not views["large"].facing and not views["large"].fully_inside
    assert camera.render(drone, CEILING, noise_sigma=0.0).std() == 0.0


def test_noise_exposure_blur_and_background(camera):
    drone = Pose.from_xyz_rpy(*POSES[0])
    CEILING = ALIGNED
    r, t = camera.target_in_camera(drone, CEILING)
    ideal = camera.render_ideal(r, t)
    flat = np.abs(cv2.Laplacian(ideal, cv2.CV_32F)) < 1e-3
    flat = cv2.erode(flat.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    noisy = camera.render(drone, CEILING, noise_sigma=4.0, rng=np.random.default_rng(0)).astype(
        float
    )
    resid = (noisy - ideal)[flat & (ideal > 30) & (ideal < 220)]
    assert resid.std() == pytest.approx(4.0, rel=0.1)
    assert abs(resid.mean()) < 0.2
    dark = camera.render(drone, CEILING, noise_sigma=0.0, exposure_gain=0.5).astype(float)
    np.testing.assert_allclose(dark[flat], 0.5 * ideal[flat], atol=0.51)
    bright = camera.render(drone, CEILING, noise_sigma=0.0, exposure_gain=2.0)
    assert bright[flat & (ideal > 200)].min() == 255  # saturates like a real sensor
    sharp = camera.render(drone, CEILING, noise_sigma=0.0).astype(float)
    soft = camera.render(drone, CEILING, noise_sigma=0.0, blur_sigma_px=1.5).astype(float)
    assert np.abs(np.diff(soft, axis=1)).max() < 0.6 * np.abs(np.diff(sharp, axis=1)).max()
    # Motion blur along x smears vertical edges (x gradients) but not horizontal ones.
    moving = camera.render(drone, CEILING, noise_sigma=0.0, motion_blur_px=(8.0, 0.0)).astype(float)
    gx = lambda im: (np.diff(im, axis=1) ** 2).sum()
    gy = lambda im: (np.diff(im, axis=0) ** 2).sum()
    assert gx(moving) < 0.4 * gx(sharp) and gy(moving) > 0.7 * gy(sharp)
    ramp = np.tile(np.linspace(0, 250, 640, dtype=np.float32), (480, 1))
    far = Pose.from_xyz_rpy(2.0, 0.0, 0.8, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(
        camera.render(far, CEILING, noise_sigma=0.0, background=ramp),
        np.rint(ramp).astype(np.uint8),
    )
    with_bg = camera.render(drone, CEILING, noise_sigma=0.0, background=ramp)
    outside = ~cv2.dilate(
        (np.abs(ideal - camera.ceiling_level) > 1e-3).astype(np.uint8), np.ones((3, 3))
    ).astype(bool)
    np.testing.assert_array_equal(with_bg[outside], np.rint(ramp[outside]).astype(np.uint8))


def test_motion_blur_kernel_is_a_centred_normalised_line():
    k = motion_blur_kernel(6.0, -3.0)
    assert k.sum() == pytest.approx(1.0)
    ys, xs = np.mgrid[: k.shape[0], : k.shape[1]]
    c = (k.shape[0] - 1) / 2
    assert (k * xs).sum() == pytest.approx(c, abs=1e-6) and (k * ys).sum() == pytest.approx(
        c, abs=1e-6
    )
    spread_x = math.sqrt((k * (xs - c) ** 2).sum())
    assert spread_x == pytest.approx(6.0 / math.sqrt(12), rel=0.15)


def test_supersampling_agrees_with_single_rays():
    cal = load_calibration(CAL_DIR / LENSES[0])
    one = SyntheticCamera(cal, NestedTarget.default())
    four = SyntheticCamera(cal, NestedTarget.default(), supersample=2)
    drone = Pose.from_xyz_rpy(*POSES[1])
    r, t = one.target_in_camera(drone, CEILING)
    a, b = one.render_ideal(r, t), four.render_ideal(r, t)
    assert a.shape == b.shape == (480, 640)
    assert np.abs(a - b).mean() < 1.0


def _row_sum_edge_offsets(camera, img, r, t, a_t, b_t, half_window_px):
    """Signed offsets (px, + = outward) of a pixel-aligned edge a->b from the lens model.

    Each image row (column) crossing the edge is summed across it: for samples of a blurred
    step the normalised sum is the edge's distance from the window's end, exactly up to the
    sampling's own phase error, which is what this measures (no interpolation involved).
    """
    cal = camera.calibration
    s = np.linspace(0.15, 0.85, 200)
    q = a_t[None] + s[:, None] * (b_t - a_t)[None]
    tangent = (b_t - a_t) / np.linalg.norm(b_t - a_t)
    outward = np.array([-tangent[1], tangent[0], 0.0])
    px = cal.project_points(q @ r.T + t)
    out_px = cal.project_points((q + 1e-4 * outward) @ r.T + t)
    axis = 1 if np.ptp(px[:, 1]) > np.ptp(px[:, 0]) else 0  # 1: edge runs down the image
    across = 1 - axis
    sign = float(np.sign(np.mean(out_px[:, across] - px[:, across])))
    order = np.argsort(px[:, axis])
    contrast = camera.white_level - camera.black_level
    offsets = []
    for line in range(int(np.ceil(px[:, axis].min())), int(np.floor(px[:, axis].max())) + 1):
        edge = float(np.interp(line, px[order, axis], px[order, across]))
        lo, hi = int(np.floor(edge - half_window_px)), int(np.ceil(edge + half_window_px))
        prof = img[line, lo : hi + 1] if axis == 1 else img[lo : hi + 1, line]
        f = (prof.astype(np.float64) - camera.black_level) / contrast
        if sign < 0:
            f = f[::-1]
        assert abs(f[0]) < 0.02 and abs(f[-1] - 1.0) < 0.02  # window spans ink to paper
        from_ink_end = len(f) - f.sum() - 0.5
        offsets.append(((lo + from_ink_end if sign > 0 else hi - from_ink_end) - edge) * sign)
    return np.array(offsets)


def test_pixel_aligned_edges_sit_where_the_lens_puts_them_at_any_phase(camera):
    """The worst case for a point-sampled texture: edges along the pixel grid, stepped through
    sub-pixel phases. Every edge's mean offset stays within 0.025 px at the default setting
    (one texel per pixel, the renderer before texels_per_px, was off by up to ~0.04 px)."""
    worst = 0.0
    for range_m in (0.3, 0.65):
        for step in range(6):  # lateral steps of ~1/6 px at the image centre
            shift_m = step / 6.0 * range_m / camera.calibration.fx
            drone = Pose.from_xyz_rpy(shift_m, 0.7 * shift_m, 1.0 - 0.02 - range_m, 0.0, 0.0, 0.0)
            r, t = camera.target_in_camera(drone, ALIGNED)
            img = camera.render_ideal(r, t)
            pts = camera.target.large.object_points_m
            for i in range(4):
                e = _row_sum_edge_offsets(camera, img, r, t, pts[i], pts[(i + 1) % 4], 3.5)
                assert len(e) > 10
                worst = max(worst, abs(float(e.mean())))
    assert worst < 0.025
