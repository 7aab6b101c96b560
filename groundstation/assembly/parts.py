"""Each flight part built from its own sections of a profile: the parts never see the profile."""

from __future__ import annotations

from typing import Any

from groundstation.clock import Clock
from groundstation.estimation.estimator import Estimator
from groundstation.logbook.profile_copy import ProfileCopy
from groundstation.logbook.writer import RunWriter
from groundstation.planner import Planner
from groundstation.profile import Profile
from groundstation.radio.radio import Radio
from groundstation.vision.calibration import CameraCalibration, load_calibration
from groundstation.vision.image import to_gray
from groundstation.vision.perception import Perception
from groundstation.vision.target import NestedTarget


def build_perception(profile: Profile, calibration: CameraCalibration | None = None) -> Perception:
    """Vision for the profile's target, camera mount and gear; ``calibration`` overrides the
    profile's file (raises CalibrationError for a file that cannot be used)."""
    return Perception(
        calibration=calibration or load_calibration(profile.calibration_path),
        target=NestedTarget.from_settings(profile.target),
        mount=profile.camera.mount.camera_mount(),
        gear_b_m=profile.gear.position_m,
        detection=profile.detection,
        interlace=profile.camera.interlace,
    )


def build_estimator(profile: Profile) -> Estimator:
    """The per-marker filters and the staged merge, named after the profile's markers."""
    names = tuple(m.name for m in profile.target.markers)
    large, small = names if len(names) == 2 else (names[0], "")
    return Estimator(profile.estimation, marker_names=(large, small))


def build_planner(profile: Profile) -> Planner:
    return Planner(profile.planner)


def build_radio(profile: Profile, uri: str, clock: Clock) -> Radio:
    return Radio(uri, profile.radio, clock=clock)


def profile_copy(profile: Profile) -> ProfileCopy:
    """What the logbook keeps of ``profile`` (it never loads profiles itself)."""
    return ProfileCopy(
        name=profile.name,
        data=profile.model_dump(mode="json", exclude_none=True),
        calibration_path=profile.calibration_path,
        logbook=profile.logbook,
        frame_rate_hz=profile.camera.frame_rate_hz,
    )


def build_writer(profile: Profile, meta: dict[str, Any]) -> RunWriter:
    """The flight log of one run, not yet opened (the pipeline opens it at the start)."""
    return RunWriter(
        profile.logbook.directory,
        profile_copy(profile),
        meta={**meta, "frame_color": profile.logbook.frame_color},
        record_frames=profile.logbook.record_frames,
        # Vision's own conversion: what replay feeds it is what it took live, bit for bit.
        store_frame=to_gray if profile.logbook.frame_color == "grey" else None,
    )
