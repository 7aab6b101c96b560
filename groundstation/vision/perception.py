"""The per-frame vision stage: frame in, marker measurements with drone-to-target errors out.

``Perception.process`` is what the pipeline runs for every camera frame (through
``asyncio.to_thread``; a lock makes it safe to call from any thread). It detects the markers
(``vision.detect``), solves and gates each marker's pose (``vision.pose``), checks that the
nested markers agree with each other, and converts each pose to the drone-to-target error
with ``frames`` (up from the drone's attitude, never from the recovered marker tilt). Between
frames it remembers where each marker was (with a constant-velocity guess) and where the
other marker must be given the target's geometry, which is what lets the next frame skip the
whole-frame search.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from groundstation import records
from groundstation.frames import (
    CameraMount,
    error_from_camera_pose,
    target_origin_in_camera,
    vision_tilt_deg,
)
from groundstation.vision.calibration import CalibrationError, CameraCalibration
from groundstation.vision.detect import Detection, Hint, MarkerDetector, quad_side_px
from groundstation.vision.lens import Lens
from groundstation.vision.pose import (
    MarkerPose,
    PoseRejected,
    expected_target_normal_c,
    solve_marker_pose,
)
from groundstation.vision.settings import DetectionSettings
from groundstation.vision.target import NestedTarget

__all__ = ["CalibrationError", "Perception", "PerceptionStats"]

#: A marker missed for more frames than this is looked for by whole-frame search only.
_MAX_MISSED_FRAMES = 2
#: Fraction of last frame's corner motion added to the prediction.
_VELOCITY_GAIN = 0.5


@dataclass
class PerceptionStats:
    """Counters since the last reset (diagnostics and the benchmark's breakdown)."""

    frames: int = 0
    searches: int = 0
    #: Seconds the last frame spent detecting (incl. corner refinement) and solving poses.
    last_detect_s: float = 0.0
    last_pose_s: float = 0.0
    found: dict[str, int] = field(default_factory=dict)  # frames with an accepted measurement
    via: dict[str, int] = field(default_factory=dict)  # detection path of accepted measurements
    rejected: int = 0
    #: Frames in which the detector identified each marker, before the pose gate (a marker
    #: too small for an accurate pose, or only "read", counts here but not in ``found``).
    detected: dict[str, int] = field(default_factory=dict)


@dataclass
class _Track:
    corners_px: np.ndarray
    velocity_px: np.ndarray | None  # corner motion per frame, if seen in consecutive frames
    missed: int = 0


class Perception:
    """Detection, pose and error for one camera and one nested target.

    Built from its parts (keywords, or ``Perception.from_parts``); the composition layer
    (``groundstation.assembly``) builds it from a profile's sections.
    """

    def __init__(
        self,
        *,
        calibration: CameraCalibration | None = None,
        target: NestedTarget | None = None,
        mount: CameraMount | None = None,
        gear_b_m: np.ndarray | tuple[float, float, float] | None = None,
        detection: DetectionSettings | None = None,
    ) -> None:
        if calibration is None:
            raise ValueError("Perception needs a calibration")
        self.target = target or NestedTarget.default()
        self.calibration = calibration
        self.mount = mount or CameraMount.default()
        self.gear_b_m = np.asarray(
            gear_b_m if gear_b_m is not None else (0.0, 0.0, 0.0), float
        ).reshape(3)
        self.settings = detection or DetectionSettings()
        self.lens = Lens(calibration)
        self.detector = MarkerDetector(self.target.markers, self.settings, self.lens)
        self._markers = {m.name: m for m in self.target.markers}
        self._local = {
            m.name: np.ascontiguousarray(m.local_object_points_m()) for m in self.target.markers
        }
        self._lock = threading.Lock()
        self.reset()

    @classmethod
    def from_parts(
        cls,
        target: NestedTarget,
        calibration: CameraCalibration,
        mount: CameraMount,
        gear_b_m: np.ndarray | tuple[float, float, float],
        detection: DetectionSettings | None = None,
    ) -> Perception:
        return cls(
            calibration=calibration,
            target=target,
            mount=mount,
            gear_b_m=gear_b_m,
            detection=detection,
        )

    def warm_up(self) -> None:
        """Run every detection path once on rendered frames, then forget them.

        The hot loops are compiled (numba) on first use, which takes seconds on a fresh install
        and holds the interpreter meanwhile: done in flight it would starve the radio threads.
        With the compile cache present this takes a few milliseconds.
        """
        from groundstation.frames import Pose, ceiling_target_pose
        from groundstation.records import Frame
        from groundstation.vision.render import SyntheticCamera

        if self.calibration is None:
            return
        camera = SyntheticCamera(self.calibration, self.target, self.mount)
        target = ceiling_target_pose(0.0, 0.0, 2.0, 0.0)
        for i, below_m in enumerate((0.9, 0.5, 0.25, 0.25, 0.12)):
            drone = Pose.from_xyz_rpy(0.01, -0.01, 2.0 - below_m, 0.0, 0.0, 10.0)
            image = camera.render(drone, target, rng=None, noise_sigma=0.0)
            self.process(Frame(image=image, capture_time_s=float(i), index=i + 1, source="warm-up"))
        self.reset()

    def reset(self) -> None:
        """Forget every track (the next frame is searched whole) and the counters."""
        with self._lock:
            self._tracks: dict[str, _Track] = {}
            self._predicted: dict[str, np.ndarray] = {}
            self.stats = PerceptionStats()
            self.last_problems: tuple[str, ...] = ()
            #: The detector's output of the last frame, before the pose gate.
            self.last_detections: tuple[Detection, ...] = ()
            self.detector.reset()

    # ---- one frame ---------------------------------------------------------------------

    def process(
        self, frame: records.Frame, roll_deg: float = 0.0, pitch_deg: float = 0.0
    ) -> records.FrameDetections:
        """Markers, poses and errors in one frame; raises CalibrationError on a size mismatch.

        ``roll_deg`` and ``pitch_deg`` are the drone's attitude at the frame's capture time:
        they define "up" for the error and the expected facing of the target.
        """
        start = time.perf_counter()
        self.calibration.check_frame(frame.image)
        gray = _to_gray(frame.image)
        with self._lock:
            measurements, problems = self._process(gray, frame.capture_time_s, roll_deg, pitch_deg)
            self.last_problems = tuple(problems)
        return records.FrameDetections(
            frame_index=frame.index,
            capture_time_s=frame.capture_time_s,
            measurements=tuple(measurements),
            processing_time_s=time.perf_counter() - start,
            truth=frame.truth,
            roll_deg=float(roll_deg),
            pitch_deg=float(pitch_deg),
        )

    def _process(
        self, gray: np.ndarray, capture_time_s: float, roll_deg: float, pitch_deg: float
    ) -> tuple[list[records.MarkerMeasurement], list[str]]:
        stats = self.stats
        stats.frames += 1
        t0 = time.perf_counter()
        result = self.detector.detect(gray, self._hints())
        t1 = time.perf_counter()
        stats.last_detect_s = t1 - t0
        stats.searches += int(result.searched)
        problems = list(result.rejected)
        self.last_detections = tuple(result.detections.values())
        for name in result.detections:
            stats.detected[name] = stats.detected.get(name, 0) + 1
        expected = expected_target_normal_c(self.mount, roll_deg, pitch_deg)
        poses: dict[str, tuple[Detection, MarkerPose]] = {}
        for name, det in result.detections.items():
            cell_px = quad_side_px(det.corners_px) / self._markers[name].cells
            if det.refined == "predicted":
                problems.append(
                    f"{name}: identified by its code where the other marker puts it "
                    f"({cell_px:.1f} px cells), no pose of its own"
                )
                continue
            if cell_px < self.settings.min_pose_cell_px:
                problems.append(
                    f"{name}: cells of {cell_px:.1f} px < min_pose_cell_px "
                    f"{self.settings.min_pose_cell_px:g}, too small for an accurate pose"
                )
                continue
            try:
                pose = solve_marker_pose(
                    det.corners_px,
                    self._local[name],
                    self.lens,
                    expected,
                    self.settings.max_reprojection_error_px,
                    self.settings.max_tilt_from_up_deg,
                    normalized_corners=det.corners_n,
                )
            except PoseRejected as exc:
                problems.append(f"{name}: {exc}")
                continue
            poses[name] = (det, pose)
        problems.extend(self._check_nesting(poses))
        stats.last_pose_s = time.perf_counter() - t1
        stats.rejected += len(problems)
        measurements = []
        for name, (det, pose) in poses.items():
            marker = self._markers[name]
            p_t = target_origin_in_camera(pose.rotation, pose.tvec_m, marker.offset_m)
            measurements.append(
                records.MarkerMeasurement(
                    marker=name,
                    dictionary=marker.dictionary,
                    id=marker.id,
                    corners_px=det.corners_px,
                    rvec=pose.rvec,
                    tvec_m=pose.tvec_m,
                    reprojection_error_px=pose.reprojection_error_px,
                    error=error_from_camera_pose(
                        pose.rotation, p_t, self.mount, self.gear_b_m, roll_deg, pitch_deg
                    ),
                    vision_tilt_deg=vision_tilt_deg(pose.rotation, self.mount, roll_deg, pitch_deg),
                    capture_time_s=capture_time_s,
                )
            )
            stats.found[name] = stats.found.get(name, 0) + 1
            stats.via[det.via] = stats.via.get(det.via, 0) + 1
        self._update_tracks(poses)
        return measurements, problems

    def _check_nesting(self, poses: dict[str, tuple[Detection, MarkerPose]]) -> list[str]:
        """Drop a nested marker that is not where the large marker's pose puts it.

        A second printed copy of the small marker, or a look-alike elsewhere in view, would
        otherwise be merged with the large marker as if it were the target's centre.
        """
        large = self.target.large
        if large.name not in poses or len(poses) < 2:
            return []
        _, lpose = poses[large.name]
        problems = []
        for name in [n for n in poses if n != large.name]:
            det, _ = poses[name]
            marker = self._markers[name]
            p = lpose.rotation @ (marker.offset_m - large.offset_m) + lpose.tvec_m
            if not p[2] > 0:
                continue
            expected_px = self.lens.project(p[:2] / p[2])[0]
            c = det.corners_px
            seen_x = 0.25 * (c[0, 0] + c[1, 0] + c[2, 0] + c[3, 0])
            seen_y = 0.25 * (c[0, 1] + c[1, 1] + c[2, 1] + c[3, 1])
            tolerance = max(3.0, 0.5 * quad_side_px(c))
            miss = math.hypot(seen_x - expected_px[0], seen_y - expected_px[1])
            if not miss <= tolerance:
                problems.append(
                    f"{name}: {miss:.1f} px from where marker {large.name!r} puts it "
                    f"(> {tolerance:.1f} px), rejected as not part of this target"
                )
                del poses[name]
        return problems

    # ---- tracking between frames -------------------------------------------------------

    def _update_tracks(self, poses: dict[str, tuple[Detection, MarkerPose]]) -> None:
        for name, (det, _) in poses.items():
            old = self._tracks.get(name)
            velocity = (
                det.corners_px - old.corners_px if old is not None and old.missed == 0 else None
            )
            self._tracks[name] = _Track(det.corners_px, velocity)
        for name in list(self._tracks):
            if name not in poses:
                track = self._tracks[name]
                track.missed += 1
                track.velocity_px = None
                if track.missed > _MAX_MISSED_FRAMES:
                    del self._tracks[name]
        # Where each unseen marker must be, from the best pose of this frame.
        self._predicted = {}
        if not poses:
            return
        ref_name = self.target.large.name if self.target.large.name in poses else next(iter(poses))
        ref = self._markers[ref_name]
        _, ref_pose = poses[ref_name]
        size = (self.calibration.width_px, self.calibration.height_px)
        ref_det, _ = poses[ref_name]
        for marker in self.target.markers:
            if marker.name in poses or not self.detector.could_read(marker.name, ref_det):
                continue
            local = marker.object_points_m - ref.offset_m
            quad = self.lens.project_points(local @ ref_pose.rotation.T + ref_pose.tvec_m)
            if self.detector.usable_quad(marker.name, quad, size):
                self._predicted[marker.name] = quad

    def _hints(self) -> dict[str, Hint]:
        hints: dict[str, Hint] = {}
        for name, track in self._tracks.items():
            if track.missed == 0:
                guess = track.corners_px
                if track.velocity_px is not None:  # damped: hover jitter is not a velocity
                    guess = guess + _VELOCITY_GAIN * track.velocity_px
                hints[name] = Hint(guess, tracked=True)
            else:
                hints[name] = Hint(track.corners_px, tracked=False)
        for name, quad in self._predicted.items():
            if name not in hints or not hints[name].tracked:
                hints[name] = Hint(quad, tracked=False)
        return hints


def _to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit single-channel view of a frame (BGR/BGRA converted; 16-bit scaled down)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.integer):
            info = np.iinfo(img.dtype)
            img = (img.astype(np.float64) * (255.0 / info.max)).astype(np.uint8)
        else:
            img = np.clip(np.nan_to_num(img.astype(np.float64)), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        img = cv2.cvtColor(img, code)
    if img.ndim != 2:
        raise CalibrationError(f"frame must be a grey or colour image, got shape {np.shape(image)}")
    return np.ascontiguousarray(img)
