"""Re-run detection, filtering and merging on recorded frames and compare with the log.

The live pipeline handed each processed frame to ``Perception.process(frame, roll, pitch)`` and
the result to ``Estimator.update``; replay does the same, in the same order, with the attitude
recorded in each FrameDetections line, so a run replayed with its own profile reproduces its
estimates exactly (the report says ``identical``). With another profile the report says how
much the merged and per-marker errors move (RMS and max per axis) and how often the stage
agrees. Frames the live pipeline skipped (it drops stale frames) are skipped here too, unless
``all_frames``. A processed frame left out of the recording on purpose because vision found
no marker in it (``logbook.keep_empty_frames_every``) is replayed as a blank frame of the same
size: a frame without a measurement moves vision's state (tracks and their misses) the same way
whatever it showed, so the replay stays exact, and the blank frame is checked to give no
measurement either. A processed frame with a measurement missing from the recording (the
logger dropped it, or ``keep_detected_frames_every`` > 1) is stood in for by its recorded
detections so that the filters stay in step, and counted. The writer logs vision's state after
such a frame (``FrameDetections.vision_state``: tracks, predictions, search budget), and replay
restores it there, so the next recorded frame replays bit for bit and the replay stays exact;
a log without that state (an older one) is close from there on, not bit-exact.
A frame the log names (a frames.jsonl line) whose entry is refused (wrong shape, a file
outside the run folder) or whose image is missing or unreadable is counted in
``frames_missing``, and the replay is then never ``identical``: only a replay of every
recorded frame can be.

The logbook does not build the stages: the composition layer (``groundstation.assembly.replay``)
builds a Perception and an Estimator from a profile exactly as for a flight and hands them over.
"""

from __future__ import annotations

import bisect
import json
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.logbook.codec import encode
from groundstation.logbook.reader import RunLog
from groundstation.logbook.series import AXES, axis_differences, estimate_series
from groundstation.logbook.writer import dump_line
from groundstation.records import DroneState, EstimateRecord, Frame, FrameDetections, VisionState

__all__ = [
    "AxisStats",
    "EstimateStage",
    "FrameStage",
    "ReplayError",
    "ReplayReport",
    "compare_estimates",
    "iter_frame_source",
    "replay_run",
]


class ReplayError(GroundStationError, RuntimeError):
    """Nothing to replay (no recorded frames and no frame source), or no profile."""


class _Calibrated(Protocol):
    @property
    def size(self) -> tuple[int, int]: ...  # (width, height) in pixels


class FrameStage(Protocol):
    """The vision stage as replay uses it (``vision.perception.Perception``)."""

    @property
    def calibration(self) -> _Calibrated: ...  # the frame size blank stand-ins take

    def process(
        self, frame: Frame, roll_deg: float = 0.0, pitch_deg: float = 0.0
    ) -> FrameDetections: ...

    def restore(self, state: VisionState) -> None: ...  # carry on from a left-out frame


class EstimateStage(Protocol):
    """The estimation stage as replay uses it (``estimation.estimator.Estimator``)."""

    def update(self, detections: FrameDetections) -> EstimateRecord: ...


@dataclass(frozen=True, slots=True)
class AxisStats:
    """Difference replayed - recorded on one axis over the frames where both have a value."""

    rms: float
    max_abs: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return {"rms": self.rms, "max_abs": self.max_abs, "n": self.n}


def _axis_stats(a: np.ndarray, b: np.ndarray) -> dict[str, AxisStats]:
    both = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    d = axis_differences(a[both], b[both]) if both.any() else np.zeros((0, 4))
    out = {}
    for k, axis in enumerate(AXES):
        col = np.abs(d[:, k])
        out[axis] = AxisStats(
            float(np.sqrt(np.mean(col**2))) if len(col) else 0.0,
            float(col.max()) if len(col) else 0.0,
            len(col),
        )
    return out


@dataclass
class ReplayReport:
    run: str
    profile_name: str
    frames_replayed: int = 0
    frames_compared: int = 0
    frames_stood_in: int = 0  # processed live, not recorded: recorded detections reused
    #: Of those, left out with vision's state logged: restored, so the replay stays exact.
    frames_restored: int = 0
    frames_blank: int = 0  # left out (no measurement live): replayed as a blank frame
    blank_mismatches: int = 0  # blank frames that gave a measurement (should never happen)
    frames_not_in_log: int = 0  # replayed frames that have no recorded estimate
    frames_missing: int = 0  # named by frames.jsonl but refused, missing or unreadable
    attitude: Counter[str] = field(default_factory=Counter)  # recorded / telemetry / level
    stage_agreement: float = 1.0
    stage_confusion: dict[str, int] = field(default_factory=dict)  # "recorded->replayed": n
    validity_mismatches: int = 0  # merged valid in one and not the other
    detection_agreement: float = 1.0  # same set of markers detected
    merged: dict[str, AxisStats] = field(default_factory=dict)
    markers: dict[str, dict[str, dict[str, AxisStats]]] = field(default_factory=dict)

    @property
    def identical(self) -> bool:
        """Every compared value equal (to 1e-9) and every stage and validity the same."""
        stats = list(self.merged.values()) + [
            s for kinds in self.markers.values() for axes in kinds.values() for s in axes.values()
        ]
        return (
            self.frames_compared > 0
            and self.frames_missing == 0
            and self.frames_stood_in == self.frames_restored
            and self.blank_mismatches == 0
            and self.stage_agreement == 1.0
            and self.validity_mismatches == 0
            and self.detection_agreement == 1.0
            and all(s.max_abs <= 1e-9 for s in stats)
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "run": self.run,
            "profile": self.profile_name,
            "identical": self.identical,
            "frames_replayed": self.frames_replayed,
            "frames_compared": self.frames_compared,
            "frames_stood_in": self.frames_stood_in,
            "frames_restored": self.frames_restored,
            "frames_blank": self.frames_blank,
            "blank_mismatches": self.blank_mismatches,
            "frames_not_in_log": self.frames_not_in_log,
            "frames_missing": self.frames_missing,
            "attitude": dict(self.attitude),
            "stage_agreement": self.stage_agreement,
            "stage_confusion": self.stage_confusion,
            "validity_mismatches": self.validity_mismatches,
            "detection_agreement": self.detection_agreement,
            "merged": {k: v.as_dict() for k, v in self.merged.items()},
            "markers": {
                name: {
                    kind: {k: v.as_dict() for k, v in axes.items()} for kind, axes in kinds.items()
                }
                for name, kinds in self.markers.items()
            },
        }

    def format(self) -> str:
        lines = [
            f"replay of {self.run} with profile {self.profile_name!r}: "
            + ("IDENTICAL to the recorded estimates" if self.identical else "estimates differ"),
            (
                f"  frames replayed {self.frames_replayed}, compared {self.frames_compared}, "
                f"stood in by recorded detections {self.frames_stood_in}"
                + (
                    f" (vision state restored at {self.frames_restored})"
                    if self.frames_restored
                    else ""
                )
                + (
                    " (frames missing: not exact)"
                    if self.frames_stood_in > self.frames_restored
                    else ""
                )
                + f", left out without a marker (blank) {self.frames_blank}, "
                f"not in log {self.frames_not_in_log}"
            ),
            *(
                [
                    (
                        f"  MISSING {self.frames_missing} frame(s) named by the log: refused, "
                        "missing or unreadable (not every frame was replayed)"
                    )
                ]
                if self.frames_missing
                else []
            ),
            "  attitude per frame: "
            + ", ".join(f"{k} {v}" for k, v in sorted(self.attitude.items())),
            (
                f"  stage agreement {100 * self.stage_agreement:.2f}%, merged validity mismatches "
                f"{self.validity_mismatches}, same markers detected {100 * self.detection_agreement:.2f}%"
            ),
        ]
        if self.stage_confusion:
            lines.append(
                "  stage changes (recorded->replayed): "
                + ", ".join(f"{k}: {v}" for k, v in sorted(self.stage_confusion.items()))
            )
        header = f"  {'difference (replayed - recorded)':<34}" + "".join(
            f"{a + ' rms/max':>20}" for a in AXES
        )
        lines.append(header)

        def row(label: str, stats: dict[str, AxisStats]) -> str:
            cells = "".join(f"{f'{stats[a].rms:.4g}/{stats[a].max_abs:.4g}':>20}" for a in AXES)
            n = next(iter(stats.values())).n if stats else 0
            return f"  {label + f' (n={n})':<34}{cells}"

        lines.append(row("merged", self.merged))
        for name, kinds in self.markers.items():
            for kind, stats in kinds.items():
                lines.append(row(f"{name} {kind}", stats))
        return "\n".join(lines)


# ---- frame sources ------------------------------------------------------------------------

_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}


def iter_frame_source(path: Path, fps_hz: float = 30.0) -> Iterator[Frame]:
    """Every frame of a video file or image folder, in order, none dropped.

    A folder with a logbook ``frames.jsonl`` (in it or its parent) keeps the recorded indices
    and capture times; otherwise frames are numbered from 1 and spaced at ``fps_hz``.
    """
    import cv2

    path = Path(path)
    if path.is_dir():
        for index_file in (path / "frames.jsonl", path.parent / "frames.jsonl"):
            if index_file.is_file():
                yield from RunLog(index_file.parent).frames()
                return
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES)
        if not files:
            raise ReplayError(f"{path}: no images in this folder")
        for i, f in enumerate(files, start=1):
            image = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ReplayError(f"{f}: not a readable image")
            yield Frame(image=image, capture_time_s=(i - 1) / fps_hz, index=i, source=str(f))
        return
    if not path.is_file():
        raise ReplayError(f"{path}: no such video file or folder")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ReplayError(f"{path}: OpenCV cannot open this video")
    try:
        fps = cap.get(cv2.CAP_PROP_FPS) or fps_hz
        i = 0
        while True:
            ok, image = cap.read()
            if not ok:
                return
            i += 1
            yield Frame(image=image, capture_time_s=(i - 1) / fps, index=i, source=str(path))
    finally:
        cap.release()


# ---- attitude ---------------------------------------------------------------------------


class _TelemetryAttitude:
    """Roll/pitch interpolated from the logged state estimate: the fallback for logs whose
    detections lack the attitude (not exact: the live pipeline only knew the past)."""

    def __init__(self, states: Iterable[DroneState]):
        items = sorted(states, key=lambda s: s.time_s)
        self.t = [s.time_s for s in items]
        self.rp = [(s.roll_deg, s.pitch_deg) for s in items]

    def at(self, t_s: float) -> tuple[float, float] | None:
        if not self.t:
            return None
        i = bisect.bisect_left(self.t, t_s)
        if i <= 0:
            return self.rp[0]
        if i >= len(self.t):
            return self.rp[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        a = 0.0 if t1 == t0 else (t_s - t0) / (t1 - t0)
        (r0, p0), (r1, p1) = self.rp[i - 1], self.rp[i]
        return r0 + a * (r1 - r0), p0 + a * (p1 - p0)


# ---- replay ------------------------------------------------------------------------------


def _blank_frame(perception: FrameStage) -> np.ndarray:
    """A uniform grey frame of the calibrated size: no marker can be found in it."""
    width, height = perception.calibration.size
    return np.full((height, width), 128, np.uint8)


def replay_run(
    run: RunLog,
    perception: FrameStage,
    estimator: EstimateStage,
    *,
    profile_name: str,
    frames: Iterable[Frame] | None = None,
    all_frames: bool = False,
    on_result: Callable[[FrameDetections, EstimateRecord], None] | None = None,
) -> tuple[list[FrameDetections], list[EstimateRecord], ReplayReport]:
    """Replay ``run`` (its recorded frames, or ``frames``) through fresh vision and estimation
    stages, built from the profile called ``profile_name``.

    Returns the replayed detections and estimates and the comparison with the recorded ones.
    """
    if frames is None:
        if not run.has_frames:
            raise ReplayError(
                f"{run.path}: no recorded frames (logbook.record_frames was off); "
                "give a video file or frame folder"
            )
        frames = run.frames()
        recorded_frames = True
    else:
        recorded_frames = False
    recorded_dets = {d.frame_index: d for d in run.records(FrameDetections)}
    telemetry = _TelemetryAttitude(r for r in run.records("telemetry") if isinstance(r, DroneState))
    report = ReplayReport(run=run.name, profile_name=profile_name)
    out_dets: list[FrameDetections] = []
    out_est: list[EstimateRecord] = []
    pending = sorted(recorded_dets) if not all_frames else []
    p = 0  # next recorded detection index not yet replayed

    def step(dets: FrameDetections) -> None:
        est = estimator.update(dets)
        out_dets.append(dets)
        out_est.append(est)
        if on_result is not None:
            on_result(dets, est)

    blank = _blank_frame(perception)

    def attitude_at(index: int, capture_time_s: float) -> tuple[float, float]:
        rec = recorded_dets.get(index)
        if rec is not None and rec.roll_deg is not None and rec.pitch_deg is not None:
            report.attitude["recorded"] += 1
            return rec.roll_deg, rec.pitch_deg
        if (rp := telemetry.at(capture_time_s)) is not None:
            report.attitude["telemetry"] += 1
            return rp
        report.attitude["level"] += 1
        return 0.0, 0.0

    def stand_in(index: int) -> None:
        """A frame processed live but not in the recording."""
        rec = recorded_dets[index]
        if rec.measurements:  # cannot be reproduced without its image
            step(rec)
            report.frames_stood_in += 1
            if rec.vision_state is not None:  # ... but vision can carry on from it exactly
                perception.restore(rec.vision_state)
                report.frames_restored += 1
            return
        frame = Frame(blank, rec.capture_time_s, index, "blank", rec.truth)
        roll, pitch = attitude_at(index, rec.capture_time_s)
        dets = perception.process(frame, roll, pitch)
        if dets.measurements:
            report.blank_mismatches += 1
        step(dets)
        report.frames_blank += 1

    for frame in frames:
        if not all_frames and recorded_dets:
            if frame.index not in recorded_dets:
                continue  # the live pipeline skipped this frame: so does replay
            while p < len(pending) and pending[p] < frame.index:
                stand_in(pending[p])
                p += 1
            if p < len(pending) and pending[p] == frame.index:
                p += 1
        roll, pitch = attitude_at(frame.index, frame.capture_time_s)
        step(perception.process(frame, roll, pitch))
        report.frames_replayed += 1
    while p < len(pending):
        stand_in(pending[p])
        p += 1
    if recorded_frames:
        report.frames_missing = run.frames_refused
    compare_estimates(
        run.records(EstimateRecord),
        out_est,
        report,
        recorded_detections=recorded_dets,
        replayed_detections=out_dets,
    )
    return out_dets, out_est, report


def compare_estimates(
    recorded: Iterable[EstimateRecord],
    replayed: Iterable[EstimateRecord],
    report: ReplayReport,
    *,
    recorded_detections: dict[int, FrameDetections] | None = None,
    replayed_detections: Iterable[FrameDetections] = (),
) -> ReplayReport:
    """Fill ``report`` with the per-axis differences of frames present in both."""
    rec_by_frame = {r.frame_index: r for r in recorded}
    replayed = list(replayed)
    rep = [r for r in replayed if r.frame_index in rec_by_frame]
    report.frames_not_in_log = len(replayed) - len(rep)
    report.frames_compared = len(rep)
    a = estimate_series(rep)
    b = estimate_series(rec_by_frame[r.frame_index] for r in rep)
    if len(rep):
        report.stage_agreement = float(np.mean(a.stage == b.stage))
        confusion = Counter(
            f"{s_b or 'none'}->{s_a or 'none'}" for s_a, s_b in zip(a.stage, b.stage) if s_a != s_b
        )
        report.stage_confusion = dict(confusion)
        va = np.isfinite(a.merged).all(axis=1)
        vb = np.isfinite(b.merged).all(axis=1)
        report.validity_mismatches = int(np.sum(va != vb))
    report.merged = _axis_stats(a.merged, b.merged)
    for name in dict.fromkeys(list(a.markers) + list(b.markers)):
        if name not in a.markers or name not in b.markers:
            continue
        report.markers[name] = {
            "raw": _axis_stats(a.markers[name].raw, b.markers[name].raw),
            "filtered": _axis_stats(a.markers[name].filtered, b.markers[name].filtered),
        }
    if recorded_detections:
        same = [
            {m.marker for m in d.measurements}
            == {m.marker for m in recorded_detections[d.frame_index].measurements}
            for d in replayed_detections
            if d.frame_index in recorded_detections
        ]
        report.detection_agreement = float(np.mean(same)) if same else 1.0
    return report


def write_estimates_jsonl(path: Path, estimates: Iterable[EstimateRecord]) -> int:
    """Replayed estimates in the same line shape as a run's estimates.jsonl."""
    n = 0
    with open(path, "w", encoding="utf-8") as fh:
        for est in estimates:
            fh.write(dump_line(encode(est)))
            n += 1
    return n


def write_report_json(path: Path, report: ReplayReport) -> None:
    Path(path).write_text(json.dumps(report.as_dict(), indent=2) + "\n", encoding="utf-8")
