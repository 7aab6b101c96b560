"""Compiled tiny linear algebra shared by the vision hot loops (numba).

WHY not np.linalg / cv2.getPerspectiveTransform: for 8x8 systems solved every frame their call
overhead costs more than the solve itself.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _pivot_row(m: np.ndarray, c: int) -> int:  # pragma: no cover - compiled
    """Row at or below ``c`` with the largest ``|m[r, c]|`` (partial pivoting); -1 if the
    column is zero there (the matrix is singular)."""
    piv = c
    big = abs(m[c, c])
    for r in range(c + 1, m.shape[0]):
        if abs(m[r, c]) > big:
            big = abs(m[r, c])
            piv = r
    return piv if big > 1e-300 else -1


@njit(cache=True, nogil=True)
def solve_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Gaussian elimination with partial pivoting of a small system (NaN if singular)."""
    n = a.shape[0]
    m = a.copy()
    x = b.copy()
    for c in range(n):
        piv = _pivot_row(m, c)
        if piv < 0:
            return np.full(n, np.nan)
        if piv != c:
            for k in range(n):
                m[c, k], m[piv, k] = m[piv, k], m[c, k]
            x[c], x[piv] = x[piv], x[c]
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            if f != 0.0:
                for k in range(c, n):
                    m[r, k] -= f * m[c, k]
                x[r] -= f * x[c]
    for r in range(n - 1, -1, -1):
        t = x[r]
        for k in range(r + 1, n):
            t -= m[r, k] * x[k]
        x[r] = t / m[r, r]
    return x


@njit(cache=True, nogil=True)
def homography_4pt(src: np.ndarray, dst: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The 8 free entries (h33 = 1) of the homography taking the 4 points ``src`` to ``dst``
    (both (4, 2)), row-major; NaN if the points are degenerate."""
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i in range(4):
        x, y = src[i, 0], src[i, 1]
        u, v = dst[i, 0], dst[i, 1]
        a[2 * i, 0], a[2 * i, 1], a[2 * i, 2] = x, y, 1.0
        a[2 * i, 6], a[2 * i, 7] = -u * x, -u * y
        a[2 * i + 1, 3], a[2 * i + 1, 4], a[2 * i + 1, 5] = x, y, 1.0
        a[2 * i + 1, 6], a[2 * i + 1, 7] = -v * x, -v * y
        b[2 * i] = u
        b[2 * i + 1] = v
    return solve_small(a, b)


@njit(cache=True, nogil=True)
def invert_into(a: np.ndarray, out: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Inverse of a small square matrix into ``out`` by Gauss-Jordan with partial pivoting,
    allocating nothing (the code reader inverts two blocks per candidate); False if it is
    singular. ``a`` is overwritten."""
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(n):
        piv = _pivot_row(a, c)
        if piv < 0:
            return False
        if piv != c:
            for k in range(n):
                a[c, k], a[piv, k] = a[piv, k], a[c, k]
                out[c, k], out[piv, k] = out[piv, k], out[c, k]
        f = 1.0 / a[c, c]
        for k in range(n):
            a[c, k] *= f
            out[c, k] *= f
        for r in range(n):
            if r != c:
                g = a[r, c]
                if g != 0.0:
                    for k in range(n):
                        a[r, k] -= g * a[c, k]
                        out[r, k] -= g * out[c, k]
    return True


@njit(cache=True, nogil=True)
def invert_small(a: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """Inverse of a small square matrix (NaN if singular); ``a`` is left as it is."""
    n = a.shape[0]
    out = np.empty((n, n))
    if not invert_into(a.copy(), out):
        return np.full((n, n), np.nan)
    return out


@njit(cache=True, nogil=True)
def matmul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``a @ b`` of two 3x3 matrices. WHY not ``@``: in compiled code it is a BLAS call,
    ~1 us of overhead for 27 multiplications, and the pose polish makes up to 12 per pose."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out
