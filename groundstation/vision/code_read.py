"""Reading a nested marker's code cells through the blur, at a position known from the other marker.

WHY: beyond ~50 cm the 25 mm marker's cells are 1-2.4 px wide. The camera's blur (about a
pixel) then spreads each cell over its neighbours: a lone white cell among black ones never
reaches the midway grey level, so a per-cell threshold (ArUco's, or ``EdgeRefiner.code_matches``)
misreads it, and the naive whole-frame ArUco pass decodes the marker in only a fraction of
frames. But where the large marker is found, the small one's corners are known to a small
fraction of a pixel (the target is planar), so the pixels can be explained instead of
thresholded: each pixel is modelled as

    I(p) = dark + (light - dark) * sum_c w_c * K_c(p)

where K_c(p) is the fraction of a Gaussian blur centred on pixel p that falls on cell c (in
the marker's cell coordinates, through the homography of the predicted corners), w_c = 0 for
the black border, 1 for the white paper around it, and unknown for the code cells. Dark,
light and the code cells' whiteness are solved by linear least squares over every pixel up to
``_FIT_MARGIN_CELLS`` outside the marker; the blur width is the candidate with the smallest
residual. A code cell reads white when its solved whiteness is above 0.5: the code is read
bit by bit from the pixels and must equal the configured one exactly (no expected value
enters the fit), so a look-alike with a flipped bit at the same place is not our marker.

The corners come from the other marker, not from this one, so such a read detects and
identifies the marker but gives no pose of its own (``vision.detect`` marks it "read").
Compiled with numba (``nogil``): ~10-25 us per blur candidate for a 10-20 px marker.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

#: Blur widths tried (px, Gaussian sigma of optics + pixel integration); the best fit wins.
DEFAULT_SIGMAS_PX = (0.65, 0.85, 1.1)
#: Pixels this many cells outside the marker's border still enter the fit (the white paper
#: there pins the light level; the nested marker has at least one white cell round it).
_FIT_MARGIN_CELLS = 0.75
#: Cells modelled round the marker (white); blur reaching beyond them also counts as white.
_RINGS = 2
#: A cell whose blur weight on a pixel is below this is left out of that pixel's row.
_SUPPORT_SIGMAS = 3.2
#: Tabulated normal CDF: Phi(t) for t in [-6, 6] at 1/128 steps (linear interpolation).
_PHI_MIN = -6.0
_PHI_SCALE = 128.0
_PHI = np.array([0.5 * (1.0 + math.erf((_PHI_MIN + i / _PHI_SCALE) / math.sqrt(2.0)))
                 for i in range(int(12 * _PHI_SCALE) + 2)])


class CodeRead(NamedTuple):
    whiteness: np.ndarray  # (n-2, n-2) solved whiteness of the code cells, row 0 at the top
    dark: float  # solved grey level of the ink
    light: float  # solved grey level of the paper
    rms: float  # RMS residual of the fit (grey levels)
    sigma_px: float  # blur width of the best fit
    pixels: int


@njit(cache=True, nogil=True)
def _phi(t, table):  # pragma: no cover - compiled
    s = (t - _PHI_MIN) * _PHI_SCALE
    if s <= 0.0:
        return 0.0
    i = int(s)
    if i >= table.shape[0] - 1:
        return 1.0
    f = s - i
    return table[i] * (1.0 - f) + table[i + 1] * f


@njit(cache=True, nogil=True)
def _cell_homography(corners, n):  # pragma: no cover - compiled
    """3x3 map from pixels to cell coordinates (x = column, y = row, 0..n across the marker)."""
    fn = float(n)
    dst = np.array([[0.0, 0.0], [fn, 0.0], [fn, fn], [0.0, fn]])
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i in range(4):
        x, y = corners[i, 0], corners[i, 1]
        u, v = dst[i, 0], dst[i, 1]
        a[2 * i, 0], a[2 * i, 1], a[2 * i, 2] = x, y, 1.0
        a[2 * i, 6], a[2 * i, 7] = -u * x, -u * y
        a[2 * i + 1, 3], a[2 * i + 1, 4], a[2 * i + 1, 5] = x, y, 1.0
        a[2 * i + 1, 6], a[2 * i + 1, 7] = -v * x, -v * y
        b[2 * i] = u
        b[2 * i + 1] = v
    h = np.linalg.solve(a, b)
    out = np.ones((3, 3))
    for i in range(8):
        out[i // 3, i % 3] = h[i]
    return out


@njit(cache=True, nogil=True)
def _solve_spd(a, b):  # pragma: no cover - compiled
    """Cholesky solve of a small symmetric positive definite system (NaN if it is not).

    WHY not np.linalg.solve: its LAPACK call costs ~20 us for 27 unknowns here, this ~4 us.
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
    y = np.empty(n)
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= low[i, k] * y[k]
        y[i] = t / low[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        t = y[i]
        for k in range(i + 1, n):
            t -= low[k, i] * x[k]
        x[i] = t / low[i, i]
    return x


@njit(cache=True, nogil=True)
def _read(gray, corners, known, unknown_index, n_unknown, sigmas, table):  # pragma: no cover
    """Least-squares read at each blur width; returns the best (solution, ss, pixels, sigma)."""
    n = known.shape[0] - 2 * _RINGS
    size = known.shape[0]
    g = _cell_homography(corners, n)
    # Pixels per cell along the marker's two axes (blur is isotropic in the image).
    sx = 0.5 * (math.hypot(corners[1, 0] - corners[0, 0], corners[1, 1] - corners[0, 1])
                + math.hypot(corners[2, 0] - corners[3, 0], corners[2, 1] - corners[3, 1])) / n
    sy = 0.5 * (math.hypot(corners[3, 0] - corners[0, 0], corners[3, 1] - corners[0, 1])
                + math.hypot(corners[2, 0] - corners[1, 0], corners[2, 1] - corners[1, 1])) / n
    h, w = gray.shape
    fm = _FIT_MARGIN_CELLS
    x0 = max(0, int(math.floor(corners[:, 0].min() - fm * sx)))
    x1 = min(w - 1, int(math.ceil(corners[:, 0].max() + fm * sx)))
    y0 = max(0, int(math.floor(corners[:, 1].min() - fm * sy)))
    y1 = min(h - 1, int(math.ceil(corners[:, 1].max() + fm * sy)))
    cap = (x1 - x0 + 1) * (y1 - y0 + 1)
    us = np.empty((cap, 2))
    values = np.empty(cap)
    p = 0
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            den = g[2, 0] * x + g[2, 1] * y + g[2, 2]
            ux = (g[0, 0] * x + g[0, 1] * y + g[0, 2]) / den
            uy = (g[1, 0] * x + g[1, 1] * y + g[1, 2]) / den
            if ux < -fm or ux > n + fm or uy < -fm or uy > n + fm:
                continue
            us[p, 0] = ux
            us[p, 1] = uy
            values[p] = gray[y, x]
            p += 1
    nu = 2 + n_unknown
    best_sol = np.zeros(nu)
    best_ss = math.inf
    best_sigma = math.nan
    if p < nu + 4:
        return best_sol, best_ss, p, best_sigma
    ex = np.empty(size + 1)
    ey = np.empty(size + 1)
    cols = np.empty(nu, np.int64)
    vals = np.empty(nu)
    sum_sq = 0.0
    for i in range(p):
        sum_sq += values[i] * values[i]
    for s in range(sigmas.shape[0]):
        sux = sigmas[s] / sx
        suy = sigmas[s] / sy
        # Normal equations accumulated row by row: a pixel's row has only the few cells its
        # blur reaches (upper triangle; the unknowns' indices rise with the loops below).
        ata = np.zeros((nu, nu))
        atb = np.zeros(nu)
        for i in range(p):
            ux = us[i, 0]
            uy = us[i, 1]
            cx0 = max(0, int(math.floor(ux - _SUPPORT_SIGMAS * sux)) + _RINGS)
            cx1 = min(size - 1, int(math.floor(ux + _SUPPORT_SIGMAS * sux)) + _RINGS)
            cy0 = max(0, int(math.floor(uy - _SUPPORT_SIGMAS * suy)) + _RINGS)
            cy1 = min(size - 1, int(math.floor(uy + _SUPPORT_SIGMAS * suy)) + _RINGS)
            for j in range(cx0, cx1 + 2):
                ex[j] = _phi((j - _RINGS - ux) / sux, table)
            for j in range(cy0, cy1 + 2):
                ey[j] = _phi((j - _RINGS - uy) / suy, table)
            white = 1.0 - (ex[cx1 + 1] - ex[cx0]) * (ey[cy1 + 1] - ey[cy0])  # beyond: paper
            m = 2
            for r in range(cy0, cy1 + 1):
                ky = ey[r + 1] - ey[r]
                for c in range(cx0, cx1 + 1):
                    v = ky * (ex[c + 1] - ex[c])
                    k = known[r, c]
                    if k >= 0.0:
                        white += k * v
                    else:
                        cols[m] = 2 + unknown_index[r, c]
                        vals[m] = v
                        m += 1
            cols[0] = 0
            vals[0] = 1.0
            cols[1] = 1
            vals[1] = white
            value = values[i]
            for a in range(m):
                ca = cols[a]
                va = vals[a]
                atb[ca] += va * value
                for b in range(a, m):
                    ata[ca, cols[b]] += va * vals[b]
        for u in range(nu):
            for v in range(u):
                ata[u, v] = ata[v, u]
        trace = 0.0
        for u in range(nu):
            trace += ata[u, u]
        for u in range(nu):
            ata[u, u] += 1e-9 * trace
        sol = _solve_spd(ata, atb)
        if not np.isfinite(sol).all():
            continue
        ss = sum_sq - 2.0 * np.dot(sol, atb) + np.dot(sol, ata @ sol)
        if ss < best_ss:
            best_ss = ss
            best_sol = sol
            best_sigma = sigmas[s]
    return best_sol, best_ss, p, best_sigma


class CodeReader:
    """Deblurred read of one marker's code cells (stateless after construction, thread-safe)."""

    def __init__(self, cells_white: np.ndarray, sigmas_px: tuple[float, ...] = DEFAULT_SIGMAS_PX) -> None:
        cells = np.asarray(cells_white, bool)
        n = cells.shape[0]
        if cells.shape != (n, n) or n < 3:
            raise ValueError(f"cells_white must be a square grid of at least 3x3, got {cells.shape}")
        size = n + 2 * _RINGS
        self.cells_white = cells
        self.code = cells[1:-1, 1:-1].copy()
        self._known = np.ones((size, size))
        self._known[_RINGS : _RINGS + n, _RINGS : _RINGS + n] = cells
        self._unknown = -np.ones((size, size), np.int64)
        k = 0
        for r in range(1, n - 1):
            for c in range(1, n - 1):
                self._known[_RINGS + r, _RINGS + c] = -1.0
                self._unknown[_RINGS + r, _RINGS + c] = k
                k += 1
        self._n_unknown = k
        self._sigmas = np.asarray(sigmas_px, np.float64)

    def read(self, gray: np.ndarray, corners_px: np.ndarray,
             sigmas_px: tuple[float, ...] | None = None) -> CodeRead | None:
        """Solve the code cells at ``corners_px`` (TL, TR, BR, BL as printed); None if unfit.

        ``gray`` is a 2-D uint8 frame; the marker plus its fit margin should lie inside it
        (pixels outside are simply not used). ``sigmas_px`` overrides the blur widths tried
        (e.g. only the one the last frame's read found, which is the cheap common case).
        """
        corners = np.ascontiguousarray(corners_px, np.float64).reshape(4, 2)
        if not np.isfinite(corners).all():
            return None
        sigmas = self._sigmas if sigmas_px is None else np.asarray(sigmas_px, np.float64).reshape(-1)
        sol, ss, pixels, sigma = _read(gray, corners, self._known, self._unknown, self._n_unknown,
                                       sigmas, _PHI)
        if not math.isfinite(ss):
            return None
        dark, contrast = float(sol[0]), float(sol[1])
        m = self.code.shape[0]
        whiteness = (sol[2:] / contrast).reshape(m, m) if contrast != 0.0 else np.full((m, m), np.nan)
        return CodeRead(whiteness, dark, dark + contrast, math.sqrt(max(ss, 0.0) / pixels), float(sigma), pixels)

    def matches(self, read: CodeRead | None, min_contrast: float = 8.0, max_rms_fraction: float = 0.2) -> bool:
        """The read is our code bit for bit, with ink darker than paper and a fit that explains
        the pixels (RMS residual below ``max_rms_fraction`` of the contrast)."""
        if read is None:
            return False
        contrast = read.light - read.dark
        if not contrast >= min_contrast or not read.rms <= max_rms_fraction * contrast:
            return False
        return bool(np.array_equal(read.whiteness > 0.5, self.code))
