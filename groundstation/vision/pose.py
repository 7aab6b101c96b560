"""A square marker's pose from its four corners, and the gate that decides whether to trust it.

The corners are undistorted to ideal normalised coordinates first (``vision.lens``, exact for
both lens models) and ``SOLVEPNP_IPPE_SQUARE`` runs with an identity camera matrix and no
distortion. WHY not pass the distortion to solvePnP: OpenCV then undistorts with a fixed five
iterations, which leaves a visible error toward the border of a wide lens (see
cv2.undistortPoints' note), and fisheye coefficients cannot be passed at all.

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
from numba import njit

from groundstation.frames import CameraMount, level_from_body
from groundstation.vision.lens import Lens, _project

#: The other IPPE solution wins only if it fits this many times better and by this much (px).
_AMBIGUITY_RATIO = 4.0
_AMBIGUITY_MIN_GAIN_PX = 0.3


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


@njit(cache=True, nogil=True)
def _rms_px(obj, rot, tvec, corners, k, d, r_max, fisheye):  # pragma: no cover - compiled
    """RMS distance (px) between the corners and the marker projected at (rot, tvec)."""
    xy = np.empty((4, 2))
    for i in range(4):
        x = rot[0, 0] * obj[i, 0] + rot[0, 1] * obj[i, 1] + rot[0, 2] * obj[i, 2] + tvec[0]
        y = rot[1, 0] * obj[i, 0] + rot[1, 1] * obj[i, 1] + rot[1, 2] * obj[i, 2] + tvec[1]
        z = rot[2, 0] * obj[i, 0] + rot[2, 1] * obj[i, 1] + rot[2, 2] * obj[i, 2] + tvec[2]
        if not z > 0.0:
            return math.inf
        xy[i, 0] = x / z
        xy[i, 1] = y / z
    px = _project(xy, k, d, r_max, fisheye)
    acc = 0.0
    for i in range(4):
        acc += (px[i, 0] - corners[i, 0]) ** 2 + (px[i, 1] - corners[i, 1]) ** 2
    rms = math.sqrt(acc / 4.0)
    return rms if math.isfinite(rms) else math.inf


_IDENTITY = np.eye(3)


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
    corners = np.ascontiguousarray(corners_px, np.float64).reshape(4, 2)
    obj = np.ascontiguousarray(object_points_m, np.float64).reshape(4, 3)
    xy = lens.undistort(corners) if normalized_corners is None else normalized_corners
    xy = np.asarray(xy, np.float64).reshape(4, 1, 2)
    if not np.isfinite(xy).all():
        raise PoseRejected("corner outside the lens model's valid field")
    n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, xy, _IDENTITY, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    candidates = []
    for rv, tv in zip(rvecs[:n_sol], tvecs[:n_sol]):
        rot, _ = cv2.Rodrigues(rv)
        tv = tv.reshape(3)
        err = _rms_px(obj, rot, tv, corners, lens.k, lens.d, lens.r_max, lens.fisheye)
        if expected_normal_c is not None:
            c = float(rot[:, 2] @ expected_normal_c)
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        else:
            tilt = math.nan
        candidates.append((rv.reshape(3), tv, rot, err, tilt))
    if not candidates:
        raise PoseRejected("IPPE found no pose")
    candidates.sort(key=lambda c: c[3])  # best fit first
    best = candidates[0]
    other_err = candidates[1][3] if len(candidates) > 1 else math.inf
    if expected_normal_c is not None and len(candidates) > 1:
        a, b = candidates[0], candidates[1]
        prior, alt = (a, b) if a[4] <= b[4] else (b, a)
        clearly_better = (
            alt[3] * _AMBIGUITY_RATIO < prior[3] and prior[3] - alt[3] > _AMBIGUITY_MIN_GAIN_PX
        )
        best, other_err = (alt, prior[3]) if clearly_better else (prior, alt[3])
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
