"""Finding the nested target's markers in a frame, fast enough to leave the core to the rest.

Two paths, both returning full-resolution sub-pixel corners in OpenCV's corner order:

* **search** (nothing tracked): one ``detectMarkersMultiDict`` pass over the whole frame with
  both dictionaries.
* **window** (a marker's position is known from the last frame or predicted from the other
  marker's pose): detect that marker alone in a small crop around it, downscaled by an integer
  factor so the marker is about ``roi_marker_side_px`` across, with a single adaptive-threshold
  window sized to the marker's cells.

Either way the corners are then refined once at full resolution, and only those four corners.

WHY a one-code dictionary per marker: OpenCV identifies every candidate quad by comparing its
bits with every code of the dictionary in all four rotations, which for DICT_4X4_1000 costs
~150 us per candidate on one core and dominates a whole-frame detection. A dictionary that
holds only the configured code makes "only configured ids accepted" the detector's own rule
and removes that cost. Both OpenCV dictionaries used by the target correct no bit errors at
the default ``errorCorrectionRate`` (0 resp. 1 x 0.6 bits), so a code is accepted only when
it is bit-exact: a look-alike (another id, another dictionary, one flipped bit) never becomes
our marker, exactly as with the full dictionary.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from groundstation.vision.settings import DetectionSettings

#: Corners are refined until they move less than this (px) or after this many iterations.
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.005)


class MarkerSpec(Protocol):
    """What the detector needs to know about a marker (``vision.target.TargetMarker`` fits)."""

    name: str
    dictionary: str
    id: int


@dataclass(frozen=True, slots=True)
class Detection:
    """One accepted marker: full-resolution corners (4, 2) in OpenCV order, and how found."""

    marker: str
    corners_px: np.ndarray
    via: str  # "search" (whole frame) or "window" (tracked / predicted crop)


@dataclass(slots=True)
class DetectResult:
    detections: dict[str, Detection] = field(default_factory=dict)
    rejected: list[str] = field(default_factory=list)  # why a configured marker was dropped
    searched: bool = False  # the whole-frame pass ran


def predefined_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined dictionary by its profile name (e.g. ``DICT_4X4_1000``)."""
    try:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    except AttributeError:
        raise ValueError(f"unknown ArUco dictionary {name!r}") from None


def single_code_dictionary(name: str, marker_id: int) -> cv2.aruco.Dictionary:
    """A dictionary holding only ``marker_id`` of ``name`` with the same bit-error tolerance."""
    full = predefined_dictionary(name)
    count = full.bytesList.shape[0]
    if not 0 <= marker_id < count:
        raise ValueError(f"marker id {marker_id} is not in {name} (ids 0..{count - 1})")
    return cv2.aruco.Dictionary(
        full.bytesList[marker_id : marker_id + 1].copy(), full.markerSize, full.maxCorrectionBits
    )


def _odd(value: float, lo: int = 3) -> int:
    v = max(lo, int(round(value)))
    return v if v % 2 else v + 1


def quad_side_px(corners_px: np.ndarray) -> float:
    """Mean side length of a quad (px)."""
    c = np.asarray(corners_px, float).reshape(4, 2)
    return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


class MarkerDetector:
    """Search and window detection of a fixed set of markers (not thread-safe: one per caller)."""

    def __init__(self, markers: Sequence[MarkerSpec], settings: DetectionSettings) -> None:
        if not markers:
            raise ValueError("no markers configured")
        names = [m.name for m in markers]
        if len(set(names)) != len(names):
            raise ValueError(f"marker names must be unique, got {names}")
        self.settings = settings
        self.markers = list(markers)
        self._dicts = [single_code_dictionary(m.dictionary, m.id) for m in markers]
        self._cells = [d.markerSize + 2 for d in self._dicts]  # cells across incl. black border
        refine = {
            "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        }.get(settings.corner_refinement, cv2.aruco.CORNER_REFINE_NONE)
        self._refine_method = refine

        search = self._base_parameters()
        search.adaptiveThreshWinSizeMin = settings.search_window_min_px
        search.adaptiveThreshWinSizeMax = settings.search_window_max_px
        search.adaptiveThreshWinSizeStep = settings.search_window_step_px
        self._search_params = search
        self._search = cv2.aruco.ArucoDetector(self._dicts[0], search)
        self._search.setDictionaries(self._dicts)
        self._search_size: tuple[int, int] | None = None

        # One detector per marker for windows; its parameters are updated per window.
        self._window_params = [self._base_parameters() for _ in markers]
        self._window = [
            cv2.aruco.ArucoDetector(d, p) for d, p in zip(self._dicts, self._window_params)
        ]
        self._window_key: list[tuple[int, int, int] | None] = [None] * len(markers)

    def _base_parameters(self) -> cv2.aruco.DetectorParameters:
        p = cv2.aruco.DetectorParameters()
        p.cornerRefinementMethod = self._refine_method
        p.polygonalApproxAccuracyRate = self.settings.polygon_accuracy_rate
        p.detectInvertedMarker = False
        return p

    # ---- whole frame -------------------------------------------------------------------

    def search(self, gray: np.ndarray) -> tuple[dict[str, np.ndarray], list[str]]:
        """One multi-dictionary pass over the frame: ``({name: corners}, rejections)``."""
        h, w = gray.shape[:2]
        if self._search_size != (w, h):
            self._search_params.minMarkerPerimeterRate = (
                4.0 * self.settings.min_marker_side_px / max(w, h)
            )
            self._search.setDetectorParameters(self._search_params)
            self._search_size = (w, h)
        corners, ids, _rejected, dict_indices = self._search.detectMarkersMultiDict(gray)
        found: dict[str, list[np.ndarray]] = {}
        if ids is not None:
            for c, di in zip(corners, np.asarray(dict_indices).ravel()):
                found.setdefault(self.markers[int(di)].name, []).append(
                    np.asarray(c, np.float64).reshape(4, 2)
                )
        accepted: dict[str, np.ndarray] = {}
        problems: list[str] = []
        for name, quads in found.items():
            if len(quads) > 1:
                problems.append(f"{name}: {len(quads)} copies in view, all rejected as ambiguous")
            else:
                accepted[name] = quads[0]
        return accepted, problems

    # ---- window around a known position ------------------------------------------------

    def detect_in_window(
        self, gray: np.ndarray, name: str, quad_px: np.ndarray
    ) -> tuple[np.ndarray | None, str | None]:
        """Look for marker ``name`` near ``quad_px`` (full-res corners): ``(corners, problem)``."""
        i = self._index(name)
        h, w = gray.shape[:2]
        quad = np.asarray(quad_px, float).reshape(4, 2)
        side = quad_side_px(quad)
        if not np.isfinite(side) or side < 4.0:
            return None, None
        factor = max(1, int(side // self.settings.roi_marker_side_px))
        margin = self.settings.roi_margin * side + 2.0 * factor
        x0 = max(0, int(math.floor(quad[:, 0].min() - margin)))
        y0 = max(0, int(math.floor(quad[:, 1].min() - margin)))
        x1 = min(w, int(math.ceil(quad[:, 0].max() + margin)) + 1)
        y1 = min(h, int(math.ceil(quad[:, 1].max() + margin)) + 1)
        cw, ch = (x1 - x0) // factor, (y1 - y0) // factor
        if cw < 12 or ch < 12:
            return None, None
        crop = gray[y0 : y0 + ch * factor, x0 : x0 + cw * factor]
        if factor > 1:
            crop = cv2.resize(crop, (cw, ch), interpolation=cv2.INTER_AREA)
        else:
            crop = np.ascontiguousarray(crop)
        scaled_side = side / factor
        cell = scaled_side / self._cells[i]
        key = (_odd(1.5 * cell), int(scaled_side), max(cw, ch))
        if self._window_key[i] != key:
            p = self._window_params[i]
            p.adaptiveThreshWinSizeMin = p.adaptiveThreshWinSizeMax = key[0]
            p.adaptiveThreshWinSizeStep = 2
            # Accept the marker from half to twice its predicted size, nothing else.
            p.minMarkerPerimeterRate = 0.5 * 4.0 * scaled_side / key[2]
            p.maxMarkerPerimeterRate = 2.0 * 4.0 * scaled_side / key[2]
            self._window[i].setDetectorParameters(p)
            self._window_key[i] = key
        corners, ids, _ = self._window[i].detectMarkers(crop)
        if ids is None or len(ids) == 0:
            return None, None
        if len(ids) > 1:
            return None, f"{name}: {len(ids)} copies near the tracked position, rejected"
        c = np.asarray(corners[0], np.float64).reshape(4, 2)
        # Centre of a downscaled pixel i covers full pixels i*f .. i*f+f-1.
        c = c * factor + (factor - 1) / 2.0 + np.array([x0, y0], float)
        return c, None

    # ---- full-resolution corner refinement ---------------------------------------------

    def refine(self, gray: np.ndarray, name: str, corners_px: np.ndarray) -> np.ndarray:
        """Sub-pixel corners at full resolution with a window inside the marker's border cell.

        The window stays within about one cell of the corner so that only the two border
        edges meeting there are in it (the code bits begin one cell in). A corner that wanders
        further than the window is left where detection put it.
        """
        if self.settings.corner_refinement != "subpix":
            return corners_px
        i = self._index(name)
        cell = quad_side_px(corners_px) / self._cells[i]
        half = int(min(8, max(2, round(0.6 * cell))))
        pts = np.asarray(corners_px, np.float32).reshape(4, 1, 2).copy()
        h, w = gray.shape[:2]
        inside = (
            (pts[:, 0, 0] > half + 1)
            & (pts[:, 0, 0] < w - half - 2)
            & (pts[:, 0, 1] > half + 1)
            & (pts[:, 0, 1] < h - half - 2)
        )
        if not inside.all():
            return corners_px
        refined = cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), _SUBPIX_CRITERIA)
        refined = refined.reshape(4, 2).astype(np.float64)
        moved = np.linalg.norm(refined - corners_px, axis=1)
        return np.where((moved <= half)[:, None], refined, corners_px)

    # ---- one frame ---------------------------------------------------------------------

    def detect(
        self, gray: np.ndarray, hints: Mapping[str, np.ndarray] | None = None
    ) -> DetectResult:
        """Detect the configured markers; ``hints`` are expected full-res quads per marker.

        Markers with a hint are looked for in their window; if none of them is found there
        (or there are no hints, or ``track_roi`` is off) the whole frame is searched once.
        """
        result = DetectResult()
        if self.settings.track_roi and hints:
            for name, quad in hints.items():
                corners, problem = self.detect_in_window(gray, name, quad)
                if problem:
                    result.rejected.append(problem)
                if corners is not None:
                    result.detections[name] = Detection(name, corners, "window")
        if not result.detections:
            found, problems = self.search(gray)
            result.searched = True
            result.rejected.extend(problems)
            for name, corners in found.items():
                result.detections[name] = Detection(name, corners, "search")
        for name, det in list(result.detections.items()):
            result.detections[name] = Detection(
                name, self.refine(gray, name, det.corners_px), det.via
            )
        return result

    def _index(self, name: str) -> int:
        for i, m in enumerate(self.markers):
            if m.name == name:
                return i
        raise KeyError(f"unknown marker {name!r}; configured: {[m.name for m in self.markers]}")


class PointMapper(Protocol):
    """Lens point mappings (``vision.pose.Lens``): pixels <-> ideal normalised coordinates."""

    def undistort(self, px: np.ndarray) -> np.ndarray: ...

    def project(self, xy: np.ndarray) -> np.ndarray: ...


def refine_corners_by_edges(
    gray: np.ndarray, corners_px: np.ndarray, cells: int, lens: PointMapper
) -> tuple[np.ndarray, np.ndarray] | None:
    """Corners from straight-line fits to the four border edges in undistorted space.

    WHY: a corner detector on the blurred L-shaped outer corner of a marker is pulled inward
    (measured 0.1-0.4 px on rendered frames), which at 30 px per marker is a 1-3 % range
    error, centimetres at a metre. Edges are unbiased under a symmetric blur, and a marker
    edge is a straight line in ideal normalised coordinates whatever the lens does to it in
    the picture. So: sample intensity profiles across each side, locate the edge in each by
    area (the normalised profile between the dark and light plateaus integrates to the
    distance from the edge to the profile's end, for any symmetric blur and with no
    pixel-phase bias), undistort those points, fit one line per side, intersect. Dozens of
    points per side also average the noise down.

    Returns ``(corners_px, corners_normalized)``, or None when the edges are not clean
    enough (the caller then keeps the corner-detector result).
    """
    c_px = np.asarray(corners_px, np.float64).reshape(4, 2)
    h, w = gray.shape[:2]
    side = quad_side_px(c_px)
    cell = side / cells
    # From the middle of the black border cell (further in, code bits may be white) to half
    # a cell outside (the quiet zone may be just one cell), but at least the blur's reach.
    reach_in = min(4.0, max(1.5, 0.5 * cell))
    reach_out = min(4.0, max(2.0, 0.5 * cell))
    cn = lens.undistort(c_px)
    if not np.all(np.isfinite(cn)):
        return None
    n = int(min(24, max(6, side // 2)))
    t0 = min(0.3, (max(reach_in, reach_out) + 2.0) / max(side, 1.0))
    t = np.linspace(t0, 1.0 - t0, n)
    d = np.roll(cn, -1, axis=0) - cn  # edge k runs from corner k to corner k+1
    base = lens.project((cn[:, None, :] + t[None, :, None] * d[:, None, :]).reshape(-1, 2))
    base3 = base.reshape(4, n, 2)
    tangent = np.gradient(base3, axis=1).reshape(-1, 2)
    tangent /= np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-12)[:, None]
    # Detected corners run clockwise on screen, so (t_y, -t_x) points out of the marker;
    # the shoelace sign covers a mirrored quad.
    x, y = c_px[:, 0], c_px[:, 1]
    orient = 1.0 if float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) > 0 else -1.0
    normal = orient * np.column_stack([tangent[:, 1], -tangent[:, 0]])
    offsets = np.arange(-reach_in, reach_out + 1e-9, 0.5)
    sample = base[:, None, :] + offsets[None, :, None] * normal[:, None, :]
    if not np.all(np.isfinite(sample)):
        return None
    sx, sy = sample[..., 0], sample[..., 1]
    inside = (sx.min(axis=1) >= 0) & (sx.max(axis=1) <= w - 1) & (sy.min(axis=1) >= 0) & (
        sy.max(axis=1) <= h - 1
    )
    profile = cv2.remap(gray, sx.astype(np.float32), sy.astype(np.float32), cv2.INTER_LINEAR)
    profile = profile.astype(np.float64).reshape(4, n, -1)
    # Plateau levels per side: medians, robust to the few profiles that a white code cell or
    # the ceiling leaks into; those profiles are then dropped as not clean.
    dark = np.median(profile[:, :, 0], axis=1)[:, None, None]
    light = np.median(profile[:, :, -1], axis=1)[:, None, None]
    contrast = light - dark
    if np.any(contrast < 8.0):
        return None
    frac = (profile - dark) / contrast
    area = (frac.sum(axis=2) - 0.5 * (frac[:, :, 0] + frac[:, :, -1])) * (offsets[1] - offsets[0])
    s_edge = (offsets[-1] - area).reshape(-1)
    clean = (np.abs(frac[:, :, 0]) < 0.12) & (np.abs(frac[:, :, -1] - 1.0) < 0.12)
    good = (
        inside.reshape(4, n) & clean
        & (s_edge.reshape(4, n) > 0.5 - reach_in) & (s_edge.reshape(4, n) < reach_out - 0.5)
    )
    edge_n = lens.undistort(base + s_edge[:, None] * normal).reshape(4, n, 2)
    good &= np.isfinite(edge_n).all(axis=2)
    lines = _fit_lines(edge_n, good.astype(np.float64))
    if lines is None:
        return None
    normals, offs = lines  # n_k . x = c_k
    n1, c1 = np.roll(normals, 1, axis=0), np.roll(offs, 1)  # corner i joins edges i-1 and i
    det = n1[:, 0] * normals[:, 1] - n1[:, 1] * normals[:, 0]
    if np.any(np.abs(det) < 1e-6):
        return None
    corners_n = np.column_stack([
        (c1 * normals[:, 1] - offs * n1[:, 1]) / det,
        (n1[:, 0] * offs - normals[:, 0] * c1) / det,
    ])
    refined_px = lens.project(corners_n)
    if not np.all(np.isfinite(refined_px)):
        return None
    if np.max(np.hypot(*(refined_px - c_px).T)) > max(2.0, 0.5 * cell):
        return None
    return refined_px, corners_n


def _fit_lines(points: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Total-least-squares lines for (4, n, 2) points with 0/1 weights, one outlier pass.

    Returns unit normals (4, 2) and offsets (4,) with ``normal . x = offset`` on the line.
    """
    pts = np.where(weight[..., None] > 0, points, 0.0)
    for _ in range(2):
        count = weight.sum(axis=1)
        if np.any(count < 3):
            return None
        mean = (pts * weight[..., None]).sum(axis=1) / count[:, None]
        q = (pts - mean[:, None, :]) * np.sqrt(weight)[..., None]
        sxx = (q[..., 0] ** 2).sum(axis=1)
        syy = (q[..., 1] ** 2).sum(axis=1)
        sxy = (q[..., 0] * q[..., 1]).sum(axis=1)
        # Direction of largest spread; the normal is perpendicular to it.
        theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        normal = np.column_stack([-np.sin(theta), np.cos(theta)])
        resid = ((pts - mean[:, None, :]) * normal[:, None, :]).sum(axis=2)
        rms = np.sqrt((resid**2 * weight).sum(axis=1) / count)
        keep = (np.abs(resid) <= 3.0 * rms[:, None] + 1e-12) & (weight > 0)
        if np.array_equal(keep, weight > 0):
            break
        weight = keep.astype(np.float64)
    return normal, (normal * mean).sum(axis=1)
