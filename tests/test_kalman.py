"""The per-marker Kalman track driven with known sequences."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from groundstation.estimation.kalman import MarkerTrack, process_noise, transition_matrix
from groundstation.estimation.settings import EstimationSettings
from groundstation.frames import PoseError, wrap_deg
from groundstation.records import TrackStatus

DT_S = 1.0 / 30.0


def constant_velocity(t_s: float) -> PoseError:
    """x +20 cm/s, y -6 cm/s, z -10 cm/s, heading +30 deg/s."""
    return PoseError(
        10.0 + 20.0 * t_s, 4.0 - 6.0 * t_s, 60.0 - 10.0 * t_s, wrap_deg(20.0 + 30.0 * t_s)
    )


def noisy(e: PoseError, rng: np.random.Generator, sigma: float = 0.2) -> PoseError:
    return PoseError(
        e.x_cm + rng.normal(0, sigma),
        e.y_cm + rng.normal(0, sigma),
        e.z_cm + rng.normal(0, sigma),
        wrap_deg(e.psi_deg + rng.normal(0, sigma)),
    )


def run_track(track: MarkerTrack, times_s, truth=constant_velocity, rng=None):
    state = None
    for t in times_s:
        z = truth(t) if rng is None else noisy(truth(t), rng)
        state = track.step(z, t)
    return state


def test_matrices_follow_the_paper():
    f = transition_matrix(0.04)
    assert f.shape == (8, 8)
    assert np.allclose(np.diag(f), 1.0)
    for i in (0, 2, 4, 6):
        assert f[i, i + 1] == pytest.approx(0.04)
    assert np.count_nonzero(f) == 12
    s = EstimationSettings(process_noise="paper", k2=0.3)
    assert np.allclose(process_noise(s, 0.04), 0.3 * np.eye(8))
    wna = process_noise(
        EstimationSettings(process_noise="white_acceleration", accel_std_cm_s2=10.0), 0.1
    )
    assert wna[3, 3] == pytest.approx(100.0 * 0.01)  # sigma^2 dt^2 on x_dot
    assert np.allclose(wna, wna.T) and np.all(np.linalg.eigvalsh(wna) > -1e-12)


def test_constant_velocity_is_recovered_exactly_without_noise():
    track = MarkerTrack("large", EstimationSettings())
    times = np.arange(60) * DT_S
    state = run_track(track, times)
    assert track.velocity == pytest.approx([20.0, -6.0, -10.0, 30.0], abs=0.05)
    truth = constant_velocity(times[-1])
    assert state.filtered.x_cm == pytest.approx(truth.x_cm, abs=0.01)


@pytest.mark.parametrize(
    "settings",
    [
        EstimationSettings(process_noise="paper", k1=0.05, k2=0.01),
        EstimationSettings(
            process_noise="white_acceleration",
            k1=0.05,
            accel_std_cm_s2=20.0,
            yaw_accel_std_deg_s2=20.0,
        ),
    ],
    ids=["paper", "white_acceleration"],
)
def test_constant_velocity_is_recovered_through_noise(settings):
    track = MarkerTrack("large", settings)
    rng = np.random.default_rng(1)
    times = np.arange(90) * DT_S
    state = run_track(track, times, rng=rng)
    assert state.status is TrackStatus.MEASURED
    v = track.velocity
    assert v[0] == pytest.approx(20.0, abs=1.0)
    assert v[1] == pytest.approx(-6.0, abs=1.0)
    assert v[2] == pytest.approx(-10.0, abs=1.0)
    assert v[3] == pytest.approx(30.0, abs=1.5)
    truth = constant_velocity(times[-1])
    assert state.filtered.x_cm == pytest.approx(truth.x_cm, abs=0.3)
    assert state.filtered.z_cm == pytest.approx(truth.z_cm, abs=0.3)
    assert track.rejected == 0


def test_real_dt_with_irregular_timestamps():
    """Frames at jittery intervals: the velocity must come out in cm per SECOND regardless."""
    rng = np.random.default_rng(2)
    times = np.cumsum(rng.uniform(0.01, 0.09, size=120))
    track = MarkerTrack("large", EstimationSettings())
    run_track(track, times)
    assert track.velocity[0] == pytest.approx(20.0, abs=0.2)
    assert track.velocity[2] == pytest.approx(-10.0, abs=0.2)
    # The same sequence stepped as if frames were evenly spaced would get it wrong: the
    # test would catch a filter that ignored the timestamps.
    mean_dt = float(np.mean(np.diff(times)))
    assert abs(mean_dt - DT_S) > 0.005


def test_missed_frames_decay_velocity_and_coast():
    s = EstimationSettings(alpha=0.85, n_max=8)
    track = MarkerTrack("large", s)
    times = list(np.arange(60) * DT_S)
    run_track(track, times)
    v0 = track.velocity.copy()
    last = track.estimate
    t = times[-1]
    for k in range(1, s.n_max + 1):
        t += DT_S
        state = track.step(None, t)
        assert state.status is TrackStatus.COASTING
        assert state.missed_frames == k
        assert state.filtered is not None
        assert track.velocity == pytest.approx(v0 * s.alpha**k, rel=1e-6)
        # Position moved by the (already decayed) velocity times the real dt.
        expected_dx = v0[0] * s.alpha ** (k - 1) * DT_S
        assert state.filtered.x_cm - last.x_cm == pytest.approx(expected_dx, rel=1e-6)
        last = state.filtered


def test_track_is_lost_after_n_max_missed_frames_and_restarts():
    s = EstimationSettings(n_max=5)
    track = MarkerTrack("small", s)
    times = list(np.arange(30) * DT_S)
    run_track(track, times)
    t = times[-1]
    statuses = []
    for _ in range(7):
        t += DT_S
        statuses.append(track.step(None, t).status)
    assert statuses[:5] == [TrackStatus.COASTING] * 5
    assert statuses[5:] == [TrackStatus.LOST, TrackStatus.LOST]
    assert track.estimate is None and track.predict_to(t) is None
    # A new measurement far away starts a fresh track (no gate against a lost one).
    state = track.step(PoseError(-40.0, 30.0, 90.0, -100.0), t + DT_S)
    assert state.status is TrackStatus.MEASURED
    assert state.filtered.x_cm == pytest.approx(-40.0)
    assert track.velocity == pytest.approx(np.zeros(4))


def test_time_without_measurements_also_loses_the_track():
    s = EstimationSettings(n_max=8, max_coast_s=0.5)
    track = MarkerTrack("large", s)
    run_track(track, np.arange(10) * DT_S)
    state = track.step(None, 9 * DT_S + 0.6)  # one missed frame, but 0.6 s late
    assert state.status is TrackStatus.LOST


def test_heading_wraps_through_180_without_a_spin():
    track = MarkerTrack("large", EstimationSettings())
    headings = []
    for k in range(120):
        t = k * DT_S
        psi = wrap_deg(170.0 + 40.0 * t)  # 170 -> 180/-180 -> -170 ...
        state = track.step(PoseError(0.0, 0.0, 50.0, psi), t)
        headings.append(state.filtered.psi_deg)
        assert -180.0 < state.filtered.psi_deg <= 180.0
        assert abs(wrap_deg(state.filtered.psi_deg - psi)) < 1.0
    steps = np.abs([wrap_deg(b - a) for a, b in itertools.pairwise(headings)])
    assert steps.max() < 3.0  # no 360 deg jump and no spin the other way
    assert track.rejected == 0
    assert track.velocity[3] == pytest.approx(40.0, abs=1.0)


def test_outlier_is_rejected_and_counted():
    track = MarkerTrack("large", EstimationSettings())
    times = list(np.arange(40) * DT_S)
    run_track(track, times, rng=np.random.default_rng(3))
    t = times[-1] + DT_S
    good = constant_velocity(t)
    outlier = PoseError(good.x_cm + 30.0, good.y_cm, good.z_cm, good.psi_deg)
    state = track.step(outlier, t)
    assert track.rejected == 1
    assert state.rejected == 1
    assert state.status is TrackStatus.COASTING  # predicted through it
    assert state.raw == outlier
    assert abs(state.filtered.x_cm - good.x_cm) < 1.0
    # The next good measurement is accepted again.
    t += DT_S
    state = track.step(constant_velocity(t), t)
    assert state.status is TrackStatus.MEASURED
    assert track.consecutive_rejections == 0


def test_a_run_of_rejections_reinitialises_the_track():
    s = EstimationSettings(reinit_after_rejections=3)
    track = MarkerTrack("large", s)
    times = list(np.arange(40) * DT_S)
    run_track(track, times)
    t = times[-1]
    jumped = PoseError(-50.0, 20.0, 30.0, -90.0)  # the target really is elsewhere now
    for k in range(1, 4):
        t += DT_S
        state = track.step(jumped, t)
        if k < 3:
            assert state.status is TrackStatus.COASTING
            assert abs(state.filtered.x_cm - jumped.x_cm) > 40.0
    assert track.rejected == 3
    assert track.reinitialisations == 1
    assert state.status is TrackStatus.MEASURED
    assert state.filtered.x_cm == pytest.approx(jumped.x_cm)
    assert state.filtered.psi_deg == pytest.approx(jumped.psi_deg)
    # It keeps tracking from there.
    t += DT_S
    assert track.step(jumped, t).status is TrackStatus.MEASURED


def test_predict_to_now_does_not_mutate_the_filter():
    track = MarkerTrack("large", EstimationSettings())
    times = np.arange(60) * DT_S
    run_track(track, times)
    before = track.state
    ahead = track.predict_to(times[-1] + 0.05)
    assert np.array_equal(track.state, before)
    truth = constant_velocity(times[-1] + 0.05)
    assert ahead.x_cm == pytest.approx(truth.x_cm, abs=0.1)
    assert ahead.psi_deg == pytest.approx(truth.psi_deg, abs=0.2)
    assert track.time_s == pytest.approx(times[-1])
    assert track.predict_to(times[-1] + 10.0) is None  # beyond max_predict_s


def test_out_of_order_frame_is_ignored():
    track = MarkerTrack("large", EstimationSettings())
    run_track(track, np.arange(10) * DT_S)
    before = track.state
    track.step(PoseError(99.0, 99.0, 99.0, 99.0), 2 * DT_S)
    assert np.array_equal(track.state, before)


@pytest.mark.parametrize("mode", ["paper", "white_acceleration"])
def test_both_process_noise_models_track(mode):
    track = MarkerTrack("large", EstimationSettings(process_noise=mode))
    rng = np.random.default_rng(4)
    times = np.arange(90) * DT_S
    state = run_track(track, times, rng=rng)
    truth = constant_velocity(times[-1])
    assert math.hypot(state.filtered.x_cm - truth.x_cm, state.filtered.y_cm - truth.y_cm) < 0.5


def test_a_new_track_is_not_gated_until_it_has_a_velocity():
    s = EstimationSettings(gate_after_updates=3)
    track = MarkerTrack("small", s)
    track.step(PoseError(0.0, 0.0, 20.0, 0.0), 0.0)
    # The second point implies 150 cm/s; a gate on a one-point track would reject it.
    state = track.step(PoseError(5.0, 0.0, 20.0, 0.0), DT_S)
    assert state.status is TrackStatus.MEASURED and track.rejected == 0
    for k in range(2, 6):
        track.step(PoseError(5.0, 0.0, 20.0, 0.0), k * DT_S)
    # Now it is gated: a 30 cm jump is rejected.
    state = track.step(PoseError(35.0, 0.0, 20.0, 0.0), 6 * DT_S)
    assert state.status is TrackStatus.COASTING and track.rejected == 1
