"""Profile section owned by the planner: every threshold, speed, timeout and attempt count.

The defaults follow the paper's behaviour. The planner's owner extends this section.
"""

from __future__ import annotations

from pydantic import Field

from groundstation.strict import StrictModel


class PlannerSettings(StrictModel):
    rate_hz: float = Field(50.0, gt=0, le=200, description="Planner and setpoint clock.")
    approach_position_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 1.2), description="Where to hover and search (x, y, z in W)."
    )
    search_time_s: float = Field(3.0, gt=0)
    search_climb_step_m: float = Field(0.15, gt=0)
    search_max_attempts: int = Field(3, ge=1)
    min_ceiling_clearance_m: float = Field(0.25, gt=0)
    max_perch_attempts: int = Field(3, ge=1)
    perch_time_limit_s: float = Field(90.0, gt=0)
    retry_descend_m: float = Field(0.10, gt=0)
