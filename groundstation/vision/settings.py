"""Profile sections owned by vision: the nested target, the camera and detection tuning."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator

from groundstation.strict import StrictModel

ARUCO_DICTIONARIES = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
    "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
    "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL", "DICT_ARUCO_MIP_36h12",
    "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11",
)


class MarkerSettings(StrictModel):
    """One marker of the nested target. Offsets are in the target frame T (docs/frames.md)."""

    name: str = Field(description="Short name used in logs and the merge ('large', 'small').")
    dictionary: str = Field(description="OpenCV ArUco dictionary name, e.g. DICT_4X4_1000.")
    id: int = Field(ge=0, description="Marker id within the dictionary.")
    side_length_m: float = Field(gt=0, lt=2, description="Printed black-border side length.")
    offset_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Marker origin in the target frame T."
    )

    @field_validator("dictionary")
    @classmethod
    def _known_dictionary(cls, value: str) -> str:
        if value not in ARUCO_DICTIONARIES:
            import difflib

            close = difflib.get_close_matches(value, ARUCO_DICTIONARIES, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"unknown ArUco dictionary {value!r}{hint}")
        return value


def _default_markers() -> list[MarkerSettings]:
    return [
        MarkerSettings(name="large", dictionary="DICT_4X4_1000", id=997, side_length_m=0.150),
        MarkerSettings(name="small", dictionary="DICT_ARUCO_ORIGINAL", id=5, side_length_m=0.025),
    ]


class TargetSettings(StrictModel):
    """The perching target: the first marker is the large one (stage 1), the second the small."""

    markers: list[MarkerSettings] = Field(default_factory=_default_markers, min_length=1, max_length=2)


class MountSettings(StrictModel):
    """Camera mounting on the drone, relative to the default up-looking mount (docs/frames.md)."""

    position_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.02), description="Lens centre in the body frame B."
    )
    tilt_rpy_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Extra rotation of the camera about body x, y, z."
    )


class CameraSettings(StrictModel):
    source: str = Field(
        "sim", description="'sim', a V4L2 device (/dev/video0 or 0), a video file or image folder."
    )
    calibration: Path = Field(
        Path("calibration/fpv_wide_640x480.yaml"),
        description="OpenCV FileStorage YAML; relative paths are relative to the profile file.",
    )
    frame_rate_hz: float = Field(30.0, gt=0, le=240)
    mount: MountSettings = Field(default_factory=MountSettings)


class DetectionSettings(StrictModel):
    max_reprojection_error_px: float = Field(2.0, gt=0)
    track_roi: bool = Field(True, description="Detect in a window around the last detection.")
    roi_margin: float = Field(0.6, ge=0, description="ROI grows by this fraction of the marker size.")
    corner_refinement: Literal["subpix", "contour", "none"] = "subpix"
