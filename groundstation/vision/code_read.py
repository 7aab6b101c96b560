"""Reading a nested marker's code cells through the blur, at a position known from the other marker.

WHY: beyond ~50 cm the 25 mm marker's cells are 1-2.4 px wide. The camera's blur (about a
pixel) then spreads each cell over its neighbours: a lone white cell among black ones never
reaches the midway grey level, so a per-cell threshold (ArUco's, or ``EdgeRefiner.code_matches``)
misreads it, and the naive whole-frame ArUco pass decodes the marker in only a fraction of
frames. But where the large marker is found, the small one's corners are known to a small
fraction of a pixel (the target is planar), so the blur can be undone instead of thresholded:

1. the image is sampled (bilinear) on a grid of ``_SAMPLES_PER_CELL`` points per cell in the
   marker's own cell coordinates, through the homography of the predicted corners, over the
   marker and one cell of paper around it (perspective is then gone);
2. in those coordinates the blur (optics, pixel integration and the bilinear sampling, a
   Gaussian of width sigma in pixels) is separable, so the samples are O = B_y V B_x^T where
   B_y, B_x hold the fraction of the blur centred on each sample that falls on each row /
   column of cells and V is each cell's grey level: ``dark`` on the black border, ``light``
   on the margin, and unknown on the code cells. ``dark``, ``light`` and the code cells are
   solved by linear least squares; the separable structure makes the normal equations
   Kronecker products of two small matrices, so a solve costs a few microseconds. The blur
   width is the candidate with the smallest residual;
3. a code cell reads white when its solved level is above the midway level.

The code is read bit by bit from the pixels and must equal the configured one exactly (no
expected value enters the fit), with ink darker than paper and a fit that explains the
samples, so a look-alike with a flipped bit at the same place is not our marker.

The corners come from the other marker, not from this one, so such a read detects and
identifies the marker but gives no pose of its own (``vision.detect`` marks it "read").
Compiled with numba (``nogil``): a few microseconds per blur candidate.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from groundstation.vision.small_linalg import homography_4pt, invert_into

#: Blur widths tried (px, Gaussian sigma of optics + pixel integration); the best fit wins.
DEFAULT_SIGMAS_PX = (0.65, 0.85, 1.1)
#: A read must see the ink at least this much darker than the paper (grey levels) ...
MIN_CONTRAST = 8.0
#: ... and explain the samples to an RMS residual of at most this fraction of that contrast
#: (a border that is not black, a different pattern or no marker at all does not fit).
MAX_RMS_FRACTION = 0.2
#: Sample points per cell and axis of the resampled marker.
_SAMPLES_PER_CELL = 2
#: Cells of paper modelled round the marker (the nested marker has at least one white cell
#: round it, ``NestedTarget.check_layout``); blur reaching beyond counts as that paper.
_RINGS = 1
#: Variance (px^2) the bilinear resampling adds to the blur, averaged over sample phases.
_BILINEAR_VAR_PX2 = 1.0 / 6.0
#: Tabulated normal CDF: Phi(t) for t in [-6, 6] at 1/128 steps (linear interpolation).
_PHI_MIN = -6.0
_PHI_SCALE = 128.0
_PHI = np.array(
    [
        0.5 * (1.0 + math.erf((_PHI_MIN + i / _PHI_SCALE) / math.sqrt(2.0)))
        for i in range(int(12 * _PHI_SCALE) + 2)
    ]
)


class CodeRead(NamedTuple):
    whiteness: np.ndarray  # (n-2, n-2) the code cells, 0 = ink .. 1 = paper, row 0 on top
    dark: float  # solved grey level of the ink
    light: float  # solved grey level of the paper
    rms: float  # RMS residual of the fit (grey levels)
    sigma_px: float  # blur width of the best fit


@njit(cache=True, nogil=True)
def _phi(t: float, table: np.ndarray) -> float:  # pragma: no cover - compiled
    s = (t - _PHI_MIN) * _PHI_SCALE
    if s <= 0.0:
        return 0.0
    i = int(s)
    if i >= table.shape[0] - 1:
        return 1.0
    f = s - i
    return float(table[i] * (1.0 - f) + table[i + 1] * f)


@njit(cache=True, nogil=True)
def _kron_apply(
    left: np.ndarray, mat: np.ndarray, right: np.ndarray, tmp: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """(left (x) right) applied to vec(mat), row-major: out = left @ mat @ right^T."""
    k = mat.shape[0]
    for r in range(k):
        for c in range(k):
            acc = 0.0
            for j in range(k):
                acc += left[r, j] * mat[j, c]
            tmp[r, c] = acc
    for r in range(k):
        for c in range(k):
            acc = 0.0
            for j in range(k):
                acc += tmp[r, j] * right[c, j]
            out[r, c] = acc


@njit(cache=True, nogil=True)
def _dot(a: np.ndarray, b: np.ndarray) -> float:  # pragma: no cover - compiled
    acc = 0.0
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            acc += a[i, j] * b[i, j]
    return acc


@njit(cache=True, nogil=True)
def _cell_to_pixel(corners: np.ndarray, n: int) -> np.ndarray:  # pragma: no cover - compiled
    """3x3 homography from cell coordinates (x = column, y = row, 0..n) to pixels."""
    fn = float(n)
    src = np.array([[0.0, 0.0], [fn, 0.0], [fn, fn], [0.0, fn]])
    h = homography_4pt(src, corners)
    out = np.ones((3, 3))
    for i in range(8):
        out[i // 3, i % 3] = h[i]
    return out


@njit(cache=True, nogil=True)
def _blur_into(
    pos: np.ndarray, sigma_u: float, table: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """(samples, cells) fraction of a Gaussian at each sample position on each cell.

    Cells are [j - _RINGS, j - _RINGS + 1]; the blur beyond the first and last cells is
    counted on them (the paper continues), so every row sums to one.
    """
    m, cells = out.shape
    for i in range(m):
        prev = 0.0
        for j in range(cells):
            edge = 1.0 if j == cells - 1 else _phi((j + 1 - _RINGS - pos[i]) / sigma_u, table)
            out[i, j] = edge - prev
            prev = edge


@njit(cache=True, nogil=True)
def _gram_into(b: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    m, k = b.shape
    for r in range(k):
        for c in range(r, k):
            acc = 0.0
            for i in range(m):
                acc += b[i, r] * b[i, c]
            out[r, c] = acc
            out[c, r] = acc


@njit(cache=True, nogil=True)
def _sandwich_into(
    by: np.ndarray, mat: np.ndarray, bx: np.ndarray, tmp: np.ndarray, out: np.ndarray
) -> None:  # pragma: no cover - compiled
    """out = by^T @ mat @ bx (tmp holds mat @ bx)."""
    _m, k = by.shape
    for i in range(mat.shape[0]):
        for c in range(k):
            acc = 0.0
            for j in range(mat.shape[1]):
                acc += mat[i, j] * bx[j, c]
            tmp[i, c] = acc
    for r in range(k):
        for c in range(k):
            acc = 0.0
            for i in range(mat.shape[0]):
                acc += by[i, r] * tmp[i, c]
            out[r, c] = acc


@njit(cache=True, nogil=True)
def _read(
    gray: np.ndarray, corners: np.ndarray, known: np.ndarray, sigmas: np.ndarray, table: np.ndarray
) -> tuple[np.ndarray, float, float]:  # pragma: no cover - compiled
    """Best fit over ``sigmas``: (solution [dark, contrast, code cells row-major], rms, sigma).

    ``known`` (cells, cells) is 0 for ink, 1 for paper, -1 for the code cells (the marker's
    inner square). rms is inf when a sample falls outside the image.
    """
    cells = known.shape[0]
    n = cells - 2 * _RINGS
    m = cells * _SAMPLES_PER_CELL
    k = n - 2
    lo = _RINGS + 1
    best = np.zeros(2 + k * k)
    g = _cell_to_pixel(corners, n)
    pos = np.empty(m)
    for i in range(m):
        pos[i] = -_RINGS + (i + 0.5) / _SAMPLES_PER_CELL
    h, w = gray.shape
    obs = np.empty((m, m))
    total = 0.0
    obs_sq = 0.0
    for i in range(m):
        for j in range(m):
            u, v = pos[j], pos[i]
            den = g[2, 0] * u + g[2, 1] * v + g[2, 2]
            x = (g[0, 0] * u + g[0, 1] * v + g[0, 2]) / den
            y = (g[1, 0] * u + g[1, 1] * v + g[1, 2]) / den
            if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
                return best, math.inf, math.nan
            x0 = min(int(x), w - 2)
            y0 = min(int(y), h - 2)
            fx = x - x0
            fy = y - y0
            top = gray[y0, x0] * (1.0 - fx) + gray[y0, x0 + 1] * fx
            bottom = gray[y0 + 1, x0] * (1.0 - fx) + gray[y0 + 1, x0 + 1] * fx
            o = top * (1.0 - fy) + bottom * fy
            obs[i, j] = o
            total += o
            obs_sq += o * o
    # Pixels per cell along the marker's two axes (the blur is isotropic in the image).
    sx = (
        0.5
        * (
            math.hypot(corners[1, 0] - corners[0, 0], corners[1, 1] - corners[0, 1])
            + math.hypot(corners[2, 0] - corners[3, 0], corners[2, 1] - corners[3, 1])
        )
        / n
    )
    sy = (
        0.5
        * (
            math.hypot(corners[3, 0] - corners[0, 0], corners[3, 1] - corners[0, 1])
            + math.hypot(corners[2, 0] - corners[1, 0], corners[2, 1] - corners[1, 1])
        )
        / n
    )
    white = np.empty((cells, cells))
    for r in range(cells):
        for c in range(cells):
            white[r, c] = 1.0 if known[r, c] > 0.0 else 0.0
    bx = np.empty((m, cells))
    by = np.empty((m, cells))
    gx = np.empty((cells, cells))
    gy = np.empty((cells, cells))
    tmp = np.empty((m, cells))
    proj = np.empty((cells, cells))
    gwg = np.empty((cells, cells))
    sub = np.empty((k, k))
    gx_inv = np.empty((k, k))
    gy_inv = np.empty((k, k))
    c_one = np.empty((k, k))
    c_white = np.empty((k, k))
    q = np.empty((k, k))
    kq = np.empty((k, k))
    k1 = np.empty((k, k))
    kw = np.empty((k, k))
    ktmp = np.empty((k, k))
    colx = np.empty(cells)
    coly = np.empty(cells)
    best_ss = math.inf
    best_sigma = math.nan
    for s in range(sigmas.shape[0]):
        spread = math.sqrt(sigmas[s] ** 2 + _BILINEAR_VAR_PX2)
        _blur_into(pos, spread / sx, table, bx)
        _blur_into(pos, spread / sy, table, by)
        _gram_into(bx, gx)
        _gram_into(by, gy)
        # Model: O = dark + contrast * B_y White B_x^T + sum over code cells of v_rc E_rc with
        # E_rc = (B_y e_r)(B_x e_c)^T, whose inner products are <E_rc, E_r'c'> = Gy[r, r'] Gx[c, c'],
        # <1, E_rc> = colsum(B_y)[r] colsum(B_x)[c], <O, E_rc> = (B_y^T O B_x)[r, c].
        _sandwich_into(by, obs, bx, tmp, proj)
        _sandwich_into(gy, white, gx, tmp, gwg)  # G symmetric: G^T W G
        for c in range(cells):
            ax = 0.0
            ay = 0.0
            for i in range(m):
                ax += bx[i, c]
                ay += by[i, c]
            colx[c] = ax
            coly[c] = ay
        # Normal equations [[A00, A01], [A01^T, K]] [levels; code] = [t; q], where the code
        # block is K = Gy_code (x) Gx_code (the code cells are the marker's inner square, in
        # row-major order), solved through K^-1 = Gy^-1 (x) Gx^-1 and a 2x2 Schur complement.
        for r in range(k):
            for c in range(k):
                sub[r, c] = gy[lo + r, lo + c]
        if not invert_into(sub, gy_inv):
            continue
        for r in range(k):
            for c in range(k):
                sub[r, c] = gx[lo + r, lo + c]
        if not invert_into(sub, gx_inv):
            continue
        a00 = m * m
        a01 = 0.0
        a11 = 0.0
        t0 = total
        t1 = 0.0
        for r in range(cells):
            for c in range(cells):
                if white[r, c] > 0.0:
                    a01 += coly[r] * colx[c]
                    a11 += gwg[r, c]
                    t1 += proj[r, c]
        for r in range(k):
            for c in range(k):
                c_one[r, c] = coly[lo + r] * colx[lo + c]  # code cells vs the dark level
                c_white[r, c] = gwg[lo + r, lo + c]  # ... vs the contrast
                q[r, c] = proj[lo + r, lo + c]
        _kron_apply(gy_inv, q, gx_inv, ktmp, kq)
        _kron_apply(gy_inv, c_one, gx_inv, ktmp, k1)
        _kron_apply(gy_inv, c_white, gx_inv, ktmp, kw)
        s00 = a00 - _dot(c_one, k1)
        s01 = a01 - _dot(c_one, kw)
        s10 = a01 - _dot(c_white, k1)
        s11 = a11 - _dot(c_white, kw)
        r0 = t0 - _dot(c_one, kq)
        r1 = t1 - _dot(c_white, kq)
        det = s00 * s11 - s01 * s10
        if not abs(det) > 0.0:
            continue
        dark = (s11 * r0 - s01 * r1) / det
        contrast = (s00 * r1 - s10 * r0) / det
        # At the least-squares optimum the residual is |O|^2 - solution . right-hand side.
        ss = obs_sq - dark * t0 - contrast * t1
        for r in range(k):
            for c in range(k):
                v = kq[r, c] - dark * k1[r, c] - contrast * kw[r, c]
                ss -= v * q[r, c]
                ktmp[r, c] = v
        if ss < best_ss:
            best_ss = ss
            best_sigma = sigmas[s]
            best[0] = dark
            best[1] = contrast
            for r in range(k):
                for c in range(k):
                    best[2 + r * k + c] = ktmp[r, c]
    return best, math.sqrt(max(best_ss, 0.0) / (m * m)), best_sigma


@njit(cache=True, nogil=True)
def _matches(
    gray: np.ndarray,
    corners: np.ndarray,
    known: np.ndarray,
    code: np.ndarray,
    sigmas: np.ndarray,
    table: np.ndarray,
    min_contrast: float,
    max_rms_fraction: float,
) -> tuple[bool, float]:  # pragma: no cover
    """(the read is the code bit for bit with a sound fit, blur width of the fit)."""
    sol, rms, sigma = _read(gray, corners, known, sigmas, table)
    contrast = sol[1]
    if not (math.isfinite(rms) and contrast >= min_contrast and rms <= max_rms_fraction * contrast):
        return False, sigma
    k = code.shape[0]
    threshold = 0.5 * contrast
    for r in range(k):
        for c in range(k):
            if (sol[2 + r * k + c] > threshold) != code[r, c]:
                return False, sigma
    return True, sigma


class CodeReader:
    """Deblurred read of one marker's code cells (stateless after construction, thread-safe)."""

    def __init__(
        self, cells_white: np.ndarray, sigmas_px: tuple[float, ...] = DEFAULT_SIGMAS_PX
    ) -> None:
        cells = np.asarray(cells_white, bool)
        n = cells.shape[0]
        if cells.shape != (n, n) or n < 3:
            raise ValueError(
                f"cells_white must be a square grid of at least 3x3, got {cells.shape}"
            )
        if cells[[0, -1], :].any() or cells[:, [0, -1]].any():
            raise ValueError("cells_white: the marker's border cells must all be black (False)")
        size = n + 2 * _RINGS
        self.cells_white = cells.copy()
        self.code = cells[1:-1, 1:-1].copy()
        self._known = np.ones((size, size))
        self._known[_RINGS : _RINGS + n, _RINGS : _RINGS + n] = cells
        self._known[_RINGS + 1 : _RINGS + n - 1, _RINGS + 1 : _RINGS + n - 1] = -1.0
        self._sigmas = np.asarray(sigmas_px, np.float64)

    def read(
        self, gray: np.ndarray, corners_px: np.ndarray, sigmas_px: tuple[float, ...] | None = None
    ) -> CodeRead | None:
        """Solve the code cells at ``corners_px`` (TL, TR, BR, BL as printed); None if the
        marker and its one-cell margin are not wholly inside ``gray`` (a 2-D uint8 frame).

        ``sigmas_px`` overrides the blur widths tried (e.g. only the one the last frame's read
        found, which is the cheap common case).
        """
        corners = np.ascontiguousarray(corners_px, np.float64).reshape(4, 2)
        if not np.isfinite(corners).all():
            return None
        sigmas = (
            self._sigmas if sigmas_px is None else np.asarray(sigmas_px, np.float64).reshape(-1)
        )
        sol, rms, sigma = _read(gray, corners, self._known, sigmas, _PHI)
        if not math.isfinite(rms):
            return None
        dark, contrast = float(sol[0]), float(sol[1])
        k = self.code.shape[0]
        whiteness = sol[2:].reshape(k, k) / contrast if contrast != 0.0 else np.full((k, k), np.nan)
        return CodeRead(whiteness, dark, dark + contrast, float(rms), float(sigma))

    def matches_at(
        self,
        gray: np.ndarray,
        corners_px: np.ndarray,
        sigmas_px: np.ndarray | tuple[float, ...] | None = None,
    ) -> tuple[bool, float]:
        """``matches(read(...))`` in one compiled call (the per-frame path): (ok, blur width)."""
        corners = np.ascontiguousarray(corners_px, np.float64).reshape(4, 2)
        sigmas = (
            self._sigmas if sigmas_px is None else np.asarray(sigmas_px, np.float64).reshape(-1)
        )
        ok, sigma = _matches(
            gray, corners, self._known, self.code, sigmas, _PHI, MIN_CONTRAST, MAX_RMS_FRACTION
        )
        return bool(ok), float(sigma)

    def matches(
        self,
        read: CodeRead | None,
        min_contrast: float = MIN_CONTRAST,
        max_rms_fraction: float = MAX_RMS_FRACTION,
    ) -> bool:
        """The read is our code bit for bit, with ink darker than paper by ``min_contrast`` grey
        levels and a fit that explains the samples (RMS residual below ``max_rms_fraction`` of
        the contrast: a border that is not black, or no marker at all, does not fit)."""
        if read is None:
            return False
        contrast = read.light - read.dark
        if not contrast >= min_contrast or not read.rms <= max_rms_fraction * contrast:
            return False
        return bool(np.array_equal(read.whiteness > 0.5, self.code))
