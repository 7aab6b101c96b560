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
from groundstation.vision.small_linalg import homography_4pt, solve_small

#: Corners that move more than this (px) in one pass are refined once more.
_RECENTRE_PX = 0.05
#: Grey levels at which a sample counts as clipped (the sensor's or the encoder's limits).
_CLIP_LO = 1.5
_CLIP_HI = 253.5
#: Below this cell size (px) sides with white cells behind the border are located with the
#: blurred-border model (the profile's half-length, half a cell, no longer clears the blur).
_MODEL_BELOW_CELL_PX = 8.0
#: The model's fit stops once an accepted step moves no offset more than this (px) and the
#: log blur less than this: Gauss-Newton near the minimum shrinks the step ~10x per
#: iteration, so what is left is a few 1e-4 px, a tenth of the corners' noise.
_MODEL_STEP_PX = 5e-3
#: Least robust scale (px) of the line fits: below it the biweight would reject noise.
_RESIDUAL_FLOOR_PX = 0.03
#: Longest half-profile (px) of the first pass and of the re-centred passes.
_FIRST_REACH_PX = 8.0
_REACH_PX = 4.0


class EdgeFit(NamedTuple):
    corners_px: np.ndarray  # (4, 2) distorted pixels, OpenCV corner order
    corners_n: np.ndarray  # (4, 2) ideal normalised coordinates
    dark: float  # grey level of the black border
    light: float  # grey level of the paper around it
    passes: int
    #: Worst side's RMS distance (px) of its edge points to its robust line.
    residual_px: float = math.nan
    #: Fewest edge points that carry weight on one side, as a fraction of its profiles that
    #: could be used (low when part of a side is occluded or glared).
    inliers: float = math.nan
    #: Fraction of profiles with clipped samples (located by the censored edge model).
    clipped: float = 0.0
    #: Blur sigma (px) measured across the edges.
    blur_px: float = math.nan
    #: Inlier fraction of each side (TL-TR, TR-BR, BR-BL, BL-TL).
    side_inliers: tuple[float, float, float, float] = (math.nan,) * 4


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
    return float(top * (1.0 - fy) + bottom * fy)


@njit(cache=True, nogil=True)
def _robust_linear(
    t: np.ndarray, v: np.ndarray, use: np.ndarray, floor: float
) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """Least-squares ``v = a + b t`` over ``use``, refit once without outliers: (a, b, ok).

    WHY linear in t and not one median per side: under vignetting or an illumination
    gradient the paper's level changes along a side by 10-20 %; an edge located against a
    level that is off by a fraction q of the contrast moves by about q times the profile's
    half-length.
    """
    m = t.shape[0]
    keep = use.copy()
    a = math.nan
    b = 0.0
    for rnd in range(2):
        c = 0
        st = 0.0
        sv = 0.0
        for i in range(m):
            if keep[i]:
                c += 1
                st += t[i]
                sv += v[i]
        if c < 2:
            return a, b, False
        mt = st / c
        mv = sv / c
        stt = 0.0
        stv = 0.0
        for i in range(m):
            if keep[i]:
                stt += (t[i] - mt) ** 2
                stv += (t[i] - mt) * (v[i] - mv)
        b = stv / stt if c >= 4 and stt > 1e-9 else 0.0
        a = mv - b * mt
        if rnd == 1:
            break
        res = np.empty(c)
        j = 0
        for i in range(m):
            if keep[i]:
                res[j] = abs(v[i] - a - b * t[i])
                j += 1
        limit = max(3.0 * 1.4826 * np.median(res), floor)
        changed = False
        for i in range(m):
            if keep[i] and abs(v[i] - a - b * t[i]) > limit:
                keep[i] = False
                changed = True
        if not changed:
            break
    return a, b, True


#: The standard normal CDF and density tabulated for ``_phi_pdf`` (16 nodes per sigma to 8
#: sigma; beyond, 0 or 1 and 0 to double precision's use here).
_PHI_STEPS_PER_U = 16.0
_PHI_U_MAX = 8.0
_PHI_NODES = np.arange(-_PHI_U_MAX, _PHI_U_MAX + 0.5 / _PHI_STEPS_PER_U, 1.0 / _PHI_STEPS_PER_U)
_PHI_TABLE = np.array([0.5 * math.erfc(-u / math.sqrt(2.0)) for u in _PHI_NODES])
_PDF_TABLE = np.exp(-0.5 * _PHI_NODES**2) / math.sqrt(2.0 * math.pi)


@njit(cache=True, nogil=True, inline="always")
def _phi_pdf(u: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """Standard normal CDF and density at ``u``, by cubic Hermite interpolation of tables.

    The CDF's derivative is the density, so each interval's cubic matches both at its nodes:
    |error| <= 6e-8 (a ten-millionth of a grey level on these edges), the density from the
    cubic's slope to ~1e-6 (it only steers the Gauss-Newton step). No transcendental call:
    this is the inner loop of the far marker's refinement.
    """
    if u <= -_PHI_U_MAX:
        return 0.0, 0.0
    if u >= _PHI_U_MAX:
        return 1.0, 0.0
    x = (u + _PHI_U_MAX) * _PHI_STEPS_PER_U
    i = int(x)
    t = x - i
    h = 1.0 / _PHI_STEPS_PER_U
    p0 = _PHI_TABLE[i]
    p1 = _PHI_TABLE[i + 1]
    m0 = _PDF_TABLE[i] * h
    m1 = _PDF_TABLE[i + 1] * h
    t2 = t * t
    t3 = t2 * t
    phi = (
        (2.0 * t3 - 3.0 * t2 + 1.0) * p0
        + (t3 - 2.0 * t2 + t) * m0
        + (-2.0 * t3 + 3.0 * t2) * p1
        + (t3 - t2) * m1
    )
    slope = (
        (6.0 * t2 - 6.0 * t) * (p0 - p1)
        + (3.0 * t2 - 4.0 * t + 1.0) * m0
        + (3.0 * t2 - 2.0 * t) * m1
    )
    return phi, slope * _PHI_STEPS_PER_U


@njit(cache=True, nogil=True)
def _model_normal(
    prof: np.ndarray,
    s_grid: np.ndarray,
    rows: np.ndarray,
    white_inner: np.ndarray,
    cell_px: float,
    lo: float,
    hi: float,
    d: float,
    a: float,
    log_sig: float,
    s_i: np.ndarray,
    hqq: np.ndarray,
    gq: np.ndarray,
    hqs: np.ndarray,
    hss: np.ndarray,
    gs: np.ndarray,
) -> float:  # pragma: no cover - compiled
    """Sum of squared residuals of the blurred-border model at one point, and (into the
    arrays) its Gauss-Newton normal equations: shared block ``hqq``/``gq`` (D, A, log sigma),
    per-profile ``hss``/``gs`` and the coupling ``hqs``. One pass over the samples gives both,
    so a Levenberg-Marquardt step costs one evaluation, not a cost pass plus a Jacobian pass.
    """
    n = rows.shape[0]
    k = s_grid.shape[0]
    inv_sig = math.exp(-log_sig)
    shift_u = cell_px * inv_sig
    # Scalar accumulators: numba keeps them in registers (array elements it re-loads).
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    g0 = g1 = g2 = 0.0
    acc = 0.0
    for r in range(n):
        w = white_inner[r]  # blurred fraction of white behind the border (0..1)
        row = rows[r]
        s_r = s_i[r]
        q0 = q1 = q2 = 0.0
        h_ss = 0.0
        g_s = 0.0
        for j in range(k):
            obs = prof[row, j]
            if obs <= lo or obs >= hi:
                continue
            u = (s_grid[j] - s_r) * inv_sig
            mdl, pdf = _phi_pdf(u)
            dmdl_du = pdf  # d(model)/du; the inner edge enters with u + cell / sigma
            dmdl_dlogsig = -pdf * u  # per unit of log sigma
            if w > 0.0:
                v = u + shift_u
                phi_v, pv = _phi_pdf(v)
                mdl += w * (1.0 - phi_v)
                dmdl_du -= w * pv
                dmdl_dlogsig += w * pv * v
            e = obs - d - a * mdl
            acc += e * e
            j1 = mdl
            j2 = a * dmdl_dlogsig
            js = -a * dmdl_du * inv_sig
            g0 += e
            g1 += j1 * e
            g2 += j2 * e
            h00 += 1.0
            h01 += j1
            h02 += j2
            h11 += j1 * j1
            h12 += j1 * j2
            h22 += j2 * j2
            q0 += js
            q1 += j1 * js
            q2 += j2 * js
            h_ss += js * js
            g_s += js * e
        hqs[r, 0] = q0
        hqs[r, 1] = q1
        hqs[r, 2] = q2
        hss[r] = h_ss
        gs[r] = g_s
    hqq[0, 0] = h00
    hqq[0, 1] = hqq[1, 0] = h01
    hqq[0, 2] = hqq[2, 0] = h02
    hqq[1, 1] = h11
    hqq[1, 2] = hqq[2, 1] = h12
    hqq[2, 2] = h22
    gq[0] = g0
    gq[1] = g1
    gq[2] = g2
    return acc


@njit(cache=True, nogil=True)
def _model_side(
    prof: np.ndarray,
    s_grid: np.ndarray,
    rows: np.ndarray,
    s_init: np.ndarray,
    white_inner: np.ndarray,
    cell_px: float,
    dark0: float,
    light0: float,
    sigma0: float,
    lo: float,
    hi: float,
    iterations: int,
) -> tuple[np.ndarray, bool, float]:  # pragma: no cover - compiled
    """Edge offsets of one side's profiles from a blurred-border model fitted to the samples
    that are not clipped: (offsets, ok, sigma).

    WHY: two cases where locating the edge by area is biased. With the paper clipped at
    white (overexposure, a glare) the profile is flattened on its light side and the area
    moves the edge into the black border (the marker looks smaller, the range longer: 2-5 cm
    at 1-1.5 m). With cells of a few pixels, a white code cell right behind the one-cell
    border lightens the inside end of the profile through the blur, which moves the edge
    outward. The model is the border as printed, blurred:
    ``I = D + A [Phi((s - s_i) / sigma) + w_i (1 - Phi((s - s_i + cell) / sigma))]``
    with the ink level D, the (unclipped) contrast A and the blur sigma shared by the side,
    one offset s_i per profile, w_i the fraction of white behind the border there, blurred
    along the side (``_inner_white``: 0 or 1 mid-cell, between near a cell boundary); samples at
    the clip levels are left out (censored). Levenberg-Marquardt on the block-arrow normal
    equations (Schur complement on the three shared parameters), started from the blur
    ``sigma0`` the profiles' rise measured (1 px when they could not). This runs for every
    small-celled side of every frame, so its cost is the far marker's detection time.
    """
    n = rows.shape[0]
    s_i = s_init.copy()
    d = dark0
    a = max(light0 - dark0, 8.0)
    log_sig = math.log(min(max(sigma0, 0.1), 4.5)) if math.isfinite(sigma0) else 0.0
    lam = 1e-3
    hqq = np.empty((3, 3))
    gq = np.empty(3)
    hqs = np.empty((n, 3))
    hss = np.empty(n)
    gs = np.empty(n)
    t_hqq = np.empty((3, 3))
    t_gq = np.empty(3)
    t_hqs = np.empty((n, 3))
    t_hss = np.empty(n)
    t_gs = np.empty(n)
    schur = np.empty((3, 3))
    rhs = np.empty(3)
    ds = np.empty(n)
    ns = np.empty(n)
    current = _model_normal(
        prof, s_grid, rows, white_inner, cell_px, lo, hi, d, a, log_sig, s_i,
        hqq, gq, hqs, hss, gs,
    )  # fmt: skip
    for _ in range(iterations):
        for x in range(3):
            rhs[x] = gq[x]
            for y in range(3):
                schur[x, y] = hqq[x, y]
            schur[x, x] = schur[x, x] * (1.0 + lam) + 1e-9
        for r in range(n):
            h = hss[r] * (1.0 + lam) + 1e-9
            for x in range(3):
                rhs[x] -= hqs[r, x] * gs[r] / h
                for y in range(3):
                    schur[x, y] -= hqs[r, x] * hqs[r, y] / h
        dq = solve_small(schur, rhs)
        step = 0.0
        for r in range(n):
            h = hss[r] * (1.0 + lam) + 1e-9
            ds[r] = (gs[r] - hqs[r, 0] * dq[0] - hqs[r, 1] * dq[1] - hqs[r, 2] * dq[2]) / h
            ns[r] = s_i[r] + ds[r]
            step = max(step, abs(ds[r]))
        nd, na, nl = d + dq[0], a + dq[1], min(max(log_sig + dq[2], -2.5), 1.6)
        trial = _model_normal(
            prof, s_grid, rows, white_inner, cell_px, lo, hi, nd, na, nl, ns,
            t_hqq, t_gq, t_hqs, t_hss, t_gs,
        )  # fmt: skip
        if trial < current:
            # Accepted: the trial's normal equations are the next step's, no second pass.
            d, a, log_sig = nd, na, nl
            s_i, ns = ns, s_i
            hqq, t_hqq = t_hqq, hqq
            gq, t_gq = t_gq, gq
            hqs, t_hqs = t_hqs, hqs
            hss, t_hss = t_hss, hss
            gs, t_gs = t_gs, gs
            current = trial
            lam = max(lam * 0.3, 1e-7)
            if step < _MODEL_STEP_PX and abs(dq[2]) < _MODEL_STEP_PX:
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                break
    ok = a > 8.0 and math.isfinite(current)
    return s_i, ok, math.exp(log_sig)


@njit(cache=True, nogil=True)
def _edge_points(
    gray: np.ndarray,
    base: np.ndarray,
    plus: np.ndarray,
    n: int,
    reach: float,
    orient: float,
    inner_black: np.ndarray,
    cell_px: float,
    long_window: bool,
    cells_white: np.ndarray,
    t0: float,
) -> tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]:  # pragma: no cover
    """Edge point per profile (px), its validity, the dark/light levels per side, and per
    side: clipped profiles, blur width estimate (px), profiles eligible (sampled, and not
    left out by design: a long window's white-backed profiles).

    ``base`` (4n, 2) are points on the current sides (n per side), ``plus`` the same points
    nudged along the side (for the tangent), ``inner_black`` (4n,) whether the code cell
    just inside the border at each profile is black. Profiles run from ``-reach`` (inside)
    to ``+reach`` (outside) in 0.5 px steps.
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
        # The image is convex: both ends inside means every sample between them is.
        s_end = -reach + 0.5 * (k - 1)  # the last sample's offset
        x0, x1 = base[i, 0] - reach * nx, base[i, 0] + s_end * nx
        y0, y1 = base[i, 1] - reach * ny, base[i, 1] + s_end * ny
        if not (
            min(x0, x1) >= 0.0
            and min(y0, y1) >= 0.0
            and max(x0, x1) <= w - 1.0
            and max(y0, y1) <= h - 1.0
        ):
            inside[i] = False
            continue
        for j in range(k):
            s = -reach + 0.5 * j
            prof[i, j] = _bilinear(gray, base[i, 0] + s * nx, base[i, 1] + s * ny)
    # Levels: the mean of the two outermost samples at each end (a symmetric pair about the
    # edge, which is all the area estimate needs), fitted linearly along each side. The
    # ink level is fitted to the profiles whose inner neighbour cell is black: with small
    # cells the blur of a white code cell right behind the border lightens the inside end.
    levels = np.full((4, 2), np.nan)
    dark_fit = np.full((4, 2), np.nan)
    light_fit = np.full((4, 2), np.nan)
    t = np.empty(n)
    dv = np.empty(n)
    lv = np.empty(n)
    use_d = np.zeros(n, np.bool_)
    use_l = np.zeros(n, np.bool_)
    own_dark = np.zeros(4, np.bool_)
    for rnd in range(2):
        for e in range(4):
            if rnd == 1 and own_dark[e]:
                continue
            nb = 0
            for q in range(n):
                i = e * n + q
                t[q] = q / max(n - 1, 1)
                use_l[q] = inside[i]
                if inside[i]:
                    dv[q] = 0.5 * (prof[i, 0] + prof[i, 1])
                    lv[q] = 0.5 * (prof[i, k - 1] + prof[i, k - 2])
                    if inner_black[i]:
                        nb += 1
                else:
                    dv[q] = 0.0
                    lv[q] = 0.0
            if rnd == 0 and nb < 3:
                continue  # second round: from the neighbouring sides' ink level
            for q in range(n):
                use_d[q] = use_l[q] and (inner_black[e * n + q] or nb < 3)
            ad, bd, okd = _robust_linear(t, dv, use_d, 3.0)
            al, bl, okl = _robust_linear(t, lv, use_l, 3.0)
            if rnd == 1:
                # A side with white code cells all along it: its ink level runs between the
                # neighbouring sides' levels at the shared corners, when they have their own.
                prev, nxt = (e + 3) % 4, (e + 1) % 4
                if own_dark[prev] and own_dark[nxt]:
                    d0 = dark_fit[prev, 0] + dark_fit[prev, 1]
                    d1 = dark_fit[nxt, 0]
                    ad, bd, okd = d0, d1 - d0, True
            if okd and okl:
                dark_fit[e, 0], dark_fit[e, 1] = ad, bd
                light_fit[e, 0], light_fit[e, 1] = al, bl
                levels[e, 0] = ad + 0.5 * bd
                levels[e, 1] = al + 0.5 * bl
                own_dark[e] = rnd == 0
    black_count = np.zeros(4, np.int64)
    for i in range(m):
        if inside[i] and inner_black[i]:
            black_count[i // n] += 1
    edge = np.empty((m, 2))
    good = np.zeros(m, np.bool_)
    s_edge = np.zeros(m)
    clipped = np.zeros(4)
    width = np.full(4, np.nan)
    is_clipped = np.zeros(m, np.bool_)
    eligible = np.zeros(4)
    for i in range(m):
        e = i // n
        q = i - e * n
        edge[i, 0] = base[i, 0]
        edge[i, 1] = base[i, 1]
        if inside[i] and not (long_window and not inner_black[i] and black_count[e] >= 3):
            eligible[e] += 1.0
        if not inside[i] or not math.isfinite(dark_fit[e, 0]):
            continue
        tq = q / max(n - 1, 1)
        dark = dark_fit[e, 0] + dark_fit[e, 1] * tq
        light = light_fit[e, 0] + light_fit[e, 1] * tq
        contrast = light - dark
        if not contrast >= 8.0:
            continue
        area = 0.0
        for j in range(k):
            f = (prof[i, j] - dark) / contrast
            area += f if 0 < j < k - 1 else 0.5 * f
        area *= 0.5
        s_edge[i] = reach - area
        f0 = (0.5 * (prof[i, 0] + prof[i, 1]) - dark) / contrast
        f1 = (0.5 * (prof[i, k - 1] + prof[i, k - 2]) - dark) / contrast
        tol0 = 0.15 if inner_black[i] else 0.3
        if long_window and not inner_black[i] and black_count[e] >= 3:
            continue  # the profile reaches into the white cell behind the border
        for j in range(k):
            if prof[i, j] >= _CLIP_HI or prof[i, j] <= _CLIP_LO:
                is_clipped[i] = True
        if abs(f0) < tol0 and abs(f1 - 1.0) < 0.15 and abs(s_edge[i]) < reach - 0.5:
            good[i] = True
            if is_clipped[i]:
                clipped[e] += 1.0
    # Blur: the profile's width between 20 % and 80 % of the contrast (about 1.68 sigma for
    # a Gaussian blur), median per side.
    buf = np.empty(n)
    for e in range(4):
        c = 0
        for q in range(n):
            i = e * n + q
            if not good[i] or is_clipped[i]:
                continue
            tq = q / max(n - 1, 1)
            dark = dark_fit[e, 0] + dark_fit[e, 1] * tq
            contrast = light_fit[e, 0] + light_fit[e, 1] * tq - dark
            lo_s = math.nan
            hi_s = math.nan
            for j in range(1, k):
                f_a = (prof[i, j - 1] - dark) / contrast
                f_b = (prof[i, j] - dark) / contrast
                if math.isnan(lo_s) and f_a < 0.2 <= f_b:
                    lo_s = 0.5 * (j - 1 + (0.2 - f_a) / (f_b - f_a))
                if math.isnan(hi_s) and f_a < 0.8 <= f_b:
                    hi_s = 0.5 * (j - 1 + (0.8 - f_a) / (f_b - f_a))
            if math.isfinite(lo_s) and math.isfinite(hi_s):
                buf[c] = hi_s - lo_s
                c += 1
        if c >= 3:
            width[e] = np.median(buf[:c]) / 1.683
    # The blurred-border model instead of the area with cells too small for the profile to
    # reach the ink level past the blur of a white code cell behind the border.
    s_grid = np.empty(k)
    for j in range(k):
        s_grid[j] = -reach + 0.5 * j
    small_cells = cell_px < _MODEL_BELOW_CELL_PX
    for e in range(4):
        any_white = False
        for q in range(n):
            if good[e * n + q] and not inner_black[e * n + q]:
                any_white = True
        if clipped[e] >= 1.0 or not (small_cells and any_white):
            continue  # clipped sides: the area, corrected with the inner edges (_one_pass)
        rows = np.empty(n, np.int64)
        init = np.empty(n)
        t_prof = np.empty(n)
        c = 0
        for q in range(n):
            i = e * n + q
            if good[i]:
                rows[c] = i
                init[c] = s_edge[i]
                t_prof[c] = t0 + (1.0 - 2.0 * t0) * q / max(n - 1, 1)
                c += 1
        if c < 3:
            continue
        # The side's length (px) from its first and last profile, for the blur along it.
        a0, a1 = e * n, e * n + n - 1
        side_e = math.hypot(base[a1, 0] - base[a0, 0], base[a1, 1] - base[a0, 1]) / max(
            1.0 - 2.0 * t0, 1e-6
        )
        # w_i from the measured blur, then once more from the model's if that differs.
        sigma_w = width[e] if math.isfinite(width[e]) else 1.0
        white = np.empty(c)
        offs = init[:c].copy()
        ok = False
        sig = sigma_w
        for _ in range(2):
            for r in range(c):
                white[r] = _inner_white(cells_white, e, t_prof[r], sigma_w / max(side_e, 1.0))
            offs, ok, sig = _model_side(
                prof, s_grid, rows[:c], offs, white, cell_px, levels[e, 0], levels[e, 1],
                sigma_w, _CLIP_LO, _CLIP_HI, 12,
            )  # fmt: skip
            if not ok or abs(sig - sigma_w) < 0.1:
                break
            sigma_w = sig
        width[e] = sig
        for r in range(c):
            i = rows[r]
            if ok and abs(offs[r]) < reach - 0.5:
                s_edge[i] = offs[r]
            else:
                good[i] = False
    for i in range(m):
        if good[i]:
            edge[i, 0] = base[i, 0] + s_edge[i] * normal[i, 0]
            edge[i, 1] = base[i, 1] + s_edge[i] * normal[i, 1]
    for e in range(4):
        clipped[e] /= n
    return edge, good, levels, clipped, width, eligible


@njit(cache=True, nogil=True)
def _fit_corners(
    points: np.ndarray, good: np.ndarray, n: int, floor: float
) -> tuple[np.ndarray, bool, np.ndarray]:  # pragma: no cover - compiled
    """Robust lines through each side's good points -> 4 corners, ok, per-side (RMS residual,
    inlier count).

    Total least squares re-weighted with Tukey's biweight (4.685 robust sigmas, the sigma
    from the median absolute residual, at least ``floor``): points off the line by an
    occluder, a glare or a notch in the print get no weight, however many there are, as long
    as the visible majority of the side is straight.
    """
    normals = np.empty((4, 2))
    offs = np.empty(4)
    corners = np.full((4, 2), np.nan)
    stats = np.zeros((4, 2))
    wts = np.empty(n)
    res = np.empty(n)
    for e in range(4):
        c = 0
        for i in range(n):
            p = e * n + i
            ok = good[p] and math.isfinite(points[p, 0]) and math.isfinite(points[p, 1])
            wts[i] = 1.0 if ok else 0.0
            c += int(ok)
        if c < 3:
            return corners, False, stats
        nx = 0.0
        ny = 0.0
        mx = 0.0
        my = 0.0
        last_theta = last_mx = last_my = math.nan  # the previous iteration's line
        for it in range(6):
            sw = 0.0
            mx = 0.0
            my = 0.0
            for i in range(n):
                if wts[i] > 0.0:
                    sw += wts[i]
                    mx += wts[i] * points[e * n + i, 0]
                    my += wts[i] * points[e * n + i, 1]
            if not sw > 0.0:
                return corners, False, stats
            mx /= sw
            my /= sw
            sxx = 0.0
            syy = 0.0
            sxy = 0.0
            for i in range(n):
                if wts[i] > 0.0:
                    dx = points[e * n + i, 0] - mx
                    dy = points[e * n + i, 1] - my
                    sxx += wts[i] * dx * dx
                    syy += wts[i] * dy * dy
                    sxy += wts[i] * dx * dy
            theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # direction of largest spread
            nx = -math.sin(theta)
            ny = math.cos(theta)
            if it == 5:
                break
            # Converged (1e-9 normalised is ~1e-6 px): the same weights would come again.
            if (
                abs(theta - last_theta) < 1e-9
                and abs(mx - last_mx) < 1e-9
                and abs(my - last_my) < 1e-9
            ):
                break
            last_theta, last_mx, last_my = theta, mx, my
            c = 0
            for i in range(n):
                p = e * n + i
                if good[p] and math.isfinite(points[p, 0]) and math.isfinite(points[p, 1]):
                    res[c] = abs((points[p, 0] - mx) * nx + (points[p, 1] - my) * ny)
                    c += 1
            scale = max(1.4826 * np.median(res[:c]), floor)
            limit = 4.685 * scale
            for i in range(n):
                p = e * n + i
                if good[p] and math.isfinite(points[p, 0]) and math.isfinite(points[p, 1]):
                    r = ((points[p, 0] - mx) * nx + (points[p, 1] - my) * ny) / limit
                    wts[i] = (1.0 - r * r) ** 2 if abs(r) < 1.0 else 0.0
                else:
                    wts[i] = 0.0
        # Residual RMS and count of the points that carry weight.
        ss = 0.0
        cnt = 0
        for i in range(n):
            if wts[i] > 0.25:
                r = (points[e * n + i, 0] - mx) * nx + (points[e * n + i, 1] - my) * ny
                ss += r * r
                cnt += 1
        if cnt < 3:
            return corners, False, stats
        stats[e, 0] = math.sqrt(ss / cnt)
        stats[e, 1] = cnt
        normals[e, 0] = nx
        normals[e, 1] = ny
        offs[e] = nx * mx + ny * my
    for i in range(4):
        a = (i + 3) % 4  # corner i joins side i-1 (corner i-1 -> i) and side i
        det = normals[a, 0] * normals[i, 1] - normals[a, 1] * normals[i, 0]
        if abs(det) < 1e-6:
            return corners, False, stats
        corners[i, 0] = (offs[a] * normals[i, 1] - offs[i] * normals[a, 1]) / det
        corners[i, 1] = (normals[a, 0] * offs[i] - normals[i, 0] * offs[a]) / det
    return corners, True, stats


@njit(cache=True, nogil=True)
def _cell_means(
    gray: np.ndarray, px: np.ndarray, samples_per_cell: int
) -> np.ndarray:  # pragma: no cover - compiled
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


@njit(cache=True, nogil=True, inline="always")
def _strip_white(cells_white: np.ndarray, e: int, c: int) -> bool:  # pragma: no cover - compiled
    """Whether cell ``c`` (1 .. n - 2) of the strip just inside side ``e``'s border is white."""
    n = cells_white.shape[0]
    if e == 0:
        return bool(cells_white[1, c])
    if e == 1:
        return bool(cells_white[c, n - 2])
    if e == 2:
        return bool(cells_white[n - 2, n - 1 - c])
    return bool(cells_white[n - 1 - c, 1])


@njit(cache=True, nogil=True)
def _inner_black(cells_white: np.ndarray, e: int, t: float) -> bool:  # pragma: no cover - compiled
    """Whether the cell just inside the border at fraction ``t`` along side ``e`` is black."""
    n = cells_white.shape[0]
    c = min(max(int(t * n), 0), n - 1)
    if c == 0 or c == n - 1:
        return True  # a corner cell of the border
    return not _strip_white(cells_white, e, c)


@njit(cache=True, nogil=True)
def _inner_white(
    cells_white: np.ndarray, e: int, t: float, sigma_t: float
) -> float:  # pragma: no cover - compiled
    """Fraction of white just inside the border at ``t`` along side ``e``, blurred along the
    side by ``sigma_t`` (a Gaussian, in units of the side): the model's w_i.

    WHY not the cell's colour: with cells of two pixels and a one-pixel blur, a profile near
    the boundary of a white and a black code cell sees half of each. The blurred border is
    separable along and across the side (the code cells behind it are one strip), so the
    profile's inner step is the strip's pattern blurred along the side.
    """
    n = cells_white.shape[0]
    if not sigma_t > 1e-6:
        return 0.0 if _inner_black(cells_white, e, t) else 1.0
    total = 0.0
    for c in range(1, n - 1):  # cells 0 and n - 1 of the strip are the border's corners
        if _strip_white(cells_white, e, c):
            hi, _ = _phi_pdf(((c + 1) / n - t) / sigma_t)
            lo, _ = _phi_pdf((c / n - t) / sigma_t)
            total += hi - lo
    return min(max(total, 0.0), 1.0)


@njit(cache=True, nogil=True)
def _inner_edge_shift(
    gray: np.ndarray,
    cn: np.ndarray,
    cells_white: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
    reach: float,
) -> tuple[float, int]:  # pragma: no cover
    """Mean displacement (px) of the border's inner edges into the black border, measured
    against where the outer corners put them, and the number of profiles.

    Located like the outer edges (by area, over the same half-length), where a white code
    cell lies behind the border. WHY: clipping (and print gain, ringing) moves every
    black-white edge toward the black by about the same amount b, whatever the edge; the
    outer edges then come out b too far in and the inner ones b too far out, so the border
    looks 2b thinner: the inner edges measure b (see ``_one_pass``).
    """
    n = cells_white.shape[0]
    fn = float(n)
    src = np.array([[0.0, 0.0], [fn, 0.0], [fn, fn], [0.0, fn]])
    h = homography_4pt(src, cn)
    total = 0.0
    count = 0
    kk = round(4.0 * reach) + 1
    pts = np.empty((3, 2))
    for e in range(4):
        for c in range(1, n - 1):
            if e == 0:
                white = cells_white[1, c]
            elif e == 1:
                white = cells_white[c, n - 2]
            elif e == 2:
                white = cells_white[n - 2, c]
            else:
                white = cells_white[c, 1]
            if not white:
                continue
            for sub in (0.3, 0.7):
                along = c + sub
                # A point on the inner edge and one a little toward the outer edge.
                for j, off in enumerate((0.0, 0.01)):
                    if e == 0:
                        x, y = along, 1.0 - off
                    elif e == 1:
                        x, y = fn - 1.0 + off, along
                    elif e == 2:
                        x, y = along, fn - 1.0 + off
                    else:
                        x, y = 1.0 - off, along
                    w = h[6] * x + h[7] * y + 1.0
                    pts[j, 0] = (h[0] * x + h[1] * y + h[2]) / w
                    pts[j, 1] = (h[3] * x + h[4] * y + h[5]) / w
                px = _project(pts[:2], k, d, r_max, fisheye)
                ox = px[1, 0] - px[0, 0]
                oy = px[1, 1] - px[0, 1]
                norm = math.sqrt(ox * ox + oy * oy)
                if not norm > 0.0:
                    continue
                ox /= norm
                oy /= norm
                prof = np.empty(kk)
                ok = True
                for j in range(kk):
                    sj = -reach + 0.5 * j  # from inside the white cell to inside the border
                    xx = px[0, 0] + sj * ox
                    yy = px[0, 1] + sj * oy
                    if not (0.0 <= xx <= gray.shape[1] - 1.0 and 0.0 <= yy <= gray.shape[0] - 1.0):
                        ok = False
                        break
                    prof[j] = _bilinear(gray, xx, yy)
                if not ok:
                    continue
                white_end = 0.5 * (prof[0] + prof[1])
                black_end = 0.5 * (prof[kk - 1] + prof[kk - 2])
                contrast = white_end - black_end
                if not contrast >= 8.0:
                    continue
                area = 0.0
                for j in range(kk):
                    f = (prof[j] - black_end) / contrast
                    area += f if 0 < j < kk - 1 else 0.5 * f
                area *= 0.5
                shift = area - reach  # > 0: the edge lies further out than predicted
                if abs(shift) < reach - 0.5:
                    total += shift
                    count += 1
    return (total / count if count > 0 else 0.0), count


@njit(cache=True, nogil=True)
def _shift_sides(cn: np.ndarray, shift_n: float) -> np.ndarray:  # pragma: no cover - compiled
    """Corners of the quad whose four sides are moved outward by ``shift_n`` (normalised)."""
    mx = 0.25 * (cn[0, 0] + cn[1, 0] + cn[2, 0] + cn[3, 0])
    my = 0.25 * (cn[0, 1] + cn[1, 1] + cn[2, 1] + cn[3, 1])
    normals = np.empty((4, 2))
    offs = np.empty(4)
    for e in range(4):
        f = (e + 1) % 4
        tx = cn[f, 0] - cn[e, 0]
        ty = cn[f, 1] - cn[e, 1]
        norm = math.sqrt(tx * tx + ty * ty)
        nx, ny = ty / norm, -tx / norm
        if (cn[e, 0] - mx) * nx + (cn[e, 1] - my) * ny < 0.0:
            nx, ny = -nx, -ny
        normals[e, 0], normals[e, 1] = nx, ny
        offs[e] = nx * cn[e, 0] + ny * cn[e, 1] + shift_n
    out = np.empty((4, 2))
    for i in range(4):
        a = (i + 3) % 4
        det = normals[a, 0] * normals[i, 1] - normals[a, 1] * normals[i, 0]
        out[i, 0] = (offs[a] * normals[i, 1] - offs[i] * normals[a, 1]) / det
        out[i, 1] = (normals[a, 0] * offs[i] - normals[i, 0] * offs[a]) / det
    return out


@njit(cache=True, nogil=True)
def _one_pass(
    gray: np.ndarray,
    c_px: np.ndarray,
    cn: np.ndarray,
    cells_white: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
    tangential: bool,
    max_reach: float,
    blur_reach: float,
) -> tuple[np.ndarray, np.ndarray, float, float, bool, np.ndarray]:  # pragma: no cover
    """One refinement pass: (new_px, new_n, dark, light, ok, quality).

    ``quality`` (8,): worst side RMS residual (px), fewest inliers on a side (fraction of its
    profiles that could be used), clipped fraction, blur sigma (px, median of the sides);
    slots 4-7 hold each side's inlier fraction.
    """
    cells = cells_white.shape[0]
    side = 0.0
    for i in range(4):
        j = (i + 1) % 4
        side += math.sqrt((c_px[j, 0] - c_px[i, 0]) ** 2 + (c_px[j, 1] - c_px[i, 1]) ** 2)
    side /= 4.0
    cell = side / cells
    # Half a cell (the border is one cell wide) up to ``max_reach``; longer, up to 0.9 cell,
    # when the measured blur needs it (``blur_reach``): inside a ramp wider than the profile
    # the area says nothing about where the edge is.
    normal = min(max_reach, max(1.5, 0.5 * cell))
    reach = round(2.0 * max(normal, min(blur_reach, 0.9 * cell))) / 2.0
    long_window = reach > 0.6 * cell
    # One profile per 1.5 px of side (up to 32): line jitter and noise average over rows.
    n = int(min(32.0, max(6.0, side / 1.5)))
    # The profiles stay clear of the corners by their reach and a margin for the blur of the
    # perpendicular side: 2 px, or 1 px with small cells. WHY less there: on a 13 px side
    # the 2 px margin leaves the profiles half the side, and the line's angle then errs by
    # ~1 deg (0.1 px at the corners, 0.26 px worst); measured with 1 px: 0.3 deg and a
    # third of the corner error on rendered frames at 55-60 cm, and on real-photo frames
    # at 40-65 cm more fits accepted with lower mean error at all but 50 cm.
    t0 = min(0.3, (reach + (1.0 if cell < _MODEL_BELOW_CELL_PX else 2.0)) / max(side, 1.0))
    pts = np.empty((8 * n, 2))
    inner = np.empty(4 * n, np.bool_)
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
            inner[e * n + i] = _inner_black(cells_white, e, t)
    mapped = _project(pts, k, d, r_max, fisheye)
    base = mapped[: 4 * n]
    plus = mapped[4 * n :]
    area2 = 0.0  # shoelace: > 0 when the corners run clockwise on screen (y down)
    for i in range(4):
        j = (i + 1) % 4
        area2 += c_px[i, 0] * c_px[j, 1] - c_px[j, 0] * c_px[i, 1]
    orient = 1.0 if area2 > 0 else -1.0
    edge_px, good, levels, clipped, width, eligible = _edge_points(
        gray, base, plus, n, reach, orient, inner, cell, long_window, cells_white, t0
    )
    new_px = np.full((4, 2), np.nan)
    quality = np.full(8, np.nan)
    dark = 0.0
    light = 0.0
    for e in range(4):
        dark += levels[e, 0] / 4.0
        light += levels[e, 1] / 4.0
    edge_n = _undistort(edge_px, k, d, r_max, fisheye, tangential)
    # Pixels per normalised unit along the sides (for the residual floor and the report).
    side_n = 0.0
    for i in range(4):
        j = (i + 1) % 4
        side_n += math.sqrt((cn[j, 0] - cn[i, 0]) ** 2 + (cn[j, 1] - cn[i, 1]) ** 2)
    px_per_n = 4.0 * side / max(side_n, 1e-12)
    new_n, ok, stats = _fit_corners(edge_n, good, n, _RESIDUAL_FLOOR_PX / px_per_n)
    if not ok:
        return new_px, new_n, dark, light, False, quality
    clip = 0.0
    for e in range(4):
        clip += clipped[e] / 4.0
    dilation = 0.0
    if clip > 0.25:
        # Clipped whites: every edge is located too far into the black by about b; the
        # border's inner edges measure it (_inner_edge_shift), the sides move out by b.
        shift, count = _inner_edge_shift(gray, new_n, cells_white, k, d, r_max, fisheye, reach)
        if count >= 6:
            dilation = shift / (2.0 * (1.0 - 1.0 / cells))
            new_n = _shift_sides(new_n, dilation / px_per_n)
    new_px = _project(new_n, k, d, r_max, fisheye)
    limit = max(2.5, 0.6 * cell)
    for i in range(4):
        for c in range(2):
            if not (abs(new_px[i, c] - c_px[i, c]) <= limit):
                return new_px, new_n, dark, light, False, quality
    worst = 0.0
    fewest = 1.0
    for e in range(4):
        # Of the profiles that could have been used: a long window leaves out by design
        # those with a white code cell behind the border, which is no sign of occlusion.
        kept = min(1.0, stats[e, 1] / max(eligible[e], 1.0))
        worst = max(worst, stats[e, 0] * px_per_n)
        fewest = min(fewest, kept)
        quality[4 + e] = kept
    widths = np.empty(4)
    c = 0
    for e in range(4):
        if math.isfinite(width[e]):
            widths[c] = width[e]
            c += 1
    quality[0] = worst
    quality[1] = fewest
    quality[2] = clip
    quality[3] = np.median(widths[:c]) if c > 0 else math.nan
    return new_px, new_n, dark, light, True, quality


@njit(cache=True, nogil=True)
def cells_px(c_px: np.ndarray, cells: int) -> float:  # pragma: no cover - compiled
    """Cell size (px) of a quad with ``cells`` cells per side."""
    side = 0.0
    for i in range(4):
        j = (i + 1) % 4
        side += math.sqrt((c_px[j, 0] - c_px[i, 0]) ** 2 + (c_px[j, 1] - c_px[i, 1]) ** 2)
    return side / (4.0 * cells)


@njit(cache=True, nogil=True)
def _refine(
    gray: np.ndarray,
    c_px: np.ndarray,
    cn: np.ndarray,
    cells_white: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
    tangential: bool,
    max_passes: int,
) -> tuple[np.ndarray, np.ndarray, float, float, int, bool, np.ndarray]:  # pragma: no cover
    """Up to ``max_passes`` passes, re-centred while the corners still move."""
    cells = cells_white.shape[0]
    dark = light = math.nan
    widened = False
    passes = 0
    quality = np.full(8, np.nan)
    blur_reach = 0.0
    while passes < max_passes:
        passes += 1
        max_reach = _FIRST_REACH_PX if widened else _REACH_PX
        new_px, new_n, dark, light, ok, quality = _one_pass(
            gray, c_px, cn, cells_white, k, d, r_max, fisheye, tangential, max_reach, blur_reach
        )
        if not ok:
            # The marker may have moved further than a short profile reaches: one wider try
            # (up to half a cell), then give up.
            if passes == 1 and cells_px(c_px, cells) > 2.0 * _REACH_PX:
                widened = True
                continue
            return c_px, cn, dark, light, passes, False, quality
        widened = False
        moved = 0.0
        for i in range(4):
            for c in range(2):
                moved = max(moved, abs(new_px[i, c] - c_px[i, c]))
        c_px, cn = new_px, new_n
        # Re-centre only where it matters: an off-centre window biases the area estimate
        # through the blur tail it cuts off, which is negligible for long profiles.
        cell = cells_px(c_px, cells)
        reach = max(min(max_reach, max(1.5, 0.5 * cell)), min(blur_reach, 0.9 * cell))
        # A blur wider than the profiles: lengthen them (next pass) to clear the ramp.
        # (Small cells are located with the blurred-border model instead.)
        needed = 2.5 * quality[3] + 1.0
        if (
            cell >= _MODEL_BELOW_CELL_PX
            and math.isfinite(needed)
            and needed > reach + 0.5
            and reach < 0.9 * cell - 0.5
        ):
            blur_reach = needed
            continue
        if moved < max(_RECENTRE_PX, 0.02 * reach):
            break
        # Small cells: the blurred-border model fits the whole profile (the border and the
        # cell behind it) wherever the window sits, so re-centring pays only while the corners
        # still move by more than a tenth of a cell (the profiles' w_i then stay right).
        # Measured on real-photo frames at 45-55 cm and 150 cm (8 conditions, 640 fits):
        # the same mean corner error in half the passes.
        if cell < _MODEL_BELOW_CELL_PX and moved <= 0.1 * cell:
            break
        # The ramp was inside this pass's window with 2.5 blur sigmas of plateau to spare
        # at either end: the cut tail moves the area by < 0.01 px (a Gaussian edge, 1 px
        # blur, 1 px off centre), under the corners' noise, so a re-centred pass would only
        # resample the same edge. Within a tenth of a cell, which profiles have a white
        # code cell behind them (the model's w_i) stays right too.
        sigma = quality[3]
        if math.isfinite(sigma) and moved <= min(reach - 0.5 - 2.5 * sigma, 0.1 * cell):
            break
    return c_px, cn, dark, light, passes, True, quality


@njit(cache=True, nogil=True)
def _code_mismatches(
    gray: np.ndarray,
    cn: np.ndarray,
    cells_white: np.ndarray,
    dark: float,
    light: float,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
) -> int:  # pragma: no cover
    """Cells that do not read as ``cells_white`` (-1 if a sample falls outside the image
    or the quad is degenerate)."""
    n = cells_white.shape[0]
    fn = float(n)
    # Homography from the cell grid (x = column, y = row, 0..n) to the normalised corners.
    src = np.array([[0.0, 0.0], [fn, 0.0], [fn, fn], [0.0, fn]])
    h = homography_4pt(src, cn)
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


@njit(cache=True, nogil=True)
def _track(
    gray: np.ndarray,
    c_px: np.ndarray,
    cells_white: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    r_max: float,
    fisheye: bool,
    tangential: bool,
    max_passes: int,
) -> tuple[bool, np.ndarray, np.ndarray, float, float, int, np.ndarray]:  # pragma: no cover
    """``EdgeRefiner.track`` in one call: undistort, refine, read every cell.
    (ok, corners_px, corners_n, dark, light, passes, quality)."""
    cn = _undistort(c_px, k, d, r_max, fisheye, tangential)
    for i in range(4):
        if not (math.isfinite(cn[i, 0]) and math.isfinite(cn[i, 1])):
            return False, c_px, cn, math.nan, math.nan, 0, np.full(8, np.nan)
    new_px, new_n, dark, light, passes, ok, q = _refine(
        gray, c_px, cn, cells_white, k, d, r_max, fisheye, tangential, max_passes
    )
    if ok:
        ok = _code_mismatches(gray, new_n, cells_white, dark, light, k, d, r_max, fisheye) == 0
    return ok, new_px, new_n, dark, light, passes, q


# ---- refinement ------------------------------------------------------------------------


class EdgeRefiner:
    """Edge-based corner refinement and code check for one lens (stateless, thread-safe)."""

    def __init__(self, lens: Lens, max_passes: int = 6) -> None:
        self.lens = lens
        self.max_passes = max_passes

    def refine(
        self,
        gray: np.ndarray,
        corners_px: np.ndarray,
        cells: int,
        corners_n: np.ndarray | None = None,
        cells_white: np.ndarray | None = None,
    ) -> EdgeFit | None:
        """Refined corners, or None when the edges are not clean enough to trust.

        ``gray`` must be a 2-D uint8 array; ``corners_n`` may pass the ideal normalised
        coordinates of ``corners_px`` if they are known already; ``cells_white`` (the
        marker's cells, border included) tells which profiles have a white code cell right
        behind the border (used for the ink level with small cells).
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
        pattern = (
            np.zeros((int(cells), int(cells)), np.bool_)
            if cells_white is None
            else np.ascontiguousarray(cells_white, np.bool_)
        )
        new_px, new_n, dark, light, passes, ok, q = _refine(
            gray,
            c_px,
            cn,
            pattern,
            lens.k,
            lens.d,
            lens.r_max,
            lens.fisheye,
            lens.tangential,
            self.max_passes,
        )
        return _edge_fit(new_px, new_n, dark, light, passes, q) if ok else None

    def track(
        self, gray: np.ndarray, corners_px: np.ndarray, cells_white: np.ndarray
    ) -> EdgeFit | None:
        """``refine`` from predicted corners, kept only if every cell then reads as
        ``cells_white`` says (``code_matches``): one compiled call, for the tracking path."""
        lens = self.lens
        ok, new_px, new_n, dark, light, passes, q = _track(
            gray,
            np.ascontiguousarray(corners_px, np.float64).reshape(4, 2),
            np.ascontiguousarray(cells_white, np.bool_),
            lens.k,
            lens.d,
            lens.r_max,
            lens.fisheye,
            lens.tangential,
            self.max_passes,
        )
        return _edge_fit(new_px, new_n, dark, light, passes, q) if ok else None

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


def _edge_fit(
    new_px: np.ndarray, new_n: np.ndarray, dark: float, light: float, passes: int, q: np.ndarray
) -> EdgeFit:
    (q0, q1, q2, q3, q4, q5, q6, q7) = q.tolist()
    return EdgeFit(new_px, new_n, dark, light, passes, q0, q1, q2, q3, (q4, q5, q6, q7))
