"""Camera calibration from views of a board: which views to keep, what is still missing, the fit.

``CalibrationSession`` takes frames one by one (a live camera, a video, a folder), finds the
board, rejects blurred and duplicate views, and keeps track of coverage: which cells of an
image grid have board corners and which tilts of the board were seen. ``missing()`` says in
words what is still needed, which is what the command prints on a set that is too small.
``calibrate_views`` runs OpenCV's calibration for the pinhole (``cv2.calibrateCameraExtended``,
with its standard deviations) or fisheye model (``cv2.fisheye.calibrate``; standard deviations
from the Jacobian of ``cv2.fisheye.projectPoints``, since OpenCV returns none).

WHY coverage and tilt are required, not advised: a wide lens calibrated from views in the
middle of the image extrapolates its distortion badly toward the border, exactly where the
nested target is when the drone is off to the side; and without tilted views the focal length
is barely observable (a fronto-parallel board trades focal length for distance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from groundstation.errors import GroundStationError
from groundstation.vision.board import BoardDetector, BoardSpec, BoardView
from groundstation.vision.calibration import CameraCalibration, LensModel

Verdict = Literal["kept", "no board", "too few corners", "blurred", "duplicate"]

#: Tilt directions a set must contain, named by the board edge turned away from the camera.
TILT_DIRECTIONS = ("top", "bottom", "left", "right")


class CalibrationRunError(GroundStationError, RuntimeError):
    """The views do not allow a calibration (the message says what is missing)."""


@dataclass(frozen=True)
class Requirements:
    min_views: int = 15
    grid_cols: int = 4
    grid_rows: int = 3
    #: Corners one view must put in a grid cell for that cell to count as covered.
    min_corners_per_cell: int = 3
    #: Board tilt (deg) from facing the camera above which a view counts as tilted.
    tilt_deg: float = 20.0
    #: Views tilted each way (TILT_DIRECTIONS) the set must have.
    min_views_per_tilt: int = 1
    #: Blur (edge sigma, px, ``BoardDetector.edge_blur_px``) above which a view is rejected.
    #: Rendered views measure 0.73-0.86 px sharp and 0.98-1.16 px with a 1.2 px Gaussian blur
    #: added; ChArUco markers of the default board at 30 cm stop being found from ~1.5 px.
    max_blur_px: float = 1.0
    #: A view none of whose shared corners moved more than this (fraction of the image
    #: diagonal) from a kept view is a duplicate.
    duplicate_fraction: float = 0.01
    min_corners: int = 8


@dataclass
class KeptView:
    view: BoardView
    tilt_deg: float
    tilt_direction: str | None
    blur_px: float
    label: str = ""


@dataclass
class CalibrationSession:
    """Views of one board at one image size, with their coverage."""

    board: BoardSpec
    size: tuple[int, int]  # (width, height) px
    requirements: Requirements = field(default_factory=Requirements)
    views: list[KeptView] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.detector = BoardDetector(self.board, self.requirements.min_corners)
        r = self.requirements
        self.cell_hits = np.zeros((r.grid_rows, r.grid_cols), int)
        w, h = self.size
        f = 0.5 * w  # rough pinhole guess (90 deg across) for the tilt only
        self._guess_k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])

    # ---- adding views --------------------------------------------------------------------
    def add(self, gray: np.ndarray, label: str = "") -> tuple[Verdict, str]:
        """Judge one frame; keep it if it is a new, sharp view of the board."""
        h, w = gray.shape[:2]
        if (w, h) != tuple(self.size):
            raise CalibrationRunError(
                f"{label or 'frame'} is {w}x{h} px, the session {self.size[0]}x{self.size[1]}: "
                "calibrate one resolution at a time"
            )
        view = self.detector.detect(gray)
        if view is None:
            return self._reject("no board", "no board found")
        if len(view) < self.requirements.min_corners:
            return self._reject("too few corners", f"{len(view)} corners")
        blur = self.detector.edge_blur_px(gray, view)
        if math.isfinite(blur) and blur > self.requirements.max_blur_px:
            return self._reject(
                "blurred", f"edges blurred {blur:.2f} px > {self.requirements.max_blur_px:g}"
            )
        dup = self._duplicate_of(view)
        if dup is not None:
            return self._reject("duplicate", f"same view as {dup}")
        tilt, direction = self._tilt(view)
        self.views.append(KeptView(view, tilt, direction, blur, label))
        for r, c in self._cells_of(view):
            self.cell_hits[r, c] += 1
        what = f"{len(view)} corners, tilt {tilt:.0f} deg" + (f" {direction}" if direction else "")
        return "kept", what + (f", blur {blur:.2f} px" if math.isfinite(blur) else "")

    def _reject(self, verdict: Verdict, why: str) -> tuple[Verdict, str]:
        self.rejected[verdict] = self.rejected.get(verdict, 0) + 1
        return verdict, why

    def _duplicate_of(self, view: BoardView) -> str | None:
        limit = self.requirements.duplicate_fraction * math.hypot(*self.size)
        for i, kept in enumerate(self.views):
            common, a, b = np.intersect1d(kept.view.ids, view.ids, return_indices=True)
            if len(common) < 0.5 * min(len(view), len(kept.view)):
                continue
            shift = np.linalg.norm(kept.view.image_px[a] - view.image_px[b], axis=1)
            if float(np.max(shift)) < limit:
                return kept.label or f"view {i + 1}"
        return None

    def _tilt(self, view: BoardView) -> tuple[float, str | None]:
        """Board tilt from facing the camera (rough pinhole guess) and which edge turned away."""
        ok, rvec, _ = cv2.solvePnP(
            view.object_m, view.image_px, self._guess_k, None, flags=cv2.SOLVEPNP_IPPE
        )
        if not ok:
            return 0.0, None
        r = cv2.Rodrigues(rvec)[0]
        normal = r[:, 2]  # board z (into the board) in the camera
        tilt = math.degrees(math.acos(min(1.0, abs(float(normal[2])))))
        if tilt < self.requirements.tilt_deg:
            return tilt, None
        # Which board edge is farther: the board's own x / y axes in the camera tell.
        x_b, y_b = r[:, 0], r[:, 1]
        away_x = float(x_b[2])  # > 0: the right edge (+x_B) is farther
        away_y = float(y_b[2])  # > 0: the bottom edge (+y_B) is farther
        if abs(away_x) >= abs(away_y):
            return tilt, "right" if away_x > 0 else "left"
        return tilt, "bottom" if away_y > 0 else "top"

    def _cells_of(self, view: BoardView) -> list[tuple[int, int]]:
        r = self.requirements
        w, h = self.size
        cols = np.clip((view.image_px[:, 0] / w * r.grid_cols).astype(int), 0, r.grid_cols - 1)
        rows = np.clip((view.image_px[:, 1] / h * r.grid_rows).astype(int), 0, r.grid_rows - 1)
        counts = np.zeros((r.grid_rows, r.grid_cols), int)
        np.add.at(counts, (rows, cols), 1)
        return [tuple(rc) for rc in np.argwhere(counts >= r.min_corners_per_cell)]

    # ---- progress ---------------------------------------------------------------------------
    def tilt_counts(self) -> dict[str, int]:
        counts = dict.fromkeys(TILT_DIRECTIONS, 0)
        for v in self.views:
            if v.tilt_direction:
                counts[v.tilt_direction] += 1
        return counts

    def missing(self) -> list[str]:
        """What the set still lacks, in words; empty when it is enough to calibrate."""
        r = self.requirements
        out = []
        more = r.min_views - len(self.views)
        if more > 0:
            out.append(
                f"{more} more view{'s' if more > 1 else ''} (have {len(self.views)}, need {r.min_views})"
            )
        empty = [self.cell_name(rr, cc) for rr, cc in np.argwhere(self.cell_hits == 0)]
        if empty:
            out.append("board corners in the image regions: " + ", ".join(empty))
        lacking = [d for d, n in self.tilt_counts().items() if n < r.min_views_per_tilt]
        if lacking:
            out.append(
                f"views tilted more than {r.tilt_deg:g} deg with the "
                + ", ".join(f"{d} edge" for d in lacking)
                + " turned away"
            )
        return out

    def cell_name(self, row: int, col: int) -> str:
        r = self.requirements
        vert = (
            ["top", "middle", "bottom"]
            if r.grid_rows == 3
            else [f"row {i + 1}" for i in range(r.grid_rows)]
        )
        if r.grid_cols == 4:
            horiz = ["left", "centre-left", "centre-right", "right"]
        elif r.grid_cols == 3:
            horiz = ["left", "centre", "right"]
        else:
            horiz = [f"column {i + 1}" for i in range(r.grid_cols)]
        return f"{vert[row]} {horiz[col]}"

    def progress(self) -> str:
        """A few lines: views kept and rejected, tilts, and the coverage grid (# = covered)."""
        rej = ", ".join(f"{n} {k}" for k, n in sorted(self.rejected.items())) or "none"
        tilts = " ".join(f"{k} {n}" for k, n in self.tilt_counts().items())
        lines = [
            (
                f"views kept {len(self.views)}/{self.requirements.min_views} (rejected: {rej}); "
                f"tilted: {tilts}"
            )
        ]
        for row in self.cell_hits:
            lines.append("  coverage |" + "".join("#" if n else "." for n in row) + "|")
        return "\n".join(lines)


# ---- the fit ----------------------------------------------------------------------------------

PINHOLE_PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
FISHEYE_PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")


@dataclass
class CalibrationResult:
    calibration: CameraCalibration
    rms_px: float
    per_view_rms_px: list[float]
    std_dev: dict[str, float]  # parameter -> one standard deviation
    views: int
    corners: int
    outliers: int = 0  # corners removed as off the first fit

    def as_dict(self) -> dict[str, Any]:
        cal = self.calibration
        return {
            "model": cal.model,
            "image_width": cal.width_px,
            "image_height": cal.height_px,
            "camera_matrix": cal.camera_matrix.tolist(),
            "distortion_coefficients": cal.dist_coeffs.tolist(),
            "rms_reprojection_error_px": self.rms_px,
            "per_view_rms_px": self.per_view_rms_px,
            "std_dev": self.std_dev,
            "views": self.views,
            "corners": self.corners,
            "outliers_removed": self.outliers,
        }

    def format(self) -> str:
        cal = self.calibration
        names = FISHEYE_PARAMS if cal.is_fisheye else PINHOLE_PARAMS
        values = [cal.fx, cal.fy, cal.cx, cal.cy, *cal.dist_coeffs.tolist()]
        lines = [
            (
                f"{cal.model} model from {self.views} views ({self.corners} corners, "
                f"{self.outliers} outlying removed): "
                f"RMS reprojection error {self.rms_px:.3f} px (worst view "
                f"{max(self.per_view_rms_px):.3f} px)"
            ),
            f"  {cal.describe()}",
        ]
        for name, value in zip(names, values):
            sd = self.std_dev.get(name)
            lines.append(
                f"  {name:>3} = {value:12.6g}" + (f"  +- {sd:.3g}" if sd is not None else "")
            )
        return "\n".join(lines)


#: Outlier pass: a corner whose residual exceeds this many times the fit's RMS (and
#: OUTLIER_MIN_PX) is dropped and the fit repeated, up to OUTLIER_ROUNDS times.
OUTLIER_SIGMAS = 3.0
OUTLIER_MIN_PX = 0.5
OUTLIER_ROUNDS = 3


def calibrate_views(
    views: list[BoardView], size: tuple[int, int], model: LensModel = "pinhole"
) -> CalibrationResult:
    """OpenCV's calibration of ``views`` for ``model``; raises CalibrationRunError if it fails.

    Corners far off the first fit (a misplaced corner, e.g. where the board leaves the image)
    are removed and the fit repeated; ``CalibrationResult.outliers`` counts them.
    """
    if len(views) < 3:
        raise CalibrationRunError(f"{len(views)} views: at least 3 are needed to calibrate")
    obj = [v.object_m.astype(np.float64).reshape(-1, 1, 3) for v in views]
    img = [v.image_px.astype(np.float64).reshape(-1, 1, 2) for v in views]
    fit = _fisheye if model == "fisheye" else _pinhole
    removed = 0
    for _ in range(OUTLIER_ROUNDS):
        result, residuals = fit(obj, img, size)
        limit = max(OUTLIER_MIN_PX, OUTLIER_SIGMAS * result.rms_px)
        keep = [r <= limit for r in residuals]
        if all(k.all() for k in keep):
            break
        obj2, img2 = [], []
        for o, i, k in zip(obj, img, keep):
            removed += int((~k).sum())
            if k.sum() >= 6:
                obj2.append(o[k])
                img2.append(i[k])
        obj, img = obj2, img2
        if len(obj) < 3:
            raise CalibrationRunError("too few views left after removing outlying corners")
    result.outliers = removed
    return result


def _pinhole(
    obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int]
) -> tuple[CalibrationResult, list[np.ndarray]]:
    obj32 = [o.astype(np.float32) for o in obj]
    img32 = [i.astype(np.float32) for i in img]
    try:
        rms, k, d, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
            obj32,
            img32,
            size,
            None,  # type: ignore[call-overload]  # OpenCV allocates K and D
            None,
        )
    except cv2.error as exc:
        raise CalibrationRunError(f"OpenCV calibrateCamera failed: {exc}") from None
    residuals = []
    for o, i, rv, tv in zip(obj, img, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, rv, tv, k, d)
        residuals.append(np.hypot(*(proj.reshape(-1, 2) - i.reshape(-1, 2)).T))
    d = np.asarray(d, float).reshape(-1)[:5]
    std = np.asarray(std_in, float).reshape(-1)
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    cal = CameraCalibration(k, d, size[0], size[1], "pinhole")
    result = CalibrationResult(
        cal,
        float(rms),
        [float(e) for e in np.asarray(per_view).reshape(-1)],
        {n: float(s) for n, s in zip(names, std)},
        len(obj),
        int(sum(len(o) for o in obj)),
    )
    return result, residuals


def _fisheye(
    obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int]
) -> tuple[CalibrationResult, list[np.ndarray]]:
    flags = (
        cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC
        | cv2.fisheye.CALIB_FIX_SKEW
        | cv2.fisheye.CALIB_CHECK_COND
    )
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    obj, img = list(obj), list(img)
    w, h = size
    k0 = np.array([[0.5 * w, 0, w / 2], [0, 0.5 * w, h / 2], [0, 0, 1.0]])
    while True:
        try:
            rms, k, d, rvecs, tvecs = cv2.fisheye.calibrate(
                obj, img, size, k0.copy(), np.zeros(4), flags=flags, criteria=criteria
            )
            break
        except cv2.error as exc:
            # CALIB_CHECK_COND names the ill-conditioned view ("... input array N"): drop it.
            bad = _bad_view_index(str(exc))
            if bad is None or len(obj) <= 4:
                raise CalibrationRunError(f"OpenCV fisheye.calibrate failed: {exc}") from None
            del obj[bad], img[bad]
    d = np.asarray(d, float).reshape(-1)
    rvecs = [np.asarray(r, float).reshape(3) for r in rvecs]
    tvecs = [np.asarray(t, float).reshape(3) for t in tvecs]
    k, d, rvecs, tvecs = _refine_fisheye(obj, img, np.asarray(k, float), d, rvecs, tvecs)
    res, jmat, per_view = _fisheye_jacobian(obj, img, k, d, rvecs, tvecs)
    residuals = np.split(res, np.cumsum([2 * len(o) for o in obj])[:-1])
    n_views = len(obj)
    rms = float(np.sqrt(np.mean(res.reshape(-1, 2) ** 2) * 2))
    dof = max(1, len(res) - jmat.shape[1])
    sigma2 = float(res @ res) / dof
    try:
        cov = np.linalg.inv(jmat.T @ jmat) * sigma2
        std = np.sqrt(np.clip(np.diag(cov)[:8], 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(8, np.nan)
    cal = CameraCalibration(k, d, size[0], size[1], "fisheye")
    result = CalibrationResult(
        cal,
        float(rms),
        per_view,
        {n: float(s) for n, s in zip(FISHEYE_PARAMS, std)},
        n_views,
        int(sum(len(o) for o in obj)),
    )
    return result, [np.hypot(*r.reshape(-1, 2).T) for r in residuals]


def _fisheye_jacobian(
    obj: list[np.ndarray],
    img: list[np.ndarray],
    k: np.ndarray,
    d: np.ndarray,
    rvecs: list[np.ndarray],
    tvecs: list[np.ndarray],
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Residuals (projected - seen), their Jacobian in (fx fy cx cy k1..k4, per view rvec tvec)
    and the per-view RMS, from ``cv2.fisheye.projectPoints``."""
    n_views = len(obj)
    res_parts, jac_rows, per_view = [], [], []
    for i, (o, p) in enumerate(zip(obj, img)):
        proj, jac = cv2.fisheye.projectPoints(o, rvecs[i], tvecs[i], k, d)
        r = (proj.reshape(-1, 2) - p.reshape(-1, 2)).reshape(-1)
        per_view.append(float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, axis=1)))))
        res_parts.append(r)
        # Jacobian columns (OpenCV fisheye.cpp, JacobianRow): f(2) c(2) alpha(1) k(4) om(3) T(3)
        jac = np.asarray(jac, float)
        rows = np.zeros((len(r), 8 + 6 * n_views))
        rows[:, 0:4] = jac[:, 0:4]
        rows[:, 4:8] = jac[:, 5:9]
        rows[:, 8 + 6 * i : 14 + 6 * i] = jac[:, 9:15]
        jac_rows.append(rows)
    return np.concatenate(res_parts), np.vstack(jac_rows), per_view


def _refine_fisheye(
    obj: list[np.ndarray],
    img: list[np.ndarray],
    k: np.ndarray,
    d: np.ndarray,
    rvecs: list[np.ndarray],
    tvecs: list[np.ndarray],
    iterations: int = 30,
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Levenberg-Marquardt on every parameter from ``cv2.fisheye.calibrate``'s answer.

    WHY: OpenCV's fisheye calibration alternates intrinsics and extrinsics and stops short of
    the joint minimum; on rendered views of the shipped 110 deg lens it left the focal
    lengths 0.16 % high and the lens 0.3 px off. The joint refinement removes that.
    """

    def unpack(
        x: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
        kk = np.array([[x[0], 0.0, x[2]], [0.0, x[1], x[3]], [0.0, 0.0, 1.0]])
        ext = x[8:].reshape(-1, 6)
        return kk, x[4:8].copy(), [e[:3].copy() for e in ext], [e[3:].copy() for e in ext]

    x = np.concatenate(
        [[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], d, *[np.r_[r, t] for r, t in zip(rvecs, tvecs)]]
    )
    res, jac, _ = _fisheye_jacobian(obj, img, *unpack(x))
    cost = float(res @ res)
    lam = 1e-3
    for _ in range(iterations):
        jtj = jac.T @ jac
        g = jac.T @ res
        try:
            step = np.linalg.solve(jtj + lam * np.diag(np.diag(jtj)), -g)
        except np.linalg.LinAlgError:
            break
        x_new = x + step
        try:
            res_new, jac_new, _ = _fisheye_jacobian(obj, img, *unpack(x_new))
        except cv2.error:
            lam *= 10
            continue
        cost_new = float(res_new @ res_new)
        if cost_new < cost:
            done = cost - cost_new < 1e-12 * cost
            x, res, jac, cost = x_new, res_new, jac_new, cost_new
            lam = max(lam / 10, 1e-9)
            if done:
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    return unpack(x)


def _bad_view_index(message: str) -> int | None:
    import re

    match = re.search(r"input array (\d+)", message)
    return int(match.group(1)) if match else None


def lens_difference_px(
    a: CameraCalibration, b: CameraCalibration, step_px: int = 8, *, align: bool = False
) -> float:
    """RMS pixel distance between where two lenses image the same rays, over the image.

    Rays through a grid of ``a``'s pixels (every ``step_px``) are projected with ``b``; the
    RMS of the distances is how far apart the two models put a point anywhere in the frame.
    With ``align`` the rays are first turned by the small rotation that best lines the two
    models up: a calibration fixes the camera frame only up to such a rotation (it trades
    against the principal point and every view's pose), so the aligned figure is the
    difference in the lens's shape (distortion and focal length) alone.
    """
    w, h = a.size
    u, v = np.meshgrid(np.arange(0, w, step_px) + 0.5, np.arange(0, h, step_px) + 0.5)
    px = np.column_stack([u.ravel(), v.ravel()])
    rays = a.pixel_rays(px)
    ok = np.all(np.isfinite(rays), axis=1)
    rays, px = rays[ok], px[ok]

    def residual(rvec: np.ndarray) -> np.ndarray:
        back = b.project_points(rays @ cv2.Rodrigues(rvec)[0].T)
        return np.asarray(back - px).reshape(-1)

    rvec = np.zeros(3)
    if align:
        for _ in range(10):  # Gauss-Newton on the three rotation angles
            r0 = residual(rvec)
            good = np.isfinite(r0)
            jac = np.column_stack([(residual(rvec + 1e-6 * e) - r0) / 1e-6 for e in np.eye(3)])
            good &= np.all(np.isfinite(jac), axis=1)
            step = np.linalg.lstsq(jac[good], -r0[good], rcond=None)[0]
            rvec = rvec + step
            if np.linalg.norm(step) < 1e-10:
                break
    err = residual(rvec).reshape(-1, 2)
    good = np.all(np.isfinite(err), axis=1)
    if not good.any():
        return float("inf")
    return float(np.sqrt(np.mean(np.sum(err[good] ** 2, axis=1))))
