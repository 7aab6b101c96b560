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

from groundstation.errors import GroundStationError
from groundstation.frames import CameraMount, level_from_body
from groundstation.vision.lens import Lens, _project
from groundstation.vision.small_linalg import homography_4pt, invert_small, matmul3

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


class PoseRejected(GroundStationError, ValueError):
    """The marker's pose failed the sanity gate (message says which check and the numbers)."""


def expected_target_normal_c(
    mount: CameraMount, roll_deg: float = 0.0, pitch_deg: float = 0.0
) -> np.ndarray:
    """Where z_T of a level ceiling target points in C: gravity-down seen from the camera."""
    down_b = level_from_body(roll_deg, pitch_deg).T @ np.array([0.0, 0.0, -1.0])
    normal: np.ndarray = mount.rotation_bc.T @ down_b
    return normal


@njit(cache=True, nogil=True)
def _rms_px(
    obj: np.ndarray,
    rot: np.ndarray,
    tvec: np.ndarray,
    corners: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
) -> float:  # pragma: no cover - compiled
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
def _exp_so3(wx: float, wy: float, wz: float) -> np.ndarray:  # pragma: no cover - compiled
    """Rotation matrix of a rotation vector (Rodrigues' formula, as cv2.Rodrigues)."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    if theta < 1e-15:
        return np.eye(3)
    kx, ky, kz = wx / theta, wy / theta, wz / theta
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    return np.array(
        [
            [c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s],
            [ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s],
            [kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v],
        ]
    )


@njit(cache=True, nogil=True)
def _solve_normal(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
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
def _refine_pose(
    obj: np.ndarray, xy: np.ndarray, rot: np.ndarray, tvec: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, float]:  # pragma: no cover - compiled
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
        for i in range(obj.shape[0]):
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
            jx[0], jx[1], jx[2], jx[3], jx[4], jx[5] = (
                a2 * py,
                a0 * pz - a2 * px,
                -a0 * py,
                a0,
                0.0,
                a2,
            )
            jy[0], jy[1], jy[2], jy[3], jy[4], jy[5] = (
                -b1 * pz + b2 * py,
                -b2 * px,
                b1 * px,
                0.0,
                b1,
                b2,
            )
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
        r = matmul3(_exp_so3(step[0], step[1], step[2]), r)
        t = t + step[3:]
        if theta < 1e-10 and abs(step[3]) + abs(step[4]) + abs(step[5]) < 1e-11:
            break
    acc = 0.0
    for i in range(obj.shape[0]):
        x = r[0, 0] * obj[i, 0] + r[0, 1] * obj[i, 1] + r[0, 2] * obj[i, 2] + t[0]
        y = r[1, 0] * obj[i, 0] + r[1, 1] * obj[i, 1] + r[1, 2] * obj[i, 2] + t[1]
        z = r[2, 0] * obj[i, 0] + r[2, 1] * obj[i, 1] + r[2, 2] * obj[i, 2] + t[2]
        if z <= 0.0:
            return rot, tvec, math.inf
        acc += (x / z - xy[i, 0]) ** 2 + (y / z - xy[i, 1]) ** 2
    return r, t, math.sqrt(acc / obj.shape[0])


@njit(cache=True, nogil=True)
def _ippe_square(
    obj: np.ndarray, xy: np.ndarray
) -> tuple[int, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """The two poses (rotations (2, 3, 3), translations (2, 3)) of a square marker from its
    four corners in ideal normalised coordinates; n = 0 if degenerate, -1 if ``obj`` is not the
    IPPE_SQUARE layout ((-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0)).

    Infinitesimal plane-based pose estimation (Collins & Bartoli, IJCV 2014), as OpenCV's
    SOLVEPNP_IPPE_SQUARE does it, in one compiled call. WHY: the OpenCV call costs ~16-20 us
    per marker on this project's machines, mostly argument handling, for ~1 us of
    arithmetic; both poses are polished by Gauss-Newton afterwards anyway.

    With H the homography from the marker plane to the image, the marker origin images at
    v = H(0) and the image's Jacobian there is J = dH/dX(0). For the pose (R, t), t is along
    (v, 1) and J = [I | -v] R[:, :2] / t_z. Writing R = R_v R~ with R_v the rotation taking
    z to (v, 1), [I | -v] R_v = [B | 0], so the top-left 2x2 block of R~ is t_z B^-1 J: a
    2x2 block of a rotation, whose largest singular value is one. That fixes t_z and the
    block; the block's completion to a rotation has two solutions (the third row's sign),
    the two poses. Each translation is then the least-squares fit to the four corners.
    """
    rots = np.zeros((2, 3, 3))
    ts = np.zeros((2, 3))
    half = 0.5 * (obj[1, 0] - obj[0, 0])
    tol = 1e-9 * max(1.0, half)
    for i in range(4):
        sx = -1.0 if i == 0 or i == 3 else 1.0
        sy = 1.0 if i < 2 else -1.0
        if not (
            half > 0.0
            and abs(obj[i, 0] - sx * half) <= tol
            and abs(obj[i, 1] - sy * half) <= tol
            and abs(obj[i, 2]) <= tol
        ):
            return -1, rots, ts
    h = homography_4pt(obj[:, :2].copy(), xy)
    if not np.isfinite(h).all():
        return 0, rots, ts
    vx, vy = h[2], h[5]
    j00, j01 = h[0] - h[6] * vx, h[1] - h[7] * vx
    j10, j11 = h[3] - h[6] * vy, h[4] - h[7] * vy
    # R_v: rotation about z x (v, 1) taking z onto (v, 1) / |(v, 1)|.
    nv = math.sqrt(vx * vx + vy * vy)
    s = math.sqrt(1.0 + nv * nv)
    rv = np.eye(3)
    if nv > 1e-12:
        kx, ky = -vy / nv, vx / nv  # unit axis (kx, ky, 0)
        sin_t, cos_t = nv / s, 1.0 / s
        c1 = 1.0 - cos_t
        rv[0, 0] = cos_t + kx * kx * c1
        rv[0, 1] = kx * ky * c1
        rv[0, 2] = ky * sin_t
        rv[1, 0] = kx * ky * c1
        rv[1, 1] = cos_t + ky * ky * c1
        rv[1, 2] = -kx * sin_t
        rv[2, 0] = -ky * sin_t
        rv[2, 1] = kx * sin_t
        rv[2, 2] = cos_t
    b00 = rv[0, 0] - vx * rv[2, 0]
    b01 = rv[0, 1] - vx * rv[2, 1]
    b10 = rv[1, 0] - vy * rv[2, 0]
    b11 = rv[1, 1] - vy * rv[2, 1]
    det_b = b00 * b11 - b01 * b10
    if abs(det_b) < 1e-15:
        return 0, rots, ts
    # A = B^-1 J
    a00 = (b11 * j00 - b01 * j10) / det_b
    a01 = (b11 * j01 - b01 * j11) / det_b
    a10 = (-b10 * j00 + b00 * j10) / det_b
    a11 = (-b10 * j01 + b00 * j11) / det_b
    frob = a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11
    det_a = a00 * a11 - a01 * a10
    gamma = math.sqrt(0.5 * (frob + math.sqrt(max(frob * frob - 4.0 * det_a * det_a, 0.0))))
    if not gamma > 0.0:
        return 0, rots, ts
    r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
    # Third-row entries (c0, c1) of the first two columns: unit columns, orthogonal.
    q0 = max(0.0, 1.0 - r00 * r00 - r10 * r10)
    q1 = max(0.0, 1.0 - r01 * r01 - r11 * r11)
    dot = -(r00 * r01 + r10 * r11)  # = c0 * c1
    if q0 >= q1:
        c0 = math.sqrt(q0)
        c1 = dot / c0 if c0 > 1e-12 else math.sqrt(q1)
    else:
        c1 = math.sqrt(q1)
        c0 = dot / c1 if c1 > 1e-12 else math.sqrt(q0)
    for sol in range(2):
        sign = 1.0 if sol == 0 else -1.0
        col0 = np.array([r00, r10, sign * c0])
        col1 = np.array([r01, r11, sign * c1])
        col0 /= math.sqrt(col0[0] ** 2 + col0[1] ** 2 + col0[2] ** 2)
        col1 -= (col1[0] * col0[0] + col1[1] * col0[1] + col1[2] * col0[2]) * col0
        col1 /= math.sqrt(col1[0] ** 2 + col1[1] ** 2 + col1[2] ** 2)
        col2 = np.array(
            [
                col0[1] * col1[2] - col0[2] * col1[1],
                col0[2] * col1[0] - col0[0] * col1[2],
                col0[0] * col1[1] - col0[1] * col1[0],
            ]
        )
        rt = np.empty((3, 3))
        for r in range(3):
            rt[r, 0], rt[r, 1], rt[r, 2] = col0[r], col1[r], col2[r]
        rot = matmul3(rv, rt)
        # Translation: x_i (r3 . X_i + t_z) = r1 . X_i + t_x (and y), least squares in t.
        ata = np.zeros((3, 3))
        atb = np.zeros(3)
        for i in range(4):
            px = rot[0, 0] * obj[i, 0] + rot[0, 1] * obj[i, 1] + rot[0, 2] * obj[i, 2]
            py = rot[1, 0] * obj[i, 0] + rot[1, 1] * obj[i, 1] + rot[1, 2] * obj[i, 2]
            pz = rot[2, 0] * obj[i, 0] + rot[2, 1] * obj[i, 1] + rot[2, 2] * obj[i, 2]
            for row in range(2):
                coord = xy[i, row]
                rhs = (px if row == 0 else py) - coord * pz
                # row: t_row - coord * t_z = -rhs
                e0 = 1.0 if row == 0 else 0.0
                e1 = 1.0 if row == 1 else 0.0
                e2 = -coord
                ata[0, 0] += e0 * e0
                ata[0, 1] += e0 * e1
                ata[0, 2] += e0 * e2
                ata[1, 1] += e1 * e1
                ata[1, 2] += e1 * e2
                ata[2, 2] += e2 * e2
                atb[0] -= e0 * rhs
                atb[1] -= e1 * rhs
                atb[2] -= e2 * rhs
        ata[1, 0], ata[2, 0], ata[2, 1] = ata[0, 1], ata[0, 2], ata[1, 2]
        t = _solve_normal(ata, atb)
        if not np.isfinite(t).all():
            return 0, rots, ts
        rots[sol] = rot
        ts[sol] = t
    return 2, rots, ts


@njit(cache=True, nogil=True)
def _polish(
    obj: np.ndarray,
    xy: np.ndarray,
    corners: np.ndarray,
    rots0: np.ndarray,
    ts0: np.ndarray,
    expected: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """Refine each IPPE solution; return rotations, translations, px errors, tilts (deg).

    One compiled call instead of ~20 small array operations per solution. ``expected`` of
    zeros means no expected facing (tilt NaN).
    """
    n = rots0.shape[0]
    rots = np.empty((n, 3, 3))
    ts = np.empty((n, 3))
    errs = np.empty(n)
    tilts = np.empty(n)
    for i in range(n):
        r, t, _ = _refine_pose(obj, xy, rots0[i].copy(), ts0[i].copy(), 6)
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


@njit(cache=True, nogil=True)
def rotation_log(r: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Rodrigues vector of a rotation matrix (``cv2.Rodrigues``'s, without its call cost).

    The angle from atan2(|antisymmetric part| / 2, (trace - 1) / 2), accurate at every angle;
    near 180 deg (an up-looking camera sees a ceiling target at about that) the axis comes
    from the symmetric part, signed by the antisymmetric part where that still has one.
    """
    ax = r[2, 1] - r[1, 2]
    ay = r[0, 2] - r[2, 0]
    az = r[1, 0] - r[0, 1]
    s = 0.5 * math.sqrt(ax * ax + ay * ay + az * az)
    c = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    theta = math.atan2(s, c)
    out = np.empty(3)
    if s > 1e-6:
        f = theta / (2.0 * s)
        out[0], out[1], out[2] = f * ax, f * ay, f * az
        return out
    if c > 0.0:  # ~identity: theta ~ s
        out[0], out[1], out[2] = 0.5 * ax, 0.5 * ay, 0.5 * az
        return out
    # ~180 deg: the symmetric part is cos(theta) I + (1 - cos(theta)) u u^T, so without
    # its cos(theta) I it is a multiple of u u^T, whose largest column is along u.
    best = 0
    for i in range(1, 3):
        if r[i, i] > r[best, best]:
            best = i
    u = np.empty(3)
    for i in range(3):
        u[i] = 0.5 * (r[i, best] + r[best, i]) - (c if i == best else 0.0)
    norm = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    if u[0] * ax + u[1] * ay + u[2] * az < 0.0:
        norm = -norm
    for i in range(3):
        out[i] = theta * u[i] / norm
    return out


@njit(cache=True, nogil=True)
def _choose_solution(
    errs: np.ndarray, tilts: np.ndarray, n: int, has_expected: bool
) -> tuple[int, float]:  # pragma: no cover - compiled
    """The ambiguity rule over ``n`` (1 or 2) polished IPPE solutions: (index of the one
    kept, the other's px error). The better fit first; with an expected facing, the one
    closer to it unless the other fits clearly better (``_AMBIGUITY_RATIO`` times and by
    ``_AMBIGUITY_MIN_GAIN_PX``)."""
    if n < 2:
        return 0, math.inf
    first = 1 if errs[1] < errs[0] else 0  # a stable sort by error
    second = 1 - first
    if not has_expected:
        return first, errs[second]
    prior = first if tilts[first] <= tilts[second] else second
    alt = 1 - prior
    if (
        errs[alt] * _AMBIGUITY_RATIO < errs[prior]
        and errs[prior] - errs[alt] > _AMBIGUITY_MIN_GAIN_PX
    ):
        return alt, errs[prior]
    return prior, errs[alt]


@njit(cache=True, nogil=True)
def _square_pose(
    obj: np.ndarray,
    xy: np.ndarray,
    corners: np.ndarray,
    expected: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, float, float, float]:  # pragma: no cover
    """IPPE, both solutions polished, the ambiguity resolved (``solve_marker_pose``'s rule),
    in one call: (n solutions (-1: not the IPPE_SQUARE layout), rvec, tvec, R, px error,
    the other solution's px error, tilt deg). ``expected`` of zeros: no expected facing."""
    rvec = np.zeros(3)
    n, rots0, ts0 = _ippe_square(obj, xy)
    if n <= 0:
        return n, rvec, np.zeros(3), np.eye(3), math.inf, math.inf, math.nan
    rots, ts, errs, tilts = _polish(obj, xy, corners, rots0, ts0, expected, k, d, r_max, fisheye)
    has_expected = expected[0] != 0.0 or expected[1] != 0.0 or expected[2] != 0.0
    best, other_err = _choose_solution(errs, tilts, n, has_expected)
    rot = rots[best].copy()
    return n, rotation_log(rot), ts[best].copy(), rot, errs[best], other_err, tilts[best]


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
    xy2 = np.ascontiguousarray(xy.reshape(4, 2))
    expected = (
        _NO_NORMAL if expected_normal_c is None else np.asarray(expected_normal_c, np.float64)
    )
    n_sol, rv, tv, rot, err, other_err, tilt = _square_pose(
        obj, xy2, corners, expected, lens.k, lens.d, lens.r_max, lens.fisheye
    )
    if n_sol < 0:  # not the layout the compiled IPPE assumes: OpenCV's (which then refuses it too)
        rv, tv, rot, err, other_err, tilt = _opencv_square_pose(
            obj, xy, corners, expected_normal_c, expected, lens
        )
    elif n_sol == 0:
        raise PoseRejected("IPPE found no pose")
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


def _opencv_square_pose(
    obj: np.ndarray,
    xy: np.ndarray,
    corners: np.ndarray,
    expected_normal_c: np.ndarray | None,
    expected: np.ndarray,
    lens: Lens,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float, float]:
    """``_square_pose`` through OpenCV's IPPE_SQUARE, for object points in another layout
    (which it refuses too: "IPPE found no pose")."""
    n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(
        obj, xy, _IDENTITY, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
    )
    if n_sol == 0:
        raise PoseRejected("IPPE found no pose")
    rots0 = np.array([cv2.Rodrigues(np.asarray(r, np.float64))[0] for r in rvecs[:n_sol]]).reshape(
        -1, 3, 3
    )
    ts0 = np.asarray(tvecs[:n_sol], np.float64).reshape(-1, 3)
    rots, ts, errs, tilts = _polish(
        obj, np.ascontiguousarray(xy.reshape(-1, 2)), corners, rots0, ts0, expected,
        lens.k, lens.d, lens.r_max, lens.fisheye,
    )  # fmt: skip
    best, other_err = _choose_solution(errs, tilts, int(n_sol), expected_normal_c is not None)
    rot = rots[best]
    return (
        cv2.Rodrigues(rot)[0].reshape(3),
        ts[best],
        rot,
        float(errs[best]),
        float(other_err),
        float(tilts[best]),
    )


@njit(cache=True, nogil=True)
def _information(
    obj: np.ndarray, rot: np.ndarray, tvec: np.ndarray, weights: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """J^T W J of the normalised reprojection of ``obj`` at (rot, tvec), for the rotation
    update omega (R <- exp(omega) R) and t: the inverse covariance of (omega, t) per unit
    of normalised corner variance."""
    jtj = np.zeros((6, 6))
    jx = np.empty(6)
    jy = np.empty(6)
    for i in range(obj.shape[0]):
        px = rot[0, 0] * obj[i, 0] + rot[0, 1] * obj[i, 1] + rot[0, 2] * obj[i, 2]
        py = rot[1, 0] * obj[i, 0] + rot[1, 1] * obj[i, 1] + rot[1, 2] * obj[i, 2]
        pz = rot[2, 0] * obj[i, 0] + rot[2, 1] * obj[i, 1] + rot[2, 2] * obj[i, 2]
        x, y, z = px + tvec[0], py + tvec[1], pz + tvec[2]
        iz = 1.0 / z
        a0, a2 = iz, -x * iz * iz
        b1, b2 = iz, -y * iz * iz
        jx[0], jx[1], jx[2], jx[3], jx[4], jx[5] = a2 * py, a0 * pz - a2 * px, -a0 * py, a0, 0.0, a2
        jy[0], jy[1], jy[2], jy[3], jy[4], jy[5] = (
            -b1 * pz + b2 * py,
            -b2 * px,
            b1 * px,
            0.0,
            b1,
            b2,
        )
        for u in range(6):
            for v in range(6):
                jtj[u, v] += weights[i] * (jx[u] * jx[v] + jy[u] * jy[v])
    return jtj


def pose_covariance(
    pose: MarkerPose,
    object_points_m: np.ndarray,
    corners_n: np.ndarray,
    corner_sigma_px: float,
    lens: Lens,
) -> np.ndarray:
    """6x6 covariance of (omega, t) (rad, m) of a pose from corners with ``corner_sigma_px``.

    First-order propagation through the reprojection (Gauss-Newton's J^T J at the
    solution), each corner's pixel sigma turned into normalised units with the lens's local
    scale there. WHY: the same corner error means far more range error on a small, distant
    or steeply viewed marker; the Jacobian knows that, a fixed noise figure does not.
    """
    obj = np.ascontiguousarray(object_points_m, np.float64).reshape(-1, 3)
    xy = np.ascontiguousarray(corners_n, np.float64).reshape(-1, 2)
    return _covariance(
        obj,
        np.ascontiguousarray(pose.rotation, np.float64),
        np.ascontiguousarray(pose.tvec_m, np.float64).reshape(3),
        xy,
        float(corner_sigma_px),
        lens.k,
        lens.d,
        lens.r_max,
        lens.fisheye,
    )


@njit(cache=True, nogil=True)
def _covariance(
    obj: np.ndarray,
    rot: np.ndarray,
    tvec: np.ndarray,
    xy: np.ndarray,
    sigma_px: float,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
) -> np.ndarray:  # pragma: no cover - compiled
    """``pose_covariance`` compiled: it runs for every measurement of every frame, and in
    numpy its dozen small array calls cost a quarter of a tracked frame."""
    n = xy.shape[0]
    step = 1e-4
    pts = np.empty((3 * n, 2))
    for i in range(n):
        pts[i, 0], pts[i, 1] = xy[i, 0], xy[i, 1]
        pts[n + i, 0], pts[n + i, 1] = xy[i, 0] + step, xy[i, 1]
        pts[2 * n + i, 0], pts[2 * n + i, 1] = xy[i, 0], xy[i, 1] + step
    px = _project(pts, k, d, r_max, fisheye)
    weights = np.empty(n)
    for i in range(n):
        s1 = math.hypot(px[n + i, 0] - px[i, 0], px[n + i, 1] - px[i, 1])
        s2 = math.hypot(px[2 * n + i, 0] - px[i, 0], px[2 * n + i, 1] - px[i, 1])
        scale = 0.5 * (s1 + s2) / step  # px per normalised unit here
        sigma_n = sigma_px / scale if (math.isfinite(scale) and scale > 0.0) else math.nan
        if not math.isfinite(sigma_n):
            return np.full((6, 6), np.nan)
        weights[i] = 1.0 / (sigma_n * sigma_n)
    info = _information(obj, rot, tvec, weights)
    for u in range(6):
        info[u, u] += 1e-18
    cov = invert_small(info)
    out = np.empty((6, 6))
    for u in range(6):
        for v in range(6):
            out[u, v] = 0.5 * (cov[u, v] + cov[v, u])
    return out


def solve_points_pose(
    object_points_m: np.ndarray,
    normalized: np.ndarray,
    rotation: np.ndarray,
    tvec_m: np.ndarray,
    lens: Lens,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Gauss-Newton pose from N >= 4 points of the target plane, from a starting pose:
    (rotation, tvec, RMS reprojection error in px). For a pose from part of a marker plus
    the other marker's corners (``Perception``'s occlusion fallback)."""
    obj = np.ascontiguousarray(object_points_m, np.float64).reshape(-1, 3)
    xy = np.ascontiguousarray(normalized, np.float64).reshape(-1, 2)
    rot, t, _ = _refine_pose(
        obj, xy, np.ascontiguousarray(rotation, np.float64), np.asarray(tvec_m, np.float64), 10
    )
    proj = lens.project_points(obj @ rot.T + t)
    px = lens.project(xy)
    rms = float(np.sqrt(np.mean(np.sum((proj - px) ** 2, axis=1))))
    return rot, t, rms if math.isfinite(rms) else math.inf
