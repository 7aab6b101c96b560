"""A square marker's pose from its four corners, and the gate that decides whether to trust it.

The corners are undistorted to ideal normalised coordinates first (``vision.lens``, exact for
both lens models) and ``SOLVEPNP_IPPE_SQUARE`` runs with an identity camera matrix and no
distortion. WHY not pass the distortion to solvePnP: OpenCV then undistorts with a fixed five
iterations, which leaves a visible error toward the border of a wide lens (see
cv2.undistortPoints' note), and fisheye coefficients cannot be passed at all.

Each of IPPE's two poses is polished by a few Gauss-Newton steps on the corners (IPPE is
analytic, not a least-squares fit, and near fronto-parallel it is off by a degree).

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


@njit(cache=True, nogil=True)
def _exp_so3(wx, wy, wz):  # pragma: no cover - compiled
    """Rotation matrix of a rotation vector (Rodrigues' formula, as cv2.Rodrigues)."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    if theta < 1e-15:
        return np.eye(3)
    kx, ky, kz = wx / theta, wy / theta, wz / theta
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    return np.array([
        [c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
        [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
        [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v],
    ])


@njit(cache=True, nogil=True)
def _solve_normal(a, b):  # pragma: no cover - compiled
    """Cholesky solve of the 6x6 normal equations (NaN if not positive definite).

    WHY not np.linalg.solve: its LAPACK call costs ~1 us per step, more than the solve, and
    a pose takes up to 12 steps.
    """
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        if not s > 0.0:
            return np.full(n, np.nan)
        low[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= low[i, k] * low[j, k]
            low[i, j] = t / low[j, j]
    x = np.empty(n)
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= low[i, k] * x[k]
        x[i] = t / low[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= low[k, i] * x[k]
        x[i] = t / low[i, i]
    return x


@njit(cache=True, nogil=True)
def _refine_pose(obj, xy, rot, tvec, iterations):  # pragma: no cover - compiled
    """Gauss-Newton on the normalised reprojection error of the four corners.

    WHY: IPPE's two poses are analytic (from the homography's first-order behaviour at the
    marker centre), not the least-squares fit: near fronto-parallel a corner noise of 0.03 px
    leaves both about 1 deg tilted and 0.4 px off. A few Gauss-Newton steps from each of
    them (rotation updated by exp of a small rotation vector) reach the minimum of its branch.
    Returns (rot, tvec, rms) with rms in normalised units.
    """
    r = rot.copy()
    t = tvec.copy()
    jx = np.empty(6)
    jy = np.empty(6)
    for _ in range(iterations):
        jtj = np.zeros((6, 6))
        jtr = np.zeros(6)
        for i in range(4):
            px = r[0, 0] * obj[i, 0] + r[0, 1] * obj[i, 1] + r[0, 2] * obj[i, 2]
            py = r[1, 0] * obj[i, 0] + r[1, 1] * obj[i, 1] + r[1, 2] * obj[i, 2]
            pz = r[2, 0] * obj[i, 0] + r[2, 1] * obj[i, 1] + r[2, 2] * obj[i, 2]
            x, y, z = px + t[0], py + t[1], pz + t[2]
            if z <= 0.0:
                return rot, tvec, math.inf
            iz = 1.0 / z
            ex = x * iz - xy[i, 0]
            ey = y * iz - xy[i, 1]
            # d(projection)/dP, and dP/d(omega) = -[R X]_x, dP/dt = I.
            a0, a2 = iz, -x * iz * iz
            b1, b2 = iz, -y * iz * iz
            jx[0], jx[1], jx[2], jx[3], jx[4], jx[5] = a2 * py, a0 * pz - a2 * px, -a0 * py, a0, 0.0, a2
            jy[0], jy[1], jy[2], jy[3], jy[4], jy[5] = -b1 * pz + b2 * py, -b2 * px, b1 * px, 0.0, b1, b2
            for u in range(6):
                jtr[u] += jx[u] * ex + jy[u] * ey
                for v in range(u, 6):
                    jtj[u, v] += jx[u] * jx[v] + jy[u] * jy[v]
        for u in range(6):
            for v in range(u):
                jtj[u, v] = jtj[v, u]
        for u in range(6):
            jtj[u, u] += 1e-12
        step = _solve_normal(jtj, -jtr)
        if not np.isfinite(step).all():
            break
        theta = math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2)
        r = _exp_so3(step[0], step[1], step[2]) @ r
        t = t + step[3:]
        if theta < 1e-10 and abs(step[3]) + abs(step[4]) + abs(step[5]) < 1e-11:
            break
    acc = 0.0
    for i in range(4):
        x = r[0, 0] * obj[i, 0] + r[0, 1] * obj[i, 1] + r[0, 2] * obj[i, 2] + t[0]
        y = r[1, 0] * obj[i, 0] + r[1, 1] * obj[i, 1] + r[1, 2] * obj[i, 2] + t[1]
        z = r[2, 0] * obj[i, 0] + r[2, 1] * obj[i, 1] + r[2, 2] * obj[i, 2] + t[2]
        if z <= 0.0:
            return rot, tvec, math.inf
        acc += (x / z - xy[i, 0]) ** 2 + (y / z - xy[i, 1]) ** 2
    return r, t, math.sqrt(acc / 4.0)


@njit(cache=True, nogil=True)
def _polish(obj, xy, corners, rvecs, tvecs, expected, k, d, r_max, fisheye):  # pragma: no cover
    """Refine each IPPE solution; return rotations, translations, px errors, tilts (deg).

    One compiled call instead of ~20 small array operations per solution. ``expected`` of
    zeros means no expected facing (tilt NaN).
    """
    n = rvecs.shape[0]
    rots = np.empty((n, 3, 3))
    ts = np.empty((n, 3))
    errs = np.empty(n)
    tilts = np.empty(n)
    for i in range(n):
        w = rvecs[i].reshape(3)
        rot = _exp_so3(w[0], w[1], w[2])
        r, t, _ = _refine_pose(obj, xy, rot, tvecs[i].reshape(3).copy(), 6)
        rots[i] = r
        ts[i] = t
        errs[i] = _rms_px(obj, r, t, corners, k, d, r_max, fisheye)
        norm = math.sqrt(expected[0] ** 2 + expected[1] ** 2 + expected[2] ** 2)
        if norm > 0.0:
            c = (r[0, 2] * expected[0] + r[1, 2] * expected[1] + r[2, 2] * expected[2]) / norm
            tilts[i] = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        else:
            tilts[i] = math.nan
    return rots, ts, errs, tilts


_IDENTITY = np.eye(3)
_NO_NORMAL = np.zeros(3)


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
    xy = np.ascontiguousarray(xy, np.float64).reshape(4, 1, 2)
    if not np.isfinite(xy).all():
        raise PoseRejected("corner outside the lens model's valid field")
    n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, xy, _IDENTITY, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if n_sol == 0:
        raise PoseRejected("IPPE found no pose")
    expected = _NO_NORMAL if expected_normal_c is None else np.asarray(expected_normal_c, np.float64)
    rots, ts, errs, tilts = _polish(
        obj, np.ascontiguousarray(xy.reshape(4, 2)), corners, np.asarray(rvecs[:n_sol], np.float64),
        np.asarray(tvecs[:n_sol], np.float64), expected, lens.k, lens.d, lens.r_max, lens.fisheye,
    )
    candidates = [(None, ts[i], rots[i], float(errs[i]), float(tilts[i])) for i in range(n_sol)]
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
    _, tv, rot, err, tilt = best
    rv = cv2.Rodrigues(rot)[0].reshape(3)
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
