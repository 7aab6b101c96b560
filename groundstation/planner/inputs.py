"""What the planner sees on one tick, and the planner's reading of the estimate.

``PlannerInputs`` is a plain snapshot assembled by the pipeline; the planner never reads a clock
or a channel itself, which is what makes every transition testable with a hand-advanced time.
"""

from __future__ import annotations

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


@dataclass(frozen=True, slots=True)
class EstimateView:
    """The planner's verdict on this tick's estimate.

    ``usable``: a merged error exists, a track is valid (stage) and its frame is younger than
    ``max_estimate_age_s``. ``new_frame``: first tick that sees this frame. ``measured``: a
    marker was actually detected in that frame (not only coasted through).
    """

    error: PoseError | None
    age_s: float | None
    stage: int | None
    usable: bool
    new_frame: bool
    measured: bool

    @classmethod
    def none(cls) -> EstimateView:
        return cls(None, None, None, False, False, False)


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
    usable = estimate.merged is not None and estimate.stage is not None and age_s <= max_age_s
    view = EstimateView(
        error=estimate.merged,
        age_s=age_s,
        stage=estimate.stage,
        usable=usable,
        new_frame=key != previous_key,
        measured=measured,
    )
    return view, key
