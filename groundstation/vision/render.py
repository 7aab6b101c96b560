"""Synthetic camera: the target on a ceiling, seen through the calibrated lens from any pose.

How a frame is made (fast enough for the simulator's 30 frames per simulated second):

1. The calibration's cached ray table gives the ideal normalised coordinates of every pixel
   centre, i.e. the lens distortion (standard or fisheye) is inverted once, exactly.
2. The target plane maps normalised coordinates to plane coordinates by one homography
   ``[r1 r2 t]^-1`` (``frames.target_in_camera`` gives R_CT, t_CT); composed with the texel
   scale it is applied to the whole table by ``cv2.perspectiveTransform``.
3. ``cv2.remap`` samples a pre-filtered texture (exact area coverage, ``NestedTarget.paper_fraction``)
   whose resolution is chosen per frame so a texel is 0.35 to 0.5 pixel where the target is
   most magnified (a mip level), pre-blurred to ~0.55-0.8 px: anti-aliased without a bias in
   edge positions (see ``MIN_TEXELS_PER_PX``).
4. Optical blur, motion blur along a pixel vector, exposure gain, Gaussian sensor noise and
   8-bit quantisation. Noise comes from a pre-drawn bank (seeded) read at offsets drawn from
   the caller's generator, so frames are deterministic and noise costs no RNG time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation.frames import CameraMount, Pose, target_in_camera
from groundstation.vision.calibration import CameraCalibration
from groundstation.vision.target import NestedTarget

#: Texture levels are 2**(k/2) texels per metre (half-octave steps), k in this range
#: (32 .. 16384 px/m). Closer than ~4 cm the finest level has fewer than the asked-for
#: ``MIN_TEXELS_PER_PX`` (one texel per pixel at ~2 cm, where it is magnified and blurred a little).
MIN_LEVEL, MAX_LEVEL = 10, 28
#: Largest texture a level may have (texels); deeper zoom reuses the finest level allowed.
MAX_TEXELS = 16_000_000
#: Gaussian pre-blur of every level, in texels, at one texel per (sub)pixel. With half-octave
#: levels a texel is 0.71 to 1 of that, so the image's blur is 0.55 to 0.8 px: about the
#: softness of pixel integration plus a small FPV lens.
LEVEL_BLUR_TEXELS = 0.78
#: Texels per output pixel at least (the level is chosen this much finer, and its pre-blur in
#: texels this much wider, so the blur in pixels stays the same). WHY: ``cv2.remap``'s bilinear
#: reconstruction of a texture sampled at about the pixel pitch lets a spectral replica of
#: the texture through, so an edge's rendered position depended on its phase against the
#: pixel grid: up to 0.047 px per edge at one texel per pixel (``benchmarks/render.py``), as
#: good as supersample 2 at twice the texture density, at the same cost per frame (the
#: remap reads four texels per ray whatever the texture's size).
MIN_TEXELS_PER_PX = 2.0

#: Texels the shared level cache may hold (float32, so 4 bytes each) before dropping the oldest.
CACHE_TEXELS = 40_000_000
#: Levels shared by every camera rendering the same target: {(id(target), k): texture}.
_LEVEL_CACHE: dict[tuple[int, int, float], tuple[NestedTarget, np.ndarray]] = {}


def level_texture(
    target: NestedTarget, k: int, blur_texels: float = LEVEL_BLUR_TEXELS
) -> np.ndarray:
    """Paper fraction of ``target`` at 2**(k/2) px/m, pre-blurred (cached per target)."""
    import cv2

    key = (id(target), k, blur_texels)
    hit = _LEVEL_CACHE.pop(key, None)
    if hit is not None and hit[0] is target:
        _LEVEL_CACHE[key] = hit  # most recently used last
        return hit[1]
    tex = target.paper_fraction(level_ppm(k))
    if blur_texels > 0:
        tex = cv2.GaussianBlur(tex, (0, 0), blur_texels, borderType=cv2.BORDER_REPLICATE)
    tex = np.ascontiguousarray(tex)
    tex.setflags(write=False)
    _LEVEL_CACHE[key] = (target, tex)
    while sum(t.size for _, t in _LEVEL_CACHE.values()) > CACHE_TEXELS and len(_LEVEL_CACHE) > 1:
        del _LEVEL_CACHE[next(iter(_LEVEL_CACHE))]  # oldest first
    return tex


def level_ppm(k: int) -> float:
    return float(2.0 ** (k / 2.0))


@dataclass(frozen=True, eq=False)
class MarkerView:
    """Where one marker lands in the image, from the true pose."""

    name: str
    corners_px: np.ndarray  # (4, 2) distorted pixels, TL TR BR BL; NaN where not imageable
    distance_m: float  # lens to marker centre
    facing: bool  # the camera is on the printed side of the target
    fully_inside: bool  # facing, and all four (curved) edges lie inside the image margin
    side_px: float  # mean side length in the image (NaN if not imageable)


class SyntheticCamera:
    """Render the nested target as the calibrated camera would see it.

    Radiometry is in grey levels: ``white_level`` for the paper, ``black_level`` for the ink
    and ``ceiling_level`` for the ceiling around the sheet, all before ``exposure_gain``.
    ``supersample`` > 1 renders s x s rays per pixel and averages them (box filter) for the
    most faithful pixel integration, at s^2 the cost. ``texels_per_px`` is the least texture
    density per output pixel (``MIN_TEXELS_PER_PX``; 1 reproduces the earlier, phase-biased
    renderer for comparison).
    """

    def __init__(
        self,
        calibration: CameraCalibration,
        target: NestedTarget,
        mount: CameraMount | None = None,
        *,
        supersample: int = 1,
        white_level: float = 230.0,
        black_level: float = 20.0,
        ceiling_level: float = 175.0,
        noise_seed: int = 0,
        seed: int = 0,
        texels_per_px: float = MIN_TEXELS_PER_PX,
    ):
        if supersample < 1:
            raise ValueError(f"supersample must be >= 1, got {supersample}")
        if not texels_per_px >= 1.0:
            raise ValueError(f"texels_per_px must be >= 1, got {texels_per_px}")
        if not white_level > black_level:
            raise ValueError(f"white_level ({white_level}) must exceed black_level ({black_level})")
        self.calibration = calibration
        self.target = target
        self.mount = mount if mount is not None else CameraMount.default()
        self.supersample = int(supersample)
        self.white_level = float(white_level)
        self.black_level = float(black_level)
        self.ceiling_level = float(ceiling_level)
        self._rng = np.random.default_rng(seed)
        grid, valid = calibration.pixel_grid_normalized(self.supersample)
        self._grid_hw = grid.shape[:2]
        self._grid = np.ascontiguousarray(grid.reshape(-1, 1, 2))
        self._invalid = np.flatnonzero(~valid.reshape(-1))
        self._grid_flat = grid.reshape(-1, 2)
        edge = np.zeros(self._grid_hw, bool)
        edge[[0, -1], :] = True
        edge[:, [0, -1]] = True
        edge &= valid
        self._edge = np.flatnonzero(edge.reshape(-1))
        h, w = calibration.height_px, calibration.width_px
        bank_rng = np.random.default_rng(noise_seed)
        self._noise_bank = bank_rng.standard_normal((2 * h, 2 * w), dtype=np.float32)
        #: Texels per (sub)pixel ray: supersampling already gives s rays per pixel.
        self.texel_oversample = max(1.0, float(texels_per_px) / self.supersample)
        self.level_blur_texels = LEVEL_BLUR_TEXELS * self.texel_oversample
        self._x0, self._x1, self._y0, self._y1 = target.extent_m()

    # --------------------------------------------------------------------------- geometry
    def target_in_camera(self, drone: Pose, target_pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        return target_in_camera(drone, target_pose, self.mount)

    def marker_corners_px(self, drone: Pose, target_pose: Pose) -> dict[str, np.ndarray]:
        """True distorted corner pixels of each marker (TL, TR, BR, BL), NaN if not imageable."""
        r_ct, t_ct = self.target_in_camera(drone, target_pose)
        return {
            m.name: self.calibration.project_points(m.object_points_m @ r_ct.T + t_ct)
            for m in self.target.markers
        }

    def marker_views(
        self, drone: Pose, target_pose: Pose, margin_px: float = 0.0
    ) -> dict[str, MarkerView]:
        """Each marker's true image position and whether it is wholly inside the frame.

        ``fully_inside`` samples every edge (a straight edge bends under distortion, so four
        corners inside the image do not imply the edges are) against the image shrunk by
        ``margin_px``.
        """
        r_ct, t_ct = self.target_in_camera(drone, target_pose)
        cal = self.calibration
        facing = float(-(r_ct[:, 2] @ t_ct)) > 0.0  # camera on the +z_T side of the plane
        s = np.linspace(0.0, 1.0, 17)[:-1, None]
        views = {}
        for m in self.target.markers:
            pts = m.object_points_m
            edges = np.vstack([pts[i] + s * (pts[(i + 1) % 4] - pts[i]) for i in range(4)])
            px = cal.project_points(edges @ r_ct.T + t_ct)
            corners = px[:: len(s)]
            finite = bool(np.all(np.isfinite(px)))
            inside = finite and bool(
                np.all(px[:, 0] >= -0.5 + margin_px)
                and np.all(px[:, 0] <= cal.width_px - 0.5 - margin_px)
                and np.all(px[:, 1] >= -0.5 + margin_px)
                and np.all(px[:, 1] <= cal.height_px - 0.5 - margin_px)
            )
            sides = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
            views[m.name] = MarkerView(
                name=m.name,
                corners_px=corners,
                distance_m=float(np.linalg.norm(r_ct @ m.offset_m + t_ct)),
                facing=facing,
                fully_inside=facing and inside,
                side_px=float(np.mean(sides)) if finite else float("nan"),
            )
        return views

    # --------------------------------------------------------------------------- texture levels
    def _texels_per_px_needed(self, r_ct: np.ndarray, t_ct: np.ndarray) -> float:
        """Texels per metre the level needs: the largest image magnification over the markers
        (pixels per metre on the target) times the rays and texels per pixel."""
        cal = self.calibration
        d = 1e-4
        base = np.vstack([self.target.large.object_points_m, self.target.large.offset_m[None, :]])
        pts = np.vstack([base, base + [d, 0, 0], base + [0, d, 0]])
        px = cal.project_points(pts @ r_ct.T + t_ct).reshape(3, -1, 2)
        jx = (px[1] - px[0]) / d
        jy = (px[2] - px[0]) / d
        ok = np.all(np.isfinite(jx), axis=1) & np.all(np.isfinite(jy), axis=1)
        if not ok.any():
            best = max(cal.fx, cal.fy) / max(float(np.linalg.norm(t_ct)), 1e-3)
            return best * self.supersample * self.texel_oversample
        best = 0.0
        for a, b in zip(jx[ok], jy[ok]):
            best = max(best, float(np.linalg.svd(np.column_stack([a, b]), compute_uv=False)[0]))
        return best * self.supersample * self.texel_oversample

    def _choose_level(self, px_per_m: float) -> int:
        """Coarsest half-octave level with at least ``px_per_m`` texels per metre."""
        k = math.ceil(2.0 * math.log2(max(px_per_m, 1.0)) - 1e-9)
        k = min(max(k, MIN_LEVEL), MAX_LEVEL)
        area_m2 = (self._x1 - self._x0) * (self._y1 - self._y0)
        while k > MIN_LEVEL and area_m2 * level_ppm(k) ** 2 > MAX_TEXELS:
            k -= 1
        return k

    # --------------------------------------------------------------------------- rendering
    def render(
        self,
        drone: Pose,
        target_pose: Pose,
        *,
        rng: np.random.Generator | None = None,
        noise_sigma: float = 2.0,
        blur_sigma_px: float = 0.0,
        motion_blur_px: tuple[float, float] = (0.0, 0.0),
        exposure_gain: float = 1.0,
        background: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """One (H, W) uint8 frame of the target at ``target_pose`` seen from ``drone``.

        ``background`` is the ceiling: a grey level, an (H, W) image, or None for
        ``ceiling_level``. ``rng`` picks the noise (the camera's own seeded generator if None).
        """
        r_ct, t_ct = self.target_in_camera(drone, target_pose)
        return self.render_camera(
            r_ct,
            t_ct,
            rng=rng,
            noise_sigma=noise_sigma,
            blur_sigma_px=blur_sigma_px,
            motion_blur_px=motion_blur_px,
            exposure_gain=exposure_gain,
            background=background,
        )

    def render_ideal(
        self, r_ct: np.ndarray, t_ct: np.ndarray, background: float | np.ndarray | None = None
    ) -> np.ndarray:
        """Noise-free float32 radiance (grey levels) for the target pose in the camera frame."""
        import cv2

        contrast = self.white_level - self.black_level
        if background is None:
            bg_frac: float | np.ndarray = (self.ceiling_level - self.black_level) / contrast
        elif np.ndim(background) == 0:
            bg_frac = (float(background) - self.black_level) / contrast
        else:
            bg = np.asarray(background, dtype=np.float32)
            if bg.shape != (self.calibration.height_px, self.calibration.width_px):
                raise ValueError(
                    f"background image is {bg.shape[1]}x{bg.shape[0]} px, the camera "
                    f"{self.calibration.width_px}x{self.calibration.height_px}"
                )
            bg_frac = (bg - self.black_level) / contrast
            if self.supersample > 1:
                bg_frac = cv2.resize(bg_frac, self._grid_hw[::-1], interpolation=cv2.INTER_LINEAR)
        h, w = self._grid_hw
        r_ct = np.asarray(r_ct, float)
        t_ct = np.asarray(t_ct, float).reshape(3)
        facing = float(-(r_ct[:, 2] @ t_ct)) > 0.0
        homography = np.column_stack([r_ct[:, 0], r_ct[:, 1], t_ct])
        if not facing or abs(np.linalg.det(homography)) < 1e-12:
            frac = self._fill(bg_frac, h, w)
        else:
            k = self._choose_level(self._texels_per_px_needed(r_ct, t_ct))
            texture = level_texture(self.target, k, self.level_blur_texels)
            ppm = level_ppm(k)
            to_texel = np.array(
                [
                    [ppm, 0.0, -self._x0 * ppm - 0.5],
                    [0.0, -ppm, self._y1 * ppm - 0.5],
                    [0.0, 0.0, 1.0],
                ]
            )
            hinv = np.linalg.inv(homography)
            m = to_texel @ hinv
            maps = cv2.perspectiveTransform(self._grid, m).reshape(h, w, 2)
            # Rays that meet the plane behind the camera have w = (H^-1 ray)_z <= 0.
            row = hinv[2]
            edge = self._grid_flat[self._edge]
            if edge.size and float(np.min(edge @ row[:2] + row[2])) <= 1e-9:
                wz = self._grid_flat @ row[:2] + row[2]
                maps.reshape(-1, 2)[wz <= 1e-9] = -10.0
            if self._invalid.size:
                maps.reshape(-1, 2)[self._invalid] = -10.0
            if np.ndim(bg_frac) == 0:
                frac = cv2.remap(
                    texture,
                    maps,
                    None,
                    cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT,
                    borderValue=float(bg_frac),
                )
            else:
                frac = np.array(bg_frac, dtype=np.float32, copy=True)
                cv2.remap(
                    texture,
                    maps,
                    None,
                    cv2.INTER_LINEAR,
                    dst=frac,
                    borderMode=cv2.BORDER_TRANSPARENT,
                )
        if self.supersample > 1:
            frac = cv2.resize(
                frac,
                (self.calibration.width_px, self.calibration.height_px),
                interpolation=cv2.INTER_AREA,
            )
        return frac * np.float32(contrast) + np.float32(self.black_level)

    @staticmethod
    def _fill(value: float | np.ndarray, h: int, w: int) -> np.ndarray:
        if np.ndim(value) == 0:
            return np.full((h, w), float(value), np.float32)
        return np.array(value, dtype=np.float32, copy=True)

    def render_camera(
        self,
        r_ct: np.ndarray,
        t_ct: np.ndarray,
        *,
        rng: np.random.Generator | None = None,
        noise_sigma: float = 2.0,
        blur_sigma_px: float = 0.0,
        motion_blur_px: tuple[float, float] = (0.0, 0.0),
        exposure_gain: float = 1.0,
        background: float | np.ndarray | None = None,
    ) -> np.ndarray:
        """:meth:`render` for a target pose already in the camera frame (R_CT, t_CT)."""
        import cv2

        if noise_sigma < 0 or blur_sigma_px < 0 or exposure_gain < 0:
            raise ValueError("noise_sigma, blur_sigma_px and exposure_gain must be >= 0")
        img = self.render_ideal(r_ct, t_ct, background)
        if blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
        dx, dy = float(motion_blur_px[0]), float(motion_blur_px[1])
        if math.hypot(dx, dy) > 0.05:
            img = cv2.filter2D(img, -1, motion_blur_kernel(dx, dy), borderType=cv2.BORDER_REPLICATE)
        gen = rng if rng is not None else self._rng
        h, w = img.shape
        oy = int(gen.integers(0, h + 1))
        ox = int(gen.integers(0, w + 1))
        noise = self._noise_bank[oy : oy + h, ox : ox + w]
        return cv2.addWeighted(
            img, float(exposure_gain), noise, float(noise_sigma), 0.0, dtype=cv2.CV_8U
        )


def motion_blur_kernel(dx_px: float, dy_px: float) -> np.ndarray:
    """Normalised kernel of a uniform exposure sweep along the pixel vector (dx, dy).

    The sweep is centred on the pixel, so the blurred image keeps the mid-exposure position.
    """
    length = math.hypot(dx_px, dy_px)
    half = math.ceil(max(abs(dx_px), abs(dy_px)) / 2) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), np.float64)
    n = max(8, math.ceil(length * 8))
    for s in (np.arange(n) + 0.5) / n - 0.5:
        x, y = half + s * dx_px, half + s * dy_px
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    normalised: np.ndarray = (kernel / kernel.sum()).astype(np.float32)
    return normalised
