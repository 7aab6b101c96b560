"""Calibration boards: a ChArUco board or a plain chessboard, found in a frame, printed at size.

WHY ChArUco by default: its corners are identified by the markers around them, so a view that
shows only part of the board (the border of a wide lens, where calibration needs data most)
still gives corners with known board coordinates; a plain chessboard must be wholly in view.

Board coordinates (metres, z = 0 on the printed face) are OpenCV's: origin at the board's
top-left outer corner, x to the right, y down the printed sheet. Inner chessboard corners are
numbered row by row (``id = row * (squares_x - 1) + col``), for both kinds, so that
neighbouring corners are known (the blur measure samples the edge between two of them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from groundstation.errors import GroundStationError

BoardKind = Literal["charuco", "chessboard"]


class BoardError(GroundStationError, ValueError):
    """A board description that cannot be used (names the value)."""


@dataclass(frozen=True)
class BoardSpec:
    """A printed calibration board. Squares are counted across (x) and down (y)."""

    kind: BoardKind = "charuco"
    squares_x: int = 8
    squares_y: int = 6
    square_m: float = 0.024
    marker_m: float = 0.017  # ChArUco only: side of the marker inside each white square
    dictionary: str = "DICT_5X5_100"  # ChArUco only

    def __post_init__(self) -> None:
        if self.kind not in ("charuco", "chessboard"):
            raise BoardError(f"board kind must be 'charuco' or 'chessboard', got {self.kind!r}")
        if self.squares_x < 3 or self.squares_y < 3:
            raise BoardError(
                f"a board needs at least 3 x 3 squares, got {self.squares_x} x {self.squares_y}"
            )
        if not (math.isfinite(self.square_m) and 0.002 <= self.square_m <= 1.0):
            raise BoardError(f"square size must be 2 mm to 1 m, got {self.square_m * 1000:g} mm")
        if self.kind == "charuco":
            if not (math.isfinite(self.marker_m) and 0 < self.marker_m < self.square_m):
                raise BoardError(
                    f"marker size ({self.marker_m * 1000:g} mm) must be smaller than the square "
                    f"({self.square_m * 1000:g} mm)"
                )
            if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
                raise BoardError(f"unknown ArUco dictionary {self.dictionary!r}")
            needed = (self.squares_x * self.squares_y) // 2
            size = cv2.aruco.getPredefinedDictionary(
                getattr(cv2.aruco, self.dictionary)
            ).bytesList.shape[0]
            if needed > size:
                raise BoardError(
                    f"{self.squares_x} x {self.squares_y} squares need {needed} markers but "
                    f"{self.dictionary} has {size}"
                )

    # ---- geometry ------------------------------------------------------------------------
    @property
    def corners_x(self) -> int:
        return self.squares_x - 1

    @property
    def corners_y(self) -> int:
        return self.squares_y - 1

    @property
    def corner_count(self) -> int:
        return self.corners_x * self.corners_y

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def margin_fraction(self) -> float:
        """White margin round a ChArUco marker, as a fraction of the square (0.5 for a chessboard:
        the whole white square is clean)."""
        if self.kind == "chessboard":
            return 0.5
        return 0.5 * (self.square_m - self.marker_m) / self.square_m

    def corner_points_m(self) -> np.ndarray:
        """(corner_count, 3) board coordinates of the inner corners, id order."""
        ids = np.arange(self.corner_count)
        col, row = ids % self.corners_x, ids // self.corners_x
        return np.column_stack(
            [(col + 1) * self.square_m, (row + 1) * self.square_m, np.zeros(len(ids))]
        )

    def describe(self) -> str:
        w, h = (v * 1000 for v in self.size_m)
        text = (
            f"{self.kind} {self.squares_x} x {self.squares_y} squares of "
            f"{self.square_m * 1000:g} mm ({w:g} x {h:g} mm)"
        )
        if self.kind == "charuco":
            text += f", {self.marker_m * 1000:g} mm {self.dictionary} markers"
        return text

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "squares_x": self.squares_x,
            "squares_y": self.squares_y,
            "square_m": self.square_m,
            "marker_m": self.marker_m if self.kind == "charuco" else None,
            "dictionary": self.dictionary if self.kind == "charuco" else None,
        }

    # ---- OpenCV objects ---------------------------------------------------------------------
    def cv_board(self) -> Any:
        if self.kind != "charuco":
            raise BoardError("only a ChArUco board has an OpenCV board object")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )

    def image(self, px_per_square: int, margin_px: int = 0) -> np.ndarray:
        """The board as an 8-bit image (255 = paper) with ``px_per_square`` pixels per square."""
        w, h = self.squares_x * px_per_square, self.squares_y * px_per_square
        if self.kind == "charuco":
            img = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
        else:
            rows, cols = np.indices((self.squares_y, self.squares_x))
            cells = np.where((rows + cols) % 2 == 0, 0, 255).astype(np.uint8)
            img = np.kron(cells, np.ones((px_per_square, px_per_square), np.uint8))
        if margin_px:
            m = int(margin_px)
            img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
        return np.asarray(img)

    def black_squares(self) -> list[tuple[int, int]]:
        """(col, row) of every black square, read off the board's own image."""
        px = 16
        img = self.image(px)
        out = []
        for r in range(self.squares_y):
            for c in range(self.squares_x):
                patch = img[r * px : (r + 1) * px, c * px : (c + 1) * px]
                if patch[1:-1, 1:-1].max() < 128:  # wholly dark: a black square
                    out.append((c, r))
        return out


@dataclass(frozen=True)
class BoardView:
    """The board corners found in one frame."""

    ids: np.ndarray  # (N,) corner ids
    image_px: np.ndarray  # (N, 2) float64
    object_m: np.ndarray  # (N, 3) board coordinates
    markers: int = 0  # ChArUco markers seen (0 for a chessboard)

    def __len__(self) -> int:
        return len(self.ids)


class BoardDetector:
    """Finds a :class:`BoardSpec` in grey frames (ChArUco markers + corners, or a chessboard)."""

    def __init__(self, board: BoardSpec, min_corners: int = 6):
        self.board = board
        self.min_corners = int(min_corners)
        self._points = board.corner_points_m()
        if board.kind == "charuco":
            params = cv2.aruco.CharucoParameters()
            params.minMarkers = 1
            self._detector = cv2.aruco.CharucoDetector(board.cv_board(), params)

    def detect(self, gray: np.ndarray) -> BoardView | None:
        """The corners in ``gray``, or None when fewer than ``min_corners`` were found."""
        if self.board.kind == "charuco":
            corners, ids, _, marker_ids = self._detector.detectBoard(gray)
            if ids is None or len(ids) < self.min_corners:
                return None
            ids = np.asarray(ids, int).reshape(-1)
            px = np.asarray(corners, np.float64).reshape(-1, 2)
            markers = 0 if marker_ids is None else len(marker_ids)
        else:
            pattern = (self.board.corners_x, self.board.corners_y)
            flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
            found, corners = cv2.findChessboardCornersSB(gray, pattern, flags=flags)
            if not found or corners is None:
                return None
            px = np.asarray(corners, np.float64).reshape(-1, 2)
            ids = np.arange(len(px))
            markers = 0
        order = np.argsort(ids)
        ids, px = ids[order], px[order]
        if self.board.kind == "charuco":
            ids, px = self._refine(gray, ids, px)
            if len(ids) < self.min_corners:
                return None
        return BoardView(ids, px, self._points[ids], markers)

    #: Successive cornerSubPix windows (half-size as a fraction of the distance to the nearest
    #: neighbouring corner). WHY: OpenCV interpolates a ChArUco corner from the homography of
    #: the markers next to it, which under a wide lens's distortion puts border corners up to
    #: 3 px off, beyond the reach of a window that stays inside the squares' clean margin; a
    #: wide first window pulls them in, a narrow one then removes the markers' influence.
    #: On rendered views through the shipped 110 deg lens: corner RMS 0.05-0.1 px in most views
    #: (0.1-0.6 px before). Corners still off are removed by the calibration's outlier pass.
    REFINE_WINDOWS = (0.3, 0.3, 0.1, 0.1)

    def _refine(
        self, gray: np.ndarray, ids: np.ndarray, px: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        h, w = gray.shape[:2]
        pos = {int(i): k for k, i in enumerate(ids)}
        nx = self.board.corners_x
        spacing = np.full(len(ids), np.inf)
        for k, i in enumerate(ids):
            for j in (i - 1, i + 1, i - nx, i + nx):
                if j in pos and abs(j % nx - i % nx) <= 1:
                    spacing[k] = min(spacing[k], float(np.hypot(*(px[pos[j]] - px[k]))))
        spacing[~np.isfinite(spacing)] = float(np.median(spacing[np.isfinite(spacing)]))
        start = px.copy()
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        for frac in self.REFINE_WINDOWS:
            for k in range(len(ids)):
                win = max(2, round(frac * spacing[k]))
                x, y = px[k]
                if not (win + 1 <= x < w - win - 1 and win + 1 <= y < h - win - 1):
                    continue  # the window would leave the image: keep the estimate
                c = px[k].astype(np.float32).reshape(1, 1, 2).copy()
                px[k] = cv2.cornerSubPix(gray, c, (win, win), (-1, -1), criteria).reshape(2)
        # A corner that ran off (a quarter of the spacing) is not trusted; nor one at the border.
        moved = np.hypot(*(px - start).T)
        border = 0.25 * spacing
        keep = (
            (moved < 0.25 * spacing)
            & (px[:, 0] >= border)
            & (px[:, 1] >= border)
            & (px[:, 0] <= w - 1 - border)
            & (px[:, 1] <= h - 1 - border)
        )
        return ids[keep], px[keep]

    def edge_blur_px(self, gray: np.ndarray, view: BoardView) -> float:
        """Median blur (Gaussian sigma, px) of the square edges between neighbouring corners.

        The midpoint of two neighbouring inner corners lies on the edge between a black and a
        white square; the intensity profile across it, over the white square's clean margin,
        is a blurred step whose derivative's spread is the blur. NaN if no edge was measurable
        (the board too small in the image).
        """
        pos = {int(i): p for i, p in zip(view.ids, view.image_px)}
        nx = self.board.corners_x
        img = gray.astype(np.float32)
        sigmas = []
        for i, p in pos.items():
            for j in (i + 1, i + nx):
                if j not in pos or (j == i + 1 and (i + 1) % nx == 0):
                    continue
                q = pos[j]
                d = q - p
                length = float(np.hypot(*d))
                # The clean margin is measured across the edge: a foreshortened square is
                # narrower that way, and a window reaching the marker would widen the profile.
                across = [
                    float(np.hypot(*(pos[k] - p)))
                    for k in ((i + nx, i - nx) if j == i + 1 else (i + 1, i - 1))
                    if k in pos and (j != i + 1 or abs(k % nx - i % nx) <= 1)
                ]
                if not across:
                    continue
                half = 0.7 * self.board.margin_fraction * min(length, *across)
                if half < 2.5:
                    continue
                n = np.array([-d[1], d[0]]) / length
                t = np.linspace(-half, half, max(9, int(4 * half)))
                pts = (p + q) / 2 + t[:, None] * n
                prof = _bilinear(img, pts)
                if prof is None:
                    continue
                deriv = np.diff(prof)
                if deriv.sum() < 0:
                    deriv = -deriv
                contrast = float(deriv.sum())
                if contrast < 20.0:  # no clear black/white step here
                    continue
                w = np.clip(deriv, 0.0, None)
                x = 0.5 * (t[1:] + t[:-1])
                mu = float((w * x).sum() / w.sum())
                var = float((w * (x - mu) ** 2).sum() / w.sum()) - (t[1] - t[0]) ** 2 / 12
                sigmas.append(math.sqrt(max(var, 0.0)))
        return float(np.median(sigmas)) if sigmas else float("nan")


def _bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray | None:
    h, w = img.shape
    x, y = pts[:, 0], pts[:, 1]
    if x.min() < 0 or y.min() < 0 or x.max() > w - 2 or y.max() > h - 2:
        return None
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    a = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return np.asarray(a * (1 - fy) + b * fy)
