"""Camera calibration: the lens model, its files, and the per-pixel rays the renderer uses.

Two lens models, both as OpenCV defines them, because small FPV cameras are wide-angle:

* ``pinhole``: OpenCV's standard model, ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4]]]``
  (plumb_bob = 5, rational_polynomial = 8, thin prism = 12 coefficients). Five coefficients
  cannot describe a lens much beyond ~100 deg: the polynomial folds back inside the image.
* ``fisheye``: OpenCV's ``cv2.fisheye`` (Kannala-Brandt) model, ``theta_d = theta (1 + k1
  theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, ROS ``equidistant``.

The forward model is written out in numpy (checked against ``cv2.projectPoints`` and
``cv2.fisheye.projectPoints`` by the tests) so that projection and undistortion are exact
inverses of each other, including where OpenCV's own iterative undistortion does not converge
(the strongly distorted border of a wide lens). Points the model cannot image (behind the
camera, or past the radius where the distortion polynomial stops being monotonic) project to
NaN instead of folding back into the picture.

Files: OpenCV FileStorage YAML/XML/JSON as written by OpenCV's calibration sample
(``camera_matrix``, ``distortion_coefficients``, ``image_width``, ``image_height``,
``fisheye_model``) and ROS ``camera_calibration`` YAML (``camera_matrix: {rows, cols, data}``,
``distortion_model``). See docs/camera.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np

from groundstation.errors import GroundStationError

LensModel = Literal["pinhole", "fisheye"]

#: Coefficient counts OpenCV's standard model accepts (14 = tilted sensor, not supported).
PINHOLE_COEFF_COUNTS = (4, 5, 8, 12)
FISHEYE_COEFF_COUNT = 4

#: ROS ``distortion_model`` names and the lens model they mean.
ROS_DISTORTION_MODELS: dict[str, LensModel] = {
    "plumb_bob": "pinhole",
    "rational_polynomial": "pinhole",
    "equidistant": "fisheye",
    "fisheye": "fisheye",
}


class CalibrationError(GroundStationError, ValueError):
    """A calibration that cannot be used, or a frame it does not fit (names file and key)."""


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """Intrinsics of one camera at one resolution.

    Pixel coordinates follow OpenCV: integer ``(u, v)`` is the centre of pixel column u, row v.
    Normalised coordinates are ``(x/z, y/z)`` of a point in the camera frame C.
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    width_px: int
    height_px: int
    model: LensModel = "pinhole"
    source: Path | None = None
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        k = np.array(self.camera_matrix, dtype=float)
        d = np.array(self.dist_coeffs, dtype=float).reshape(-1)
        where = str(self.source) if self.source else "<calibration>"
        if k.shape != (3, 3) or not np.all(np.isfinite(k)):
            raise CalibrationError(
                f"{where}: camera_matrix must be a finite 3x3 matrix, got {k.shape}"
            )
        if (
            k[0, 0] <= 0
            or k[1, 1] <= 0
            or abs(k[2, 2] - 1.0) > 1e-9
            or np.any(k[[1, 2, 2], [0, 0, 1]])
        ):
            raise CalibrationError(
                f"{where}: camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with "
                f"fx, fy > 0, got {k.tolist()}"
            )
        if self.model not in ("pinhole", "fisheye"):
            raise CalibrationError(
                f"{where}: lens model must be 'pinhole' or 'fisheye', got {self.model!r}"
            )
        if not np.all(np.isfinite(d)):
            raise CalibrationError(
                f"{where}: distortion_coefficients must be finite, got {d.tolist()}"
            )
        if self.model == "fisheye":
            if d.size == 0:
                d = np.zeros(4)
            if d.size != FISHEYE_COEFF_COUNT:
                raise CalibrationError(
                    f"{where}: distortion_coefficients: the fisheye model takes 4 (k1..k4), got {d.size}"
                )
        else:
            if d.size == 0:
                d = np.zeros(5)
            if d.size == 14 and not np.any(d[12:]):
                d = d[:12]
            if d.size not in PINHOLE_COEFF_COUNTS:
                raise CalibrationError(
                    f"{where}: distortion_coefficients: the standard model takes 4, 5, 8 or 12 "
                    f"coefficients (tilted-sensor terms are not supported), got {d.size}"
                )
        if int(self.width_px) <= 0 or int(self.height_px) <= 0:
            raise CalibrationError(
                f"{where}: image_width/image_height must be positive, got {self.width_px}x{self.height_px}"
            )
        k.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        if self.max_valid_radius < 0.05:
            raise CalibrationError(
                f"{where}: distortion_coefficients {d.tolist()} fold back within "
                f"{self.max_valid_radius:.3f} of the axis: not a usable lens"
            )

    # ----------------------------------------------------------------------------- basics
    @property
    def name(self) -> str:
        return str(self.source) if self.source else "<calibration>"

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels, the order OpenCV's functions take."""
        return self.width_px, self.height_px

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    @property
    def is_fisheye(self) -> bool:
        return self.model == "fisheye"

    def check_frame(self, image: np.ndarray) -> None:
        """Raise if ``image`` is not the size this calibration was made for.

        A frame of another size would give a silently wrong pose (wrong focal length and
        principal point in pixels), so this is an error, not a rescale.
        """
        shape = np.shape(image)
        if len(shape) < 2:
            raise CalibrationError(f"{self.name}: frame is not an image (shape {shape})")
        h, w = int(shape[0]), int(shape[1])
        if (w, h) != (self.width_px, self.height_px):
            raise CalibrationError(
                f"frame is {w}x{h} px but calibration {self.name} is for "
                f"{self.width_px}x{self.height_px} px; recalibrate at this resolution or set the "
                "camera to the calibrated size"
            )

    def scaled(self, factor: float) -> CameraCalibration:
        """The same lens at ``factor`` times the resolution (e.g. 0.5 for a half-size frame).

        Uses OpenCV's pixel-centre convention: ``u' = factor (u + 0.5) - 0.5``.
        """
        if factor <= 0:
            raise CalibrationError(f"{self.name}: scale factor must be positive, got {factor}")
        w, h = self.width_px * factor, self.height_px * factor
        if abs(w - round(w)) > 1e-9 or abs(h - round(h)) > 1e-9:
            raise CalibrationError(
                f"{self.name}: {factor} x {self.width_px}x{self.height_px} is not whole pixels"
            )
        k = self.camera_matrix.copy()
        k[0, :2] *= factor
        k[1, 1] *= factor
        k[0, 2] = factor * (k[0, 2] + 0.5) - 0.5
        k[1, 2] = factor * (k[1, 2] + 0.5) - 0.5
        return CameraCalibration(
            k, self.dist_coeffs.copy(), round(w), round(h), self.model, self.source
        )

    # ----------------------------------------------------------------------------- model
    def _radial_profile(self, r: np.ndarray) -> np.ndarray:
        """Distorted radius of an undistorted one along a ray, ignoring tangential terms.

        Pinhole: ``r`` is tan(angle) (normalised radius). Fisheye: ``r`` is the angle theta.
        """
        d = self.dist_coeffs
        r2 = r * r
        if self.is_fisheye:
            k1, k2, k3, k4 = d
            fisheye: np.ndarray = r * (1 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4))))
            return fisheye
        k = np.zeros(8)
        k[: min(8, d.size)] = d[:8]
        k1, k2, _, _, k3, k4, k5, k6 = k
        num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        rational: np.ndarray = r * num / den
        return rational

    @cached_property
    def max_valid_radius(self) -> float:
        """Largest undistorted radius the model images one-to-one.

        Pinhole: normalised radius (tan of the off-axis angle); fisheye: the angle theta in
        radians (at most pi). Past it the distortion polynomial turns back, so such points
        would wrongly land inside the image; projection returns NaN for them instead.
        """
        if self.is_fisheye:
            r = np.linspace(0.0, math.pi, 200001)
        else:
            r = np.linspace(0.0, 50.0, 500001)
        with np.errstate(all="ignore"):
            f = self._radial_profile(r)
        if not self.is_fisheye:
            k = np.zeros(8)
            k[: min(8, self.dist_coeffs.size)] = self.dist_coeffs[:8]
            r2 = r * r
            den = 1 + r2 * (k[5] + r2 * (k[6] + r2 * k[7]))
            f = np.where(den > 0, f, np.nan)
        step = np.diff(f)
        bad = ~(step > 0)
        if not bad.any():
            return float(r[-1])
        return float(r[int(np.argmax(bad))])

    def _distort_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Pinhole only: undistorted normalised (N,2) -> distorted normalised (N,2)."""
        d = np.zeros(12)
        d[: self.dist_coeffs.size] = self.dist_coeffs
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        r4 = r2 * r2
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
        return np.column_stack([xd, yd])

    def _to_pixels(self, xd: np.ndarray) -> np.ndarray:
        k = self.camera_matrix
        u = k[0, 0] * xd[:, 0] + k[0, 1] * xd[:, 1] + k[0, 2]
        v = k[1, 1] * xd[:, 1] + k[1, 2]
        return np.column_stack([u, v])

    def _from_pixels(self, px: np.ndarray) -> np.ndarray:
        k = self.camera_matrix
        yd = (px[:, 1] - k[1, 2]) / k[1, 1]
        xd = (px[:, 0] - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        return np.column_stack([xd, yd])

    def project_points(self, points_c_m: np.ndarray) -> np.ndarray:
        """Camera-frame points (N,3) -> distorted pixels (N,2); NaN where the lens cannot see.

        The same mapping as ``cv2.projectPoints`` / ``cv2.fisheye.projectPoints`` with
        rvec = tvec = 0, except that points behind the camera or past
        :attr:`max_valid_radius` give NaN rather than a folded-back pixel.
        """
        p = np.asarray(points_c_m, dtype=float).reshape(-1, 3)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        rho = np.hypot(x, y)
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.is_fisheye:
                theta = np.arctan2(rho, z)
                theta_d = self._radial_profile(theta)
                scale = np.where(rho > 1e-15, theta_d / rho, 1.0 / np.where(z > 0, z, np.nan))
                xd = np.column_stack([x * scale, y * scale])
                valid = (theta < self.max_valid_radius) & (rho + np.abs(z) > 0)
            else:
                xy = np.column_stack([x / z, y / z])
                xd = self._distort_normalized(xy)
                valid = (z > 0) & (rho / np.where(z > 0, z, 1.0) < self.max_valid_radius)
        out = self._to_pixels(xd)
        out[~valid] = np.nan
        return out

    def project_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Undistorted normalised coordinates (N,2) -> distorted pixels (N,2)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return self.project_points(np.column_stack([xy, np.ones(len(xy))]))

    # ----------------------------------------------------------------------------- inverse
    @cached_property
    def _radial_inverse_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(distorted radius, undistorted radius) samples over the valid range, for np.interp."""
        r_max = self.max_valid_radius
        r = np.linspace(0.0, r_max, 20001)
        return self._radial_profile(r), r

    def _undistort_radius(self, rd: np.ndarray) -> np.ndarray:
        """Invert the radial profile (monotonic on the valid range); NaN past its end."""
        table_d, table_r = self._radial_inverse_table
        r = np.interp(rd, table_d, table_r)
        for _ in range(4):  # Newton polish of the table's linear interpolation
            h = 1e-7 * np.maximum(r, 1e-3)
            f = self._radial_profile(r) - rd
            df = (self._radial_profile(r + h) - self._radial_profile(r - h)) / (2 * h)
            r = r - f / np.where(np.abs(df) > 1e-12, df, 1e-12)
        r = np.where(rd > table_d[-1], np.nan, np.maximum(r, 0.0))
        return r

    def pixel_rays(self, px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> unit rays in C (N,3); NaN where no ray images there.

        Works past 90 deg off axis (fisheye lenses wider than 180 deg), unlike normalised
        coordinates.
        """
        px = np.asarray(px, dtype=float).reshape(-1, 2)
        xd = self._from_pixels(px)
        if self.is_fisheye:
            theta_d = np.hypot(xd[:, 0], xd[:, 1])
            theta = self._undistort_radius(theta_d)
            with np.errstate(invalid="ignore", divide="ignore"):
                s = np.where(theta_d > 1e-15, np.sin(theta) / theta_d, 1.0)
            rays = np.column_stack([xd[:, 0] * s, xd[:, 1] * s, np.cos(theta)])
            rays[~np.isfinite(theta)] = np.nan
            return rays
        xy = self._undistort_pinhole(xd)
        rays = np.column_stack([xy, np.ones(len(xy))])
        unit: np.ndarray = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        return unit

    def _undistort_pinhole(self, xd: np.ndarray) -> np.ndarray:
        """Distorted normalised -> undistorted normalised for the standard model (Newton)."""
        rd = np.hypot(xd[:, 0], xd[:, 1])
        r = self._undistort_radius(rd)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(rd > 1e-15, r / rd, 1.0)
        xy = xd * s[:, None]  # exact when there are no tangential or prism terms
        if np.any(self.dist_coeffs[2:4]) or np.any(self.dist_coeffs[8:]):
            ok = np.isfinite(xy[:, 0])
            p = xy[ok]
            target = xd[ok]
            for _ in range(8):
                f = self._distort_normalized(p) - target
                h = 1e-7 * np.maximum(np.abs(p), 1e-3)
                jx = (
                    self._distort_normalized(p + np.column_stack([h[:, 0], 0 * h[:, 0]]))
                    - self._distort_normalized(p - np.column_stack([h[:, 0], 0 * h[:, 0]]))
                ) / (2 * h[:, :1])
                jy = (
                    self._distort_normalized(p + np.column_stack([0 * h[:, 1], h[:, 1]]))
                    - self._distort_normalized(p - np.column_stack([0 * h[:, 1], h[:, 1]]))
                ) / (2 * h[:, 1:])
                det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
                det = np.where(np.abs(det) > 1e-12, det, 1e-12)
                dx = (jy[:, 1] * f[:, 0] - jy[:, 0] * f[:, 1]) / det
                dy = (-jx[:, 1] * f[:, 0] + jx[:, 0] * f[:, 1]) / det
                p = p - np.column_stack([dx, dy])
            residual = (
                np.abs(self._distort_normalized(p) - target).max(axis=1) if len(p) else np.zeros(0)
            )
            p[residual > 1e-9] = np.nan
            p[np.hypot(p[:, 0], p[:, 1]) >= self.max_valid_radius] = np.nan
            xy[ok] = p
        return xy

    def undistort_points(self, px: np.ndarray) -> np.ndarray:
        """Distorted pixels (N,2) -> ideal normalised coordinates (N,2), NaN if not imageable.

        Feed the result to ``cv2.solvePnP`` with an identity camera matrix and no distortion;
        that works the same for both lens models.
        """
        px = np.asarray(px, dtype=float).reshape(-1, 2)
        if self.is_fisheye:
            rays = self.pixel_rays(px)
            with np.errstate(invalid="ignore", divide="ignore"):
                z = np.where(rays[:, 2] > 1e-12, rays[:, 2], np.nan)
                return rays[:, :2] / z[:, None]
        return self._undistort_pinhole(self._from_pixels(px))

    # ----------------------------------------------------------------------------- tables
    def pixel_grid_normalized(self, supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The renderer's ray table: normalised coordinates of every (sub)pixel centre.

        Returns ``(grid, valid)``: ``grid`` is ``(H*s, W*s, 2)`` float32 with the ideal
        normalised coordinates of the centres of an s x s subdivision of each pixel, ``valid``
        a bool mask of where they exist. Computed once per ``supersample`` and cached.
        """
        key = f"grid{supersample}"
        if key not in self._cache:
            s = int(supersample)
            if s < 1:
                raise CalibrationError(f"supersample must be >= 1, got {supersample}")
            u = (np.arange(self.width_px * s) + 0.5) / s - 0.5
            v = (np.arange(self.height_px * s) + 0.5) / s - 0.5
            uu, vv = np.meshgrid(u, v)
            xy = self.undistort_points(np.column_stack([uu.ravel(), vv.ravel()]))
            valid = np.all(np.isfinite(xy), axis=1)
            xy[~valid] = 0.0
            grid = xy.reshape(len(v), len(u), 2).astype(np.float32)
            mask = valid.reshape(len(v), len(u))
            grid.setflags(write=False)
            mask.setflags(write=False)
            self._cache[key] = (grid, mask)
        cached: tuple[np.ndarray, np.ndarray] = self._cache[key]
        return cached

    # ----------------------------------------------------------------------------- field of view
    def _fov_between_deg(self, a_px: tuple[float, float], b_px: tuple[float, float]) -> float:
        """Angle from ray a to the optical axis plus from the axis to ray b.

        Summing the off-axis angles (the principal point lies between a and b) stays right for
        lenses wider than 180 deg, where the angle between the two rays would wrap.
        """
        rays = self.pixel_rays(np.array([a_px, b_px], dtype=float))
        if not np.all(np.isfinite(rays)):
            return float("nan")
        off_axis = np.arccos(np.clip(rays[:, 2], -1.0, 1.0))
        return math.degrees(float(off_axis.sum()))

    @property
    def horizontal_fov_deg(self) -> float:
        """Angle between the rays through the left and right image edges on the centre row."""
        return self._fov_between_deg((-0.5, self.cy), (self.width_px - 0.5, self.cy))

    @property
    def vertical_fov_deg(self) -> float:
        return self._fov_between_deg((self.cx, -0.5), (self.cx, self.height_px - 0.5))

    @property
    def diagonal_fov_deg(self) -> float:
        return self._fov_between_deg((-0.5, -0.5), (self.width_px - 0.5, self.height_px - 0.5))

    def describe(self) -> str:
        return (
            f"{self.model} lens {self.width_px}x{self.height_px} px, fx={self.fx:.1f} fy={self.fy:.1f} "
            f"cx={self.cx:.1f} cy={self.cy:.1f}, FOV {self.horizontal_fov_deg:.1f} x "
            f"{self.vertical_fov_deg:.1f} deg (diagonal {self.diagonal_fov_deg:.1f})"
        )


# --------------------------------------------------------------------------------- files
def _fail(path: Path, key: str, problem: str) -> CalibrationError:
    return CalibrationError(f"{path}: key {key!r}: {problem}")


def _node_matrix(path: Path, node: Any, key: str) -> np.ndarray:
    """A matrix node in either OpenCV (!!opencv-matrix) or ROS ({rows, cols, data}) form."""
    if node.isMap() and not node.getNode("data").empty() and node.getNode("dt").empty():
        rows, cols, data = node.getNode("rows"), node.getNode("cols"), node.getNode("data")
        if not data.isSeq():
            raise _fail(path, f"{key}.data", "must be a list of numbers")
        values = [data.at(i).real() for i in range(data.size())]
        if rows.empty() or cols.empty():
            return np.array(values, dtype=float)
        r, c = int(rows.real()), int(cols.real())
        if r * c != len(values):
            raise _fail(path, key, f"rows x cols = {r}x{c} but data has {len(values)} values")
        return np.array(values, dtype=float).reshape(r, c)
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())], dtype=float)
    try:
        m = node.mat()
    except Exception:  # noqa: BLE001 - cv2.error / SystemError from a node that is not a matrix
        m = None
    if m is None:
        raise _fail(path, key, "is not a matrix (expected !!opencv-matrix or {rows, cols, data})")
    return np.asarray(m, dtype=float)


def _first_key(fs: Any, names: tuple[str, ...]) -> tuple[str, Any] | None:
    for name in names:
        node = fs.getNode(name)
        if not node.empty():
            return name, node
    return None


def _number(path: Path, node: Any, key: str) -> float:
    if not (node.isInt() or node.isReal()):
        raise _fail(path, key, "must be a number")
    return float(node.real())


def load_calibration(path: Path | str) -> CameraCalibration:
    """Read a calibration from OpenCV FileStorage YAML/XML/JSON or a ROS camera YAML."""
    import cv2

    p = Path(path).expanduser()
    if not p.is_file():
        raise CalibrationError(f"{p}: calibration file not found")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        detail = str(getattr(exc, "__cause__", None) or exc).strip().splitlines()[-1]
        raise CalibrationError(
            f"{p}: not a readable OpenCV/ROS calibration file ({detail})"
        ) from None
    if not fs.isOpened():
        raise CalibrationError(f"{p}: not a readable OpenCV/ROS calibration file")
    try:
        found = _first_key(fs, ("camera_matrix", "cameraMatrix", "K"))
        if found is None:
            raise _fail(p, "camera_matrix", "missing (also looked for cameraMatrix, K)")
        k_key, k_node = found
        k = _node_matrix(p, k_node, k_key)
        if k.size != 9:
            raise _fail(p, k_key, f"must be 3x3, got {k.shape}")
        k = k.reshape(3, 3)

        found = _first_key(fs, ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"))
        if found is None:
            raise _fail(p, "distortion_coefficients", "missing (also looked for dist_coeffs, D)")
        d_key, d_node = found
        d = _node_matrix(p, d_node, d_key).reshape(-1)

        width = height = None
        w_node, h_node = fs.getNode("image_width"), fs.getNode("image_height")
        if not w_node.empty() and not h_node.empty():
            width, height = _number(p, w_node, "image_width"), _number(p, h_node, "image_height")
        else:
            res = fs.getNode("cameraResolution")
            if not res.empty():
                wh = _node_matrix(p, res, "cameraResolution").reshape(-1)
                if wh.size == 2:
                    width, height = float(wh[0]), float(wh[1])
        if width is None or height is None:
            missing = "image_width" if w_node.empty() else "image_height"
            raise _fail(p, missing, "missing (the calibrated image size is required)")
        if width != int(width) or height != int(height) or width <= 0 or height <= 0:
            raise _fail(
                p, "image_width", f"image size must be positive whole pixels, got {width}x{height}"
            )

        model: LensModel = "pinhole"
        fe = fs.getNode("fisheye_model")
        dm = fs.getNode("distortion_model")
        if not fe.empty():
            model = "fisheye" if _number(p, fe, "fisheye_model") else "pinhole"
        elif not dm.empty():
            name = dm.string().strip().lower()
            if name not in ROS_DISTORTION_MODELS:
                raise _fail(
                    p,
                    "distortion_model",
                    f"unknown model {name!r}; known: {', '.join(ROS_DISTORTION_MODELS)}",
                )
            model = ROS_DISTORTION_MODELS[name]
    finally:
        fs.release()
    try:
        return CameraCalibration(k, d, int(width), int(height), model, p)
    except CalibrationError as exc:
        msg = str(exc)
        prefix = f"{p}: "
        raise CalibrationError(msg if msg.startswith(prefix) else prefix + msg) from None


def save_calibration(
    cal: CameraCalibration, path: Path | str, *, extra: dict[str, Any] | None = None
) -> Path:
    """Write OpenCV FileStorage YAML in the layout OpenCV's calibration sample uses.

    ``extra`` adds keys after the required ones (numbers, strings, or numeric lists written as
    matrices), e.g. ``avg_reprojection_error`` and ``calibration_time`` as the sample writes
    them; ``load_calibration`` ignores them. The file is written under a temporary name and
    renamed, so a failed write never leaves half a calibration under the final name.
    """
    import os

    import cv2

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp" + (p.suffix or ".yaml"))
    fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError(f"{p}: cannot write calibration file")
    try:
        fs.writeComment(f"{cal.describe()}; read by groundstation.vision.calibration")
        fs.write("image_width", int(cal.width_px))
        fs.write("image_height", int(cal.height_px))
        fs.write("fisheye_model", 1 if cal.is_fisheye else 0)
        fs.write("camera_matrix", np.asarray(cal.camera_matrix, dtype=np.float64))
        fs.write(
            "distortion_coefficients", np.asarray(cal.dist_coeffs, dtype=np.float64).reshape(-1, 1)
        )
        for key, value in (extra or {}).items():
            if isinstance(value, bool):
                fs.write(key, int(value))
            elif isinstance(value, (int, float, str)):
                fs.write(key, value)
            else:
                fs.write(key, np.asarray(value, dtype=np.float64).reshape(-1, 1))
    finally:
        fs.release()
    os.replace(tmp, p)
    return p


def ros_camera_info_yaml(cal: CameraCalibration, camera_name: str = "fpv") -> str:
    """The calibration as ROS ``camera_calibration`` / ``camera_info_manager`` YAML.

    ``distortion_model`` is ``plumb_bob`` (5 coefficients), ``rational_polynomial`` (8) or
    ``equidistant`` (fisheye); the rectification is the identity and the projection matrix
    ``[K | 0]`` (a monocular camera). ``load_calibration`` reads it back.
    """
    d = np.asarray(cal.dist_coeffs, float).reshape(-1)
    if cal.is_fisheye:
        model = "equidistant"
    elif d.size <= 5:
        model = "plumb_bob"
        d = np.concatenate([d, np.zeros(5 - d.size)])
    elif d.size <= 8:
        model = "rational_polynomial"
        d = np.concatenate([d, np.zeros(8 - d.size)])
    else:
        raise CalibrationError(
            f"{cal.name}: ROS camera_info has no model for {d.size} coefficients (thin prism)"
        )
    k = np.asarray(cal.camera_matrix, float)
    proj = np.hstack([k, np.zeros((3, 1))])

    def matrix(rows: int, cols: int, values: np.ndarray) -> str:
        data = ", ".join(repr(float(x)) for x in np.asarray(values, float).reshape(-1))
        return f"\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]"

    name = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in camera_name) or "camera"
    return (
        f"image_width: {cal.width_px}\n"
        f"image_height: {cal.height_px}\n"
        f"camera_name: {name}\n"
        f"camera_matrix:{matrix(3, 3, k)}\n"
        f"distortion_model: {model}\n"
        f"distortion_coefficients:{matrix(1, d.size, d)}\n"
        f"rectification_matrix:{matrix(3, 3, np.eye(3))}\n"
        f"projection_matrix:{matrix(3, 4, proj)}\n"
    )


def save_ros_calibration(
    cal: CameraCalibration, path: Path | str, camera_name: str = "fpv"
) -> Path:
    """Write :func:`ros_camera_info_yaml` to ``path`` (atomically)."""
    import os

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(ros_camera_info_yaml(cal, camera_name), encoding="utf-8")
    os.replace(tmp, p)
    return p
