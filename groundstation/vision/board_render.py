"""A calibration board seen through a known lens: the test images of ``groundstation calibrate``.

The same method as ``vision.render`` (the calibration's exact ray table, one homography onto
the board plane, ``cv2.remap`` of the board's texture), at two rays per pixel averaged, with
optical blur and sensor noise. Knowing the lens that made the images is what lets the tests
say how well calibration recovers it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from groundstation.vision.board import BoardSpec
from groundstation.vision.calibration import CameraCalibration

#: Texture resolution: pixels per board square (about 2 texels per image pixel for a square
#: 80 px wide in the image).
PX_PER_SQUARE = 160
SUPERSAMPLE = 2
#: Pre-blur of the texture (texels). WHY: bilinear sampling of a sharp-edged texture aliases;
#: without it rendered ChArUco corners came out 0.10-0.18 px RMS off the lens model, with it
#: 0.05-0.06 px (noise-free, 30-35 cm views of the default board).
TEXTURE_BLUR_TEXELS = 1.5


@dataclass(frozen=True)
class BoardPose:
    """The board in the camera frame C: ``R_CB`` (columns: the board's axes in C), ``t_CB`` (m)."""

    rotation: np.ndarray
    translation_m: np.ndarray

    @classmethod
    def looking_at(
        cls,
        board: BoardSpec,
        centre_ray: np.ndarray,
        distance_m: float,
        tilt_x_deg: float = 0.0,
        tilt_y_deg: float = 0.0,
        spin_deg: float = 0.0,
    ) -> BoardPose:
        """The board's centre ``distance_m`` along ``centre_ray``, facing the camera, then tilted
        about its own x axis (top away: +) and y axis (right away: +) and spun in its plane."""
        ray = np.asarray(centre_ray, float)
        ray = ray / np.linalg.norm(ray)

        def rot(axis: int, deg: float) -> np.ndarray:
            v = np.zeros(3)
            v[axis] = math.radians(deg)
            return cv2.Rodrigues(v)[0]

        # R = I faces the camera: x_B right, y_B down, z_B (into the board) along z_C.
        r = rot(0, tilt_x_deg) @ rot(1, tilt_y_deg) @ rot(2, spin_deg)
        w, h = board.size_m
        centre_b = np.array([w / 2, h / 2, 0.0])
        t = ray * distance_m - r @ centre_b
        return cls(r, t)


def render_board(
    calibration: CameraCalibration,
    board: BoardSpec,
    pose: BoardPose,
    *,
    rng: np.random.Generator | None = None,
    noise_sigma: float = 1.5,
    blur_sigma_px: float = 0.6,
    paper: float = 215.0,
    ink: float = 30.0,
    background: float = 110.0,
) -> np.ndarray:
    """One (H, W) uint8 frame of the board at ``pose``, through ``calibration``'s lens."""
    grid, valid = calibration.pixel_grid_normalized(SUPERSAMPLE)
    h, w = grid.shape[:2]
    tex = _texture(board)
    margin = PX_PER_SQUARE // 2
    ppm = PX_PER_SQUARE / board.square_m
    r, t = np.asarray(pose.rotation, float), np.asarray(pose.translation_m, float).reshape(3)
    homography = np.column_stack([r[:, 0], r[:, 1], t])
    hinv = np.linalg.inv(homography)
    to_tex = np.array([[ppm, 0, margin - 0.5], [0, ppm, margin - 0.5], [0, 0, 1.0]])
    maps = cv2.perspectiveTransform(grid.reshape(-1, 1, 2), to_tex @ hinv).reshape(h, w, 2)
    flat = grid.reshape(-1, 2)
    wz = flat @ hinv[2, :2] + hinv[2, 2]
    bad = (wz <= 1e-9) | ~valid.reshape(-1)
    maps.reshape(-1, 2)[bad] = -10.0
    frac = cv2.remap(
        tex, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0
    )
    out = np.where(frac < 0, background, ink + (paper - ink) * frac).astype(np.float32)
    out = cv2.resize(  # type: ignore[assignment]
        out, (calibration.width_px, calibration.height_px), interpolation=cv2.INTER_AREA
    )
    if blur_sigma_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma_px)  # type: ignore[assignment]
    if noise_sigma > 0:
        gen = rng if rng is not None else np.random.default_rng(0)
        out = out + gen.normal(0.0, noise_sigma, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


_TEXTURES: dict[BoardSpec, np.ndarray] = {}


def _texture(board: BoardSpec) -> np.ndarray:
    """Paper fraction (1 = white) of the board with half a square of white paper round it."""
    tex = _TEXTURES.get(board)
    if tex is None:
        img = board.image(PX_PER_SQUARE, margin_px=PX_PER_SQUARE // 2)
        tex = cv2.GaussianBlur(img.astype(np.float32) / 255.0, (0, 0), TEXTURE_BLUR_TEXELS)
        tex = np.ascontiguousarray(tex)
        _TEXTURES[board] = tex
    return tex
