"""Profile section owned by estimation: Kalman filters, gating and the merge weights."""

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
    k1: float = Field(0.05, gt=0, description="Measurement noise R = k1 * I4 (cm^2 and deg^2).")
    k2: float = Field(0.01, gt=0, description="Process noise Q = k2 * I8 (paper form).")
    process_noise: Literal["paper", "white_acceleration"] = "paper"
    alpha: float = Field(0.85, gt=0, le=1, description="Velocity decay per missed frame.")
    n_max: int = Field(8, ge=0, le=100, description="Missed frames coasted before a track is lost.")
    gate_chi2: float = Field(18.47, gt=0, description="Innovation gate (chi-square, 4 dof).")
    reinit_after_rejections: int = Field(3, ge=1)
    weights: MergeWeights = Field(default_factory=MergeWeights)
