"""Shared helpers for the perception tests: a drone placed at a known error, rendered frames."""

from __future__ import annotations

import math
from functools import cache

import numpy as np

from groundstation import records
from groundstation.frames import Pose, ceiling_target_pose, rot_z, rpy_to_matrix, true_error
from groundstation.profile import PROFILES_DIR, load_profile
from groundstation.vision.calibration import load_calibration
from groundstation.vision.render import SyntheticCamera
from groundstation.vision.target import NestedTarget

CAL_DIR = PROFILES_DIR / "calibration"
FISHEYE = CAL_DIR / "fpv_wide_640x480.yaml"
STANDARD = CAL_DIR / "fpv_wide_640x480_rational.yaml"
CEILING_Z_M = 2.0
TARGET_YAW_DEG = 20.0


@cache
def profile():
    return load_profile()


@cache
def camera(calibration_path=FISHEYE, supersample: int = 1) -> SyntheticCamera:
    p = profile()
    return SyntheticCamera(
        load_calibration(calibration_path),
        NestedTarget.from_settings(p.target),
        p.camera.mount.camera_mount(),
        supersample=supersample,
    )


def target_pose() -> Pose:
    return ceiling_target_pose(0.1, -0.2, CEILING_Z_M, TARGET_YAW_DEG)


def drone_at(
    ex_cm: float,
    ey_cm: float,
    ez_cm: float,
    psi_deg: float,
    roll_deg: float = 0.0,
    pitch_deg: float = 0.0,
) -> Pose:
    """The drone pose whose true error (gear -> target, level frame) is the one given."""
    target = target_pose()
    yaw = TARGET_YAW_DEG - psi_deg  # e_psi is the target's heading relative to the drone's
    rotation = rpy_to_matrix(roll_deg, pitch_deg, yaw)
    gear = np.asarray(profile().gear.position_m, float)
    gear_w = target.position_m - rot_z(math.radians(yaw)) @ (
        np.array([ex_cm, ey_cm, ez_cm]) / 100.0
    )
    return Pose(gear_w - rotation @ gear, rotation)


def truth(drone: Pose):
    return true_error(drone, target_pose(), np.asarray(profile().gear.position_m, float))


def frame(
    drone: Pose,
    index: int = 0,
    *,
    calibration_path=FISHEYE,
    supersample: int = 1,
    seed: int = 0,
    noise_sigma: float = 2.0,
    blur_sigma_px: float = 0.6,
) -> records.Frame:
    image = camera(calibration_path, supersample).render(
        drone,
        target_pose(),
        rng=np.random.default_rng(seed),
        noise_sigma=noise_sigma,
        blur_sigma_px=blur_sigma_px,
    )
    return records.Frame(
        image=image, capture_time_s=index / 30.0, index=index, source="test", truth=truth(drone)
    )


def heading_diff_deg(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


def make_perception(calibration_path=None, interlace: str = "progressive", **detection):
    """Perception built from its parts (target, calibration, mount, gear, detection), as the
    composition layer builds it; ``detection`` overrides detection settings by name."""
    from groundstation.vision.perception import Perception

    p = profile()
    return Perception(
        calibration=load_calibration(calibration_path or p.calibration_path),
        target=NestedTarget.from_settings(p.target),
        mount=p.camera.mount.camera_mount(),
        gear_b_m=np.asarray(p.gear.position_m, float),
        detection=p.detection.model_copy(update=detection),
        interlace=interlace,
    )
