"""Streams of records as numpy columns (NaN where a value is missing), for plots and replay.

One pass over estimates.jsonl gives every per-marker raw/filtered error, the track status, the
merged error, the stage and the truth, aligned on the frame; the same for telemetry and ticks.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from groundstation.frames import PoseError
from groundstation.records import DroneState, EstimateRecord, PlannerTick, SimTruth, TrackStatus

AXES = ("x_cm", "y_cm", "z_cm", "psi_deg")
AXIS_LABELS = ("x [cm]", "y [cm]", "z [cm]", "psi [deg]")

#: Track status as a small integer column: 0 lost, 1 coasting, 2 measured, -1 no track.
STATUS_CODE = {TrackStatus.LOST: 0, TrackStatus.COASTING: 1, TrackStatus.MEASURED: 2}


def _row(error: PoseError | None) -> tuple[float, float, float, float]:
    if error is None:
        return (np.nan, np.nan, np.nan, np.nan)
    return (error.x_cm, error.y_cm, error.z_cm, error.psi_deg)


@dataclass
class MarkerSeries:
    raw: np.ndarray  # (N, 4)
    filtered: np.ndarray  # (N, 4)
    status: np.ndarray  # (N,), STATUS_CODE, -1 when the marker had no track in that record


@dataclass
class EstimateSeries:
    frame_index: np.ndarray  # (N,) int
    time_s: np.ndarray  # (N,) capture time on the pipeline clock
    stage: np.ndarray  # (N,) 0 when None
    merged: np.ndarray  # (N, 4)
    truth: np.ndarray  # (N, 4)
    markers: dict[str, MarkerSeries] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frame_index)

    @property
    def has_truth(self) -> bool:
        return bool(np.isfinite(self.truth).any())


def estimate_series(estimates: Iterable[EstimateRecord]) -> EstimateSeries:
    items = list(estimates)
    names: list[str] = []
    for rec in items:
        for name in rec.tracks:
            if name not in names:
                names.append(name)
    n = len(items)
    markers = {
        name: MarkerSeries(np.full((n, 4), np.nan), np.full((n, 4), np.nan), np.full(n, -1))
        for name in names
    }
    for i, rec in enumerate(items):
        for name, track in rec.tracks.items():
            m = markers[name]
            m.raw[i] = _row(track.raw)
            m.filtered[i] = _row(track.filtered)
            m.status[i] = STATUS_CODE.get(track.status, -1)
    return EstimateSeries(
        frame_index=np.array([r.frame_index for r in items], dtype=np.int64),
        time_s=np.array([r.capture_time_s for r in items], dtype=float),
        stage=np.array([r.stage or 0 for r in items], dtype=np.int64),
        merged=np.array([_row(r.merged) for r in items], dtype=float).reshape(n, 4),
        truth=np.array([_row(r.truth) for r in items], dtype=float).reshape(n, 4),
        markers=markers,
    )


@dataclass
class StateSeries:
    time_s: np.ndarray
    position_m: np.ndarray  # (N, 3)
    yaw_deg: np.ndarray


def state_series(states: Iterable[DroneState | SimTruth]) -> StateSeries:
    items = list(states)
    return StateSeries(
        time_s=np.array([s.time_s for s in items], dtype=float),
        position_m=np.array([(s.x_m, s.y_m, s.z_m) for s in items], dtype=float).reshape(-1, 3),
        yaw_deg=np.array([s.yaw_deg for s in items], dtype=float),
    )


@dataclass
class TruthSeries:
    time_s: np.ndarray
    error: np.ndarray  # (N, 4)
    attached: np.ndarray  # (N,) bool
    position_m: np.ndarray  # (N, 3) drone position in W


def truth_series(truths: Iterable[SimTruth]) -> TruthSeries:
    items = list(truths)
    return TruthSeries(
        time_s=np.array([t.time_s for t in items], dtype=float),
        error=np.array([_row(t.error) for t in items], dtype=float).reshape(-1, 4),
        attached=np.array([t.attached for t in items], dtype=bool),
        position_m=np.array([(t.x_m, t.y_m, t.z_m) for t in items], dtype=float).reshape(-1, 3),
    )


def tick_series(ticks: Iterable[PlannerTick]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(time_s, error (N, 4), phase names) of the planner's ticks."""
    items = list(ticks)
    return (
        np.array([t.time_s for t in items], dtype=float),
        np.array([_row(t.error) for t in items], dtype=float).reshape(-1, 4),
        [t.phase for t in items],
    )


def wrap_difference_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b on the circle, in (-180, 180]."""
    d = np.mod(np.asarray(a, float) - np.asarray(b, float) + 180.0, 360.0) - 180.0
    return np.where(d == -180.0, 180.0, d)


def axis_differences(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4) a - b, heading wrapped."""
    d: np.ndarray = np.asarray(a, float) - np.asarray(b, float)
    d[:, 3] = wrap_difference_deg(a[:, 3], b[:, 3])
    return d
