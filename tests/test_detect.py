"""Marker detection: only our markers, sub-pixel corners, curved border edges, tracking."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from perception_kit import camera, drone_at, frame, profile, target_pose

from groundstation import records
from groundstation.assembly import build_perception
from groundstation.vision.calibration import load_calibration
from groundstation.vision.code_read import CodeReader
from groundstation.vision.detect import MarkerDetector
from groundstation.vision.edges import EdgeRefiner
from groundstation.vision.lens import Lens
from groundstation.vision.render import SyntheticCamera
from groundstation.vision.settings import DetectionSettings
from groundstation.vision.target import NestedTarget, aruco_dictionary


@pytest.fixture(scope="module")
def target():
    return NestedTarget.from_settings(profile().target)


@pytest.fixture(scope="module")
def detector(target):
    return MarkerDetector(
        target.markers, DetectionSettings(), Lens(load_calibration(profile().calibration_path))
    )


def _sheet(
    markers: list[tuple[str, int, int, tuple[int, int]]], size=(480, 640), bits=None
) -> np.ndarray:
    """A grey frame with white-margined markers (dictionary, id, side px, top-left) pasted in."""
    img = np.full(size, 150, np.uint8)
    for dictionary, marker_id, side, (x, y) in markers:
        m = cv2.aruco.generateImageMarker(aruco_dictionary(dictionary), marker_id, side)
        if bits is not None:
            m = bits(m)
        pad = side // 5
        img[y - pad : y + side + pad, x - pad : x + side + pad] = 235
        img[y : y + side, x : x + side] = np.where(m > 127, 235, 25)
    return cv2.GaussianBlur(img, (0, 0), 0.7)


def test_search_finds_both_markers_with_subpixel_corners(detector, target):
    drone = drone_at(2.0, -1.0, 25.0, 40.0)
    f = frame(drone, supersample=2)
    truth = camera(supersample=2).marker_corners_px(drone, target_pose())
    result = detector.detect(f.image)
    assert result.searched
    assert set(result.detections) == {"large", "small"}
    for name, det in result.detections.items():
        assert det.refined == "edges"
        err = np.abs(det.corners_px - truth[name]).max()
        assert err < 0.15, (name, err)


def test_only_configured_codes_are_accepted(detector):
    """Other ids, the right id in the wrong dictionary, and a look-alike dictionary are ignored."""
    img = _sheet(
        [
            ("DICT_4X4_1000", 996, 90, (40, 40)),  # neighbour id of the large marker
            ("DICT_ARUCO_ORIGINAL", 997, 90, (250, 40)),  # large's id, small's dictionary
            ("DICT_4X4_1000", 5, 90, (460, 40)),  # small's id, large's dictionary
            ("DICT_4X4_50", 5, 90, (40, 250)),  # a look-alike 4x4 dictionary
            ("DICT_ARUCO_ORIGINAL", 6, 90, (250, 250)),  # neighbour id of the small marker
        ]
    )
    # Each of them is a perfectly readable marker to the full dictionaries.
    for name in ("DICT_4X4_1000", "DICT_ARUCO_ORIGINAL"):
        _, ids, _ = cv2.aruco.ArucoDetector(aruco_dictionary(name)).detectMarkers(img)
        assert ids is not None and len(ids) >= 2
    assert detector.detect(img).detections == {}


def test_one_flipped_bit_is_not_our_marker(detector):
    def flip(m: np.ndarray) -> np.ndarray:
        cell = m.shape[0] // 6
        out = m.copy()
        r, c = 2 * cell + cell // 2, 4 * cell + cell // 2  # an inner code cell
        out[2 * cell : 3 * cell, 4 * cell : 5 * cell] = 255 - m[r, c]
        return out

    good = _sheet([("DICT_4X4_1000", 997, 120, (200, 150))])
    assert set(detector.detect(good).detections) == {"large"}
    bad = _sheet([("DICT_4X4_1000", 997, 120, (200, 150))], bits=flip)
    assert detector.detect(bad).detections == {}


def test_two_copies_of_a_marker_are_both_rejected(detector):
    img = _sheet([("DICT_4X4_1000", 997, 100, (60, 100)), ("DICT_4X4_1000", 997, 100, (400, 200))])
    result = detector.detect(img)
    assert "large" not in result.detections
    assert any("copies" in p for p in result.rejected)


def test_stray_small_marker_outside_the_target_is_rejected():
    """The large marker alone is readable (90 cm); a loose copy of the small one is in view."""
    perception = build_perception(profile())
    f = frame(drone_at(0.0, 0.0, 90.0, 10.0))
    img = f.image.copy()
    m = cv2.aruco.generateImageMarker(aruco_dictionary("DICT_ARUCO_ORIGINAL"), 5, 56)
    img[108:188, 408:488] = 230  # ~27 deg off axis: facing about down, so only nesting rejects it
    img[120:176, 420:476] = np.where(m > 127, 230, 20)
    out = perception.process(records.Frame(img, 0.0, 0))
    assert set(out.by_marker()) == {"large"}
    assert any("not part of this target" in p for p in perception.last_problems)


@pytest.mark.parametrize("lens", ["fpv_wide_640x480.yaml", "fpv_wide_640x480_rational.yaml"])
def test_strongly_curved_marker_near_the_border_is_detected(lens):
    """The large marker close to the image edge, where the lens bends its sides by pixels."""
    from perception_kit import CAL_DIR

    path = CAL_DIR / lens
    cam = camera(path, 2)
    perception = build_perception(profile(), load_calibration(path))
    drone = drone_at(-16.0, 20.0, 25.0, 0.0)  # target far to the side of the up-looking camera
    views = cam.marker_views(drone, target_pose(), margin_px=3.0)
    large = views["large"]
    assert large.fully_inside
    corners = large.corners_px
    assert (
        corners[:, 0].max() > 620
        or corners[:, 0].min() < 20
        or corners[:, 1].min() < 20
        or corners[:, 1].max() > 460
    ), corners
    # The true side between two corners bows away from the straight chord by pixels.
    r_ct, t_ct = cam.target_in_camera(drone, target_pose())
    m = cam.target.large
    mids = (m.object_points_m + np.roll(m.object_points_m, -1, axis=0)) / 2
    mid_px = cam.calibration.project_points(mids @ r_ct.T + t_ct)
    chord = (corners + np.roll(corners, -1, axis=0)) / 2
    assert np.linalg.norm(mid_px - chord, axis=1).max() > 2.0
    out = perception.process(frame(drone, calibration_path=path, supersample=2))
    det = out.by_marker()
    assert "large" in det, perception.last_problems
    assert np.abs(det["large"].corners_px - corners).max() < 0.3


def test_tracking_keeps_up_with_a_moving_drone_without_searching():
    perception = build_perception(profile())
    frames = [
        frame(drone_at(0.4 * k, -0.3 * k, 45.0 - 0.5 * k, 10.0 + 2.0 * k), index=k, seed=k)
        for k in range(12)
    ]
    for f in frames:
        out = perception.process(f)
        assert abs(out.by_marker()["large"].error.x_cm - f.truth.x_cm) < 0.3
    assert perception.stats.searches == 1
    assert perception.stats.via.get("track", 0) >= 10


def test_target_is_found_again_after_it_was_lost():
    perception = build_perception(profile())
    f = frame(drone_at(0.0, 0.0, 50.0, 0.0))
    assert perception.process(f).measurements
    blank = records.Frame(np.full_like(f.image, 170), 0.1, 1)
    assert perception.process(blank).measurements == ()
    assert perception.process(f).measurements


def test_nested_marker_is_tracked_from_the_large_one():
    """Once the large marker is found, the small one is read where the large one puts it."""
    perception = build_perception(profile())
    for k in range(4):
        out = perception.process(
            frame(drone_at(1.0, 1.0, 22.0 + 0.5 * k, 5.0 * k), index=k, seed=k)
        )
        assert set(out.by_marker()) == {"large", "small"}
    assert perception.stats.via.get("window", 0) == 0
    assert perception.stats.via.get("nested", 0) + perception.stats.via.get("track", 0) >= 6


def test_a_small_marker_the_search_found_off_is_refitted_from_the_large_ones_prediction(
    detector, monkeypatch
):
    """A whole-frame search (at half resolution) can return the small marker's corners a
    few pixels off: too far for its edge fit, so it was kept at cornerSubPix's corners, a
    cell off on cells of 3.6 px. The large marker's edge-fitted prediction is the start."""
    drone = drone_at(1.0, -2.0, 30.0, 40.0)
    truth = camera().marker_corners_px(drone, target_pose())
    gray = frame(drone, seed=2).image
    off = truth["small"] + np.array([[3.4, -3.1], [3.6, 3.3], [-3.2, 3.5], [-3.5, -3.0]])

    def search(gray, level=0):
        return {"large": truth["large"] + 0.3, "small": off}, []

    monkeypatch.setattr(detector, "search", search)
    detector.reset()
    found = detector.detect(gray).detections
    assert found["large"].refined == "edges"
    small = found["small"]
    assert (small.via, small.refined) == ("nested", "edges")
    assert np.abs(small.corners_px - truth["small"]).max() < 0.1


def test_detector_corners_beyond_the_edge_fits_reach_get_a_second_start_from_cornersubpix(
    detector, monkeypatch
):
    """The large marker at 120 cm, whites clipped (x2.2): detector corners 4 px inside are
    beyond its edge fit's reach. cornerSubPix's corners are a second start, held to the code
    check; before, the frame kept cornerSubPix's corners, biased by the clipping."""
    drone = drone_at(4.0, -3.0, 120.0, 40.0)
    truth = camera().marker_corners_px(drone, target_pose())
    gray = camera().render(
        drone, target_pose(), rng=np.random.default_rng(1), noise_sigma=2.0, exposure_gain=2.2
    )
    centre = truth["large"].mean(axis=0)
    outward = (truth["large"] - centre) / np.linalg.norm(truth["large"] - centre, axis=1)[:, None]
    start = truth["large"] - 4.0 * outward

    def search(gray, level=0):
        return {"large": start}, []

    monkeypatch.setattr(detector, "search", search)
    detector.reset()
    assert (
        detector._edges.refine(gray, start, 6, cells_white=detector.markers[0].cells_white) is None
    )
    large = detector.detect(gray).detections["large"]
    assert large.refined == "edges"
    assert np.abs(large.corners_px - truth["large"]).max() < 0.1


def test_edges_are_unbiased_where_corner_refinement_is_pulled_inward(target):
    """At 1.2 m the corner detector's blur bias is a range error; the edge fit has none."""
    drone = drone_at(0.0, 0.0, 120.0, 30.0)
    truth = camera(supersample=2).marker_corners_px(drone, target_pose())["large"]
    centre = truth.mean(axis=0)
    inward = (centre - truth) / np.linalg.norm(centre - truth, axis=1, keepdims=True)
    lens = Lens(load_calibration(profile().calibration_path))
    biases = {}
    for method in ("edges", "subpix"):
        det = MarkerDetector(target.markers, DetectionSettings(corner_refinement=method), lens)
        shifts = []
        for seed in range(4):
            found = det.detect(frame(drone, supersample=2, seed=seed, blur_sigma_px=0.8).image)
            shifts.append(np.sum((found.detections["large"].corners_px - truth) * inward, axis=1))
        biases[method] = float(np.mean(shifts))
    assert abs(biases["edges"]) < 0.05
    assert biases["subpix"] > 0.1


def test_one_pass_is_enough_when_the_edges_sit_well_inside_its_window(target):
    """A start within the window's margin (the ramp inside it with 2.5 blur sigmas to spare)
    gives the same sub-0.05 px corners in one pass as re-centring would; a start too far off
    for that is re-centred, and is as accurate."""
    drone = drone_at(0.0, 0.0, 60.0, 30.0)
    truth = camera(supersample=4).marker_corners_px(drone, target_pose())["large"]
    gray = frame(drone, supersample=4, seed=3, blur_sigma_px=0.6).image
    refiner = EdgeRefiner(Lens(load_calibration(profile().calibration_path)))
    cells = target.large.cells_white
    one = refiner.refine(gray, truth + np.array([0.3, -0.2]), cells.shape[0], cells_white=cells)
    far = refiner.refine(gray, truth + np.array([2.0, 1.5]), cells.shape[0], cells_white=cells)
    assert one is not None and far is not None
    assert one.passes == 1
    assert far.passes >= 2
    for fit in (one, far):
        assert np.abs(fit.corners_px - truth).max() < 0.05
    assert np.abs(one.corners_px - far.corners_px).max() < 0.03


def test_track_is_refine_then_the_code_check_and_refuses_another_code(target):
    """``EdgeRefiner.track`` (the tracking path's one compiled call) gives exactly what
    ``refine`` and ``code_matches`` give, and nothing where the cells read as another code."""
    drone = drone_at(1.0, -2.0, 60.0, 30.0)
    truth = camera().marker_corners_px(drone, target_pose())["large"]
    gray = frame(drone, seed=5, blur_sigma_px=0.6).image
    refiner = EdgeRefiner(Lens(load_calibration(profile().calibration_path)))
    cells = target.large.cells_white
    start = truth + np.array([0.4, -0.3])
    tracked = refiner.track(gray, start, cells)
    refined = refiner.refine(gray, start, cells.shape[0], cells_white=cells)
    assert tracked is not None and refined is not None
    assert refiner.code_matches(gray, refined, cells)
    assert np.array_equal(tracked.corners_px, refined.corners_px)
    assert np.array_equal(tracked.corners_n, refined.corners_n)
    assert tracked[2:] == refined[2:]
    flipped = cells.copy()
    flipped[2, 3] = not flipped[2, 3]
    assert refiner.track(gray, start, flipped) is None
    # A start the lens cannot map (off the image's valid field): nothing, not an exception.
    assert refiner.track(gray, np.full((4, 2), 1e6), cells) is None


def test_small_cells_stop_re_centring_once_the_corners_move_less_than_a_tenth_of_a_cell(
    target,
):
    """The small marker at 45-55 cm (2.1-2.6 px cells, the blurred-border model) on noisy,
    blurred frames, from starts 0.3 px off: about two passes (re-centring until the corners
    stop moving took 3.7 on these frames), and corners as good."""
    refiner = EdgeRefiner(Lens(load_calibration(profile().calibration_path)))
    cells = target.small.cells_white
    passes, errors = [], []
    for dist in (45.0, 55.0):
        drone = drone_at(0.0, 0.0, dist, 30.0)
        truth = camera(supersample=4).marker_corners_px(drone, target_pose())["small"]
        for seed in range(8):
            gray = frame(drone, supersample=4, seed=seed, blur_sigma_px=1.0, noise_sigma=6.0).image
            start = truth + np.random.default_rng(seed).normal(0.0, 0.3, (4, 2))
            fit = refiner.refine(gray, start, cells.shape[0], cells_white=cells)
            assert fit is not None
            passes.append(fit.passes)
            errors.append(np.abs(fit.corners_px - truth).max())
    assert np.mean(passes) <= 2.5
    assert np.mean(errors) < 0.3


def test_two_pixel_cells_are_fitted_to_a_tenth_of_a_pixel(target):
    """The small marker at 60 cm (1.95 px cells, 13.6 px sides) with a 1 px blur, headings all
    round, started at the true corners: the worst corner within ~0.1 px. (Profiles kept 2 px
    clear of the corners leave half a side and the lines' angles err by ~1 deg: 0.27 px.)"""
    refiner = EdgeRefiner(Lens(load_calibration(profile().calibration_path)))
    cells = target.small.cells_white
    worst = []
    for k, psi in enumerate((0.0, 17.0, 33.0, 71.0, 122.0, 200.0)):
        drone = drone_at(1.0 * k, -1.0, 60.0, psi)
        truth = camera(supersample=4).marker_corners_px(drone, target_pose())["small"]
        gray = frame(drone, supersample=4, seed=k, blur_sigma_px=1.0, noise_sigma=2.0).image
        fit = refiner.refine(gray, truth, cells.shape[0], cells_white=cells)
        assert fit is not None and fit.inliers >= 0.9  # no profile lost but by design
        worst.append(np.abs(fit.corners_px - truth).max())
    assert np.mean(worst) < 0.13
    assert max(worst) < 0.25


def _flipped_small_target(row: int, col: int) -> NestedTarget:
    """The profile's target with one code cell of the small marker printed the other way."""
    real = NestedTarget.from_settings(profile().target)
    cells = real.small.cells_white.copy()
    cells[row, col] = not cells[row, col]
    return NestedTarget(
        [real.large, dataclasses.replace(real.small, cells_white=cells)], real.quiet_zone_m
    )


def _frames_at(cam, drone, n):
    return [
        records.Frame(
            cam.render(
                drone,
                target_pose(),
                rng=np.random.default_rng(k),
                noise_sigma=2.0,
                blur_sigma_px=0.6,
            ),
            k / 30.0,
            k,
        )
        for k in range(n)
    ]


def test_small_marker_too_small_for_a_pose_is_identified_by_its_code():
    """At 70 cm the small marker's cells are ~1.7 px: it is identified where the large marker
    puts it (read through the blur), at its true corners, and gives no measurement."""
    drone = drone_at(2.0, -1.0, 70.0, 25.0)
    truth = camera().marker_corners_px(drone, target_pose())["small"]
    assert 1.4 < np.linalg.norm(truth[1] - truth[0]) / 7 < 2.0
    for gate in (DetectionSettings(), DetectionSettings(min_pose_cell_px=0.0)):
        perception = build_perception(profile().model_copy(update={"detection": gate}))
        read = 0
        for f in _frames_at(camera(), drone, 6):
            out = perception.process(f)
            assert set(out.by_marker()) == {"large"}  # never a pose from predicted corners
            dets = {d.marker: d for d in perception.last_detections}
            if "small" in dets:
                assert dets["small"].via == "read" and dets["small"].refined == "predicted"
                assert np.abs(dets["small"].corners_px - truth).max() < 0.5
                assert any("small: identified by its code" in p for p in perception.last_problems)
                read += 1
        assert read >= 5
        assert perception.stats.detected.get("small", 0) == read


def test_a_small_marker_under_the_tracking_size_is_read_and_fitted_once_a_frame(monkeypatch):
    """At 60 cm the small marker's cells are ~1.9 px: too small for the per-cell code check
    after a track, above the pose gate. Each frame it is read where the large marker puts it and
    edge-fitted there once (two edge fits a frame in all), gets a pose, and tracking the large
    marker never triggers a whole-frame search for it."""
    drone = drone_at(2.0, -1.0, 60.0, 25.0)
    truth = camera().marker_corners_px(drone, target_pose())["small"]
    assert 1.7 < np.linalg.norm(truth[1] - truth[0]) / 7 < 2.2
    perception = build_perception(profile())
    fits = []

    def counting(method):
        def counted(self, *args, **kwargs):
            fits.append(method.__name__)
            return method(self, *args, **kwargs)

        return counted

    # An edge fit is a refine (from detector corners or a prediction) or a track (refine
    # and code check in one call).
    monkeypatch.setattr(EdgeRefiner, "refine", counting(EdgeRefiner.refine))
    monkeypatch.setattr(EdgeRefiner, "track", counting(EdgeRefiner.track))
    frames = _frames_at(camera(), drone, 8)
    perception.process(frames[0])  # acquisition: one search
    for f in frames[1:]:
        fits.clear()
        out = perception.process(f)
        dets = {d.marker: d for d in perception.last_detections}
        assert (dets["large"].via, dets["small"].via) == ("track", "read")
        assert dets["small"].refined == "edges"
        assert np.abs(dets["small"].corners_px - truth).max() < 0.6
        assert set(out.by_marker()) == {"large", "small"}
        assert sorted(fits) == ["refine", "track"]
    assert perception.stats.searches == 1


@pytest.mark.parametrize("cell", [(1, 1), (3, 2), (5, 4)])
def test_a_look_alike_with_one_flipped_bit_is_not_read_as_our_small_marker(cell):
    """The same blurred 1.7 px cells with one code bit printed the other way are rejected."""
    look_alike = _flipped_small_target(*cell)
    p = profile()
    cam = SyntheticCamera(camera().calibration, look_alike, p.camera.mount.camera_mount())
    perception = build_perception(p)
    drone = drone_at(2.0, -1.0, 70.0, 25.0)
    for f in _frames_at(cam, drone, 6):
        perception.process(f)
        assert {d.marker for d in perception.last_detections} == {"large"}


def test_code_reader_solves_blurred_cells_a_threshold_misreads():
    """A 1.5 px-per-cell marker blurred by ~1 px: thresholding the cell centres gets some cells
    wrong, the deblurred read gets every cell right and says so."""
    target = NestedTarget.from_settings(profile().target)
    small = target.small
    reader = CodeReader(small.cells_white)
    n = small.cells
    scale = 8  # supersampled drawing, then area-averaged to pixels
    cell_px = 1.5
    margin = 3.5  # (n + 2 margin) cells of 1.5 px: a whole number of pixels
    size = round((n + 2 * margin) * cell_px * scale)
    big = np.full((size, size), 230.0)
    off = margin * cell_px * scale
    step = cell_px * scale
    for r in range(n):
        for c in range(n):
            if not small.cells_white[r, c]:
                big[
                    round(off + r * step) : round(off + (r + 1) * step),
                    round(off + c * step) : round(off + (c + 1) * step),
                ] = 20.0
    img = cv2.resize(big, (size // scale, size // scale), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), 0.9)
    img = np.clip(img + np.random.default_rng(0).normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    o = margin * cell_px - 0.5  # pixel-centre coordinates of the marker's top-left corner
    side = n * cell_px
    corners = np.array([[o, o], [o + side, o], [o + side, o + side], [o, o + side]])
    centres = o + (np.arange(n) + 0.5) * cell_px
    sampled = cv2.remap(
        img.astype(np.float32),
        *np.meshgrid(centres.astype(np.float32), centres.astype(np.float32)),
        cv2.INTER_LINEAR,
    )
    assert not np.array_equal(sampled > 125, small.cells_white)  # a plain threshold fails here
    read = reader.read(img, corners)
    assert read is not None and abs(read.dark - 20) < 15 and abs(read.light - 230) < 15
    assert np.array_equal(read.whiteness > 0.5, small.cells_white[1:-1, 1:-1])
    assert reader.matches(read) and reader.matches_at(img, corners)[0]
    # Shifted by a whole cell, the same pixels are not our code.
    assert not reader.matches_at(img, corners + cell_px)[0]


def test_the_edge_models_normal_cdf_is_erf_to_a_millionth_of_a_grey_level():
    """The blurred-border model's tabulated CDF against math.erf, off the nodes and on them:
    at a contrast of 255 grey levels a 1e-7 error is 3e-5 of a level. The density (the slope
    of the same cubic) only steers the Gauss-Newton step, so 2e-6 is plenty; the fit's
    minimum is where the CDF puts it."""
    from groundstation.vision.edges import _phi_pdf

    for u in np.linspace(-9.0, 9.0, 36001):
        phi, pdf = _phi_pdf(float(u))
        assert abs(phi - 0.5 * (1.0 + math.erf(u / math.sqrt(2.0)))) < 1e-7
        assert abs(pdf - math.exp(-0.5 * u * u) / math.sqrt(2.0 * math.pi)) < 2e-6
