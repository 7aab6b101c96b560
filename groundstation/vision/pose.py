"""A square marker's pose from its four corners, and the gate that decides whether to trust it.

The corners are undistorted to ideal normalised coordinates first (for both lens models) and
``SOLVEPNP_IPPE_SQUARE`` runs with an identity camera matrix and no distortion. WHY not pass
the distortion to solvePnP: OpenCV then undistorts with a fixed five iterations, which leaves
a visible error toward the border of a wide lens (see cv2.undistortPoints' note), and fisheye
coefficients cannot be passed at all.

IPPE returns the two poses a planar square allows (the second is the first mirrored about the
line of sight). Under weak perspective (a small or distant marker) both fit the corners about
equally, so the choice is made by what we know: the target hangs level on a ceiling, so its
z axis points along gravity-down, which the drone's attitude gives. The solution whose z_T is
closer to that wins unless the other one fits the corners clearly better.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from groundstation.frames import CameraMount, level_from_body
from groundstation.vision.calibration import CameraCalibration

#: Tight criteria for cv2.undistortPoints (its default is a fixed 5 iterations).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)

#: The other IPPE solution wins only if it fits this many times better and by this much (px).
_AMBIGUITY_RATIO = 4.0
_AMBIGUITY_MIN_GAIN_PX = 0.3


class Lens:
    """Fast point mappings of a calibration for the per-frame path.

    OpenCV's C++ point functions cost a few microseconds where the calibration's numpy model
    costs ~150 us per call; the numpy model stays the reference and is used wherever
    OpenCV's iterative standard-model undistortion does not converge.
    """

    def __init__(self, calibration: CameraCalibration) -> None:
        self.calibration = calibration
        self.k = np.asarray(calibration.camera_matrix, np.float64)
        self.d = np.asarray(calibration.dist_coeffs, np.float64).reshape(-1)
        self.fisheye = calibration.is_fisheye

    def undistort(self, px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> ideal normalised coordinates (N,2)."""
        pts = np.asarray(px, np.float64).reshape(-1, 1, 2)
        if self.fisheye:
            return cv2.fisheye.undistortPoints(pts, self.k, self.d).reshape(-1, 2)
        xy = cv2.undistortPoints(pts, self.k, self.d, criteria=_UNDISTORT_CRITERIA).reshape(-1, 2)
        back = self.project(xy)
        if not np.all(np.abs(back - pts.reshape(-1, 2)) < 1e-4):
            xy = self.calibration.undistort_points(pts.reshape(-1, 2))
        return xy

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalised coordinates (N,2) -> distorted pixels (N,2)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        pts = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.fisheye:
            out, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.k, self.d)
        else:
            out, _ = cv2.projectPoints(pts, zero, zero, self.k, self.d)
        return out.reshape(-1, 2)

    def project_points(self, points_c_m: np.ndarray) -> np.ndarray:
        """Camera-frame points (N,3) -> distorted pixels (N,2)."""
        p = np.asarray(points_c_m, np.float64).reshape(-1, 3)
        return self.project(p[:, :2] / p[:, 2:3])


@dataclass(frozen=True, slots=True)
class MarkerPose:
    """OpenCV's pose of a marker in the camera frame and how well it explains the corners."""

    rvec: np.ndarray  # (3,) Rodrigues of R_CM
    tvec_m: np.ndarray  # (3,) marker centre in C
    rotation: np.ndarray  # (3,3) R_CM
    reprojection_error_px: float  # RMS over the four corners, in distorted pixels
    other_reprojection_error_px: float  # the rejected IPPE solution's
    tilt_from_expected_deg: float  # angle between z_M and the expected z_T (nan if none)


class PoseRejected(ValueError):
    """The marker's pose failed the sanity gate (message says which check and the numbers)."""


def expected_target_normal_c(
    mount: CameraMount, roll_deg: float = 0.0, pitch_deg: float = 0.0
) -> np.ndarray:
    """Where z_T of a level ceiling target points in C: gravity-down seen from the camera."""
    down_b = level_from_body(roll_deg, pitch_deg).T @ np.array([0.0, 0.0, -1.0])
    return mount.rotation_bc.T @ down_b


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b) / (float(np.linalg.norm(a)) * float(np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _rms_px(lens: Lens, object_points_m: np.ndarray, rotation: np.ndarray, tvec: np.ndarray,
            corners_px: np.ndarray) -> float:
    p_c = object_points_m @ rotation.T + tvec
    if np.any(p_c[:, 2] <= 0):
        return math.inf
    d = lens.project_points(p_c) - corners_px
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def solve_marker_pose(
    corners_px: np.ndarray,
    object_points_m: np.ndarray,
    lens: Lens,
    expected_normal_c: np.ndarray | None = None,
    max_reprojection_error_px: float = 2.0,
    max_tilt_deg: float = 90.0,
    normalized_corners: np.ndarray | None = None,
) -> MarkerPose:
    """IPPE-square pose of one marker, ambiguity resolved and gated; raises PoseRejected.

    ``object_points_m`` are the marker's corners in its own frame in IPPE_SQUARE order
    (``(-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0)``), which is also
    OpenCV's detected-corner order. ``normalized_corners`` may pass corners already
    undistorted (e.g. by an edge fit done in undistorted space).
    """
    corners = np.asarray(corners_px, np.float64).reshape(4, 2)
    obj = np.asarray(object_points_m, np.float64).reshape(4, 3)
    xy = lens.undistort(corners) if normalized_corners is None else normalized_corners
    xy = np.asarray(xy, np.float64).reshape(4, 2)
    if not np.all(np.isfinite(xy)):
        raise PoseRejected("corner outside the lens model's valid field")
    n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, xy.reshape(4, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    candidates = []
    for rv, tv in zip(rvecs[:n_sol], tvecs[:n_sol]):
        rv = np.asarray(rv, np.float64).reshape(3)
        tv = np.asarray(tv, np.float64).reshape(3)
        rot, _ = cv2.Rodrigues(rv)
        err = _rms_px(lens, obj, rot, tv, corners)
        tilt = _angle_deg(rot[:, 2], expected_normal_c) if expected_normal_c is not None else math.nan
        candidates.append((rv, tv, rot, err, tilt))
    if not candidates:
        raise PoseRejected("IPPE found no pose")
    candidates.sort(key=lambda c: c[3])  # best fit first
    best = candidates[0]
    other_err = candidates[1][3] if len(candidates) > 1 else math.inf
    if expected_normal_c is not None and len(candidates) > 1:
        a, b = candidates[0], candidates[1]
        prior = min((a, b), key=lambda c: c[4])
        alt = b if prior is a else a
        clearly_better = (
            alt[3] * _AMBIGUITY_RATIO < prior[3] and prior[3] - alt[3] > _AMBIGUITY_MIN_GAIN_PX
        )
        best = alt if clearly_better else prior
        other_err = prior[3] if clearly_better else alt[3]
    rv, tv, rot, err, tilt = best
    if tv[2] <= 0 or not math.isfinite(err):
        raise PoseRejected(f"marker behind the camera (z = {tv[2]:.3f} m)")
    if err > max_reprojection_error_px:
        raise PoseRejected(
            f"reprojection error {err:.2f} px > max_reprojection_error_px {max_reprojection_error_px:g}"
        )
    if math.isfinite(tilt) and tilt > max_tilt_deg:
        raise PoseRejected(
            f"marker normal {tilt:.1f} deg from the attitude's down > max_tilt_from_up_deg {max_tilt_deg:g}"
        )
    return MarkerPose(rv, tv, rot, err, other_err, tilt)
