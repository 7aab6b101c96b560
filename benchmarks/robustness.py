"""Robustness benchmark: the nested target over real ceiling photos, through real-camera faults.

Issue 13. The package's synthetic camera renders the target (150 mm DICT_4X4_1000 id 997 with
the 25 mm DICT_ARUCO_ORIGINAL id 5 at its centre) through the profile's 110 deg fisheye lens,
composited over real photographs (``benchmarks/robustness_data/SOURCES.md``: public-domain and
CC0 photos shipped in scikit-image, the ``bench`` extra, and a generated tile ceiling), then
degrades the frame the way an FPV camera and an analog link do: motion blur, defocus, JPEG,
sensor noise, analog composite, interlace, sync jitter, chroma bleed, vignetting, illumination
gradient, low contrast, overexposure, glare, occlusion, BGR input, in-plane rotation, tilt.

Each condition runs at 30/60/100/150 cm (lens to target) over a short smooth hover sequence
(drifting position and heading, so pixel phase and image position change). Per marker and
cell, side by side in the same run on the same frames:

* ours, tracking mode: ``Perception.process`` frame after frame, as in flight;
* ours, reset mode: ``Perception.reset()`` before every frame (the re-acquisition path);
* OpenCV ``ArucoDetector`` with both full dictionaries (``detectMarkersMultiDict``) and
  CORNER_REFINE_SUBPIX, resp. CORNER_REFINE_CONTOUR, IPPE-square pose on exactly undistorted
  corners (the issue's best variants); "OpenCV best" per cell is the better of the two on
  each figure;
* the naive two-call baseline (one ``detectMarkers`` per dictionary, OpenCV defaults, IPPE),
  timed only, for the speed ratios.

Figures: detection rate (the marker identified at the right place: every corner within
max(1.5 px, 10 % of the side) of the truth; for ours this includes a nested marker identified
by its code without a pose), median position error of the poses given (cm, |e_xyz - truth|),
poses more than 5 cm off (count, and against the 2 % budget), ms per frame. A frame counts for
a marker only if the marker is wholly in view. ``--json FILE`` writes every cell.

Run: ``pip install -e ".[bench]"; python benchmarks/robustness.py --json out.json``
(``--quick`` for a smoke run; ``--conditions a,b`` to select).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from groundstation import records
from groundstation.frames import (
    CameraMount,
    Pose,
    PoseError,
    ceiling_target_pose,
    error_from_camera_pose,
    matrix_to_rpy,
    rot_z,
    rpy_to_matrix,
    target_origin_in_camera,
    true_error,
)
from groundstation.profile import PROFILES_DIR, load_profile
from groundstation.vision.calibration import CameraCalibration, load_calibration
from groundstation.vision.perception import Perception
from groundstation.vision.render import SyntheticCamera, motion_blur_kernel
from groundstation.vision.target import NestedTarget, TargetMarker, aruco_dictionary

DISTANCES_CM = (30, 60, 100, 150)
FPS = 30.0
CEILING_Z_M = 2.5
TARGET_YAW_DEG = 35.0
FAR_OFF_CM = 5.0
BUDGET_FRACTION = 0.02
DATA_DIR = Path(__file__).with_name("robustness_data")


# ---- backgrounds ---------------------------------------------------------------------------


def _tile_ceiling(rng: np.random.Generator, h: int = 720, w: int = 960) -> np.ndarray:
    """A suspended-ceiling photo stand-in: 60 cm tiles with a fissured texture and a grid.

    Made here (no licence question): white-noise fissures, low-pass mottling, dark T-bar
    grid lines, in grey levels 0..255 (float32).
    """
    base = rng.normal(0, 1, (h, w)).astype(np.float32)
    mottle = cv2.GaussianBlur(base, (0, 0), 18)
    fissure = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.2)
    img = 0.75 + 0.9 * mottle / (mottle.std() + 1e-6) * 0.05
    img -= 0.12 * np.clip(fissure / (fissure.std() + 1e-6) - 1.2, 0, None)
    pitch = int(rng.integers(180, 260))
    off = int(rng.integers(0, pitch))
    for x in range(off % pitch, w, pitch):
        img[:, max(0, x - 3) : x + 3] *= 0.55
    for y in range(off % pitch, h, pitch):
        img[max(0, y - 3) : y + 3, :] *= 0.55
    return np.clip(img * 255.0, 0, 255).astype(np.float32)


@dataclass
class Backgrounds:
    """Ceiling photos (grey and colour), cropped, scaled and brightness-mapped per frame."""

    grey: list[tuple[str, np.ndarray]] = field(default_factory=list)
    colour: list[tuple[str, np.ndarray]] = field(default_factory=list)

    @classmethod
    def load(cls) -> Backgrounds:
        try:
            from skimage import data  # the bench extra
        except ImportError:
            sys.exit('scikit-image is needed for the photo backgrounds: pip install -e ".[bench]"')
        out = cls()
        for name in ("gravel", "brick", "camera", "grass"):
            out.grey.append((name, np.asarray(getattr(data, name)(), np.float32)))
        for name in ("coffee", "astronaut", "rocket"):
            rgb = np.asarray(getattr(data, name)(), np.uint8)
            bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR).astype(np.float32)
            out.colour.append((name, bgr))
            out.grey.append((name, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)))
        tile = _tile_ceiling(np.random.default_rng(7))
        out.grey.append(("tiles (generated)", tile))
        return out

    def sample(
        self, rng: np.random.Generator, h: int, w: int, colour: bool = False
    ) -> tuple[str, np.ndarray]:
        """A (h, w) grey (or (h, w, 3) BGR) ceiling at a ceiling's brightness."""
        pool = self.colour if colour else self.grey
        name, img = pool[int(rng.integers(len(pool)))]
        scale = float(rng.uniform(1.0, 2.2)) * max(h / img.shape[0], w / img.shape[1])
        big = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        y0 = int(rng.integers(0, big.shape[0] - h + 1))
        x0 = int(rng.integers(0, big.shape[1] - w + 1))
        crop = big[y0 : y0 + h, x0 : x0 + w].astype(np.float32)
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        lo, hi = float(np.percentile(crop, 2)), float(np.percentile(crop, 98))
        # Map to a lit ceiling: from darker grey to nearly the paper's white.
        out_lo, out_hi = float(rng.uniform(50, 120)), float(rng.uniform(170, 225))
        crop = out_lo + (crop - lo) * (out_hi - out_lo) / max(hi - lo, 1.0)
        return name, np.ascontiguousarray(np.clip(crop, 0, 255), np.float32)


# ---- the scene -------------------------------------------------------------------------------


@dataclass
class Scene:
    calibration: CameraCalibration
    camera: SyntheticCamera
    target: NestedTarget
    target_pose: Pose
    mount: CameraMount
    gear: np.ndarray
    lens_above_gear_cm: float

    def drone(
        self,
        distance_cm: float,
        lateral_cm: tuple[float, float],
        psi_deg: float,
        roll_deg: float = 0.0,
        pitch_deg: float = 0.0,
    ) -> Pose:
        """The drone with its lens ``distance_cm`` below the target, ``lateral_cm`` off (level
        error frame), heading error ``psi_deg``."""
        yaw = TARGET_YAW_DEG - psi_deg
        rotation = rpy_to_matrix(roll_deg, pitch_deg, yaw)
        ez = distance_cm - self.lens_above_gear_cm
        err = np.array([lateral_cm[0], lateral_cm[1], ez]) / 100.0
        gear_w = self.target_pose.position_m - rot_z(math.radians(yaw)) @ err
        return Pose(gear_w - rotation @ self.gear, rotation)


def make_scene() -> Scene:
    profile = load_profile()
    cal = load_calibration(PROFILES_DIR / "calibration" / "fpv_wide_640x480.yaml")
    target = NestedTarget.from_settings(profile.target)
    mount = profile.camera.mount.camera_mount()
    gear = np.asarray(profile.gear.position_m, float)
    lens_z = float(profile.camera.mount.position_m[2])
    return Scene(
        cal,
        SyntheticCamera(cal, target, mount),
        target,
        ceiling_target_pose(0.2, -0.1, CEILING_Z_M, TARGET_YAW_DEG),
        mount,
        gear,
        (lens_z - float(gear[2])) * 100.0,
    )


# ---- degradations ----------------------------------------------------------------------------


@dataclass
class Shot:
    """One frame being made: radiance (float32 grey levels) and what the condition adds."""

    scene: Scene
    drone: Pose
    rng: np.random.Generator
    background: np.ndarray
    colour_background: np.ndarray | None = None
    #: Pose of the drone half a frame (one field) later, for interlace.
    drone_next_field: Pose | None = None


@dataclass(frozen=True)
class Condition:
    name: str
    group: str
    #: Radiance-level changes before the optics (occluders, glare): f(shot, radiance) -> radiance.
    scene_fx: Callable[[Shot, np.ndarray], np.ndarray] | None = None
    blur_sigma_px: tuple[float, float] = (0.5, 0.9)
    motion_px: float = 0.0
    motion_deg: float = 0.0
    defocus_radius_px: float = 0.0
    #: Illumination over the image (vignetting, gradient): f(shot) -> (H, W) multiplier.
    light: Callable[[Shot], np.ndarray] | None = None
    exposure_gain: tuple[float, float] = (0.9, 1.1)
    contrast: float = 1.0  # scale of (radiance - mid grey) for low contrast
    noise_sigma: float = 2.5
    #: 8-bit post-processing (JPEG, analog link, jitter): f(shot, uint8) -> uint8
    post: Callable[[Shot, np.ndarray], np.ndarray] | None = None
    colour: bool = False  # deliver a BGR frame
    chroma: bool = False  # chroma bleed / colour misregistration (colour frames)
    interlace: bool = False
    #: The camera option ours runs with (``camera.interlace``): what a user of an analog
    #: camera sets; OpenCV sees the same frames.
    field_option: str = "progressive"
    yaw_rate_dps: float = 10.0
    attitude_deg: tuple[float, float] = (0.0, 0.0)
    lateral_speed_cm_s: float = 4.0


def _disk_kernel(radius: float) -> np.ndarray:
    r = math.ceil(radius)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    # Anti-aliased disk: coverage of each pixel by a disk of ``radius``.
    d = np.sqrt(x * x + y * y)
    k = np.clip(radius + 0.5 - d, 0.0, 1.0).astype(np.float32)
    return k / k.sum()


def _jpeg(quality: int) -> Callable[[Shot, np.ndarray], np.ndarray]:
    def fx(shot: Shot, img: np.ndarray) -> np.ndarray:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        assert ok
        return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)

    return fx


def _row_shift(img: np.ndarray, shift_px: np.ndarray) -> np.ndarray:
    """Shift each row horizontally by ``shift_px[row]`` (linear interpolation)."""
    h, w = img.shape[:2]
    map_x = np.tile(np.arange(w, dtype=np.float32), (h, 1)) - shift_px[:, None].astype(np.float32)
    map_y = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, axis=1)
    return cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _sync_jitter(sigma_px: float) -> Callable[[Shot, np.ndarray], np.ndarray]:
    """Horizontal sync jitter: each line starts late or early, slowly wandering with white
    line-to-line jitter on top (a worn VHS-like or weak analog link)."""

    def fx(shot: Shot, img: np.ndarray) -> np.ndarray:
        h = img.shape[0]
        slow = cv2.GaussianBlur(shot.rng.normal(0, 1, (h, 1)), (0, 0), 6).ravel()
        slow /= slow.std() + 1e-9
        fast = shot.rng.normal(0, 1, h)
        return _row_shift(img, sigma_px * (0.8 * slow + 0.6 * fast))

    return fx


def _analog(shot: Shot, img: np.ndarray) -> np.ndarray:
    """Analog composite link into a USB grabber: luma low-passed to ~4 MHz, the receiver's
    peaking (ringing halos), a faint ghost, line noise and a little sync jitter."""
    f = img.astype(np.float32)
    lp = cv2.GaussianBlur(f, (0, 0), sigmaX=1.3, sigmaY=0.01)
    wide = cv2.GaussianBlur(lp, (0, 0), sigmaX=2.6, sigmaY=0.01)
    peaked = lp + 0.45 * (lp - wide)
    ghost = np.roll(peaked, 6, axis=1)
    out = 0.9 * peaked + 0.1 * ghost
    h, w = out.shape
    out += shot.rng.normal(0, 3.0, (h, w)).astype(np.float32)
    out += shot.rng.normal(0, 1.5, (h, 1)).astype(np.float32)  # line-to-line level noise
    out = _row_shift(out, 0.35 * shot.rng.normal(0, 1, h))
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _vignetting(shot: Shot) -> np.ndarray:
    cal = shot.scene.calibration
    h, w = cal.height_px, cal.width_px
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((x - cal.cx) ** 2 + (y - cal.cy) ** 2) / (0.5 * math.hypot(w, h)) ** 2
    return (1.0 - 0.55 * r2).astype(np.float32)  # ~45 % at the corners


def _gradient(shot: Shot) -> np.ndarray:
    cal = shot.scene.calibration
    h, w = cal.height_px, cal.width_px
    a = float(shot.rng.uniform(0, 2 * math.pi))
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    s = ((x - w / 2) * math.cos(a) + (y - h / 2) * math.sin(a)) / (0.5 * math.hypot(w, h))
    return (0.85 + 0.4 * s).astype(np.float32)  # 0.45 .. 1.25 across the frame


def _marker_px(shot: Shot, name: str) -> np.ndarray:
    return shot.scene.camera.marker_corners_px(shot.drone, shot.scene.target_pose)[name]


def _plane_polygon_px(shot: Shot, pts_t_m: np.ndarray) -> np.ndarray:
    """Points of the target plane (T, metres; edges sampled) in pixels."""
    r_ct, t_ct = shot.scene.camera.target_in_camera(shot.drone, shot.scene.target_pose)
    return shot.scene.calibration.project_points(pts_t_m @ r_ct.T + t_ct)


def _fill_polygon(shot: Shot, radiance: np.ndarray, poly_t_m: np.ndarray) -> np.ndarray:
    """Paint an occluder (a patch of another ceiling photo) over a polygon of the plane."""
    dense = []
    for i in range(len(poly_t_m)):
        a, b = poly_t_m[i], poly_t_m[(i + 1) % len(poly_t_m)]
        for s in np.linspace(0, 1, 12, endpoint=False):
            dense.append(a + s * (b - a))
    px = _plane_polygon_px(shot, np.array(dense))
    if not np.isfinite(px).all():
        return radiance
    mask = np.zeros(radiance.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(px * 16).astype(np.int32)], 1, cv2.LINE_AA, shift=4)
    occluder = np.roll(shot.background, (97, 181), axis=(0, 1)) * float(shot.rng.uniform(0.5, 1.1))
    m = mask.astype(bool)
    out = radiance.copy()
    out[m] = occluder[m]
    return out


def _occlude_corner(fraction: float) -> Callable[[Shot, np.ndarray], np.ndarray]:
    """An object over one corner of the large marker: a square of ``fraction`` of its area
    inside the marker, reaching well outside it."""

    def fx(shot: Shot, radiance: np.ndarray) -> np.ndarray:
        large = shot.scene.target.large
        s = large.side_length_m
        a = math.sqrt(fraction) * s
        corner = int(shot.rng.integers(4))
        cx, cy = large.object_points_m[corner, :2]
        sx, sy = -np.sign(cx), -np.sign(cy)  # toward the marker centre
        far = 1.5 * a
        poly = np.array(
            [
                [cx + sx * a, cy - sy * far, 0],
                [cx + sx * a, cy + sy * a, 0],
                [cx - sx * far, cy + sy * a, 0],
                [cx - sx * far, cy - sy * far, 0],
            ]
        )
        return _fill_polygon(shot, radiance, poly)

    return fx


def _occlude_border(fraction: float) -> Callable[[Shot, np.ndarray], np.ndarray]:
    """A straight-edged object over one side of the large marker, covering ``fraction`` of the
    marker's area (a band along the whole side), reaching well outside it."""

    def fx(shot: Shot, radiance: np.ndarray) -> np.ndarray:
        large = shot.scene.target.large
        h = large.side_length_m / 2
        depth = fraction * large.side_length_m
        side = int(shot.rng.integers(4))
        out_m = 0.06
        bands = [
            [
                [-h - out_m, h - depth],
                [h + out_m, h - depth],
                [h + out_m, h + out_m],
                [-h - out_m, h + out_m],
            ],
            [
                [h - depth, -h - out_m],
                [h + out_m, -h - out_m],
                [h + out_m, h + out_m],
                [h - depth, h + out_m],
            ],
            [
                [-h - out_m, -h - out_m],
                [h + out_m, -h - out_m],
                [h + out_m, -h + depth],
                [-h - out_m, -h + depth],
            ],
            [
                [-h - out_m, -h - out_m],
                [-h + depth, -h - out_m],
                [-h + depth, h + out_m],
                [-h - out_m, h + out_m],
            ],
        ]
        poly = np.column_stack([np.array(bands[side]), np.zeros(4)])
        return _fill_polygon(shot, radiance, poly)

    return fx


def _glare(shot: Shot, radiance: np.ndarray) -> np.ndarray:
    """A specular highlight (a lamp on glossy paper) over part of the large marker's border."""
    c = _marker_px(shot, "large")
    side = float(np.mean(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)))
    i = int(shot.rng.integers(4))
    t = float(shot.rng.uniform(0.2, 0.8))
    p = c[i] + t * (c[(i + 1) % 4] - c[i])
    h, w = radiance.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    sigma = 0.12 * side
    blob = 200.0 * np.exp(-((x - p[0]) ** 2 + (y - p[1]) ** 2) / (2 * sigma * sigma))
    return radiance + blob.astype(np.float32)


CONDITIONS: list[Condition] = [
    Condition("grey input (clean)", "input"),
    Condition("BGR input", "input", colour=True),
    Condition("motion blur 3 px 0 deg", "blur", motion_px=3, motion_deg=0),
    Condition("motion blur 7 px 45 deg", "blur", motion_px=7, motion_deg=45),
    Condition("motion blur 11 px 120 deg", "blur", motion_px=11, motion_deg=120),
    Condition("motion blur 15 px 0 deg", "blur", motion_px=15, motion_deg=0),
    Condition("motion blur 15 px 70 deg", "blur", motion_px=15, motion_deg=70),
    Condition("defocus r 2.5 px", "blur", defocus_radius_px=2.5),
    Condition("JPEG q60", "compression", post=_jpeg(60)),
    Condition("JPEG q30", "compression", post=_jpeg(30)),
    Condition("sensor noise sigma 8", "sensor", noise_sigma=8.0),
    Condition("analog composite", "analog", post=_analog),
    Condition(
        "interlace (moving, 60 fields/s)",
        "analog",
        interlace=True,
        lateral_speed_cm_s=40.0,
        field_option="top_field",
    ),
    Condition("sync jitter 1 px", "analog", post=_sync_jitter(1.0)),
    Condition("sync jitter 2 px", "analog", post=_sync_jitter(2.0)),
    Condition("chroma bleed (BGR)", "analog", colour=True, chroma=True),
    Condition("vignetting", "light", light=_vignetting),
    Condition("illumination gradient", "light", light=_gradient),
    Condition("low contrast (x0.3)", "light", contrast=0.3),
    Condition("overexposure x1.6", "light", exposure_gain=(1.55, 1.65)),
    Condition("overexposure x2.2", "light", exposure_gain=(2.1, 2.3)),
    Condition("glare spot", "light", scene_fx=_glare),
    Condition("corner occlusion 5 %", "occlusion", scene_fx=_occlude_corner(0.05)),
    Condition("corner occlusion 10 %", "occlusion", scene_fx=_occlude_corner(0.10)),
    Condition("corner occlusion 20 %", "occlusion", scene_fx=_occlude_corner(0.20)),
    Condition("border occlusion 5 %", "occlusion", scene_fx=_occlude_border(0.05)),
    Condition("border occlusion 10 %", "occlusion", scene_fx=_occlude_border(0.10)),
    Condition("border occlusion 20 %", "occlusion", scene_fx=_occlude_border(0.20)),
    Condition("in-plane rotation 60 deg/s", "geometry", yaw_rate_dps=60.0),
    Condition("tilt roll 12 pitch -8 deg", "geometry", attitude_deg=(12.0, -8.0)),
]


def make_frame(cond: Condition, shot: Shot) -> np.ndarray:
    """The delivered frame (uint8 grey, or BGR) for one condition."""
    scene = shot.scene
    cam = scene.camera
    r_ct, t_ct = cam.target_in_camera(shot.drone, scene.target_pose)
    radiance = cam.render_ideal(r_ct, t_ct, shot.background)
    if cond.interlace and shot.drone_next_field is not None:
        r2, t2 = cam.target_in_camera(shot.drone_next_field, scene.target_pose)
        second = cam.render_ideal(r2, t2, shot.background)
        radiance = radiance.copy()
        radiance[1::2] = second[1::2]
    if cond.scene_fx is not None:
        radiance = cond.scene_fx(shot, radiance)
    img = cv2.GaussianBlur(radiance, (0, 0), float(shot.rng.uniform(*cond.blur_sigma_px)))
    if cond.defocus_radius_px > 0:
        img = cv2.filter2D(img, -1, _disk_kernel(cond.defocus_radius_px))
    if cond.motion_px > 0:
        a = math.radians(cond.motion_deg + float(shot.rng.uniform(-10, 10)))
        k = motion_blur_kernel(cond.motion_px * math.cos(a), cond.motion_px * math.sin(a))
        img = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)
    if cond.light is not None:
        img = img * cond.light(shot)
    if cond.contrast != 1.0:
        img = 125.0 + cond.contrast * (img - 125.0)
    gain = float(shot.rng.uniform(*cond.exposure_gain))
    h, w = img.shape
    noise = shot.rng.normal(0.0, cond.noise_sigma, (h, w)).astype(np.float32)
    if not cond.colour:
        out = np.clip(img * gain + noise + 0.5, 0, 255).astype(np.uint8)
        return cond.post(shot, out) if cond.post is not None else out
    # Colour: the sheet is neutral, the ceiling keeps the colour photo's chroma.
    assert shot.colour_background is not None
    bg = shot.colour_background
    bg_luma = cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY)[..., None]
    chroma = bg - bg_luma  # per-channel offset from neutral
    sheet = np.abs(radiance - shot.background) > 0.5  # where the target was drawn
    chroma = np.where(sheet[..., None], 0.0, chroma)
    bgr = (img * gain)[..., None] + 0.8 * chroma + noise[..., None]
    if cond.chroma:
        ycc = cv2.cvtColor(np.clip(bgr, 0, 255).astype(np.float32), cv2.COLOR_BGR2YCrCb)
        for c in (1, 2):
            ycc[..., c] = np.roll(cv2.GaussianBlur(ycc[..., c], (0, 0), 4.0, sigmaY=0.8), 3, 1)
        bgr = cv2.cvtColor(ycc, cv2.COLOR_YCrCb2BGR)
        bgr[..., 2] = np.roll(bgr[..., 2], 1, axis=1)  # red and blue misregistered by a pixel
        bgr[..., 0] = np.roll(bgr[..., 0], -1, axis=1)
        bgr = bgr + shot.rng.normal(0, 3.0, bgr.shape).astype(np.float32)
    return np.clip(bgr + 0.5, 0, 255).astype(np.uint8)


# ---- detectors -------------------------------------------------------------------------------


def _undistort(cal: CameraCalibration, c: np.ndarray) -> np.ndarray:
    return cal.undistort_points(np.asarray(c, np.float64).reshape(4, 2)).reshape(4, 1, 2)


class OpenCvVariant:
    """OpenCV's ArucoDetector, both full dictionaries, one refinement, IPPE pose."""

    def __init__(self, scene: Scene, refinement: int, label: str) -> None:
        self.label = label
        self.scene = scene
        self.markers = list(scene.target.markers)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = refinement
        dicts = [aruco_dictionary(m.dictionary) for m in self.markers]
        self.detector = cv2.aruco.ArucoDetector(dicts[0], params)
        self.detector.setDictionaries(dicts)

    def detect(self, gray: np.ndarray) -> dict[str, np.ndarray]:
        corners, ids, _, dict_idx = self.detector.detectMarkersMultiDict(gray)
        found: dict[str, np.ndarray] = {}
        if ids is None:
            return found
        for c, i, di in zip(corners, np.asarray(ids).ravel(), np.asarray(dict_idx).ravel()):
            m = self.markers[int(di)]
            if int(i) == m.id and m.name not in found:
                found[m.name] = np.asarray(c, np.float64).reshape(4, 2)
        return found

    def pose_errors(
        self, found: dict[str, np.ndarray], roll_deg: float, pitch_deg: float
    ) -> dict[str, PoseError]:
        out = {}
        for name, c in found.items():
            m: TargetMarker = next(mm for mm in self.markers if mm.name == name)
            xy = _undistort(self.scene.calibration, c)
            if not np.isfinite(xy).all():
                continue
            ok, rv, tv = cv2.solvePnP(
                m.local_object_points_m(), xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
            )
            if not ok:
                continue
            rot = cv2.Rodrigues(rv)[0]
            p_t = target_origin_in_camera(rot, tv.reshape(3), m.offset_m)
            out[name] = error_from_camera_pose(
                rot, p_t, self.scene.mount, self.scene.gear, roll_deg, pitch_deg
            )
        return out


class NaiveBaseline:
    """One detectMarkers call per full dictionary on the whole frame, defaults, then IPPE."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.markers = list(scene.target.markers)
        self.detectors = [
            cv2.aruco.ArucoDetector(aruco_dictionary(m.dictionary)) for m in self.markers
        ]

    def run(self, gray: np.ndarray) -> int:
        n = 0
        for m, det in zip(self.markers, self.detectors):
            corners, ids, _ = det.detectMarkers(gray)
            if ids is None:
                continue
            for c, i in zip(corners, ids.ravel()):
                if int(i) == m.id:
                    xy = _undistort(self.scene.calibration, c)
                    if np.isfinite(xy).all():
                        cv2.solvePnP(
                            m.local_object_points_m(),
                            xy,
                            np.eye(3),
                            None,
                            flags=cv2.SOLVEPNP_IPPE_SQUARE,
                        )
                        n += 1
        return n


def _correct(corners_px: np.ndarray, truth_px: np.ndarray) -> bool:
    side = float(np.mean(np.linalg.norm(np.roll(truth_px, -1, axis=0) - truth_px, axis=1)))
    err = float(np.abs(np.asarray(corners_px, float).reshape(4, 2) - truth_px).max())
    return err <= max(1.5, 0.1 * side)


# ---- one cell --------------------------------------------------------------------------------

METHODS = ("ours_track", "ours_reset", "cv_subpix", "cv_contour")


@dataclass
class Tally:
    frames: int = 0
    detected: int = 0
    misplaced: int = 0
    errors_cm: list[float] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        e = np.array(self.errors_cm)
        return {
            "frames": self.frames,
            "detected": self.detected,
            "rate": round(self.detected / self.frames, 4) if self.frames else None,
            "poses": len(e),
            "median_cm": round(float(np.median(e)), 3) if len(e) else None,
            "p90_cm": round(float(np.percentile(e, 90)), 3) if len(e) else None,
            "far": int((e > FAR_OFF_CM).sum()),
            "misplaced": self.misplaced,
        }


def _to_gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img


def run_cell(
    scene: Scene,
    backgrounds: Backgrounds,
    cond: Condition,
    distance_cm: float,
    frames: int,
    seed: int,
    perceptions: Callable[[str], tuple[Perception, Perception]],
    variants: list[OpenCvVariant],
    naive: NaiveBaseline,
) -> dict[str, Any]:
    perception_track, perception_reset = perceptions(cond.field_option)
    rng = np.random.default_rng(seed)
    names = [m.name for m in scene.target.markers]
    tallies = {m: {n: Tally() for n in names} for m in METHODS}
    ms: dict[str, list[float]] = {m: [] for m in (*METHODS, "naive")}
    # A smooth hover: the target somewhere in the image, drifting; heading turning.
    reach = 0.22 * distance_cm
    base = rng.uniform(-reach, reach, 2)
    vel = rng.normal(0, 1, 2)
    vel *= cond.lateral_speed_cm_s / (np.linalg.norm(vel) + 1e-9)
    psi0 = float(rng.uniform(-180, 180))
    phase = rng.uniform(0, 2 * math.pi, 4)
    perception_track.reset()
    h, w = scene.calibration.height_px, scene.calibration.width_px
    name_bg, bg = backgrounds.sample(rng, h, w)
    colour_bg = backgrounds.sample(rng, h, w, colour=True)[1] if cond.colour else None
    if colour_bg is not None:
        bg = cv2.cvtColor(colour_bg, cv2.COLOR_BGR2GRAY)
    for k in range(frames):
        t = k / FPS

        def at(ts: float) -> Pose:
            amp = 0.6 + 0.02 * distance_cm
            lat = (
                base
                + vel * (ts - frames / FPS / 2)
                + amp * np.sin(2 * math.pi * 0.4 * ts + phase[:2])
            )
            # Keep the drift bounded: bounce back inside the reach.
            lat = np.clip(lat, -reach, reach)
            roll = cond.attitude_deg[0] + 0.6 * math.sin(2 * math.pi * 0.9 * ts + phase[2])
            pitch = cond.attitude_deg[1] + 0.6 * math.sin(2 * math.pi * 0.7 * ts + phase[3])
            return scene.drone(
                distance_cm,
                (float(lat[0]), float(lat[1])),
                psi0 + cond.yaw_rate_dps * ts,
                roll,
                pitch,
            )

        drone = at(t)
        shot = Shot(scene, drone, rng, bg, colour_bg, at(t + 0.5 / FPS) if cond.interlace else None)
        img = make_frame(cond, shot)
        roll, pitch, _ = matrix_to_rpy(drone.rotation)
        truth = true_error(drone, scene.target_pose, scene.gear).as_array()[:3]
        views = scene.camera.marker_views(drone, scene.target_pose, margin_px=2.0)
        truth_px = {n: v.corners_px for n, v in views.items()}
        in_view = {n for n, v in views.items() if v.fully_inside}
        frame = records.Frame(img, t, k)

        results: dict[str, tuple[dict[str, np.ndarray], dict[str, PoseError]]] = {}
        for method, perception in (
            ("ours_track", perception_track),
            ("ours_reset", perception_reset),
        ):
            if method == "ours_reset":
                perception.reset()
            t0 = time.perf_counter()
            out = perception.process(frame, roll, pitch)
            ms[method].append((time.perf_counter() - t0) * 1e3)
            dets = {d.marker: d.corners_px for d in perception.last_detections}
            results[method] = (dets, {m.marker: m.error for m in out.measurements})
        gray = _to_gray(img)
        for variant in variants:
            t0 = time.perf_counter()
            found = variant.detect(gray)
            poses = variant.pose_errors(found, roll, pitch)
            ms[variant.label].append((time.perf_counter() - t0) * 1e3)
            results[variant.label] = (found, poses)
        t0 = time.perf_counter()
        naive.run(gray)
        ms["naive"].append((time.perf_counter() - t0) * 1e3)

        for method, (dets, poses) in results.items():
            for n in names:
                if n not in in_view:
                    continue
                tal = tallies[method][n]
                tal.frames += 1
                c = dets.get(n)
                ok = c is not None and _correct(c, truth_px[n])
                if c is not None and not ok:
                    tal.misplaced += 1
                tal.detected += int(ok)
                if n in poses:
                    tal.errors_cm.append(float(np.linalg.norm(poses[n].as_array()[:3] - truth)))
    st = perception_track.stats
    cell: dict[str, Any] = {
        "condition": cond.name,
        "group": cond.group,
        "distance_cm": distance_cm,
        "background": name_bg,
        "tracking_search": {
            "budget_ms": st.search_budget_ms,
            "search_rate": round(st.search_rate, 3),
            "expected_missing_frames": st.expected_missing,
            "deferred_frames": st.searches_deferred,
            "passes": {str(k): v for k, v in st.search_passes.items()},
            "ms_per_pass": round(st.search_ms_per_pass, 3),
        },
        "ms": {m: round(float(np.median(v)), 3) for m, v in ms.items()},
        "markers": {},
    }
    for n in names:
        row = {m: tallies[m][n].summary() for m in METHODS}
        row["cv_best"] = _best(row["cv_subpix"], row["cv_contour"])
        row["verdict"] = {m: _verdict(row[m], row["cv_best"]) for m in ("ours_track", "ours_reset")}
        cell["markers"][n] = row
    return cell


def _best(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """OpenCV's best variant, figure by figure."""
    meds = [x["median_cm"] for x in (a, b) if x["median_cm"] is not None]
    return {
        "frames": a["frames"],
        "rate": max(a["rate"] or 0.0, b["rate"] or 0.0) if a["frames"] else None,
        "median_cm": min(meds) if meds else None,
        "far": min(a["far"], b["far"]),
        "poses": max(a["poses"], b["poses"]),
    }


def _verdict(ours: dict[str, Any], cv: dict[str, Any]) -> dict[str, Any]:
    """Each goal of the issue for one cell: met, or by how much it misses."""
    if not ours["frames"]:
        return {"met": True, "misses": []}
    misses = []
    if (ours["rate"] or 0.0) + 1e-9 < (cv["rate"] or 0.0):
        misses.append(f"rate {ours['rate']:.2f} < {cv['rate']:.2f}")
    if cv["median_cm"] is not None:
        if ours["median_cm"] is None:
            misses.append(f"no pose (OpenCV median {cv['median_cm']:.2f} cm)")
        elif ours["median_cm"] > cv["median_cm"] + 1e-9:
            misses.append(f"median {ours['median_cm']:.2f} > {cv['median_cm']:.2f} cm")
    if ours["far"] > cv["far"]:
        misses.append(f">5cm {ours['far']} > {cv['far']}")
    if ours["far"] > BUDGET_FRACTION * ours["frames"]:
        misses.append(f">5cm {ours['far']} > 2 % of {ours['frames']}")
    return {"met": not misses, "misses": misses}


# ---- report ----------------------------------------------------------------------------------


def _f(v: Any, fmt: str = "{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def print_table(cells: list[dict[str, Any]]) -> None:
    for marker in ("large", "small"):
        print(f"\n## {marker} marker: detection rate / median error cm / poses > 5 cm")
        print(
            f"{'condition':34s} {'cm':>4s} | {'ours track':>18s} | {'ours reset':>18s} | "
            f"{'OpenCV best':>18s} | met"
        )
        for c in cells:
            r = c["markers"][marker]
            if not r["cv_best"]["frames"]:
                continue

            def col(x: dict[str, Any]) -> str:
                return f"{_f(x['rate'])} {_f(x['median_cm']):>6s} {x['far']:>3d}"

            met = "".join(
                "y" if r["verdict"][m]["met"] else "N" for m in ("ours_track", "ours_reset")
            )
            print(
                f"{c['condition'][:34]:34s} {c['distance_cm']:4d} | {col(r['ours_track']):>18s} | "
                f"{col(r['ours_reset']):>18s} | {col(r['cv_best']):>18s} | {met}"
            )


def summarise(cells: list[dict[str, Any]]) -> dict[str, Any]:
    misses = []
    for c in cells:
        for marker, r in c["markers"].items():
            for mode in ("ours_track", "ours_reset"):
                v = r["verdict"][mode]
                if not v["met"]:
                    misses.append(
                        f"{c['condition']} @ {c['distance_cm']} cm, {marker}, {mode}: "
                        + "; ".join(v["misses"])
                    )
    ms = {m: float(np.median([c["ms"][m] for c in cells])) for m in (*METHODS, "naive")}
    tot = {m: {"far": 0, "frames": 0} for m in METHODS}
    for c in cells:
        for r in c["markers"].values():
            for m in METHODS:
                tot[m]["far"] += r[m]["far"]
                tot[m]["frames"] += r[m]["frames"]
    rates = [c["tracking_search"]["search_rate"] for c in cells]
    return {
        "cells": len(cells),
        "tracking_search_rate_median": float(np.median(rates)) if rates else None,
        "tracking_search_rate_max": float(np.max(rates)) if rates else None,
        "search_budget_ms": cells[0]["tracking_search"]["budget_ms"] if cells else None,
        "measured_ms_per_search_pass_median": float(
            np.median([c["tracking_search"]["ms_per_pass"] for c in cells])
        )
        if cells
        else None,
        "cells_marker_mode_missing_a_goal": len(misses),
        "misses": misses,
        "median_ms_per_frame": {k: round(v, 3) for k, v in ms.items()},
        "speedup_vs_naive": {
            "reset (re-acquisition)": round(ms["naive"] / ms["ours_reset"], 2),
            "tracking": round(ms["naive"] / ms["ours_track"], 2),
        },
        "poses_over_5cm_total": tot,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="Also write every cell to this JSON file.")
    parser.add_argument("--frames", type=int, default=60, help="Frames per cell.")
    parser.add_argument("--conditions", help="Comma-separated substrings of condition names.")
    parser.add_argument("--distances", default=",".join(map(str, DISTANCES_CM)))
    parser.add_argument("--quick", action="store_true", help="12 frames per cell.")
    parser.add_argument("--seed", type=int, default=13)
    args = parser.parse_args(argv)
    frames = 12 if args.quick else args.frames
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    cv2.setNumThreads(1)
    scene = make_scene()
    backgrounds = Backgrounds.load()
    conds = CONDITIONS
    if args.conditions:
        keys = [k.strip().lower() for k in args.conditions.split(",")]
        conds = [c for c in CONDITIONS if any(k in c.name.lower() for k in keys)]
    distances = [int(d) for d in args.distances.split(",")]

    cache: dict[str, tuple[Perception, Perception]] = {}

    def perceptions(field_option: str) -> tuple[Perception, Perception]:
        """(tracking, reset) instances for one ``camera.interlace`` option, made once."""
        if field_option not in cache:
            made = []
            for _ in range(2):
                p = Perception(
                    calibration=scene.calibration,
                    target=scene.target,
                    mount=scene.mount,
                    gear_b_m=scene.gear,
                    interlace=field_option,
                )
                p.warm_up()
                made.append(p)
            cache[field_option] = (made[0], made[1])
        return cache[field_option]

    variants = [
        OpenCvVariant(scene, cv2.aruco.CORNER_REFINE_SUBPIX, "cv_subpix"),
        OpenCvVariant(scene, cv2.aruco.CORNER_REFINE_CONTOUR, "cv_contour"),
    ]
    naive = NaiveBaseline(scene)
    cells = []
    t_start = time.perf_counter()
    for ci, cond in enumerate(conds):
        for di, d in enumerate(distances):
            cell = run_cell(
                scene,
                backgrounds,
                cond,
                d,
                frames,
                args.seed * 1000 + ci * 10 + di,
                perceptions,
                variants,
                naive,
            )
            cells.append(cell)
            print(
                f"{cond.name:34s} {d:4d} cm  "
                + "  ".join(
                    f"{n}: "
                    + "".join(
                        "y" if cell["markers"][n]["verdict"][m]["met"] else "N"
                        for m in ("ours_track", "ours_reset")
                    )
                    for n in cell["markers"]
                ),
                file=sys.stderr,
                flush=True,
            )
    print_table(cells)
    summary = summarise(cells)
    print("\n## summary")
    print(json.dumps({k: v for k, v in summary.items() if k != "misses"}, indent=1))
    print(f"cells (condition x distance x marker x mode) missing a goal: {len(summary['misses'])}")
    for m in summary["misses"]:
        print("  " + m)
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(
        f"\nload average {load}, {time.perf_counter() - t_start:.0f} s, {platform.processor() or platform.machine()}"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "frames_per_cell": frames,
                    "load_average": load,
                    "summary": summary,
                    "cells": cells,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
