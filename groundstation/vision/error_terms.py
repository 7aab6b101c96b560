"""One marker pose's drone-to-target error, tilt and covariance in one compiled call.

The per-frame form of ``frames.error_from_camera_pose``, ``frames.vision_tilt_deg`` and
the first-order propagation of the pose covariance (``vision.pose.pose_covariance``)
through that same conversion. ``frames`` stays the reference for every frame and sign
(docs/frames.md); the tests check that this agrees with it, and that the covariance is the
finite-difference Jacobian of ``frames.error_from_camera_pose`` applied to the pose's.

WHY compiled: in numpy the conversion is ~40 small array operations per marker (three
``level_from_body`` products, the Jacobian, two matrix products), about a fifth of a tracked
frame; one call does it in a few microseconds. The attitude's rotation is made once per
frame (``level_from_camera``), not once per marker and quantity.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from groundstation.frames import CameraMount, level_from_body
from groundstation.vision.pose import _covariance

__all__ = ["level_from_camera", "marker_error_terms"]


def level_from_camera(mount: CameraMount, roll_deg: float, pitch_deg: float) -> np.ndarray:
    """``R_LC = R_LB R_BC`` of one attitude (made once per frame)."""
    r_lc: np.ndarray = np.ascontiguousarray(
        level_from_body(roll_deg, pitch_deg) @ mount.rotation_bc, np.float64
    )
    return r_lc


@njit(cache=True, nogil=True, inline="always")
def _wrap_deg(a: float) -> float:  # pragma: no cover - compiled
    a = np.fmod(a, 360.0)  # C fmod, as frames.wrap_deg's math.fmod
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


@njit(cache=True, nogil=True)
def _error_terms(
    rot: np.ndarray,
    tvec: np.ndarray,
    offset: np.ndarray,
    r_lc: np.ndarray,
    gear_c: np.ndarray,
    cov6: np.ndarray,
) -> tuple[np.ndarray, float, np.ndarray]:  # pragma: no cover - compiled
    """(error (x, y, z cm, psi deg), tilt deg, 4x4 covariance or NaNs).

    ``gear_c`` is the landing gear's position relative to the camera, in C
    (``R_BC^T (gear_b - mount position_b)``), so that e_L = R_LC (p_T - gear_c).
    """
    ro = np.empty(3)
    for i in range(3):
        ro[i] = rot[i, 0] * offset[0] + rot[i, 1] * offset[1] + rot[i, 2] * offset[2]
    rel = np.empty(3)
    for i in range(3):
        rel[i] = tvec[i] - ro[i] - gear_c[i]
    err = np.empty(4)
    x_l = np.empty(3)
    z_l = np.empty(3)
    for i in range(3):
        err[i] = 100.0 * (r_lc[i, 0] * rel[0] + r_lc[i, 1] * rel[1] + r_lc[i, 2] * rel[2])
        x_l[i] = r_lc[i, 0] * rot[0, 0] + r_lc[i, 1] * rot[1, 0] + r_lc[i, 2] * rot[2, 0]
        z_l[i] = r_lc[i, 0] * rot[0, 2] + r_lc[i, 1] * rot[1, 2] + r_lc[i, 2] * rot[2, 2]
    err[3] = _wrap_deg(math.degrees(math.atan2(x_l[1], x_l[0])))
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, -z_l[2]))))
    cov = np.full((4, 4), np.nan)
    for u in range(6):
        for v in range(6):
            if not math.isfinite(cov6[u, v]):
                return err, tilt, cov
    # With R <- exp(omega) R and t <- t + dt the origin p_T = t - R o moves by
    # dt - omega x (R o) = dt + [R o]_x omega, and e_xyz = 100 R_LC (p_T - gear_c).
    jac = np.zeros((4, 6))
    for i in range(3):
        a0 = 100.0 * r_lc[i, 0]
        a1 = 100.0 * r_lc[i, 1]
        a2 = 100.0 * r_lc[i, 2]
        # (A [ro]_x)[i, :] with [v]_x = [[0, -v2, v1], [v2, 0, -v0], [-v1, v0, 0]]
        jac[i, 0] = a1 * ro[2] - a2 * ro[1]
        jac[i, 1] = -a0 * ro[2] + a2 * ro[0]
        jac[i, 2] = a0 * ro[1] - a1 * ro[0]
        jac[i, 3] = a0
        jac[i, 4] = a1
        jac[i, 5] = a2
    den = x_l[0] * x_l[0] + x_l[1] * x_l[1]
    if den > 1e-12:
        # psi = atan2(x_L1, x_L0), x_L = R_LC R[:, 0]; d R[:, 0] = omega x R[:, 0]
        # = -[R[:, 0]]_x omega, so d x_L = -R_LC [R[:, 0]]_x omega.
        g0 = -x_l[1] / den
        g1 = x_l[0] / den
        c0, c1, c2 = rot[0, 0], rot[1, 0], rot[2, 0]
        for j in range(3):
            # column j of -R_LC [c]_x, rows 0 and 1
            if j == 0:
                m0 = -(r_lc[0, 1] * c2 - r_lc[0, 2] * c1)
                m1 = -(r_lc[1, 1] * c2 - r_lc[1, 2] * c1)
            elif j == 1:
                m0 = -(-r_lc[0, 0] * c2 + r_lc[0, 2] * c0)
                m1 = -(-r_lc[1, 0] * c2 + r_lc[1, 2] * c0)
            else:
                m0 = -(r_lc[0, 0] * c1 - r_lc[0, 1] * c0)
                m1 = -(r_lc[1, 0] * c1 - r_lc[1, 1] * c0)
            jac[3, j] = math.degrees(g0 * m0 + g1 * m1)
    tmp = np.zeros((4, 6))
    for i in range(4):
        for v in range(6):
            s = 0.0
            for u in range(6):
                s += jac[i, u] * cov6[u, v]
            tmp[i, v] = s
    for i in range(4):
        for j in range(4):
            s = 0.0
            for v in range(6):
                s += tmp[i, v] * jac[j, v]
            cov[i, j] = s
    for i in range(4):
        for j in range(i + 1, 4):
            m = 0.5 * (cov[i, j] + cov[j, i])
            cov[i, j] = m
            cov[j, i] = m
    return err, tilt, cov


@njit(cache=True, nogil=True)
def marker_error_terms(
    obj: np.ndarray,
    rot: np.ndarray,
    tvec: np.ndarray,
    xy: np.ndarray,
    sigma_px: float,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
    offset: np.ndarray,
    r_lc: np.ndarray,
    gear_c: np.ndarray,
) -> tuple[np.ndarray, float, np.ndarray]:  # pragma: no cover - compiled
    """The pose's covariance from its corners (``pose._covariance``) carried into the error:
    (error (x, y, z cm, psi deg), tilt deg, 4x4 covariance, NaNs if not finite)."""
    cov6 = _covariance(obj, rot, tvec, xy, sigma_px, k, d, r_max, fisheye)
    return _error_terms(rot, tvec, offset, r_lc, gear_c, cov6)
