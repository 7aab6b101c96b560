"""The estimation stage: FrameDetections in, EstimateRecord out."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation import records
from groundstation.estimation.estimator import Estimator
from groundstation.estimation.settings import EstimationSettings
from groundstation.frames import PoseError
from groundstation.records import TrackStatus

DT_S = 1.0 / 30.0


def measurement(
    marker: str, error: PoseError, t_s: float, std: tuple[float, ...] | None = None
) -> records.MarkerMeasurement:
    return records.MarkerMeasurement(
        marker=marker,
        dictionary="DICT_4X4_1000" if marker == "large" else "DICT_ARUCO_ORIGINAL",
        id=997 if marker == "large" else 5,
        corners_px=np.zeros((4, 2)),
        rvec=np.zeros(3),
        tvec_m=np.zeros(3),
        reprojection_error_px=0.1,
        error=error,
        vision_tilt_deg=0.0,
        capture_time_s=t_s,
        covariance=None if std is None else np.diag(np.square(std)),
    )


def truth_at(t_s: float) -> PoseError:
    return PoseError(8.0 - 4.0 * t_s, 3.0, 60.0 - 12.0 * t_s, 10.0)


def frame(k: int, large: bool, small: bool, small_bias_cm: float = 1.0) -> records.FrameDetections:
    t = k * DT_S
    e = truth_at(t)
    ms = []
    if large:
        ms.append(measurement("large", e, t))
    if small:
        ms.append(
            measurement("small", PoseError(e.x_cm + small_bias_cm, e.y_cm, e.z_cm, e.psi_deg), t)
        )
    return records.FrameDetections(frame_index=k, capture_time_s=t, measurements=tuple(ms), truth=e)


def test_update_produces_a_full_record():
    est = Estimator(EstimationSettings(merge_rule="paper"))
    rec = None
    for k in range(30):
        rec = est.update(frame(k, True, True))
    assert rec.stage == 2
    assert set(rec.tracks) == {"large", "small"}
    assert rec.tracks["large"].status is TrackStatus.MEASURED
    assert rec.tracks["small"].raw.x_cm == pytest.approx(truth_at(29 * DT_S).x_cm + 1.0)
    assert rec.capture_time_s == pytest.approx(29 * DT_S)
    assert rec.frame_index == 29
    assert rec.truth == truth_at(29 * DT_S)
    w = EstimationSettings().weights.x
    expected_x = w * rec.tracks["large"].filtered.x_cm + (1 - w) * rec.tracks["small"].filtered.x_cm
    assert rec.merged.x_cm == pytest.approx(expected_x)


def test_a_doubtful_marker_counts_less_in_the_filter_and_the_merge():
    """With measured covariances the small marker, ten times less certain on x, has the
    larger filter variance there, so the merged x follows the large marker, unlike the
    paper's fixed weight (0.275 for the large marker on x)."""
    est = Estimator(EstimationSettings())
    rec = None
    for k in range(40):
        t = k * DT_S
        e = truth_at(t)
        small = PoseError(e.x_cm + 2.0, e.y_cm, e.z_cm, e.psi_deg)
        rec = est.update(
            records.FrameDetections(
                frame_index=k,
                capture_time_s=t,
                measurements=(
                    measurement("large", e, t, (0.05, 0.05, 0.1, 0.1)),
                    measurement("small", small, t, (0.5, 0.05, 0.1, 0.1)),
                ),
                truth=e,
            )
        )
    assert rec is not None and rec.stage == 2 and rec.merged is not None
    large_x = rec.tracks["large"].filtered.x_cm
    small_x = rec.tracks["small"].filtered.x_cm
    share = (rec.merged.x_cm - small_x) / (large_x - small_x)
    assert share > 0.75
    assert EstimationSettings().weights.x < 0.3  # the fixed rule leans on the small one
    var_l, var_s = est.tracks["large"].variances, est.tracks["small"].variances
    assert var_l is not None and var_s is not None
    assert var_s[0] > 3 * var_l[0] and var_s[1] == pytest.approx(var_l[1], rel=0.2)


def test_measured_covariance_sets_the_kalman_r_with_floors():
    from groundstation.estimation.kalman import MarkerTrack

    s = EstimationSettings(min_measurement_std_cm=0.1, attitude_std_deg=0.0)
    track = MarkerTrack("large", s)
    cov = np.diag([0.2**2, 0.3**2, 0.4**2, 0.5**2])  # x, y, z, psi
    r = track.measurement_noise(PoseError(0.0, 0.0, 50.0, 0.0), cov)
    # State order psi, x, y, z; floors added.
    assert np.allclose(np.diag(r), [0.5**2 + 0.1**2, 0.2**2 + 0.01, 0.3**2 + 0.01, 0.4**2 + 0.01])
    assert np.allclose(track.measurement_noise(PoseError(0, 0, 50, 0), None), s.k1 * np.eye(4))
    fixed = MarkerTrack("large", EstimationSettings(measurement_noise="fixed"))
    assert np.allclose(
        fixed.measurement_noise(PoseError(0, 0, 50, 0), cov), fixed.settings.k1 * np.eye(4)
    )
    # The levelling error grows with range: 0.3 deg at 100 cm is ~0.52 cm on x and y.
    tilt = MarkerTrack("large", EstimationSettings(attitude_std_deg=0.3))
    r100 = tilt.measurement_noise(PoseError(0.0, 0.0, 100.0, 0.0), cov)
    assert r100[1, 1] - r[1, 1] == pytest.approx((100 * np.radians(0.3)) ** 2, rel=0.05)


def test_stages_follow_valid_tracks_including_coasting():
    s = EstimationSettings(n_max=3)
    est = Estimator(s)
    for k in range(20):
        est.update(frame(k, True, True))
    # Small marker disappears: still stage 2 while it coasts, stage 1 after n_max.
    stages = [est.update(frame(k, True, False)).stage for k in range(20, 26)]
    assert stages == [2, 2, 2, 1, 1, 1]
    # Large disappears, small comes back: stage 3 once the large track is lost.
    seq = [est.update(frame(k, False, True)) for k in range(26, 40)]
    assert seq[0].tracks["large"].status is TrackStatus.COASTING
    assert seq[-1].stage == 3
    assert seq[-1].tracks["large"].status is TrackStatus.LOST
    assert seq[-1].tracks["large"].filtered is None
    # Nothing at all: after n_max the output says so instead of a stale value.
    last = [est.update(frame(k, False, False)) for k in range(40, 45)]
    assert last[0].merged is not None
    assert last[-1].stage is None and last[-1].merged is None
    assert est.predict(44 * DT_S) is None


def test_merged_error_has_no_step_at_stage_changes():
    est = Estimator(EstimationSettings(n_max=2, merge_slew_frames=5))
    pattern = (
        [(True, False)] * 30 + [(True, True)] * 30 + [(False, True)] * 30 + [(True, True)] * 30
    )
    xs = []
    for k, (a, b) in enumerate(pattern):
        rec = est.update(frame(k, a, b, small_bias_cm=3.0))
        xs.append(rec.merged.x_cm)
    steps = np.abs(np.diff(xs))
    # Truth moves 4/30 cm per frame; the 3 cm disagreement may only fade in at 3/5 per frame.
    assert steps[5:].max() <= 4.0 / 30.0 + 3.0 / 5.0 + 0.05


def test_predict_extrapolates_to_now():
    est = Estimator(EstimationSettings())
    for k in range(60):
        est.update(frame(k, True, False))
    now = 59 * DT_S + 0.1
    rec = est.predict(now)
    assert rec.predicted_to_s == now
    assert rec.capture_time_s == pytest.approx(59 * DT_S)
    assert rec.stage == 1
    assert rec.merged.z_cm == pytest.approx(truth_at(now).z_cm, abs=0.1)
    assert rec.age_s(now) == pytest.approx(0.1)


def test_reset_forgets_everything():
    est = Estimator(EstimationSettings())
    for k in range(10):
        est.update(frame(k, True, True))
    est.reset()
    assert est.predict(1.0) is None
    rec = est.update(frame(11, False, True))
    assert rec.stage == 3


def test_marker_names_must_be_two_distinct():
    with pytest.raises(ValueError, match="two distinct"):
        Estimator(EstimationSettings(), ("large", "large"))
