"""What the planner sees on one tick, and the planner's reading of the estimate.

``PlannerInputs`` is a plain snapshot assembled by the pipeline; the planner never reads a clock
or a channel itself, which is what makes every transition testable with a hand-advanced time.
Every number the planner acts on is checked finite here: NaN compares false, so one NaN in an
estimate or a state would otherwise pass every gate and reach a setpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation import records
from groundstation.frames import PoseError


@dataclass(frozen=True)
class PlannerInputs:
    """One tick's snapshot. Every ``time_s``/``capture_time_s`` is on the pipeline clock."""

    now_s: float
    drone: records.DroneState | None = None  # state estimate in W
    estimate: records.EstimateRecord | None = None  # merged error already predicted to now
    battery: records.BatteryState | None = None
    supervisor: records.SupervisorState | None = None
    link_ok: bool = True
    #: The radio is riding out an outage (reconnecting within the firmware's 2 s window): the
    #: link is not ok, and not lost yet.
    link_riding_out: bool = False


def finite_state(d: records.DroneState) -> bool:
    """Every field of a state estimate (its time included) is a finite number."""
    return all(
        math.isfinite(v)
        for v in (
            d.time_s,
            d.x_m,
            d.y_m,
            d.z_m,
            d.vx_mps,
            d.vy_mps,
            d.vz_mps,
            d.roll_deg,
            d.pitch_deg,
            d.yaw_deg,
        )
    )


def finite_error(e: PoseError) -> bool:
    return all(math.isfinite(v) for v in (e.x_cm, e.y_cm, e.z_cm, e.psi_deg))


@dataclass(frozen=True, slots=True)
class EstimateView:
    """The planner's verdict on this tick's estimate.

    ``usable``: a merged error exists, is finite, a track is valid (stage) and its frame is
    younger than ``max_estimate_age_s``. ``new_frame``: first tick that sees this frame.
    ``measured``: a marker was actually detected in that frame (not only coasted through).
    ``finite``: false when the error or its capture time is NaN or infinite (never usable).
    """

    error: PoseError | None
    age_s: float | None
    stage: int | None
    usable: bool
    new_frame: bool
    measured: bool
    finite: bool = True

    @classmethod
    def none(cls) -> EstimateView:
        return cls(None, None, None, False, False, False)

    @property
    def usable_error(self) -> PoseError | None:
        """The error when the estimate is usable, else None (what phases act on)."""
        return self.error if self.usable else None


def read_estimate(
    estimate: records.EstimateRecord | None,
    now_s: float,
    max_age_s: float,
    previous_key: tuple[int, float] | None,
) -> tuple[EstimateView, tuple[int, float] | None]:
    """Judge ``estimate`` at ``now_s``; returns the view and the frame key to remember."""
    if estimate is None:
        return EstimateView.none(), previous_key
    key = (estimate.frame_index, estimate.capture_time_s)
    age_s = now_s - estimate.capture_time_s
    tracks = estimate.tracks or {}
    measured = (not tracks) or any(
        t.status == records.TrackStatus.MEASURED for t in tracks.values()
    )
    finite = math.isfinite(age_s) and (estimate.merged is None or finite_error(estimate.merged))
    usable = (
        estimate.merged is not None and estimate.stage is not None and age_s <= max_age_s and finite
    )
    view = EstimateView(
        error=estimate.merged,
        age_s=age_s,
        stage=estimate.stage,
        usable=usable,
        new_frame=key != previous_key,
        measured=measured,
        finite=finite,
    )
    return view, key
