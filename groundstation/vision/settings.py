"""Profile sections owned by vision: the nested target, the camera and detection tuning."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from groundstation.frames import CameraMount
from groundstation.strict import StrictModel

ARUCO_DICTIONARIES = (
    "DICT_4X4_50",
    "DICT_4X4_100",
    "DICT_4X4_250",
    "DICT_4X4_1000",
    "DICT_5X5_50",
    "DICT_5X5_100",
    "DICT_5X5_250",
    "DICT_5X5_1000",
    "DICT_6X6_50",
    "DICT_6X6_100",
    "DICT_6X6_250",
    "DICT_6X6_1000",
    "DICT_7X7_50",
    "DICT_7X7_100",
    "DICT_7X7_250",
    "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL",
    "DICT_ARUCO_MIP_36h12",
    "DICT_APRILTAG_16h5",
    "DICT_APRILTAG_25h9",
    "DICT_APRILTAG_36h10",
    "DICT_APRILTAG_36h11",
)

#: Number of markers in each dictionary (ids are 0 .. n-1); tests check it against OpenCV.
ARUCO_DICTIONARY_SIZES = {
    **{f"DICT_{b}X{b}_{n}": n for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": 1024,
    "DICT_ARUCO_MIP_36h12": 250,
    "DICT_APRILTAG_16h5": 30,
    "DICT_APRILTAG_25h9": 35,
    "DICT_APRILTAG_36h10": 2320,
    "DICT_APRILTAG_36h11": 587,
}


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

    @model_validator(mode="after")
    def _id_in_dictionary(self) -> MarkerSettings:
        size = ARUCO_DICTIONARY_SIZES[self.dictionary]
        if self.id >= size:
            raise ValueError(
                f"marker {self.name!r}: id {self.id} is not in {self.dictionary} (ids 0..{size - 1})"
            )
        return self


def _default_markers() -> list[MarkerSettings]:
    return [
        MarkerSettings(name="large", dictionary="DICT_4X4_1000", id=997, side_length_m=0.150),
        MarkerSettings(name="small", dictionary="DICT_ARUCO_ORIGINAL", id=5, side_length_m=0.025),
    ]


class TargetSettings(StrictModel):
    """The perching target: the first marker is the large one (stage 1), the second the small."""

    markers: list[MarkerSettings] = Field(
        default_factory=_default_markers, min_length=1, max_length=2
    )
    quiet_zone_m: float = Field(
        0.025,
        ge=0,
        lt=1,
        description="White margin around the large marker on the printed sheet (one large-marker "
        "cell by default); the synthetic camera renders the paper this far out.",
    )

    @model_validator(mode="after")
    def _distinct_markers(self) -> TargetSettings:
        names = [m.name for m in self.markers]
        if len(set(names)) != len(names):
            raise ValueError(f"marker names must differ, got {names}")
        codes = [(m.dictionary, m.id) for m in self.markers]
        for i, code in enumerate(codes):
            if code in codes[:i]:
                raise ValueError(
                    f"markers {names[codes.index(code)]!r} and {names[i]!r} are both "
                    f"{code[0]} id {code[1]}: they must differ"
                )
        return self


class MountSettings(StrictModel):
    """Camera mounting on the drone, relative to the default up-looking mount (docs/frames.md)."""

    position_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.02), description="Lens centre in the body frame B."
    )
    tilt_rpy_deg: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Extra rotation of the camera about body x, y, z."
    )

    def camera_mount(self) -> CameraMount:
        """The mount as ``frames.CameraMount`` (R_BC and the lens position in B)."""
        return CameraMount.from_tilt(self.tilt_rpy_deg, self.position_m)


class CameraSettings(StrictModel):
    source: str = Field(
        "sim", description="'sim', a V4L2 device (/dev/video0 or 0), a video file or image folder."
    )
    calibration: Path = Field(
        Path("calibration/fpv_wide_640x480.yaml"),
        description="OpenCV FileStorage YAML; relative paths are relative to the profile file.",
    )
    frame_rate_hz: float = Field(
        30.0, gt=0, le=240, description="Frames per second the camera delivers."
    )
    mount: MountSettings = Field(default_factory=MountSettings)
    interlace: Literal["progressive", "top_field", "bottom_field"] = Field(
        "progressive",
        description="Interlaced analog video (an FPV camera into a USB grabber): detect in one "
        "field ('top_field': even lines, 'bottom_field': odd lines), the other field's lines "
        "interpolated, so that a moving drone's two fields do not comb its marker edges.",
    )


class DetectionSettings(StrictModel):
    """Marker detection and the pose sanity gate (docs/perception.md explains each lever)."""

    max_reprojection_error_px: float = Field(
        2.0, gt=0, description="Reject a marker pose whose RMS corner reprojection error is larger."
    )
    track_roi: bool = Field(
        True, description="Detect in a window around each marker's last (or predicted) position."
    )
    roi_margin: float = Field(
        0.6,
        ge=0,
        le=5,
        description="The window grows on each side by this fraction of the marker size.",
    )
    roi_marker_side_px: int = Field(
        40,
        ge=16,
        le=400,
        description="A tracked marker is downscaled (integer factor) to about this side before detection.",
    )
    corner_refinement: Literal["edges", "subpix", "contour", "none"] = Field(
        "edges",
        description="'edges': straight-line fits to the border edges in undistorted space "
        "(unbiased; also lets a marker be tracked without re-detecting it); 'subpix': "
        "cornerSubPix at full resolution (pulled ~0.1-0.4 px inward by blur); 'contour': "
        "OpenCV's contour line fit; 'none'.",
    )
    search_window_min_px: int = Field(
        3,
        ge=3,
        description="Smallest adaptive-threshold window (odd) of the full-frame search (OpenCV's "
        "3: a 19 px marker on a bright ceiling separates only at 3 px).",
    )
    search_window_max_px: int = Field(
        25, ge=3, description="Largest adaptive-threshold window (odd) of the full-frame search."
    )
    search_window_step_px: int = Field(
        10, ge=2, description="Step between the full-frame search's threshold windows (even)."
    )
    search_pyramid: bool = Field(
        True,
        description="Search the whole frame at half resolution first (a quarter of the cost; "
        "finds every marker of >= 18 px), then at full resolution only if still needed.",
    )
    search_when_missing: bool = Field(
        True,
        description="While tracking, search the whole frame whenever a marker expected in view "
        "(seen lately, or placed inside the image by the other marker) is missing, within "
        "search_budget_ms; off: search only when nothing at all is found.",
    )
    search_budget_ms: float = Field(
        6.0,
        ge=0,
        le=1000,
        description="Modelled whole-frame search time allowed per frame while tracking (up to "
        "3 frames' worth is banked for a burst); a search that does not fit waits for a later "
        "frame. Acquisition (nothing found) always searches.",
    )
    search_cost_ms_per_mpx: float = Field(
        30.0,
        gt=0,
        le=10000,
        description="The budget's cost model: ms per megapixel of one whole-frame pass on one "
        "core (a model, not the clock, so that a replay makes the same choices as the flight). "
        "PerceptionStats reports the measured figure to tune it.",
    )
    min_marker_side_px: float = Field(
        8.0, ge=4, description="Smallest marker side the full-frame search looks for."
    )
    min_marker_distance_rate: float = Field(
        0.05,
        ge=0,
        le=0.5,
        description="Quads whose corners are closer than this fraction of the perimeter count as "
        "one candidate. OpenCV's 0.125 merges a marker with the outline of a one-cell quiet zone "
        "on a darker ceiling and then often keeps the wrong one.",
    )
    polygon_accuracy_rate: float = Field(
        0.05,
        gt=0,
        le=0.2,
        description="Quad-fit tolerance as a fraction of the perimeter; above OpenCV's 0.03 so that "
        "edges bent by a wide lens near the image border still pass.",
    )
    min_pose_cell_px: float = Field(
        1.5,
        ge=0,
        le=50,
        description="Ignore a marker whose code cells are smaller than this in the image (px). "
        "A marker that passes carries the covariance its size, blur and fit imply, and the "
        "filter and the merge weigh it by that, so a small-celled pose counts little next to a "
        "large marker's. With 1.5 px the small 25 mm marker has a pose to ~65 cm on the default "
        "lens (a marker found by reading its code gets an edge fit from 1.8 px cells); from "
        "2.5 px cells (~48 cm) up it alone meets the per-frame accuracy goal (0.3 cm or 0.5 % of "
        "range), at 2 px (~60 cm) its range is off by ~0.6 cm, within its 3 sigma.",
    )
    nested_read_min_cell_px: float = Field(
        1.2,
        ge=0.5,
        le=50,
        description="A nested marker too small to track or detect (px per code cell) is still "
        "identified down to this cell size by reading its code cells, deblurred, where the "
        "other marker puts it (detection only: such a read gives no pose of its own).",
    )
    max_tilt_from_up_deg: float = Field(
        40.0,
        gt=0,
        le=90,
        description="Reject a pose whose recovered target normal is further than this from the "
        "attitude's up (the target hangs level on a ceiling).",
    )

    @model_validator(mode="after")
    def _odd_windows(self) -> DetectionSettings:
        for key in ("search_window_min_px", "search_window_max_px"):
            value = getattr(self, key)
            if value % 2 == 0:
                raise ValueError(f"{key} = {value}: threshold windows must be odd")
        if self.search_window_step_px % 2:
            raise ValueError(f"search_window_step_px = {self.search_window_step_px}: must be even")
        if self.search_window_max_px < self.search_window_min_px:
            raise ValueError("search_window_max_px must be >= search_window_min_px")
        return self
