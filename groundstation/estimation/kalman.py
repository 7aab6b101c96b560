"""One marker's Kalman track: the paper's constant-velocity filter, made robust.

State (psi, psi_dot, x, x_dot, y, y_dot, z, z_dot) of that marker's drone-to-target error in
degrees and cm (rates per second). F is built from the real time between frame captures, so a
late or dropped frame does not distort the velocity. On a missed frame the filter predicts only
and multiplies each velocity by ``alpha`` (the paper's decay); after ``n_max`` consecutive missed
frames the track is LOST rather than holding a stale value that looks fresh. Heading
innovations are wrapped, so crossing +-180 deg is a 2 deg step, not a 358 deg one. A measurement
failing the chi-square gate is rejected and counted; a run of rejections means the track, not
the measurements, is wrong, so it is re-initialised.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from groundstation.estimation.settings import EstimationSettings
from groundstation.frames import PoseError, wrap_deg
from groundstation.records import TrackState, TrackStatus

__all__ = ["MEASUREMENT_MATRIX", "MarkerTrack", "process_noise", "transition_matrix"]

#: Indices of the measured components in the state: psi, x, y, z.
_POS = np.array([0, 2, 4, 6])
_VEL = _POS + 1

MEASUREMENT_MATRIX = np.zeros((4, 8))
MEASUREMENT_MATRIX[np.arange(4), _POS] = 1.0


def transition_matrix(dt_s: float) -> np.ndarray:
    """Constant-velocity F for a step of ``dt_s`` seconds (the paper's eq. for F_k)."""
    f = np.eye(8)
    f[_POS, _VEL] = dt_s
    return f


def process_noise(settings: EstimationSettings, dt_s: float) -> np.ndarray:
    """Q for one step: the paper's k2*I8, or a white-noise acceleration model over ``dt_s``."""
    if settings.process_noise == "paper":
        return settings.k2 * np.eye(8)
    q = np.zeros((8, 8))
    block = np.array([[dt_s**4 / 4.0, dt_s**3 / 2.0], [dt_s**3 / 2.0, dt_s**2]])
    sigmas = (settings.yaw_accel_std_deg_s2,) + (settings.accel_std_cm_s2,) * 3
    for i, sigma in zip(_POS, sigmas):
        q[i : i + 2, i : i + 2] = sigma**2 * block
    return q


def _state_to_error(x: np.ndarray) -> PoseError:
    v = np.asarray(x, dtype=float).reshape(8)
    return PoseError(float(v[2]), float(v[4]), float(v[6]), wrap_deg(float(v[0])))


class MarkerTrack:
    """The Kalman track of one marker, stepped once per camera frame."""

    def __init__(self, marker: str, settings: EstimationSettings) -> None:
        self.marker = marker
        self.settings = settings
        self.reset()

    # ---- state ---------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget everything: the next measurement starts a new track."""
        kf = KalmanFilter(dim_x=8, dim_z=4)
        kf.H = MEASUREMENT_MATRIX.copy()
        kf.R = self.settings.k1 * np.eye(4)
        self._kf = kf
        self._initialised = False
        self.status = TrackStatus.LOST
        #: Capture time of the last frame this track was stepped with (s).
        self.time_s: float | None = None
        #: Capture time of the last accepted measurement (s).
        self.measured_time_s: float | None = None
        self.missed_frames = 0
        self.rejected = 0  # measurements rejected by the gate, over the track's life
        self.consecutive_rejections = 0
        self.reinitialisations = 0
        self.updates = 0
        #: Squared Mahalanobis distance of the last innovation (None before any).
        self.last_nis: float | None = None

    @property
    def valid(self) -> bool:
        """Measured or coasting within n_max: an estimate that may be used."""
        return self.status is not TrackStatus.LOST

    @property
    def state(self) -> np.ndarray:
        """A copy of the state vector (psi, psi_dot, x, x_dot, y, y_dot, z, z_dot)."""
        return np.array(self._kf.x, dtype=float).reshape(8)

    @property
    def covariance(self) -> np.ndarray:
        return np.array(self._kf.P, dtype=float)

    @property
    def estimate(self) -> PoseError | None:
        """The filtered error at ``time_s``, or None when lost."""
        return _state_to_error(self._kf.x) if self.valid else None

    @property
    def velocity(self) -> np.ndarray | None:
        """(x_dot, y_dot, z_dot) in cm/s and psi_dot in deg/s, or None when lost."""
        if not self.valid:
            return None
        v = self._kf.x.reshape(8)
        return np.array([v[3], v[5], v[7], v[1]])

    # ---- stepping ------------------------------------------------------------------------

    def _start(self, z: PoseError, t_s: float) -> None:
        s = self.settings
        kf = self._kf
        kf.x = np.array([[z.psi_deg], [0.0], [z.x_cm], [0.0], [z.y_cm], [0.0], [z.z_cm], [0.0]])
        p = np.zeros(8)
        p[_POS] = np.diag(kf.R)
        p[_VEL] = s.initial_velocity_std_cm_s**2
        kf.P = np.diag(p)
        self._initialised = True
        self.status = TrackStatus.MEASURED
        self.measured_time_s = t_s
        self.missed_frames = 0
        self.consecutive_rejections = 0
        self.updates = 1  # measurements taken since the track (re)started

    def _predict(self, dt_s: float) -> None:
        if dt_s > 0.0:
            self._kf.predict(F=transition_matrix(dt_s), Q=process_noise(self.settings, dt_s))
        self._kf.x[0, 0] = wrap_deg(float(self._kf.x[0, 0]))

    def _coast(self, t_s: float) -> None:
        """A frame without a usable measurement: decay velocities, maybe declare LOST."""
        self.missed_frames += 1
        d = np.ones(8)
        d[_VEL] = self.settings.alpha
        self._kf.x = self._kf.x * d[:, None]
        self._kf.P = self._kf.P * np.outer(d, d)
        too_long = (
            self.measured_time_s is not None
            and t_s - self.measured_time_s > self.settings.max_coast_s
        )
        if self.missed_frames > self.settings.n_max or too_long:
            self.status = TrackStatus.LOST
            self._initialised = False
        else:
            self.status = TrackStatus.COASTING

    def measurement_noise(
        self, measurement: PoseError, covariance: np.ndarray | None = None
    ) -> np.ndarray:
        """R in state order (psi, x, y, z) for one measurement.

        With ``measurement_noise = "measured"`` and a covariance (x, y, z cm, psi deg order,
        from vision): that covariance, plus the floors and the levelling error (range times
        ``attitude_std_deg`` on x and y); otherwise the paper's ``k1 * I4``.
        """
        s = self.settings
        if s.measurement_noise != "measured" or covariance is None:
            return s.k1 * np.eye(4)
        c = np.asarray(covariance, dtype=float).reshape(4, 4)
        if not np.all(np.isfinite(c)):
            return s.k1 * np.eye(4)
        order = [3, 0, 1, 2]  # (x, y, z, psi) -> (psi, x, y, z)
        r: np.ndarray = np.array(c[np.ix_(order, order)], dtype=float)
        level_cm = abs(measurement.z_cm) * math.radians(s.attitude_std_deg)
        r[0, 0] += s.min_measurement_std_deg**2
        for i in (1, 2):
            r[i, i] += s.min_measurement_std_cm**2 + level_cm**2
        r[3, 3] += s.min_measurement_std_cm**2
        symmetric: np.ndarray = 0.5 * (r + r.T)
        return symmetric

    @property
    def variances(self) -> np.ndarray | None:
        """Filter variances of the error (x, y, z cm^2, psi deg^2), or None when lost."""
        if not self.valid:
            return None
        p = self._kf.P
        return np.array([p[2, 2], p[4, 4], p[6, 6], p[0, 0]], dtype=float)

    def step(
        self, measurement: PoseError | None, t_s: float, covariance: np.ndarray | None = None
    ) -> TrackState:
        """Advance to the frame captured at ``t_s`` with this marker's measurement (or None).

        ``covariance`` is the measurement's own (x, y, z, psi) covariance, if vision measured
        one (see ``measurement_noise``). Frames must arrive in capture order; a frame older
        than the last one is ignored (its measurement would be applied at the wrong time).
        """
        if self.time_s is not None and t_s < self.time_s:
            return self.track_state(measurement)
        if not self._initialised:
            self.time_s = t_s
            if measurement is None:
                self.status = TrackStatus.LOST
            else:
                self._kf.R = self.measurement_noise(measurement, covariance)
                self._start(measurement, t_s)
            return self.track_state(measurement)

        dt_s = t_s - (self.time_s if self.time_s is not None else t_s)
        self.time_s = t_s
        self._predict(dt_s)
        if measurement is None:
            self._coast(t_s)
            return self.track_state(measurement)

        kf = self._kf
        kf.R = self.measurement_noise(measurement, covariance)
        # Measurement in state order (psi, x, y, z), not PoseError's (x, y, z, psi).
        z = np.array([measurement.psi_deg, measurement.x_cm, measurement.y_cm, measurement.z_cm])
        # Wrap the heading innovation: express the measured heading next to the predicted one.
        z[0] = float(kf.x[0, 0]) + wrap_deg(float(z[0]) - float(kf.x[0, 0]))
        innovation = z - (MEASUREMENT_MATRIX @ kf.x).reshape(4)
        s_mat = MEASUREMENT_MATRIX @ kf.P @ MEASUREMENT_MATRIX.T + kf.R
        nis = float(innovation @ np.linalg.solve(s_mat, innovation))
        self.last_nis = nis
        gated = self.updates >= self.settings.gate_after_updates
        if not math.isfinite(nis) or (gated and nis > self.settings.gate_chi2):
            self.rejected += 1
            self.consecutive_rejections += 1
            if self.consecutive_rejections >= self.settings.reinit_after_rejections:
                # The measurements agree with each other, not with the track: trust them.
                self.reinitialisations += 1
                self._start(measurement, t_s)
            else:
                self._coast(t_s)
            return self.track_state(measurement)

        kf.update(z.reshape(4, 1))
        kf.x[0, 0] = wrap_deg(float(kf.x[0, 0]))
        self.updates += 1
        self.status = TrackStatus.MEASURED
        self.measured_time_s = t_s
        self.missed_frames = 0
        self.consecutive_rejections = 0
        return self.track_state(measurement)

    # ---- outputs -------------------------------------------------------------------------

    def track_state(self, raw: PoseError | None = None) -> TrackState:
        return TrackState(
            marker=self.marker,
            status=self.status,
            raw=raw,
            filtered=self.estimate,
            missed_frames=self.missed_frames,
            rejected=self.rejected,
        )

    def predict_to(self, now_s: float) -> PoseError | None:
        """The error extrapolated (constant velocity) to ``now_s``; the filter is untouched.

        None when the track is lost or ``now_s`` is more than ``max_predict_s`` past the last
        frame (an extrapolation that far is a guess, not an estimate).
        """
        if not self.valid or self.time_s is None:
            return None
        dt_s = now_s - self.time_s
        if dt_s > self.settings.max_predict_s:
            return None
        x = transition_matrix(max(dt_s, 0.0)) @ self._kf.x
        return _state_to_error(x)
