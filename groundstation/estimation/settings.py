"""Profile section owned by estimation: Kalman filters, gating and the merge weights.

Units: positions in cm, heading in degrees, velocities per second, times in seconds. The
defaults of ``k1`` and ``k2`` were chosen by ``benchmarks/estimation.py`` (see
docs/estimation.md for the measured table).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from groundstation.strict import StrictModel


class MergeWeights(StrictModel):
    """Weight of the large marker per axis in stage 2 (the small one gets 1 - w)."""

    x: float = Field(0.275, ge=0, le=1)
    y: float = Field(0.306, ge=0, le=1)
    z: float = Field(0.728, ge=0, le=1)
    psi: float = Field(0.469, ge=0, le=1)


class EstimationSettings(StrictModel):
    k1: float = Field(
        0.2,
        gt=0,
        description="Measurement noise R = k1 * I4 (cm^2 and deg^2) when measurement_noise is "
        "'fixed', or for a measurement that carries no covariance.",
    )
    measurement_noise: Literal["fixed", "measured"] = Field(
        "measured",
        description="'measured': R is each measurement's own covariance (vision propagates its "
        "corner uncertainty through the pose) plus the floors below, so a doubtful pose counts "
        "less; 'fixed': the paper's R = k1 * I4.",
    )
    min_measurement_std_cm: float = Field(
        0.05, gt=0, le=100, description="Floor added to each measured position std (cm)."
    )
    min_measurement_std_deg: float = Field(
        0.1, gt=0, le=90, description="Floor added to each measured heading std (deg)."
    )
    attitude_std_deg: float = Field(
        0.3,
        ge=0,
        le=10,
        description="Error of the roll/pitch that levels each measurement: it moves the lateral "
        "error by about range x this angle, which the vision covariance cannot know.",
    )
    merge_rule: Literal["paper", "uncertainty"] = Field(
        "uncertainty",
        description="Stage-2 weights: 'uncertainty' weighs each marker's filtered error by the "
        "inverse of its filter variance per axis; 'paper': the fixed weights below.",
    )
    k2: float = Field(
        1.0,
        gt=0,
        description="Process noise Q = k2 * I8 per frame (paper form, process_noise='paper').",
    )
    process_noise: Literal["paper", "white_acceleration"] = Field(
        "white_acceleration",
        description="'paper': Q = k2 * I8 whatever dt; 'white_acceleration': Q from a random "
        "acceleration of accel_std_cm_s2 (yaw_accel_std_deg_s2 for heading) over the real dt.",
    )
    accel_std_cm_s2: float = Field(
        200.0,
        gt=0,
        description="Std of the random acceleration for process_noise='white_acceleration'.",
    )
    yaw_accel_std_deg_s2: float = Field(
        200.0, gt=0, description="Std of the random yaw acceleration for 'white_acceleration'."
    )
    initial_velocity_std_cm_s: float = Field(
        50.0,
        gt=0,
        description="Prior std of velocity (cm/s, deg/s for heading) when a track starts.",
    )
    alpha: float = Field(0.85, gt=0, le=1, description="Velocity decay per missed frame.")
    n_max: int = Field(8, ge=0, le=100, description="Missed frames coasted before a track is lost.")
    max_coast_s: float = Field(
        0.5,
        gt=0,
        description="A track is also lost once this long has passed without a measurement.",
    )
    max_predict_s: float = Field(
        0.3,
        gt=0,
        description="predict(now) refuses to extrapolate further than this past the last frame.",
    )
    gate_chi2: float = Field(18.47, gt=0, description="Innovation gate (chi-square, 4 dof).")
    gate_after_updates: int = Field(
        3,
        ge=0,
        description="A new track accepts this many measurements before the gate applies "
        "(its velocity, from two noisy points, is not yet worth defending).",
    )
    reinit_after_rejections: int = Field(
        3,
        ge=1,
        description="Consecutive gate rejections that re-initialise the track on the next one.",
    )
    merge_slew_frames: int = Field(
        5,
        ge=0,
        le=100,
        description="Frames over which the step caused by a stage change fades out (0: switch hard).",
    )
    weights: MergeWeights = Field(default_factory=MergeWeights)
