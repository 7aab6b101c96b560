"""Sub-pixel marker corners from the four border edges, and a check of the marker's code.

WHY not a corner detector: on the blurred L-shaped outer corner of a marker, cornerSubPix
(what ArUco's CORNER_REFINE_SUBPIX runs) is pulled inward by 0.1-0.4 px on rendered frames;
at 30 px per marker that is a 1-3 % range error, centimetres at a metre. Straight edges are
not biased by a symmetric blur, and a marker edge is a straight line in ideal normalised
coordinates whatever the lens does to it in the picture. So:

1. sample short intensity profiles across each side, symmetric about the current estimate;
2. locate the edge in each profile by area: between the dark and light ends the normalised
   profile integrates to the distance from the edge to the profile's end. With a window
   symmetric about the edge this holds for any symmetric blur even when the blur's tails
   run past the window (both ends' levels are then off by the same amount), and there is no
   pixel-phase bias (a gradient peak on an interpolated profile has ~0.1 px);
3. undistort the edge points, fit a line per side (total least squares, one outlier pass),
   intersect neighbouring sides; repeat if the corners moved, which re-centres the windows.

The profiles reach half a cell each way: further in, the code cells next to the border may
be white; further out, the quiet zone may end. Dozens of points per side average the noise.

``code_matches`` reads every cell at the refined corners (four samples per cell, the way
ArUco takes the majority of each cell), so a marker tracked without running the detector is
still checked to be ours, bit for bit.

The per-sample loops are compiled with numba (``nogil``, cached on disk): in numpy the same
work is ~80 small array operations per pass, ~200 us on this project's machines, more than a
whole frame's budget. The lens mappings are ``vision.lens``'s compiled ones.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from groundstation.vision.lens import Lens, _project, _undistort

#: Corners that move more than this (px) in one pass are refined once more.
_RECENTRE_PX = 0.3
#: Longest half-profile (px) of the first pass and of the re-centred passes.
_FIRST_REACH_PX = 8.0
_REACH_PX = 4.0


class EdgeFit(NamedTuple):
    corners_px: np.ndarray  # (4, 2) distorted pixels, OpenCV corner order
    corners_n: np.ndarray  # (4, 2) ideal normalised coordinates
    dark: float  # grey level of the black border
    light: float  # grey level of the paper around it
    passes: int


def quad_side_px(corners_px: np.ndarray) -> float:
    """Mean side length of a quad (px)."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = np.asarray(corners_px, float).reshape(4, 2).tolist()
    return 0.25 * (
        math.hypot(x1 - x0, y1 - y0)
        + math.hypot(x2 - x1, y2 - y1)
        + math.hypot(x3 - x2, y3 - y2)
        + math.hypot(x0 - x3, y0 - y3)
    )


# ---- compiled kernels ------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _bilinear(gray: np.ndarray, x: float, y: float) -> float:
    h, w = gray.shape
    x0 = math.floor(x)
    y0 = math.floor(y)
    fx, fy = x - x0, y - y0
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    top = gray[y0, x0] * (1.0 - fx) + gray[y0, x1] * fx
    bottom = gray[y1, x0] * (1.0 - fx) + gray[y1, x1] * fx
    return top * (1.0 - fy) + bottom * fy


@njit(cache=True, nogil=True)
def _edge_points(gray, base, plus, n, reach, orient):  # pragma: no cover - compiled
    """Edge point per profile (px), its validity, and the dark/light levels.

    ``base`` (4n, 2) are points on the current sides (n per side), ``plus`` the same points
    nudged along the side (for the tangent). Profiles run from ``-reach`` (inside) to
    ``+reach`` (outside) in 0.5 px steps.
    """
    h, w = gray.shape
    m = base.shape[0]
    k = round(4.0 * reach) + 1
    prof = np.empty((m, k))
    normal = np.empty((m, 2))
    inside = np.ones(m, np.bool_)
    for i in range(m):
        tx = plus[i, 0] - base[i, 0]
        ty = plus[i, 1] - base[i, 1]
        norm = math.sqrt(tx * tx + ty * ty)
        if not norm > 0.0:
            inside[i] = False
            normal[i, 0] = 0.0
            normal[i, 1] = 0.0
            continue
        nx = orient * ty / norm
        ny = -orient * tx / norm
        normal[i, 0] = nx
        normal[i, 1] = ny
        for j in range(k):
            s = -reach + 0.5 * j
            x = base[i, 0] + s * nx
            y = base[i, 1] + s * ny
            if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
                inside[i] = False
                break
            prof[i, j] = _bilinear(gray, x, y)
    levels = np.full((4, 2), np.nan)
    buf = np.empty(n)
    for e in range(4):
        for end in range(2):
            col = 0 if end == 0 else k - 1
            c = 0
            for i in range(e * n, (e + 1) * n):
                if inside[i]:
                    buf[c] = prof[i, col]
                    c += 1
            if c >= 3:
                levels[e, end] = np.median(buf[:c])
    edge = np.empty((m, 2))
    good = np.zeros(m, np.bool_)
    for i in range(m):
        e = i // n
        dark, light = levels[e, 0], levels[e, 1]
        contrast = light - dark
        edge[i, 0] = base[i, 0]
        edge[i, 1] = base[i, 1]
        if not inside[i] or not contrast >= 8.0:
            continue
        area = 0.0
        for j in range(k):
            f = (prof[i, j] - dark) / contrast
            area += f if 0 < j < k - 1 else 0.5 * f
        area *= 0.5
        s_edge = reach - area
        f0 = (prof[i, 0] - dark) / contrast
        f1 = (prof[i, k - 1] - dark) / contrast
        if abs(f0) < 0.15 and abs(f1 - 1.0) < 0.15 and abs(s_edge) < reach - 0.5:
            good[i] = True
            edge[i, 0] = base[i, 0] + s_edge * normal[i, 0]
            edge[i, 1] = base[i, 1] + s_edge * normal[i, 1]
    return edge, good, levels


@njit(cache=True, nogil=True)
def _fit_corners(points, good, n):  # pragma: no cover - compiled
    """Lines through each side's good points (TLS, one 3-sigma pass) -> 4 corners, ok."""
    normals = np.empty((4, 2))
    offs = np.empty(4)
    corners = np.full((4, 2), np.nan)
    for e in range(4):
        use = np.zeros(n, np.bool_)
        for i in range(n):
            p = e * n + i
            use[i] = good[p] and math.isfinite(points[p, 0]) and math.isfinite(points[p, 1])
        nx = 0.0
        ny = 0.0
        mx = 0.0
        my = 0.0
        for _ in range(2):
            c = 0
            mx = 0.0
            my = 0.0
            for i in range(n):
                if use[i]:
                    mx += points[e * n + i, 0]
                    my += points[e * n + i, 1]
                    c += 1
            if c < 3:
                return corners, False
            mx /= c
            my /= c
            sxx = 0.0
            syy = 0.0
            sxy = 0.0
            for i in range(n):
                if use[i]:
                    dx = points[e * n + i, 0] - mx
                    dy = points[e * n + i, 1] - my
                    sxx += dx * dx
                    syy += dy * dy
                    sxy += dx * dy
            theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # direction of largest spread
            nx = -math.sin(theta)
            ny = math.cos(theta)
            ss = 0.0
            for i in range(n):
                if use[i]:
                    r = (points[e * n + i, 0] - mx) * nx + (points[e * n + i, 1] - my) * ny
                    ss += r * r
            limit = 3.0 * math.sqrt(ss / c) + 1e-12
            changed = False
            for i in range(n):
                if use[i]:
                    r = (points[e * n + i, 0] - mx) * nx + (points[e * n + i, 1] - my) * ny
                    if abs(r) > limit:
                        use[i] = False
                        changed = True
            if not changed:
                break
        normals[e, 0] = nx
        normals[e, 1] = ny
        offs[e] = nx * mx + ny * my
    for i in range(4):
        a = (i + 3) % 4  # corner i joins side i-1 (corner i-1 -> i) and side i
        det = normals[a, 0] * normals[i, 1] - normals[a, 1] * normals[i, 0]
        if abs(det) < 1e-6:
            return corners, False
        corners[i, 0] = (offs[a] * normals[i, 1] - offs[i] * normals[a, 1]) / det
        corners[i, 1] = (normals[a, 0] * offs[i] - normals[i, 0] * offs[a]) / det
    return corners, True


@njit(cache=True, nogil=True)
def _cell_means(gray, px, samples_per_cell):  # pragma: no cover - compiled
    h, w = gray.shape
    cells = px.shape[0] // samples_per_cell
    out = np.empty(cells)
    for c in range(cells):
        acc = 0.0
        for s in range(samples_per_cell):
            x = px[c * samples_per_cell + s, 0]
            y = px[c * samples_per_cell + s, 1]
            if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
                out[:] = np.nan
                return out
            acc += _bilinear(gray, x, y)
        out[c] = acc / samples_per_cell
    return out


@njit(cache=True, nogil=True)
def _one_pass(
    gray, c_px, cn, cells, k, d, r_max, fisheye, tangential, max_reach
):  # pragma: no cover
    """One refinement pass: (new_px, new_n, dark, light, ok)."""
    side = 0.0
    for i in range(4):
        j = (i + 1) % 4
        side += math.sqrt((c_px[j, 0] - c_px[i, 0]) ** 2 + (c_px[j, 1] - c_px[i, 1]) ** 2)
    side /= 4.0
    cell = side / cells
    reach = round(2.0 * min(max_reach, max(1.5, 0.5 * cell))) / 2.0
    n = int(min(16.0, max(6.0, side // 2)))
    t0 = min(0.3, (reach + 2.0) / max(side, 1.0))
    pts = np.empty((8 * n, 2))
    for e in range(4):
        f = (e + 1) % 4
        dx = cn[f, 0] - cn[e, 0]
        dy = cn[f, 1] - cn[e, 1]
        for i in range(n):
            t = t0 + (1.0 - 2.0 * t0) * i / (n - 1)
            pts[e * n + i, 0] = cn[e, 0] + t * dx
            pts[e * n + i, 1] = cn[e, 1] + t * dy
            pts[4 * n + e * n + i, 0] = cn[e, 0] + (t + 1e-4) * dx
            pts[4 * n + e * n + i, 1] = cn[e, 1] + (t + 1e-4) * dy
    mapped = _project(pts, k, d, r_max, fisheye)
    base = mapped[: 4 * n]
    plus = mapped[4 * n :]
    area2 = 0.0  # shoelace: > 0 when the corners run clockwise on screen (y down)
    for i in range(4):
        j = (i + 1) % 4
        area2 += c_px[i, 0] * c_px[j, 1] - c_px[j, 0] * c_px[i, 1]
    orient = 1.0 if area2 > 0 else -1.0
    edge_px, good, levels = _edge_points(gray, base, plus, n, reach, orient)
    new_px = np.full((4, 2), np.nan)
    dark = 0.0
    light = 0.0
    for e in range(4):
        dark += levels[e, 0] / 4.0
        light += levels[e, 1] / 4.0
    edge_n = _undistort(edge_px, k, d, r_max, fisheye, tangential)
    new_n, ok = _fit_corners(edge_n, good, n)
    if not ok:
        return new_px, new_n, dark, light, False
    new_px = _project(new_n, k, d, r_max, fisheye)
    limit = max(2.5, 0.6 * cell)
    for i in range(4):
        for c in range(2):
            if not (abs(new_px[i, c] - c_px[i, c]) <= limit):
                return new_px, new_n, dark, light, False
    return new_px, new_n, dark, light, True


@njit(cache=True, nogil=True)
def cells_px(c_px, cells):  # pragma: no cover - compiled
    """Cell size (px) of a quad with ``cells`` cells per side."""
    side = 0.0
    for i in range(4):
        j = (i + 1) % 4
        side += math.sqrt((c_px[j, 0] - c_px[i, 0]) ** 2 + (c_px[j, 1] - c_px[i, 1]) ** 2)
    return side / (4.0 * cells)


@njit(cache=True, nogil=True)
def _refine(
    gray, c_px, cn, cells, k, d, r_max, fisheye, tangential, max_passes
):  # pragma: no cover
    """Up to ``max_passes`` passes, re-centred while the corners still move."""
    dark = light = math.nan
    widened = False
    passes = 0
    while passes < max_passes:
        passes += 1
        max_reach = _FIRST_REACH_PX if widened else _REACH_PX
        new_px, new_n, dark, light, ok = _one_pass(
            gray, c_px, cn, cells, k, d, r_max, fisheye, tangential, max_reach
        )
        if not ok:
            # The marker may have moved further than a short profile reaches: one wider try
            # (up to half a cell), then give up.
            if passes == 1 and cells_px(c_px, cells) > 2.0 * _REACH_PX:
                widened = True
                continue
            return c_px, cn, dark, light, passes, False
        widened = False
        moved = 0.0
        for i in range(4):
            for c in range(2):
                moved = max(moved, abs(new_px[i, c] - c_px[i, c]))
        c_px, cn = new_px, new_n
        # Re-centre only where it matters: an off-centre window biases the area estimate
        # through the blur tail it cuts off, which is negligible for long profiles.
        reach = min(max_reach, max(1.5, 0.5 * cells_px(c_px, cells)))
        if moved < max(_RECENTRE_PX, 0.15 * reach):
            break
    return c_px, cn, dark, light, passes, True


@njit(cache=True, nogil=True)
def _code_mismatches(gray, cn, cells_white, dark, light, k, d, r_max, fisheye):  # pragma: no cover
    """Cells that do not read as ``cells_white`` (-1 if a sample falls outside the image)."""
    n = cells_white.shape[0]
    fn = float(n)
    # Homography from the cell grid (x = column, y = row, 0..n) to the normalised corners.
    src = np.array([[0.0, 0.0], [fn, 0.0], [fn, fn], [0.0, fn]])
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i in range(4):
        x, y = src[i, 0], src[i, 1]
        u, v = cn[i, 0], cn[i, 1]
        a[2 * i] = np.array([x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y])
        a[2 * i + 1] = np.array([0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y])
        b[2 * i] = u
        b[2 * i + 1] = v
    h = np.linalg.solve(a, b)
    pts = np.empty((4 * n * n, 2))
    sub = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]])
    for r in range(n):
        for c in range(n):
            for s in range(4):
                x = c + 0.5 + sub[s, 0]
                y = r + 0.5 + sub[s, 1]
                w = h[6] * x + h[7] * y + 1.0
                idx = 4 * (r * n + c) + s
                pts[idx, 0] = (h[0] * x + h[1] * y + h[2]) / w
                pts[idx, 1] = (h[3] * x + h[4] * y + h[5]) / w
    px = _project(pts, k, d, r_max, fisheye)
    means = _cell_means(gray, px, 4)
    threshold = 0.5 * (dark + light)
    bad = 0
    for r in range(n):
        for c in range(n):
            m = means[r * n + c]
            if not math.isfinite(m):
                return -1
            if (m > threshold) != cells_white[r, c]:
                bad += 1
    return bad


# ---- refinement ------------------------------------------------------------------------


class EdgeRefiner:
    """Edge-based corner refinement and code check for one lens (stateless, thread-safe)."""

    def __init__(self, lens: Lens, max_passes: int = 3) -> None:
        self.lens = lens
        self.max_passes = max_passes

    def refine(
        self,
        gray: np.ndarray,
        corners_px: np.ndarray,
        cells: int,
        corners_n: np.ndarray | None = None,
    ) -> EdgeFit | None:
        """Refined corners, or None when the edges are not clean enough to trust.

        ``gray`` must be a 2-D uint8 array; ``corners_n`` may pass the ideal normalised
        coordinates of ``corners_px`` if they are known already.
        """
        lens = self.lens
        c_px = np.ascontiguousarray(corners_px, np.float64).reshape(4, 2)
        cn = (
            lens.undistort(c_px)
            if corners_n is None
            else np.ascontiguousarray(corners_n, np.float64)
        )
        if not np.isfinite(cn).all():
            return None
        new_px, new_n, dark, light, passes, ok = _refine(
            gray,
            c_px,
            cn,
            int(cells),
            lens.k,
            lens.d,
            lens.r_max,
            lens.fisheye,
            lens.tangential,
            self.max_passes,
        )
        if not ok:
            return None
        return EdgeFit(new_px, new_n, dark, light, passes)

    def code_matches(self, gray: np.ndarray, fit: EdgeFit, cells_white: np.ndarray) -> bool:
        """True if every cell (border included) reads as ``cells_white`` says.

        Each cell is read at four points and averaged; the threshold is midway between the
        border's and the paper's grey levels that the edge fit found.
        """
        lens = self.lens
        bad = _code_mismatches(
            gray,
            fit.corners_n,
            np.ascontiguousarray(cells_white, np.bool_),
            fit.dark,
            fit.light,
            lens.k,
            lens.d,
            lens.r_max,
            lens.fisheye,
        )
        return bad == 0
