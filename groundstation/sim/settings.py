"""Profile section owned by the simulator (dry runs only)."""

from __future__ import annotations

from pydantic import Field

from groundstation.strict import StrictModel


class SimSettings(StrictModel):
    seed: int = 0
    time_scale: float = Field(1.0, gt=0, le=50, description="Simulated seconds per wall second.")
    ceiling_height_m: float = Field(2.0, gt=0.5)
    target_position_m: tuple[float, float] = Field((0.0, 0.0))
    target_yaw_deg: float = 0.0
    start_position_m: tuple[float, float, float] = Field((0.0, 0.0, 0.0))
    start_yaw_deg: float = 0.0
