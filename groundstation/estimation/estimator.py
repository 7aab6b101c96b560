"""The estimation stage: per-marker Kalman tracks feeding the staged merge.

The pipeline calls ``update`` once per camera frame (whether or not anything was detected, so
tracks can coast and time out) and ``predict`` at the planner's rate to get the merged error
extrapolated to "now", which removes the camera-to-command latency from the control loop.
"""

from __future__ import annotations

from groundstation import records
from groundstation.estimation.kalman import MarkerTrack
from groundstation.estimation.merge import StagedMerger, Variances
from groundstation.estimation.settings import EstimationSettings
from groundstation.frames import PoseError

__all__ = ["Estimator"]


class Estimator:
    """Kalman track per marker plus the bumpless staged merge (large first, small second)."""

    def __init__(
        self,
        settings: EstimationSettings,
        marker_names: tuple[str, str] = ("large", "small"),
    ) -> None:
        if len(marker_names) != 2 or marker_names[0] == marker_names[1]:
            raise ValueError(
                f"Estimator needs two distinct marker names (large, small), got {marker_names!r}"
            )
        self.settings = settings
        self.marker_names = tuple(marker_names)
        self.tracks = {name: MarkerTrack(name, settings) for name in self.marker_names}
        self.merger = StagedMerger(settings.weights, settings.merge_slew_frames)
        self.last: records.EstimateRecord | None = None

    def reset(self) -> None:
        for track in self.tracks.values():
            track.reset()
        self.merger.reset()
        self.last = None

    def _variances(self) -> Variances:
        """Both tracks' filter variances when the merge weighs by uncertainty."""
        if self.settings.merge_rule != "uncertainty":
            return None
        large, small = (self.tracks[n].variances for n in self.marker_names)
        if large is None or small is None:
            return None
        return large, small

    def _filtered(self) -> tuple[PoseError | None, PoseError | None]:
        large, small = (self.tracks[n] for n in self.marker_names)
        return large.estimate, small.estimate

    def update(self, detections: records.FrameDetections) -> records.EstimateRecord:
        """Step every track with this frame's measurements and merge the filtered errors."""
        found = detections.by_marker()
        t_s = detections.capture_time_s
        states: dict[str, records.TrackState] = {}
        for name, track in self.tracks.items():
            m = found.get(name)
            states[name] = (
                track.step(m.error, t_s, m.covariance) if m is not None else track.step(None, t_s)
            )
        stage, merged = self.merger.update(*self._filtered(), self._variances())
        record = records.EstimateRecord(
            frame_index=detections.frame_index,
            capture_time_s=t_s,
            stage=stage,
            tracks=states,
            merged=merged,
            truth=detections.truth,
        )
        self.last = record
        return record

    def predict(self, now_s: float) -> records.EstimateRecord | None:
        """The merged error predicted to ``now_s`` (None when no track is valid or too old)."""
        last = self.last
        if last is None:
            return None
        large, small = (self.tracks[n].predict_to(now_s) for n in self.marker_names)
        merged = self.merger.apply(large, small, self._variances())
        if merged is None:
            return None
        stage = 2 if large is not None and small is not None else (1 if large is not None else 3)
        return records.EstimateRecord(
            frame_index=last.frame_index,
            capture_time_s=last.capture_time_s,
            stage=stage,
            tracks=last.tracks,
            merged=merged,
            predicted_to_s=now_s,
            truth=last.truth,
        )
