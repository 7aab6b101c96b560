"""The nested perching target: its markers' geometry in T and its printed image.

Target frame T is OpenCV's marker frame of the large marker (docs/frames.md): x toward the
printed marker's right edge, y toward its top edge, z out of the printed face. Each marker's
corners are listed in the order ``cv2.SOLVEPNP_IPPE_SQUARE`` and ``detectMarkers`` use:
top-left, top-right, bottom-right, bottom-left of the marker as printed.

The printed image is computed by exact area coverage of each black cell (every texel holds the
fraction of it that is paper), so it is anti-aliased at any resolution without a bias in edge
positions; the synthetic camera and the printable sheet both use it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.vision.settings import TargetSettings

if TYPE_CHECKING:
    import cv2


class TargetError(GroundStationError, ValueError):
    """A target that cannot be built or printed; the message names the marker."""


@cache
def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """OpenCV's predefined ArUco dictionary called ``name`` (e.g. ``"DICT_4X4_1000"``)."""
    import cv2

    const = getattr(cv2.aruco, name, None)
    if not name.startswith("DICT_") or not isinstance(const, int):
        import difflib

        known = [n for n in dir(cv2.aruco) if n.startswith("DICT_")]
        close = difflib.get_close_matches(name, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise TargetError(f"unknown ArUco dictionary {name!r}{hint}")
    return cv2.aruco.getPredefinedDictionary(const)


def dictionary_size(name: str) -> int:
    """Number of markers in the dictionary (valid ids are 0 .. size - 1)."""
    return int(aruco_dictionary(name).bytesList.shape[0])


def marker_cells(dictionary: str, marker_id: int) -> np.ndarray:
    """The marker as printed, one entry per cell including the one-cell black border.

    Returns an (n, n) bool array, True where the cell is white; row 0 is the top row.
    """
    import cv2

    d = aruco_dictionary(dictionary)
    n = int(d.markerSize) + 2
    image = cv2.aruco.generateImageMarker(d, int(marker_id), n, borderBits=1)
    return image > 127


@dataclass(frozen=True, eq=False)
class TargetMarker:
    """One square marker of the target, with its corners in T (metres)."""

    name: str
    dictionary: str
    id: int
    side_length_m: float
    offset_m: np.ndarray  # (3,) marker centre in T
    object_points_m: np.ndarray  # (4, 3) TL, TR, BR, BL in T
    cells_white: np.ndarray  # (n, n) bool, True = white cell, row 0 at the top (+y_T)

    @property
    def cells(self) -> int:
        """Cells per side including the black border (6 for 4x4 codes)."""
        return int(self.cells_white.shape[0])

    @property
    def cell_m(self) -> float:
        return self.side_length_m / self.cells

    @property
    def label(self) -> str:
        return f"{self.name} ({self.dictionary} id {self.id}, {self.side_length_m * 1000:g} mm)"

    def local_object_points_m(self) -> np.ndarray:
        """Corners about the marker's own centre: what ``solvePnP`` gets for this marker."""
        local: np.ndarray = self.object_points_m - self.offset_m
        return local

    def cell_bounds_m(self, row: int, col: int) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of one cell in T."""
        half = self.side_length_m / 2
        x0 = self.offset_m[0] - half + col * self.cell_m
        y1 = self.offset_m[1] + half - row * self.cell_m
        return x0, x0 + self.cell_m, y1 - self.cell_m, y1

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return aruco_dictionary(self.dictionary)


def make_marker(
    name: str,
    dictionary: str,
    marker_id: int,
    side_length_m: float,
    offset_m: Iterable[float] = (0.0, 0.0, 0.0),
) -> TargetMarker:
    """Build one marker, checking its dictionary and id (errors name the marker)."""
    try:
        size = dictionary_size(dictionary)
    except TargetError as exc:
        raise TargetError(f"marker {name!r}: {exc}") from None
    if not 0 <= int(marker_id) < size:
        raise TargetError(
            f"marker {name!r}: id {marker_id} is not in {dictionary} (ids 0..{size - 1})"
        )
    if not side_length_m > 0:
        raise TargetError(f"marker {name!r}: side_length_m must be positive, got {side_length_m}")
    offset = np.asarray(tuple(offset_m), dtype=float).reshape(3)
    if abs(offset[2]) > 0:
        raise TargetError(
            f"marker {name!r}: offset_m z must be 0 (markers are printed on the target plane)"
        )
    h = side_length_m / 2
    corners = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]]) + offset
    for arr in (offset, corners):
        arr.setflags(write=False)
    cells = marker_cells(dictionary, int(marker_id))
    cells.setflags(write=False)
    return TargetMarker(
        name, dictionary, int(marker_id), float(side_length_m), offset, corners, cells
    )


def _coverage(edges_texel: np.ndarray, count: int) -> np.ndarray:
    """Fraction of each texel [j, j+1) covered by each interval [edges[i], edges[i+1]).

    Returns (len(edges) - 1, count): row i is the overlap profile of interval i.
    """
    j = np.arange(count, dtype=np.float64)[None, :]
    e = np.asarray(edges_texel, dtype=np.float64)[:, None]
    cum = np.clip(e - j, 0.0, 1.0)  # how much of texel j lies left of each edge
    return (cum[1:] - cum[:-1]).astype(np.float32)


class NestedTarget:
    """The perching target: the large marker first, the small one (if any) nested in it."""

    def __init__(self, markers: Iterable[TargetMarker], quiet_zone_m: float = 0.025):
        self.markers: tuple[TargetMarker, ...] = tuple(markers)
        if not self.markers:
            raise TargetError("a target needs at least one marker")
        names = [m.name for m in self.markers]
        if len(set(names)) != len(names):
            raise TargetError(f"marker names must differ, got {names}")
        if quiet_zone_m < 0:
            raise TargetError(f"quiet_zone_m must be >= 0, got {quiet_zone_m}")
        self.quiet_zone_m = float(quiet_zone_m)

    @classmethod
    def from_settings(cls, settings: TargetSettings) -> NestedTarget:
        markers = [
            make_marker(m.name, m.dictionary, m.id, m.side_length_m, m.offset_m)
            for m in settings.markers
        ]
        return cls(markers, settings.quiet_zone_m)

    @classmethod
    def default(cls) -> NestedTarget:
        """The paper's target (150 mm DICT_4X4_1000 id 997, 25 mm DICT_ARUCO_ORIGINAL id 5)."""

        return cls.from_settings(TargetSettings())

    @property
    def large(self) -> TargetMarker:
        return self.markers[0]

    @property
    def small(self) -> TargetMarker | None:
        return self.markers[1] if len(self.markers) > 1 else None

    def by_name(self, name: str) -> TargetMarker:
        for m in self.markers:
            if m.name == name:
                return m
        raise KeyError(f"no marker named {name!r} (have {', '.join(m.name for m in self.markers)})")

    def __repr__(self) -> str:
        return f"NestedTarget({'; '.join(m.label for m in self.markers)})"

    # --------------------------------------------------------------------------- layout
    def check_layout(self, margin_cells: float = 1.0) -> None:
        """Raise unless every nested marker sits on white cells of the large one.

        A small marker printed over black cells of the large marker merges its black border
        with them and is not detected (the paper's DICT_4X4_100 has no id 997; DICT_4X4_1000
        id 997 has a white 2x2 centre). ``margin_cells`` of the nested marker's own cell size
        must be white around it too, so its border stands out.
        """
        large = self.large
        for m in self.markers[1:]:
            pad = margin_cells * m.cell_m
            x0 = m.offset_m[0] - m.side_length_m / 2 - pad
            x1 = m.offset_m[0] + m.side_length_m / 2 + pad
            y0 = m.offset_m[1] - m.side_length_m / 2 - pad
            y1 = m.offset_m[1] + m.side_length_m / 2 + pad
            lx0, lx1 = (
                large.offset_m[0] - large.side_length_m / 2,
                large.offset_m[0] + large.side_length_m / 2,
            )
            ly0, ly1 = (
                large.offset_m[1] - large.side_length_m / 2,
                large.offset_m[1] + large.side_length_m / 2,
            )
            if x0 < lx0 or x1 > lx1 or y0 < ly0 or y1 > ly1:
                raise TargetError(
                    f"marker {m.name!r} ({m.side_length_m * 1000:g} mm at {tuple(m.offset_m[:2])}) with a "
                    f"{margin_cells:g}-cell white margin does not fit inside marker {large.name!r}"
                )
            black = []
            for r in range(large.cells):
                for c in range(large.cells):
                    if large.cells_white[r, c]:
                        continue
                    cx0, cx1, cy0, cy1 = large.cell_bounds_m(r, c)
                    if min(cx1, x1) - max(cx0, x0) > 1e-9 and min(cy1, y1) - max(cy0, y0) > 1e-9:
                        black.append((r, c))
            if black:
                raise TargetError(
                    f"marker {m.name!r} ({m.dictionary} id {m.id}) overlaps black cells (row, col) "
                    f"{black} of marker {large.name!r} ({large.dictionary} id {large.id}); choose a "
                    "large-marker id whose cells under the small marker are white"
                )

    # --------------------------------------------------------------------------- image
    def extent_m(self, margin_m: float | None = None) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in T of all markers plus the white quiet zone."""
        pad = self.quiet_zone_m if margin_m is None else float(margin_m)
        pts = np.vstack([m.object_points_m for m in self.markers])
        return (
            float(pts[:, 0].min() - pad),
            float(pts[:, 0].max() + pad),
            float(pts[:, 1].min() - pad),
            float(pts[:, 1].max() + pad),
        )

    def texture_shape(self, px_per_m: float, margin_m: float | None = None) -> tuple[int, int]:
        x0, x1, y0, y1 = self.extent_m(margin_m)
        return math.ceil((y1 - y0) * px_per_m - 1e-9), math.ceil((x1 - x0) * px_per_m - 1e-9)

    def paper_fraction(
        self,
        px_per_m: float,
        margin_m: float | None = None,
        origin_m: tuple[float, float] | None = None,
        shape: tuple[int, int] | None = None,
    ) -> np.ndarray:
        """Float32 image of the target: 1 = paper, 0 = ink, exact area coverage per texel.

        Texel (row i, col j) covers x in [x0 + j/ppm, x0 + (j+1)/ppm] and y in
        [y1 - (i+1)/ppm, y1 - i/ppm] where ``origin_m = (x0, y1)`` is the top-left corner (by
        default that of :meth:`extent_m`). Later markers are painted over earlier ones.
        """
        if not px_per_m > 0:
            raise TargetError(f"px_per_m must be positive, got {px_per_m}")
        ex0, _, _, ey1 = self.extent_m(margin_m)
        x0, y1 = origin_m if origin_m is not None else (ex0, ey1)
        rows, cols = shape if shape is not None else self.texture_shape(px_per_m, margin_m)
        if rows * cols > 400_000_000:
            raise TargetError(
                f"texture of {rows}x{cols} px is too large; lower px_per_m ({px_per_m})"
            )
        img = np.ones((rows, cols), np.float32)
        for m in self.markers:
            n = m.cells
            half = m.side_length_m / 2
            xs = (m.offset_m[0] - half + np.arange(n + 1) * m.cell_m - x0) * px_per_m
            ds = (y1 - (m.offset_m[1] + half - np.arange(n + 1) * m.cell_m)) * px_per_m
            c_lo, c_hi = max(0, math.floor(xs[0])), min(cols, math.ceil(xs[-1]))
            r_lo, r_hi = max(0, math.floor(ds[0])), min(rows, math.ceil(ds[-1]))
            if c_lo >= c_hi or r_lo >= r_hi:
                continue
            cx = _coverage(xs - c_lo, c_hi - c_lo)  # (n, w)
            cy = _coverage(ds - r_lo, r_hi - r_lo)  # (n, h)
            white = cy.T @ m.cells_white.astype(np.float32) @ cx
            square = np.outer(cy.sum(axis=0), cx.sum(axis=0))
            block = img[r_lo:r_hi, c_lo:c_hi]
            block *= 1.0 - square
            block += white
        np.clip(img, 0.0, 1.0, out=img)
        return img

    def texture(self, px_per_m: float, margin_m: float | None = None) -> np.ndarray:
        """The printed target as uint8 grayscale (255 = white paper) with its quiet zone.

        Its top-left corner is at ``(x_min, y_max)`` of :meth:`extent_m`; see
        :meth:`paper_fraction` for the texel geometry.
        """
        return np.rint(self.paper_fraction(px_per_m, margin_m) * 255.0).astype(np.uint8)
