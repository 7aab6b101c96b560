"""Perception on a real camera's faults: search policy, clipping, occlusion, uncertainty."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from perception_kit import camera, drone_at, frame, make_perception, target_pose, truth

from groundstation import records
from groundstation.frames import PoseError
from groundstation.vision.perception import Perception
from groundstation.vision.settings import DetectionSettings


def _perception(**detection) -> Perception:
    return make_perception(**detection)


def _render(drone, seed=0, gain=1.0) -> records.Frame:
    image = camera().render(
        drone,
        target_pose(),
        rng=np.random.default_rng(seed),
        noise_sigma=2.0,
        blur_sigma_px=0.6,
        exposure_gain=gain,
    )
    return records.Frame(image, 0.0, 0, source="test", truth=truth(drone))


def _large_corners(drone) -> np.ndarray:
    return camera().marker_corners_px(drone, target_pose())["large"]


def _hide_large(f: records.Frame, drone) -> records.Frame:
    """Paint the large marker over with paper, except the white centre with the small one."""
    img = f.image.copy()
    c = _large_corners(drone)
    centre = c.mean(axis=0)
    mask = np.zeros(img.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(centre + 1.08 * (c - centre)).astype(np.int32)], 1)
    inner = np.round(centre + 0.36 * (c - centre)).astype(np.int32)
    cv2.fillPoly(mask, [inner], 0)
    img[mask.astype(bool)] = 225
    return records.Frame(img, f.capture_time_s, f.index, f.source, f.truth)


def _band_over_side(f: records.Frame, drone, fraction: float, value: int = 200) -> records.Frame:
    """An object over one side of the large marker, ``fraction`` of its side deep."""
    img = f.image.copy()
    c = _large_corners(drone)
    a, b = c[0], c[1]  # the top side
    inward = (c[3] - c[0]) * fraction
    outward = -(c[3] - c[0]) * 0.4
    poly = np.array([a + outward, b + outward, b + inward, a + inward])
    cv2.fillPoly(img, [np.round(poly * 16).astype(np.int32)], value, cv2.LINE_AA, shift=4)
    return records.Frame(img, f.capture_time_s, f.index, f.source, f.truth)


def _sequence(n: int) -> list:
    return [drone_at(0.3 * k, -0.2 * k, 28.0, 15.0 + k) for k in range(n)]


def test_a_missing_expected_marker_is_searched_for_while_the_other_is_tracked():
    drones = _sequence(10)
    frames = [frame(d, index=k, seed=k) for k, d in enumerate(drones)]
    hidden = {3, 4, 5}
    frames = [
        _hide_large(f, d) if k in hidden else f for k, (f, d) in enumerate(zip(frames, drones))
    ]
    perception = _perception()
    found = []
    for f in frames:
        out = perception.process(f)
        found.append("large" in out.by_marker())
        assert "small" in out.by_marker(), perception.last_problems
    st = perception.stats
    # Hidden frames: expected (tracked or placed by the small marker) but missing -> searched.
    assert st.expected_missing >= 3
    assert st.searches >= 1 + 3 and 0.0 < st.search_rate <= 1.0
    assert st.search_budget_ms == perception.settings.search_budget_ms
    assert found == [k not in hidden for k in range(10)]
    # Off: tracking the small marker, the whole frame is searched only at acquisition.
    off = _perception(search_when_missing=False)
    for f in frames:
        off.process(f)
    assert off.stats.searches == 1 and off.stats.expected_missing == 0


def test_the_search_budget_defers_searches_it_cannot_afford():
    drones = _sequence(8)
    frames = [
        _hide_large(frame(d, index=k, seed=k), d) if k >= 2 else frame(d, index=k, seed=k)
        for k, d in enumerate(drones)
    ]
    perception = _perception(search_budget_ms=1.0, search_cost_ms_per_mpx=30.0)
    for f in frames:
        perception.process(f)
    st = perception.stats
    # 1 ms per frame buys a half-resolution pass (2.3 ms modelled) every other frame or so.
    assert st.searches_deferred >= 2
    assert 1 < st.searches < 1 + 6
    assert st.search_passes.get(0, 0) <= 1  # full resolution only at acquisition


def test_overexposed_whites_do_not_shrink_the_marker():
    """Clipped paper moves every edge into the black; the border's inner edges measure by how
    much (range error was ~2.3 % before: 2.3 cm at 100 cm)."""
    perception = _perception()
    for seed, gain in enumerate((1.7, 2.2)):
        drone = drone_at(2.0, -1.0, 100.0, 30.0)
        out = perception.process(_render(drone, seed=seed, gain=gain))
        m = out.by_marker()["large"]
        assert m.quality is not None and m.quality.clipped > 0.5
        assert abs(m.error.z_cm - truth(drone).z_cm) < 0.35, gain
        perception.reset()


def test_a_partly_occluded_large_marker_is_posed_from_its_visible_corners():
    drone = drone_at(1.0, -2.0, 28.0, 40.0)
    f = _band_over_side(frame(drone, seed=3), drone, 0.05)
    perception = _perception()
    out = perception.process(f)
    m = out.by_marker().get("large")
    assert m is not None, perception.last_problems
    assert m.quality is not None and m.quality.refined == "partial"
    err = np.linalg.norm(m.error.as_array()[:3] - truth(drone).as_array()[:3])
    assert err < 0.3, perception.last_problems


def test_measured_covariance_grows_with_range_and_covers_the_error():
    perception = _perception()
    stds = []
    for k, z in enumerate((40.0, 90.0, 160.0)):
        drone = drone_at(1.0, 2.0, z, 20.0)
        perception.reset()
        m = perception.process(frame(drone, seed=k)).by_marker()["large"]
        assert m.covariance is not None and m.covariance.shape == (4, 4)
        assert np.all(np.linalg.eigvalsh(m.covariance) > 0)
        sd = np.sqrt(np.diag(m.covariance))
        err = np.abs(m.error.as_array() - truth(drone).as_array())
        assert np.all(err[:3] < 4.0 * sd[:3] + 0.05), (z, err, sd)
        stds.append(sd[2])
    assert stds[0] < stds[1] < stds[2]


def test_two_markers_that_disagree_beyond_their_uncertainty_drop_the_doubtful_one():
    perception = _perception()
    drone = drone_at(0.0, 0.0, 28.0, 0.0)
    out = perception.process(frame(drone))
    by = out.by_marker()
    large, small = by["large"], by["small"]
    off = dataclasses.replace(
        small,
        error=PoseError(small.error.x_cm + 3.0, small.error.y_cm, small.error.z_cm, 0.0),
    )
    measured = {"large": large, "small": off}
    problems = perception._check_agreement(measured)
    assert list(measured) == ["large"] and "disagrees" in problems[0]
    agree = {"large": large, "small": small}
    assert perception._check_agreement(agree) == [] and len(agree) == 2


def test_a_nested_marker_too_small_for_the_code_check_still_gets_its_own_pose():
    """At ~46 cm the 25 mm marker's cells are ~2.6 px: read by its code, then edge-fitted."""
    perception = make_perception()
    drone = drone_at(1.0, 1.0, 46.0, 10.0)
    out = perception.process(frame(drone, seed=2))
    m = out.by_marker().get("small")
    assert m is not None, perception.last_problems
    err = np.linalg.norm(m.error.as_array()[:3] - truth(drone).as_array()[:3])
    assert err < 1.0
    assert m.covariance is not None
    large = out.by_marker()["large"]
    assert np.trace(m.covariance[:3, :3]) > np.trace(large.covariance[:3, :3])


def test_detection_settings_have_opencvs_smallest_threshold_window():
    assert DetectionSettings().search_window_min_px == 3
    with pytest.raises(ValueError, match="odd"):
        DetectionSettings(search_window_min_px=4)
