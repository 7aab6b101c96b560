"""Finding the nested target's markers in a frame, fast enough to leave the core to the rest.

Three ways to find a marker, cheapest first; every one ends with full-resolution sub-pixel
corners in OpenCV's corner order (top-left, top-right, bottom-right, bottom-left as printed):

* **track**: the marker was found in the last frame. Its edges are refined directly from the
  predicted corners (``vision.edges``) and its code cells are read there; no detector runs.
* **window**: the marker's position is known roughly (the last frame, or projected from the
  other marker's pose). ArUco runs on a crop around it, downscaled by an integer factor so
  the marker is about ``roi_marker_side_px`` across, with one adaptive-threshold window
  sized to its cells and only this marker's code.
* **search**: nothing is known. One ``detectMarkersMultiDict`` pass over the whole frame
  with both markers' codes.
* **read**: a nested marker still missing, too small to track or detect (down to
  ``nested_read_min_cell_px``), is identified by solving its code cells through the blur where
  the marker around it puts it (``vision.code_read``). Its corners are that prediction, so it
  gives no pose of its own (``refined == "predicted"``); it counts as detected, nothing more.

WHY a one-code dictionary per marker: OpenCV identifies every candidate quad by comparing its
bits with every code of the dictionary in all four rotations, which for DICT_4X4_1000 costs
~150 us per candidate on one core and dominates a whole-frame detection. A dictionary that
holds only the configured code makes "only configured ids accepted" the detector's own rule.
Both dictionaries the target uses correct no bit errors at the default
``errorCorrectionRate`` (0, resp. 1 x 0.6 bits), so a code is accepted only when bit-exact:
a look-alike (another id, another dictionary, a flipped bit) never becomes our marker,
exactly as with the full dictionary. Two copies of one marker are both rejected.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
from numba import njit

from groundstation.vision.code_read import CodeReader
from groundstation.vision.edges import EdgeFit, EdgeRefiner, quad_side_px
from groundstation.vision.lens import Lens, _project
from groundstation.vision.settings import DetectionSettings
from groundstation.vision.small_linalg import homography_4pt

__all__ = [
    "DetectResult",
    "Detection",
    "Hint",
    "MarkerDetector",
    "MarkerSpec",
    "predefined_dictionary",
    "quad_side_px",
    "single_code_dictionary",
]

#: Smallest predicted side, in pixels per cell, worth tracking, detecting in a window or
#: searching for. Below it the per-cell code check after a track fails (at ~1.9 px cells on
#: every frame of a clean hover, at ~2.6 px on a quarter of them) and OpenCV's contour pass
#: finds the marker in about half of the frames (0.48-0.6 in the benchmarks): a smaller
#: nested marker is identified by reading its code through the blur where its host puts it,
#: which works in all of them, and edge-fitted there for a pose (``_read_predicted``).
_TRACK_MIN_PX_PER_CELL = 2.75
#: Margin (px) a predicted marker must keep from the image border to be worth tracking.
_BORDER_PX = 2.0

#: Smallest marker side (px) the half-resolution search level looks for (2x that at full).
_PYRAMID_MIN_SIDE_PX = 9.0
#: Frames of search budget that may be banked for a burst of searches.
_BANKED_FRAMES = 3.0

#: cornerSubPix criteria for the "subpix" refinement (and the fallback of "edges").
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.005)


class MarkerSpec(Protocol):
    """What the detector needs to know of a marker (``vision.target.TargetMarker`` fits)."""

    @property
    def name(self) -> str: ...
    @property
    def dictionary(self) -> str: ...
    @property
    def id(self) -> int: ...
    @property
    def cells_white(self) -> np.ndarray:
        """(n, n) bool incl. the black border, row 0 at the top."""

    @property
    def object_points_m(self) -> np.ndarray:
        """(4, 3) corners in the target frame T, OpenCV order."""


@dataclass(frozen=True, slots=True)
class Detection:
    """One accepted marker with full-resolution corners (4, 2) in OpenCV order."""

    marker: str
    corners_px: np.ndarray
    via: str  # "track", "nested" (predicted by the other marker), "window", "search" or "read"
    corners_n: np.ndarray | None = None  # ideal normalised corners when the edge fit made them
    #: "edges", "subpix", "contour", "none", or "predicted" (a "read": the corners are where
    #: the other marker puts this one, so they carry no pose information of their own)
    refined: str = "none"
    #: The edge fit behind "edges" corners (residuals, inliers, clipping, blur).
    fit: EdgeFit | None = None


@dataclass(frozen=True, slots=True)
class Hint:
    """Where a marker is expected: corners (4, 2) px and whether it was seen last frame."""

    corners_px: np.ndarray
    tracked: bool


@dataclass(slots=True)
class DetectResult:
    detections: dict[str, Detection] = field(default_factory=dict)
    rejected: list[str] = field(default_factory=list)  # why a configured marker was dropped
    searched: bool = False  # a whole-frame pass ran (at any pyramid level)
    #: (pyramid level, seconds) of each whole-frame pass of this frame (0 = full resolution).
    search_passes: list[tuple[int, float]] = field(default_factory=list)
    #: An expected marker was missing but its search did not fit the budget (run later).
    deferred: bool = False
    #: Markers expected in view (tracked, hinted or placed by another marker) but not found
    #: by tracking or windows: what triggered a search while tracking.
    expected_missing: tuple[str, ...] = ()


def predefined_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined dictionary by its profile name (e.g. ``DICT_4X4_1000``)."""
    const = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(const, int):
        raise ValueError(f"unknown ArUco dictionary {name!r}")  # noqa: TRY004 - a bad name
    return cv2.aruco.getPredefinedDictionary(const)


def single_code_dictionary(name: str, marker_id: int) -> cv2.aruco.Dictionary:
    """A dictionary holding only ``marker_id`` of ``name``, with the same bit-error tolerance."""
    full = predefined_dictionary(name)
    count = full.bytesList.shape[0]
    if not 0 <= marker_id < count:
        raise ValueError(f"marker id {marker_id} is not in {name} (ids 0..{count - 1})")
    return cv2.aruco.Dictionary(
        full.bytesList[marker_id : marker_id + 1].copy(), full.markerSize, full.maxCorrectionBits
    )


@njit(cache=True, nogil=True)
def _planar_map(
    src: np.ndarray,
    dst: np.ndarray,
    pts: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """Points ``pts`` of the plane mapped by the homography taking ``src`` (4, 2) to ``dst``
    (4, 2, ideal normalised), then through the lens: (normalised (4, 2), pixels (4, 2)).

    One compiled call for what the read path does every frame (~2 us instead of ~8 us of
    OpenCV and numpy calls).
    """
    h = homography_4pt(src, dst)
    out_n = np.empty((pts.shape[0], 2))
    for i in range(pts.shape[0]):
        x, y = pts[i, 0], pts[i, 1]
        w = h[6] * x + h[7] * y + 1.0
        out_n[i, 0] = (h[0] * x + h[1] * y + h[2]) / w
        out_n[i, 1] = (h[3] * x + h[4] * y + h[5]) / w
    return out_n, _project(out_n, k, d, r_max, fisheye)


@njit(cache=True, nogil=True)
def _readable_cell_px(
    quad: np.ndarray, cells: int, min_cell_px: float, border_px: float, width: int, height: int
) -> float:  # pragma: no cover
    """Cell size (px) of a predicted quad whose one-cell margin lies inside the image and
    whose cells are at least ``min_cell_px``; 0 otherwise (also for NaN corners)."""
    side = 0.0
    for i in range(4):
        j = (i + 1) % 4
        side += math.sqrt((quad[j, 0] - quad[i, 0]) ** 2 + (quad[j, 1] - quad[i, 1]) ** 2)
    cell = side / (4.0 * cells)
    if not cell >= min_cell_px:
        return 0.0
    pad = border_px + cell
    for i in range(4):
        if not (pad <= quad[i, 0] <= width - 1 - pad and pad <= quad[i, 1] <= height - 1 - pad):
            return 0.0
    return cell


def _fit_is_sound(fit: EdgeFit) -> bool:
    """An edge fit good enough to stand on its own where the code check could not run:
    straight sides (RMS residual <= 0.25 px) with 60 % of the profiles kept on every side."""
    return bool(fit.residual_px <= 0.25 and fit.inliers >= 0.6)


def _odd(value: float, lo: int = 3) -> int:
    v = max(lo, round(value))
    return v if v % 2 else v + 1


class MarkerDetector:
    """Track / window / search detection of a fixed set of markers (one per caller thread).

    ``lens`` (``vision.lens.Lens``) is needed for the "edges" refinement and for tracking;
    without it corners are refined with cornerSubPix.
    """

    def __init__(
        self,
        markers: Sequence[MarkerSpec],
        settings: DetectionSettings,
        lens: Lens | None = None,
    ) -> None:
        if not markers:
            raise ValueError("no markers configured")
        names = [m.name for m in markers]
        if len(set(names)) != len(names):
            raise ValueError(f"marker names must be unique, got {names}")
        self.settings = settings
        self.markers = list(markers)
        self._index_of = {m.name: i for i, m in enumerate(self.markers)}
        self._dicts = [single_code_dictionary(m.dictionary, m.id) for m in markers]
        self._cells = [d.markerSize + 2 for d in self._dicts]  # cells across incl. border
        self._sides_m = [float(np.ptp(np.asarray(m.object_points_m)[:, 0])) for m in markers]
        self._plane_xy = [
            np.ascontiguousarray(np.asarray(m.object_points_m, np.float64)[:, :2]) for m in markers
        ]
        self._cells_white = [np.ascontiguousarray(m.cells_white, np.bool_) for m in markers]
        self._edges = EdgeRefiner(lens) if lens is not None else None
        # A predicted marker smaller than this is not tracked, detected in a window or searched
        # for (nor, under the pose gate, worth it: its pose would be dropped); it is
        # identified by reading its code, and edge-fitted there from ``_pose_cell_px``.
        self._min_cell_px = max(_TRACK_MIN_PX_PER_CELL, 0.9 * settings.min_pose_cell_px)
        self._min_read_cell_px = settings.nested_read_min_cell_px
        #: A marker read by its code gets its own edge fit only if a pose could use it.
        self._pose_cell_px = max(settings.min_pose_cell_px, 1.8)
        self._readers = [CodeReader(m.cells_white) for m in markers]
        #: Blur width (px, as a 1-element array) of each marker's last successful read:
        #: tried alone first.
        self._read_sigma_px: dict[str, np.ndarray] = {}
        self._refinement = settings.corner_refinement
        if self._refinement == "edges" and self._edges is None:
            self._refinement = "subpix"
        self._aruco_refine = (
            cv2.aruco.CORNER_REFINE_CONTOUR
            if self._refinement == "contour"
            else cv2.aruco.CORNER_REFINE_NONE
        )

        # Whole-frame search, one detector per pyramid level (0: full resolution, 1: half).
        self._search_params: list[cv2.aruco.DetectorParameters] = []
        self._search_levels: list[cv2.aruco.ArucoDetector] = []
        for _level in range(2):
            search = self._base_parameters()
            search.adaptiveThreshWinSizeMin = settings.search_window_min_px
            search.adaptiveThreshWinSizeMax = settings.search_window_max_px
            search.adaptiveThreshWinSizeStep = settings.search_window_step_px
            detector = cv2.aruco.ArucoDetector(self._dicts[0], search)
            detector.setDictionaries(self._dicts)
            self._search_params.append(search)
            self._search_levels.append(detector)
        self._search_size: list[tuple[int, int] | None] = [None, None]
        #: Modelled search time (ms) banked for searches while tracking (token bucket).
        self._search_credit_ms = self._credit_cap_ms

        # One detector per marker for windows; its parameters follow the window's scale.
        self._window_params = [self._base_parameters() for _ in markers]
        self._window = [
            cv2.aruco.ArucoDetector(d, p) for d, p in zip(self._dicts, self._window_params)
        ]
        self._window_key: list[tuple[int, int, int, bool] | None] = [None] * len(markers)

    def _base_parameters(self) -> cv2.aruco.DetectorParameters:
        p = cv2.aruco.DetectorParameters()
        p.cornerRefinementMethod = self._aruco_refine
        p.polygonalApproxAccuracyRate = self.settings.polygon_accuracy_rate
        p.minMarkerDistanceRate = self.settings.min_marker_distance_rate
        p.detectInvertedMarker = False
        return p

    @property
    def can_track(self) -> bool:
        return self._refinement == "edges" and self.settings.track_roi

    @property
    def _credit_cap_ms(self) -> float:
        return _BANKED_FRAMES * self.settings.search_budget_ms

    def reset(self) -> None:
        """Forget what earlier frames taught (the blur width of the last code reads) and
        refill the search budget."""
        self._read_sigma_px.clear()
        self._search_credit_ms = self._credit_cap_ms

    @property
    def search_credit_ms(self) -> float:
        """The whole-frame search budget banked for the next frames (ms, modelled)."""
        return self._search_credit_ms

    @property
    def read_sigma_px(self) -> dict[str, float]:
        """The blur width of each marker's last successful code read."""
        return {name: float(sigma[0]) for name, sigma in self._read_sigma_px.items()}

    def restore(self, search_credit_ms: float, read_sigma_px: Mapping[str, float]) -> None:
        """Take up the state another run of this detector had after some frame (replay)."""
        self._search_credit_ms = min(self._credit_cap_ms, float(search_credit_ms))
        self._read_sigma_px = {
            name: np.array([float(sigma)])
            for name, sigma in read_sigma_px.items()
            if name in self._index_of
        }

    def search_cost_ms(self, gray: np.ndarray, level: int) -> float:
        """Modelled cost of a whole-frame pass (``search_cost_ms_per_mpx`` x megapixels).

        WHY a model and not the clock: which searches run must not depend on how loaded the
        machine is, or a replayed flight would not reproduce the live one.
        """
        mpx = gray.shape[0] * gray.shape[1] / 1e6 / (4.0 if level == 1 else 1.0)
        return float(self.settings.search_cost_ms_per_mpx * mpx)

    # ---- whole frame -------------------------------------------------------------------

    def search(self, gray: np.ndarray, level: int = 0) -> tuple[dict[str, np.ndarray], list[str]]:
        """One multi-dictionary pass over the frame: ``({name: corners}, rejections)``.

        ``level`` 1 searches the frame downscaled by two (a quarter of the pixels: about a
        quarter of the cost, and the downscale averages noise away), for markers of at least
        ``2 * _PYRAMID_MIN_SIDE_PX`` px; corners are returned in full-resolution pixels either way.
        """
        h, w = gray.shape[:2]
        if level == 1:
            image = cv2.resize(gray, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
            min_side = _PYRAMID_MIN_SIDE_PX
        else:
            image = gray
            min_side = self.settings.min_marker_side_px
        sh, sw = image.shape[:2]
        detector = self._search_levels[level]
        if self._search_size[level] != (sw, sh):
            params = self._search_params[level]
            params.minMarkerPerimeterRate = 4.0 * min_side / max(sw, sh)
            detector.setDetectorParameters(params)
            self._search_size[level] = (sw, sh)
        corners, ids, _rejected, dict_indices = detector.detectMarkersMultiDict(image)
        found: dict[str, list[np.ndarray]] = {}
        if ids is not None:
            for c, di in zip(corners, np.asarray(dict_indices).ravel()):
                quad = np.asarray(c, np.float64).reshape(4, 2)
                if level == 1:
                    # Pixel i of the half image covers full pixels 2i and 2i + 1.
                    quad = 2.0 * quad + 0.5
                found.setdefault(self.markers[int(di)].name, []).append(quad)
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
        i = self._index_of[name]
        h, w = gray.shape[:2]
        quad = np.asarray(quad_px, float).reshape(4, 2)
        side = quad_side_px(quad)
        if not np.isfinite(side) or side < 4.0:
            return None, None
        factor = max(1, int(side // self.settings.roi_marker_side_px))
        margin = self.settings.roi_margin * side + 2.0 * factor
        x0 = max(0, math.floor(quad[:, 0].min() - margin))
        y0 = max(0, math.floor(quad[:, 1].min() - margin))
        x1 = min(w, math.ceil(quad[:, 0].max() + margin) + 1)
        y1 = min(h, math.ceil(quad[:, 1].max() + margin) + 1)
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
        # One threshold window sized to the cells; a second, wider one for a marker of only
        # a few pixels per cell, whose thin border a window that small barely separates.
        small_cells = cell < 4.0
        key = (_odd(1.5 * cell), int(scaled_side), max(cw, ch), small_cells)
        if self._window_key[i] != key:
            p = self._window_params[i]
            p.adaptiveThreshWinSizeMin = key[0]
            p.adaptiveThreshWinSizeMax = key[0] + (10 if small_cells else 0)
            p.adaptiveThreshWinSizeStep = 10
            # Accept the marker from half to twice its expected size, nothing else.
            p.minMarkerPerimeterRate = 0.5 * 4.0 * scaled_side / key[2]
            p.maxMarkerPerimeterRate = 2.0 * 4.0 * scaled_side / key[2]
            self._window[i].setDetectorParameters(p)
            self._window_key[i] = key
        corners, ids, _ = self._window[i].detectMarkers(crop)
        if ids is None or len(ids) == 0:
            return None, None
        if len(ids) > 1:
            return None, f"{name}: {len(ids)} copies near the expected position, rejected"
        c = np.asarray(corners[0], np.float64).reshape(4, 2)
        # The centre of downscaled pixel i is the centre of full pixels i*f .. i*f+f-1.
        c = c * factor + (factor - 1) / 2.0 + np.array([x0, y0], float)
        return c, None

    # ---- tracking from the last frame --------------------------------------------------

    def track(self, gray: np.ndarray, name: str, quad_px: np.ndarray) -> EdgeFit | None:
        """Refine a marker's edges from its predicted corners and check its code cells."""
        if self._edges is None:
            return None
        return self._edges.track(gray, quad_px, self._cells_white[self._index_of[name]])

    # ---- full-resolution corner refinement ---------------------------------------------

    def finish(self, gray: np.ndarray, name: str, corners_px: np.ndarray, via: str) -> Detection:
        """Refine detector corners at full resolution (edges, else cornerSubPix)."""
        if self._refinement == "edges":
            assert self._edges is not None
            i = self._index_of[name]
            white = self._cells_white[i]
            fit = self._edges.refine(gray, corners_px, self._cells[i], cells_white=white)
            if fit is not None:
                return Detection(name, fit.corners_px, via, fit.corners_n, "edges", fit)
            # The detector's corners may be beyond the fit's reach (clipped whites dilate the
            # border; a half-resolution search is a pixel or two off): cornerSubPix's are a
            # second start. Measured at 150 cm under x2.2 overexposure: the fit then holds in
            # every frame where cornerSubPix's corners alone put the pose 8-11 cm off.
            # Not the detector's quad: held to the code check, as a track is.
            sub = self._subpix(gray, name, corners_px)
            fit = self._edges.track(gray, sub, white)
            if fit is not None:
                return Detection(name, fit.corners_px, via, fit.corners_n, "edges", fit)
            return Detection(name, sub, via, None, "subpix")
        if self._refinement == "subpix":
            return Detection(name, self._subpix(gray, name, corners_px), via, None, "subpix")
        return Detection(name, corners_px, via, None, self._refinement)

    def _subpix(self, gray: np.ndarray, name: str, corners_px: np.ndarray) -> np.ndarray:
        """cornerSubPix with a window inside the marker's border cell (see docs/perception.md)."""
        cell = quad_side_px(corners_px) / self._cells[self._index_of[name]]
        half = int(min(8, max(2, round(0.6 * cell))))
        h, w = gray.shape[:2]
        c = np.asarray(corners_px, np.float64)
        if (
            c[:, 0].min() <= half + 1
            or c[:, 1].min() <= half + 1
            or c[:, 0].max() >= w - half - 2
            or c[:, 1].max() >= h - half - 2
        ):
            return c
        pts = c.astype(np.float32).reshape(4, 1, 2)
        refined = cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), _SUBPIX_CRITERIA)
        refined = refined.reshape(4, 2).astype(np.float64)
        moved = np.sqrt(((refined - c) ** 2).sum(axis=1))
        return np.where((moved <= half)[:, None], refined, c)

    # ---- one frame ---------------------------------------------------------------------

    # ---- one marker predicts another ---------------------------------------------------

    def predict_from(
        self, seen: Detection, name: str, image_size: tuple[int, int]
    ) -> np.ndarray | None:
        """Where marker ``name`` is in this frame, from marker ``seen``'s edge-fitted corners.

        The target is planar, so the homography from the seen marker's printed corners (in T)
        to its ideal normalised image corners maps every point of the target, in particular
        the other marker's corners; the lens then gives pixels. None if ``seen`` has no
        normalised corners, or the prediction is off the image or too small to read.
        """
        if seen.corners_n is None or self._edges is None or seen.refined == "predicted":
            return None
        if not self.could_read(name, seen):
            return None
        _, quad = self._predicted_quad(seen, name)
        return quad if self.usable_quad(name, quad, image_size) else None

    def _predicted_quad(self, seen: Detection, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Marker ``name``'s (normalised, pixel) corners from ``seen``'s normalised corners."""
        assert seen.corners_n is not None and self._edges is not None
        lens = self._edges.lens
        return _planar_map(
            self._plane_xy[self._index_of[seen.marker]],
            np.ascontiguousarray(seen.corners_n, np.float64),
            self._plane_xy[self._index_of[name]],
            lens.k,
            lens.d,
            lens.r_max,
            lens.fisheye,
        )

    def could_read(self, name: str, seen: Detection) -> bool:
        """Cheap first check: marker ``name`` would be big enough, judging by ``seen``'s size."""
        i, j = self._index_of[seen.marker], self._index_of[name]
        ratio = self._sides_m[j] / self._sides_m[i]
        # 0.7: perspective may make one marker look relatively larger than the other.
        return quad_side_px(seen.corners_px) * ratio >= 0.7 * self._min_cell_px * self._cells[j]

    def usable_quad(self, name: str, quad_px: np.ndarray, image_size: tuple[int, int]) -> bool:
        """A predicted quad lies inside the image and is big enough to read."""
        w, h = image_size
        if not np.isfinite(quad_px).all():
            return False
        if (
            quad_px[:, 0].min() < _BORDER_PX
            or quad_px[:, 1].min() < _BORDER_PX
            or quad_px[:, 0].max() > w - 1 - _BORDER_PX
            or quad_px[:, 1].max() > h - 1 - _BORDER_PX
        ):
            return False
        return quad_side_px(quad_px) >= self._min_cell_px * self._cells[self._index_of[name]]

    # ---- one frame ---------------------------------------------------------------------

    def detect(self, gray: np.ndarray, hints: Mapping[str, Hint] | None = None) -> DetectResult:
        """Detect the configured markers in one grey frame.

        In order of cost: markers seen last frame are tracked; a marker not tracked but
        predicted by another marker found in this frame is tracked from that prediction;
        remaining hinted markers are looked for in their window. Then the whole frame is
        searched (half resolution first, then full resolution if still needed):

        * always when nothing was found so (acquisition: there is nothing better to do);
        * while tracking, whenever a marker that is expected in view (hinted, or placed
          inside the image by a marker found in this frame) is still missing, as long as the
          modelled cost fits the search budget (``search_budget_ms`` per frame, up to three
          frames' worth banked). A search that does not fit is deferred (``deferred``) and
          tried on a later frame, so tracking one marker never hides the other for long.

        Markers the search missed are then still tried at the position the found ones
        predict, and a nested marker still missing is identified by reading its code there
        (``via == "read"``, no pose of its own).
        """
        result = DetectResult()
        found = result.detections
        tried: set[tuple[str, str]] = set()
        size = (gray.shape[1], gray.shape[0])
        budget = self.settings.search_budget_ms
        self._search_credit_ms = min(self._credit_cap_ms, self._search_credit_ms + budget)
        # A hint too small to track (a nested marker last seen through its code read) is left
        # to the read at its host's prediction.
        hints = (
            {
                name: hint
                for name, hint in (hints or {}).items()
                if name in self._index_of
                and quad_side_px(hint.corners_px)
                >= self._min_cell_px * self._cells[self._index_of[name]]
            }
            if self.settings.track_roi
            else {}
        )
        if self.can_track:
            for name, hint in hints.items():
                if hint.tracked:
                    fit = self.track(gray, name, hint.corners_px)
                    if fit is not None:
                        found[name] = Detection(
                            name, fit.corners_px, "track", fit.corners_n, "edges", fit
                        )
            self._track_predicted(gray, found, size, tried)
        for name, hint in hints.items():
            if name in found:
                continue
            corners, problem = self.detect_in_window(gray, name, hint.corners_px)
            if problem:
                result.rejected.append(problem)
            if corners is not None:
                found[name] = self.finish(gray, name, corners, "window")
        refine_nested = self.can_track or self._refinement == "edges"
        if not found:
            # Acquisition: the pyramid level, then full resolution if nothing was found.
            for level in self._levels():
                self._search_into(gray, level, result)
                if refine_nested:
                    self._track_predicted(gray, found, size, tried)
                if found:
                    break
        else:
            missing = self._expected_missing(found, hints, size)
            result.expected_missing = tuple(missing)
            for level in self._levels():
                if not missing:
                    break
                cost = self.search_cost_ms(gray, level)
                if self._search_credit_ms < cost:
                    result.deferred = True
                    break
                self._search_credit_ms -= cost
                self._search_into(gray, level, result, only=missing)
                if refine_nested:
                    self._track_predicted(gray, found, size, tried)
                missing = [n for n in missing if n not in found]
        if refine_nested:
            self._track_predicted(gray, found, size, tried)
            self._read_predicted(gray, found, size)
        return result

    def _levels(self) -> tuple[int, ...]:
        return (1, 0) if self.settings.search_pyramid else (0,)

    def _search_into(
        self,
        gray: np.ndarray,
        level: int,
        result: DetectResult,
        only: Sequence[str] | None = None,
    ) -> None:
        """One whole-frame pass; adds the markers it finds (of ``only``, if given)."""
        t0 = time.perf_counter()
        corners_by_name, problems = self.search(gray, level)
        result.searched = True
        result.rejected.extend(p for p in problems if only is None or p.split(":")[0] in only)
        for name, corners in corners_by_name.items():
            if name in result.detections or (only is not None and name not in only):
                continue
            result.detections[name] = self.finish(gray, name, corners, "search")
        result.search_passes.append((level, time.perf_counter() - t0))

    def _expected_missing(
        self, found: Mapping[str, Detection], hints: Mapping[str, Hint], size: tuple[int, int]
    ) -> list[str]:
        """Markers that should be in view but were not found by tracking or windows."""
        if not self.settings.search_when_missing:
            return []
        missing = []
        for marker in self.markers:
            name = marker.name
            if name in found:
                continue
            if name in hints:
                missing.append(name)
                continue
            for seen in found.values():
                if seen.refined == "predicted" or seen.corners_n is None or self._edges is None:
                    continue
                if not self.could_read(name, seen):
                    continue
                _, quad = self._predicted_quad(seen, name)
                if self.usable_quad(name, quad, size):
                    missing.append(name)
                    break
        return missing

    def _read_predicted(
        self, gray: np.ndarray, found: dict[str, Detection], size: tuple[int, int]
    ) -> None:
        """Identify each missing nested marker by reading its code where its host puts it."""
        if len(found) == len(self.markers) or self._edges is None:
            return
        w, h = size
        for marker in self.markers:
            name = marker.name
            i = self._index_of[name]
            if name in found:
                continue
            for seen in list(found.values()):
                j = self._index_of[seen.marker]
                if (
                    seen.corners_n is None
                    or seen.refined == "predicted"
                    or self._sides_m[i] >= self._sides_m[j]
                ):
                    continue  # only a marker printed inside a bigger one that was really seen
                ratio = self._sides_m[i] / self._sides_m[j]
                if (
                    quad_side_px(seen.corners_px) * ratio
                    < 0.7 * self._min_read_cell_px * self._cells[i]
                ):
                    continue
                quad_n, quad = self._predicted_quad(seen, name)
                # The read samples one cell of paper round the marker: that must be in view too.
                if not _readable_cell_px(
                    quad, self._cells[i], self._min_read_cell_px, _BORDER_PX, w, h
                ):
                    continue
                if self.read_code(gray, name, quad):
                    # Identified by its code: its own edges may still be located (cells too
                    # small for the per-cell code check are not too small for the edge fit).
                    fit = (
                        self._edges.refine(
                            gray, quad, self._cells[i], quad_n, cells_white=marker.cells_white
                        )
                        if _readable_cell_px(
                            quad, self._cells[i], self._pose_cell_px, _BORDER_PX, w, h
                        )
                        else None
                    )
                    if fit is not None and _fit_is_sound(fit):
                        found[name] = Detection(
                            name, fit.corners_px, "read", fit.corners_n, "edges", fit
                        )
                    else:
                        found[name] = Detection(name, quad, "read", quad_n, "predicted")
                    break

    def read_code(self, gray: np.ndarray, name: str, quad_px: np.ndarray) -> bool:
        """Marker ``name``'s code reads bit for bit at ``quad_px`` (``vision.code_read``).

        The blur width found by the last successful read is tried alone first (blur changes
        slowly from frame to frame); failing that, every candidate width and the best fit.
        """
        reader = self._readers[self._index_of[name]]
        last = self._read_sigma_px.get(name)
        if last is not None and reader.matches_at(gray, quad_px, last)[0]:
            return True
        ok, sigma = reader.matches_at(gray, quad_px)
        if ok:
            self._read_sigma_px[name] = np.array([sigma])
        return ok

    def _track_predicted(
        self,
        gray: np.ndarray,
        found: dict[str, Detection],
        size: tuple[int, int],
        tried: set[tuple[str, str]],
    ) -> None:
        """Track every missing marker from the position a found marker predicts for it.

        ``tried`` holds the (missing, host) pairs already tried on this frame: a host found
        once keeps its corners, so trying its prediction again would fail again, at the cost
        of an edge fit (``detect`` calls this after each stage that may find a host).

        A marker found by a detector whose edges did not fit from the detector's corners
        (``refined == "subpix"``: a small marker found at half resolution starts a pixel or
        more off, beyond the fit's reach) is tried too: the host's prediction is a far better
        start, and cornerSubPix on cells of a few pixels can be a cell off.
        """
        for marker in self.markers:
            have = found.get(marker.name)
            if have is not None and have.refined != "subpix":
                continue
            for seen in list(found.values()):
                if seen.marker == marker.name:
                    continue
                key = (marker.name, seen.marker)
                if key in tried:
                    continue
                tried.add(key)
                quad = self.predict_from(seen, marker.name, size)
                if quad is None:
                    continue
                fit = self.track(gray, marker.name, quad)
                if fit is not None:
                    found[marker.name] = Detection(
                        marker.name, fit.corners_px, "nested", fit.corners_n, "edges", fit
                    )
                    break
