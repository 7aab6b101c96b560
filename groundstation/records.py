"""The small dataclasses that flow down the pipeline and over the telemetry bus.

Data flows camera -> vision -> estimation -> planner -> radio; each stage's output record is
defined here so that every stage, the logbook and the dashboard speak the same types. Every
record produced from a camera frame carries that frame's ``capture_time_s`` (the pipeline's
monotonic clock), so the age of anything the planner acts on is known.

``coalesce = True`` marks high-rate records: a slow subscriber of the bus only ever sees the
newest one of each type (like Textual's ``Message.can_replace``); ``False`` marks records that
must all be delivered (events, phase changes).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from groundstation.frames import PoseError
from groundstation.vocabulary import EventLevel, Phase, TruthSource


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera image with the time it was captured (pipeline clock, seconds)."""

    coalesce: ClassVar[bool] = True
    image: np.ndarray
    capture_time_s: float
    index: int
    source: str = ""
    # Simulator only: the true error at capture time (None for real cameras).
    truth: PoseError | None = None


@dataclass(frozen=True, slots=True)
class MeasurementQuality:
    """What the corner fit saw of one marker: the inputs of its measured uncertainty."""

    corner_sigma_px: float  # 1-sigma corner error the covariance was propagated from
    side_px: float  # mean side length in the image
    residual_px: float  # worst side's RMS distance of edge points to their robust line
    inliers: float  # fewest edge points with weight on one side, fraction of its profiles
    clipped: float  # fraction of edge profiles with clipped samples
    blur_px: float  # blur sigma measured across the edges (NaN if not measured)
    refined: str  # "edges", "subpix", "contour", "none" ("partial": from the visible sides)


@dataclass(frozen=True, slots=True)
class MarkerMeasurement:
    """One detected marker, its OpenCV pose and the drone-to-target error it implies."""

    coalesce: ClassVar[bool] = True
    marker: str  # profile name of the marker, e.g. "large" / "small"
    dictionary: str
    id: int
    corners_px: np.ndarray  # (4, 2), OpenCV corner order
    rvec: np.ndarray  # (3,), R_CM as Rodrigues
    tvec_m: np.ndarray  # (3,), marker origin in C
    reprojection_error_px: float
    error: PoseError  # unfiltered drone-to-target error from this marker alone
    vision_tilt_deg: float  # diagnostic: tilt that PnP recovered vs gravity-up
    capture_time_s: float
    #: Measured 4x4 covariance of ``error`` in (x_cm, y_cm, z_cm, psi_deg) order, propagated
    #: from the corner uncertainty through the pose (None: not measured, e.g. an old log).
    covariance: np.ndarray | None = None
    quality: MeasurementQuality | None = None


@dataclass(frozen=True, slots=True)
class CornerTrack:
    """One marker vision follows from frame to frame: where its corners were last seen."""

    marker: str
    corners_px: np.ndarray  # (4, 2), OpenCV corner order
    velocity_px: np.ndarray | None = None  # (4, 2) corner motion per frame, if seen twice running
    missed: int = 0  # frames since it was last seen


@dataclass(frozen=True, slots=True)
class PredictedQuad:
    """Where a marker not seen in a frame must be, from the other marker's pose in it."""

    marker: str
    corners_px: np.ndarray  # (4, 2)


@dataclass(frozen=True, slots=True)
class VisionState:
    """Everything vision carries from one frame to the next, as it was after one frame.

    WHY it is a record: a log that leaves out frames with a marker (``logbook.
    keep_detected_frames_every``) writes this state with their detections, and replay restores
    it in place of the missing image, so the next recorded frame replays bit for bit.
    """

    tracks: tuple[CornerTrack, ...] = ()
    predicted: tuple[PredictedQuad, ...] = ()
    search_credit_ms: float = 0.0  # the whole-frame search budget banked (token bucket)
    read_sigma_px: dict[str, float] = field(default_factory=dict)  # last code-read blur widths


@dataclass(frozen=True, slots=True)
class FrameDetections:
    """Everything vision found in one frame (possibly nothing)."""

    coalesce: ClassVar[bool] = True
    frame_index: int
    capture_time_s: float
    measurements: tuple[MarkerMeasurement, ...]
    processing_time_s: float = 0.0
    truth: PoseError | None = None  # copied from the Frame (simulator only)
    # The drone attitude that levelled this frame's errors; logged so replay reuses it exactly.
    roll_deg: float | None = None
    pitch_deg: float | None = None
    #: Vision's state after this frame; logged only with a frame the log leaves out.
    vision_state: VisionState | None = None

    def by_marker(self) -> dict[str, MarkerMeasurement]:
        return {m.marker: m for m in self.measurements}


class TrackStatus(str, enum.Enum):
    MEASURED = "measured"  # updated by a measurement in this frame
    COASTING = "coasting"  # predicted through a missed frame, within n_max
    LOST = "lost"  # no valid estimate


@dataclass(frozen=True, slots=True)
class TrackState:
    """One marker's Kalman track after a frame."""

    marker: str
    status: TrackStatus
    raw: PoseError | None  # the measurement of this frame, if any
    filtered: PoseError | None  # None when lost
    missed_frames: int = 0
    rejected: int = 0  # measurements rejected by the gate so far


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """The estimation stage's output for one frame: per-marker tracks and the merged error."""

    coalesce: ClassVar[bool] = True
    frame_index: int
    capture_time_s: float
    stage: int | None  # 1 large only, 2 both, 3 small only, None: no valid track
    tracks: dict[str, TrackState]
    merged: PoseError | None
    # Merged error predicted forward to ``predicted_to_s`` (set by consumers asking for "now").
    predicted_to_s: float | None = None
    truth: PoseError | None = None  # copied from the frame (simulator only)

    def age_s(self, now_s: float) -> float:
        return now_s - self.capture_time_s


# ---- Drone telemetry (radio -> pipeline) --------------------------------------------------


@dataclass(frozen=True, slots=True)
class DroneState:
    """State estimate in W (metres, degrees, right-handed; see docs/frames.md).

    ``thrust_cmd``: the controller's collective thrust command (0..65535,
    ``controller.actuatorThrust``) at the velocity sample; None when not logged. With the
    firmware's battery compensation a command is a force, so its hover average is the weight.
    """

    coalesce: ClassVar[bool] = True
    time_s: float
    x_m: float
    y_m: float
    z_m: float
    vx_mps: float
    vy_mps: float
    vz_mps: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust_cmd: float | None = None


@dataclass(frozen=True, slots=True)
class BatteryState:
    coalesce: ClassVar[bool] = True
    time_s: float
    voltage_v: float
    power_state: str  # "battery", "charging", "charged", "low_power", "shutdown"
    low: bool


@dataclass(frozen=True, slots=True)
class SupervisorState:
    coalesce: ClassVar[bool] = True
    time_s: float
    can_arm: bool
    armed: bool
    auto_armed: bool
    can_fly: bool
    flying: bool
    tumbled: bool
    locked: bool
    crashed: bool


@dataclass(frozen=True, slots=True)
class LinkState:
    coalesce: ClassVar[bool] = True
    time_s: float
    connected: bool
    link_quality_pct: float
    uplink_rssi_dbm: float | None
    latency_ms: float | None
    setpoint_rate_hz: float
    last_packet_age_s: float


# ---- Commands (planner -> radio) ----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PositionSetpoint:
    """Absolute position and yaw in W, streamed by the setpoint streamer."""

    x_m: float
    y_m: float
    z_m: float
    yaw_deg: float


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """Roll/pitch in degrees, yaw rate in deg/s, thrust as the firmware's 0..65535 command."""

    roll_deg: float
    pitch_deg: float
    yaw_rate_dps: float
    thrust: int


@dataclass(frozen=True, slots=True)
class StopMotors:
    """Stop setpoint, then notify-setpoint-stop (keeps the firmware out of the locked state)."""


@dataclass(frozen=True, slots=True)
class Land:
    """High-level land where the drone is."""

    height_m: float = 0.0
    duration_s: float = 3.0


Command = PositionSetpoint | AttitudeSetpoint | StopMotors | Land


# ---- Planner and run events ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PhaseChange:
    coalesce: ClassVar[bool] = False
    time_s: float
    phase: Phase
    previous: Phase | None
    reason: str
    attempt: int


@dataclass(frozen=True, slots=True)
class PlannerTick:
    """The planner's decision on one clock tick."""

    coalesce: ClassVar[bool] = True
    time_s: float
    phase: Phase
    time_in_phase_s: float
    attempt: int
    command: Command | None
    error: PoseError | None
    estimate_age_s: float | None


@dataclass(frozen=True, slots=True)
class Event:
    """A log-worthy event: warnings, operator actions, safe exits."""

    coalesce: ClassVar[bool] = False
    time_s: float
    level: EventLevel
    text: str
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SimTruth:
    """Ground truth: the simulator's in a dry run, or a motion-capture system's (``source``).

    The name stays for the logs already written; a motion-capture system cannot tell
    ``attached`` or ``crashed``, so both are False in its records.
    """

    coalesce: ClassVar[bool] = True
    time_s: float
    x_m: float
    y_m: float
    z_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    error: PoseError
    attached: bool
    crashed: bool
    source: TruthSource = TruthSource.SIMULATOR
