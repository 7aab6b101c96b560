"""Fast point mappings of a calibrated lens for the per-frame path.

The same mappings as ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints`` and their exact
inverses, compiled with numba. WHY not OpenCV's: its projection also computes Jacobians
(~0.15-0.35 us per point) and its standard-model undistortion runs a fixed-point iteration
that needs ~50 steps to converge on a wide lens (OpenCV's default 5 leave a visible error
toward the border) and can diverge; the edge refinement maps ~200 points per marker per
pass. ``vision.calibration.CameraCalibration`` stays the reference model: the tests check
that both agree with it and with OpenCV.

Conventions follow the calibration: pixel (u, v) = OpenCV pixel-centre coordinates;
normalised = ``(x/z, y/z)`` in the camera frame; NaN where the lens cannot image a point
(behind the camera, or past the radius where the distortion polynomial turns back).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from groundstation.vision.calibration import CameraCalibration


@njit(cache=True, nogil=True)
def _pinhole_distort(
    x: float, y: float, d: np.ndarray
) -> tuple[float, float]:  # pragma: no cover - compiled
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    radial = (1.0 + d[0] * r2 + d[1] * r4 + d[4] * r6) / (1.0 + d[5] * r2 + d[6] * r4 + d[7] * r6)
    xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x) + d[8] * r2 + d[9] * r4
    yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y + d[10] * r2 + d[11] * r4
    return xd, yd


@njit(cache=True, nogil=True)
def _pinhole_radial(r: float, d: np.ndarray) -> float:  # pragma: no cover - compiled
    r2 = r * r
    return float(
        r
        * (1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2)
        / (1.0 + d[5] * r2 + d[6] * r2 * r2 + d[7] * r2 * r2 * r2)
    )


@njit(cache=True, nogil=True)
def _fisheye_radial(theta: float, d: np.ndarray) -> float:  # pragma: no cover - compiled
    t2 = theta * theta
    return float(theta * (1.0 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3])))))


@njit(cache=True, nogil=True)
def _invert_radial(
    target: float, r_max: float, d: np.ndarray, fisheye: bool
) -> float:  # pragma: no cover - compiled
    """Undistorted radius whose distorted radius is ``target`` (monotonic on [0, r_max])."""
    lo = 0.0
    hi = r_max
    f_hi = _fisheye_radial(hi, d) if fisheye else _pinhole_radial(hi, d)
    if target > f_hi:
        return math.nan
    r = min(target, hi)
    for _ in range(60):
        f = (_fisheye_radial(r, d) if fisheye else _pinhole_radial(r, d)) - target
        if abs(f) < 1e-15:
            break
        if f > 0.0:
            hi = r
        else:
            lo = r
        h = 1e-7 * max(r, 1e-3)  # central difference: accurate to ~h^2, fine for Newton
        fp = _fisheye_radial(r + h, d) if fisheye else _pinhole_radial(r + h, d)
        fm = _fisheye_radial(r - h, d) if fisheye else _pinhole_radial(r - h, d)
        df = (fp - fm) / (2.0 * h)
        step_ok = df > 0.0
        nxt = r - f / df if step_ok else 0.5 * (lo + hi)
        if not (lo < nxt < hi):
            nxt = 0.5 * (lo + hi)
        if abs(nxt - r) < 1e-14:
            r = nxt
            break
        r = nxt
    return r


@njit(cache=True, nogil=True)
def _project(
    xy: np.ndarray, k: np.ndarray, d: np.ndarray, r_max: float, fisheye: bool
) -> np.ndarray:  # pragma: no cover - compiled
    n = xy.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        x = xy[i, 0]
        y = xy[i, 1]
        r = math.sqrt(x * x + y * y)
        if not math.isfinite(r):
            out[i, 0] = math.nan
            out[i, 1] = math.nan
            continue
        if fisheye:
            theta = math.atan(r)
            if theta >= r_max:
                out[i, 0] = math.nan
                out[i, 1] = math.nan
                continue
            scale = _fisheye_radial(theta, d) / r if r > 1e-15 else 1.0
            xd = x * scale
            yd = y * scale
        else:
            if r >= r_max:
                out[i, 0] = math.nan
                out[i, 1] = math.nan
                continue
            xd, yd = _pinhole_distort(x, y, d)
        out[i, 0] = k[0, 0] * xd + k[0, 1] * yd + k[0, 2]
        out[i, 1] = k[1, 1] * yd + k[1, 2]
    return out


@njit(cache=True, nogil=True)
def _undistort(
    px: np.ndarray, k: np.ndarray, d: np.ndarray, r_max: float, fisheye: bool, tangential: bool
) -> np.ndarray:  # pragma: no cover - compiled
    n = px.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        yd = (px[i, 1] - k[1, 2]) / k[1, 1]
        xd = (px[i, 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        rd = math.sqrt(xd * xd + yd * yd)
        if not math.isfinite(rd):
            out[i, 0] = math.nan
            out[i, 1] = math.nan
            continue
        r = _invert_radial(rd, r_max, d, fisheye)
        if not math.isfinite(r):
            out[i, 0] = math.nan
            out[i, 1] = math.nan
            continue
        if fisheye:
            if r >= 0.5 * math.pi - 1e-9:
                out[i, 0] = math.nan
                out[i, 1] = math.nan
                continue
            rr = math.tan(r)
            scale = rr / rd if rd > 1e-15 else 1.0
        else:
            scale = r / rd if rd > 1e-15 else 1.0
        x = xd * scale
        y = yd * scale
        if tangential:
            # Newton on the full standard model from the radial-only solution.
            for _ in range(20):
                fx, fy = _pinhole_distort(x, y, d)
                ex = fx - xd
                ey = fy - yd
                if abs(ex) < 1e-14 and abs(ey) < 1e-14:
                    break
                h = 1e-7 * max(abs(x) + abs(y), 1e-3)
                ax, ay = _pinhole_distort(x + h, y, d)
                bx, by = _pinhole_distort(x, y + h, d)
                j00 = (ax - fx) / h
                j10 = (ay - fy) / h
                j01 = (bx - fx) / h
                j11 = (by - fy) / h
                det = j00 * j11 - j01 * j10
                if abs(det) < 1e-12:
                    break
                x -= (j11 * ex - j01 * ey) / det
                y -= (-j10 * ex + j00 * ey) / det
            fx, fy = _pinhole_distort(x, y, d)
            if abs(fx - xd) > 1e-9 or abs(fy - yd) > 1e-9 or math.sqrt(x * x + y * y) >= r_max:
                x = math.nan
                y = math.nan
        out[i, 0] = x
        out[i, 1] = y
    return out


class Lens:
    """Pixels <-> ideal normalised coordinates for one calibration (thread-safe, no state)."""

    def __init__(self, calibration: CameraCalibration) -> None:
        self.calibration = calibration
        self.fisheye = calibration.is_fisheye
        self.k = np.ascontiguousarray(calibration.camera_matrix, np.float64)
        coeffs = np.asarray(calibration.dist_coeffs, np.float64).reshape(-1)
        if self.fisheye:
            self.d = np.ascontiguousarray(coeffs[:4])
        else:
            self.d = np.zeros(12)
            self.d[: coeffs.size] = coeffs[:12]
        self.r_max = float(calibration.max_valid_radius)
        #: The standard model has tangential or thin-prism terms (needs the 2-D inverse).
        self.tangential = bool(not self.fisheye and (np.any(self.d[2:4]) or np.any(self.d[8:])))

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalised coordinates (N, 2) -> distorted pixels (N, 2)."""
        xy = np.ascontiguousarray(xy, np.float64).reshape(-1, 2)
        return _project(xy, self.k, self.d, self.r_max, self.fisheye)

    def undistort(self, px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N, 2) -> ideal normalised coordinates (N, 2)."""
        px = np.ascontiguousarray(px, np.float64).reshape(-1, 2)
        return _undistort(px, self.k, self.d, self.r_max, self.fisheye, self.tangential)

    def project_points(self, points_c_m: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> distorted pixels (N, 2); NaN behind the camera."""
        p = np.asarray(points_c_m, np.float64).reshape(-1, 3)
        z = p[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.where(z > 0, p[:, :2] / z, np.nan)
        return self.project(xy)
