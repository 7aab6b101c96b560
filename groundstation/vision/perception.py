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

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from groundstation import records
from groundstation.frames import CameraMount, Pose, PoseError, ceiling_target_pose
from groundstation.vision.calibration import CalibrationError, CameraCalibration
from groundstation.vision.detect import Detection, Hint, MarkerDetector, quad_side_px
from groundstation.vision.error_terms import level_from_camera, marker_error_terms
from groundstation.vision.image import INTERLACE_MODES, FrameFormatError, single_field, to_gray
from groundstation.vision.lens import Lens
from groundstation.vision.pose import (
    MarkerPose,
    PoseRejected,
    rotation_log,
    solve_marker_pose,
    solve_points_pose,
)
from groundstation.vision.settings import DetectionSettings
from groundstation.vision.small_linalg import solve_small
from groundstation.vision.target import NestedTarget

__all__ = ["CalibrationError", "FrameFormatError", "Perception", "PerceptionStats"]

#: A marker missed for more frames than this is looked for by whole-frame search only.
_MAX_MISSED_FRAMES = 2
#: Fraction of last frame's corner motion added to the prediction.
_VELOCITY_GAIN = 0.5
#: What the corner model does not know (cm, cm, cm, deg): added to each marker's covariance
#: before the two markers are compared.
_MODEL_STD = np.array([0.3, 0.3, 0.5, 0.5])
_MODEL_VAR = np.diag(np.square(_MODEL_STD))
#: Chi-square (4 degrees of freedom, 0.999) beyond which two markers disagree.
_AGREEMENT_CHI2 = 18.47
#: Corner noise floors (px): what the fit's residuals cannot show (renderer-scale model
#: error), and the refinements without residuals.
_CORNER_FLOOR_PX = 0.02
#: A pose's RMS corner residual above this (and 3x what its sigma predicts) is a misfit.
_MISFIT_PX = 0.15
_CORNER_SIGMA_PX = {"subpix": 0.25, "contour": 0.4, "none": 0.5}
#: Below this cell size (px) the corner sigma grows by this much per pixel of cell lost.
_SMALL_CELL_PX = 3.0
_SMALL_CELL_SIGMA_PX = 0.1


@dataclass
class PerceptionStats:
    """Counters since the last reset (diagnostics and the benchmark's breakdown)."""

    frames: int = 0
    #: Frames with at least one whole-frame search pass, and passes per pyramid level.
    searches: int = 0
    search_passes: dict[int, int] = field(default_factory=dict)
    #: Measured seconds of all whole-frame passes (tune ``search_cost_ms_per_mpx`` with it).
    search_time_s: float = 0.0
    #: Frames in which an expected marker was missing but its search did not fit the budget.
    searches_deferred: int = 0
    #: Frames in which a marker expected in view was missing after tracking and windows.
    expected_missing: int = 0
    #: The configured budget (modelled ms of whole-frame search per frame while tracking).
    search_budget_ms: float = 0.0
    #: Seconds the last frame spent detecting (incl. corner refinement) and solving poses.
    last_detect_s: float = 0.0
    last_pose_s: float = 0.0
    found: dict[str, int] = field(default_factory=dict)  # frames with an accepted measurement
    via: dict[str, int] = field(default_factory=dict)  # detection path of accepted measurements
    rejected: int = 0
    #: Frames in which the detector identified each marker, before the pose gate (a marker
    #: too small for an accurate pose, or only "read", counts here but not in ``found``).
    detected: dict[str, int] = field(default_factory=dict)

    @property
    def search_rate(self) -> float:
        """Fraction of frames with a whole-frame search."""
        return self.searches / self.frames if self.frames else 0.0

    @property
    def search_ms_per_pass(self) -> float:
        """Measured mean duration of one whole-frame pass (ms)."""
        n = sum(self.search_passes.values())
        return 1e3 * self.search_time_s / n if n else 0.0


@dataclass(frozen=True, slots=True)
class _Attitude:
    """One frame's attitude, as the error conversion uses it (made once per frame)."""

    r_lc: np.ndarray  # R_LC = R_LB R_BC
    gear_c_m: np.ndarray  # landing gear relative to the camera, in C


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
        interlace: str = "progressive",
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
        if interlace not in INTERLACE_MODES:
            raise ValueError(
                f"interlace {interlace!r}: expected one of {', '.join(INTERLACE_MODES)}"
            )
        #: Interlaced video: which field to detect in (``vision.image.single_field``).
        self.interlace = interlace
        self.lens = Lens(calibration)
        self.detector = MarkerDetector(self.target.markers, self.settings, self.lens)
        self._markers = {m.name: m for m in self.target.markers}
        self._local = {
            m.name: np.ascontiguousarray(m.local_object_points_m()) for m in self.target.markers
        }
        self._offsets = {
            m.name: np.ascontiguousarray(m.offset_m, np.float64).reshape(3)
            for m in self.target.markers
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
        # The renderer (a test-pattern camera) loads only for the warm-up, never in flight.
        from groundstation.vision.render import SyntheticCamera

        if self.calibration is None:
            return
        camera = SyntheticCamera(self.calibration, self.target, self.mount)
        target = ceiling_target_pose(0.0, 0.0, 2.0, 0.0)
        # Far, mid, close (small cells: the blurred-border model), overexposed (the inner-edge
        # correction), motion-blurred (long profiles).
        shots = [(0.9, 1.0, 0.0), (0.5, 1.0, 0.0), (0.25, 1.0, 0.0), (0.25, 1.0, 0.0)]
        shots += [(0.12, 1.0, 0.0), (0.6, 1.8, 0.0), (0.3, 1.0, 12.0)]
        for i, (below_m, gain, motion_px) in enumerate(shots):
            drone = Pose.from_xyz_rpy(0.01, -0.01, 2.0 - below_m, 0.0, 0.0, 10.0)
            image = camera.render(
                drone,
                target,
                rng=None,
                noise_sigma=0.0,
                exposure_gain=gain,
                motion_blur_px=(motion_px, 0.0),
            )
            self.process(
                records.Frame(image=image, capture_time_s=float(i), index=i + 1, source="warm-up")
            )
        # The occlusion fallback's N-point pose.
        obj = np.vstack([self._local[m.name] for m in self.target.markers])
        if len(obj) >= 6:
            rot, t = np.eye(3), np.array([0.0, 0.0, 1.0])
            xy = obj[:, :2] / (obj[:, 2:3] + 1.0)
            solve_points_pose(obj[2:], xy[2:], rot, t, self.lens)
        self.reset()

    def reset(self) -> None:
        """Forget every track (the next frame is searched whole) and the counters."""
        with self._lock:
            self._tracks: dict[str, _Track] = {}
            self._predicted: dict[str, np.ndarray] = {}
            self.stats = PerceptionStats(search_budget_ms=self.settings.search_budget_ms)
            self.last_problems: tuple[str, ...] = ()
            #: The detector's output of the last frame, before the pose gate.
            self.last_detections: tuple[Detection, ...] = ()
            self.detector.reset()

    # ---- one frame ---------------------------------------------------------------------

    def process(
        self, frame: records.Frame, roll_deg: float = 0.0, pitch_deg: float = 0.0
    ) -> records.FrameDetections:
        """Markers, poses and errors in one frame.

        Raises ``CalibrationError`` on a size mismatch and its ``FrameFormatError`` for an
        array type or layout the pipeline cannot take (``vision.image`` lists the rules).

        ``roll_deg`` and ``pitch_deg`` are the drone's attitude at the frame's capture time:
        they define "up" for the error and the expected facing of the target.
        """
        start = time.perf_counter()
        gray = to_gray(frame.image)
        self.calibration.check_frame(gray)
        if self.interlace != "progressive":
            gray = single_field(gray, self.interlace)
        with self._lock:
            measurements, problems = self._process(gray, frame.capture_time_s, roll_deg, pitch_deg)
            self.last_problems = tuple(problems)
            state = self._state()
        return records.FrameDetections(
            frame_index=frame.index,
            capture_time_s=frame.capture_time_s,
            measurements=tuple(measurements),
            processing_time_s=time.perf_counter() - start,
            truth=frame.truth,
            roll_deg=float(roll_deg),
            pitch_deg=float(pitch_deg),
            vision_state=state,
        )

    # ---- the state carried between frames ------------------------------------------------

    def _state(self) -> records.VisionState:
        return records.VisionState(
            tracks=tuple(
                records.CornerTrack(
                    name,
                    track.corners_px.copy(),
                    None if track.velocity_px is None else track.velocity_px.copy(),
                    track.missed,
                )
                for name, track in self._tracks.items()
            ),
            predicted=tuple(
                records.PredictedQuad(name, quad.copy()) for name, quad in self._predicted.items()
            ),
            search_credit_ms=self.detector.search_credit_ms,
            read_sigma_px=self.detector.read_sigma_px,
        )

    def restore(self, state: records.VisionState) -> None:
        """Carry on from ``state`` as if this stage had just processed the frame it came
        from (replay, at a frame the log left out). Markers this target does not have are
        ignored; the counters are kept."""
        with self._lock:
            self._tracks = {
                t.marker: _Track(
                    np.array(t.corners_px, float),
                    None if t.velocity_px is None else np.array(t.velocity_px, float),
                    int(t.missed),
                )
                for t in state.tracks
                if t.marker in self._markers
            }
            self._predicted = {
                q.marker: np.array(q.corners_px, float)
                for q in state.predicted
                if q.marker in self._markers
            }
            self.detector.restore(state.search_credit_ms, state.read_sigma_px)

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
        for level, seconds in result.search_passes:
            stats.search_passes[level] = stats.search_passes.get(level, 0) + 1
            stats.search_time_s += seconds
        stats.searches_deferred += int(result.deferred)
        stats.expected_missing += int(bool(result.expected_missing))
        problems = list(result.rejected)
        self.last_detections = tuple(result.detections.values())
        for name in result.detections:
            stats.detected[name] = stats.detected.get(name, 0) + 1
        # The attitude's rotations, once per frame: R_LC, and gravity-down in C (the facing
        # ``solve_marker_pose`` expects of a level ceiling target) is R_LC^T (0, 0, -1).
        r_lc = level_from_camera(self.mount, roll_deg, pitch_deg)
        expected = -r_lc[2]
        attitude = _Attitude(
            r_lc,
            np.ascontiguousarray(
                self.mount.rotation_bc.T @ (self.gear_b_m - self.mount.position_b_m), np.float64
            ),
        )
        poses: dict[str, tuple[Detection, MarkerPose]] = {}
        failed: dict[str, Detection] = {}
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
                failed[name] = det
                continue
            poses[name] = (det, pose)
        # A marker whose own pose failed (an occluded side makes its corners no square):
        # its visible corners with the other marker's.
        partial: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, det in failed.items():
            got = self._partial_pose(name, det, poses, expected)
            if got is not None:
                poses[name] = (det, got[0])
                partial[name] = (got[1], got[2])
                problems.append(f"{name}: pose from its visible corners and the other marker's")
        problems.extend(self._check_nesting(poses))
        stats.last_pose_s = time.perf_counter() - t1
        stats.rejected += len(problems)
        measured = {
            name: self._measure(name, det, pose, partial.get(name), capture_time_s, attitude)
            for name, (det, pose) in poses.items()
        }
        disagreement = self._check_agreement(measured)
        for name in [n for n in poses if n not in measured and n not in partial]:
            # Rejected as the doubtful one of two that disagree: its visible part may agree.
            det = poses[name][0]
            got = self._partial_pose(name, det, {n: poses[n] for n in measured}, expected)
            if got is not None:
                m = self._measure(name, det, got[0], (got[1], got[2]), capture_time_s, attitude)
                if not self._check_agreement({**measured, name: m}):
                    measured[name] = m
                    poses[name] = (det, got[0])
                    disagreement.append(f"{name}: pose from its visible corners instead")
        problems.extend(disagreement)
        stats.rejected += len(disagreement)
        measurements = []
        for name, m in measured.items():
            det, _ = poses[name]
            measurements.append(m)
            stats.found[name] = stats.found.get(name, 0) + 1
            stats.via[det.via] = stats.via.get(det.via, 0) + 1
        self._update_tracks({n: poses[n] for n in measured})
        return measurements, problems

    def _measure(
        self,
        name: str,
        det: Detection,
        pose: MarkerPose,
        points: tuple[np.ndarray, np.ndarray] | None,
        capture_time_s: float,
        attitude: _Attitude,
    ) -> records.MarkerMeasurement:
        """The measurement of one posed marker, with its propagated covariance.

        ``points`` (object points, normalised image points) when the pose came from part of
        the marker and the other marker's corners. A pose whose corners fit worse than
        their uncertainty says (an occluded side, a bent print) gets its corner sigma
        raised to what the residual shows, so it counts less.
        """
        marker = self._markers[name]
        quality = corner_quality(det, marker.cells)
        if points is None:
            obj = self._local[name]
            corners_n = (
                det.corners_n if det.corners_n is not None else self.lens.undistort(det.corners_px)
            )
            dof = 2.0  # 8 coordinates, 6 pose parameters
            count = 4.0
        else:
            obj, corners_n = points
            quality = dataclasses.replace(quality, refined="partial")
            count = float(len(obj))
            dof = 2.0 * count - 6.0
        # Expected RMS corner residual is sigma * sqrt(dof / (2 n)).
        expected_rms = quality.corner_sigma_px * math.sqrt(dof / (2.0 * count))
        # Only a clear misfit (an occluded side, a bent print), not the scatter of a residual
        # with two degrees of freedom, raises the sigma.
        if pose.reprojection_error_px > max(3.0 * expected_rms, _MISFIT_PX):
            sigma = pose.reprojection_error_px * math.sqrt(2.0 * count / dof)
            quality = dataclasses.replace(
                quality, corner_sigma_px=max(quality.corner_sigma_px, sigma)
            )
        lens = self.lens
        err, tilt_deg, cov = marker_error_terms(
            np.ascontiguousarray(obj, np.float64).reshape(-1, 3),
            np.ascontiguousarray(pose.rotation, np.float64),
            np.ascontiguousarray(pose.tvec_m, np.float64).reshape(3),
            np.ascontiguousarray(corners_n, np.float64).reshape(-1, 2),
            float(quality.corner_sigma_px),
            lens.k,
            lens.d,
            lens.r_max,
            lens.fisheye,
            self._offsets[name],
            attitude.r_lc,
            attitude.gear_c_m,
        )
        return records.MarkerMeasurement(
            marker=name,
            dictionary=marker.dictionary,
            id=marker.id,
            corners_px=det.corners_px,
            rvec=pose.rvec,
            tvec_m=pose.tvec_m,
            reprojection_error_px=pose.reprojection_error_px,
            error=PoseError(float(err[0]), float(err[1]), float(err[2]), float(err[3])),
            vision_tilt_deg=float(tilt_deg),
            capture_time_s=capture_time_s,
            covariance=cov if np.isfinite(cov).all() else None,
            quality=quality,
        )

    def _partial_pose(
        self,
        name: str,
        det: Detection,
        poses: dict[str, tuple[Detection, MarkerPose]],
        expected_normal_c: np.ndarray,
    ) -> tuple[MarkerPose, np.ndarray, np.ndarray] | None:
        """Pose of marker ``name`` from two of its corners (one whole side) and another
        posed marker's four corners: the best of the four "one side hidden" hypotheses.

        WHY: an object over one side of the large marker (a prop guard, a mount, a shadow
        edge) moves that side's edge, and the four corners no longer make a square: its own
        pose is rejected, or biased by centimetres. The two corners of the opposite side and
        the small marker's corners still fix the pose, with the large marker's baseline.
        Returns (pose, object points, normalised image points) or None.
        """
        if det.refined != "edges" or det.corners_n is None:
            return None
        others = [
            (n, d, p)
            for n, (d, p) in poses.items()
            if n != name and d.refined == "edges" and d.corners_n is not None
        ]
        if not others:
            return None
        other_name, other_det, other_pose = others[0]
        marker = self._markers[name]
        other = self._markers[other_name]
        own = self._local[name]
        other_pts = other.object_points_m - marker.offset_m
        rot0 = other_pose.rotation
        t0 = other_pose.tvec_m + rot0 @ (marker.offset_m - other.offset_m)
        best: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        for j in range(4):
            keep = [i for i in range(4) if i not in (j, (j + 1) % 4)]
            obj = np.vstack([own[keep], other_pts])
            xy = np.vstack([det.corners_n[keep], np.asarray(other_det.corners_n)])
            rot, t, rms = solve_points_pose(obj, xy, rot0, t0, self.lens)
            if best is None or rms < best[0]:
                best = (rms, rot, t, obj, xy)
        assert best is not None
        rms, rot, t, obj, xy = best
        limit = 0.5 * self.settings.max_reprojection_error_px
        if not (rms <= limit and t[2] > 0):
            return None
        normal = np.asarray(expected_normal_c, float)
        cos = float(rot[:, 2] @ normal / max(float(np.linalg.norm(normal)), 1e-12))
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
        if tilt > self.settings.max_tilt_from_up_deg:
            return None
        return MarkerPose(rotation_log(rot), t, rot, rms, math.inf, tilt), obj, xy

    def _check_agreement(self, measured: dict[str, records.MarkerMeasurement]) -> list[str]:
        """Drop the less certain of two markers whose errors disagree beyond their
        uncertainties (chi-square on the 4-vector difference; ``MODEL_STD`` added to each
        covariance for what the corner model does not know)."""
        if len(measured) < 2:
            return []
        (na, a), (nb, b) = list(measured.items())[:2]
        if a.covariance is None or b.covariance is None:
            return []
        diff = a.error.as_array() - b.error.as_array()
        diff[3] = (diff[3] + 180.0) % 360.0 - 180.0
        s_mat = a.covariance + b.covariance + _MODEL_VAR
        d2 = float(diff @ solve_small(s_mat, diff))  # NaN if singular: no verdict
        if not d2 > _AGREEMENT_CHI2:
            return []
        worse = na if np.trace(a.covariance[:3, :3]) >= np.trace(b.covariance[:3, :3]) else nb
        other = nb if worse == na else na
        del measured[worse]
        message = (
            f"{worse}: disagrees with {other!r} beyond both uncertainties (chi-square "
            f"{d2:.1f} > {_AGREEMENT_CHI2:g}; position differs by "
            f"{float(np.linalg.norm(diff[:3])):.2f} cm), rejected as the less certain"
        )
        return [message]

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


def corner_quality(det: Detection, cells: int) -> records.MeasurementQuality:
    """A 1-sigma corner error for ``det`` (a marker ``cells`` cells across, border included)
    from what its edge fit measured.

    The fit's own scatter (worst side's RMS residual over the square root of its inlier
    count, doubled for the end of a line fitted over the middle of a side), plus model terms
    that residuals cannot show: a floor, blur wider than a pixel (the edge model is less
    exact), cells under 3 px (the printed-border model's profiles then span few pixels and
    its residuals stay small while the sides' angles err: 0.05-0.1 px worst corner at 2 px
    cells on rendered frames, more on real ones), clipped profiles (located through the
    dilation correction) and occluded or glared stretches of a side (fewer inliers: the
    robust fit may have kept a wrong part).
    """
    side = quad_side_px(det.corners_px)
    fit = det.fit
    if det.refined != "edges" or fit is None:
        sigma = _CORNER_SIGMA_PX.get(det.refined, 0.5)
        return records.MeasurementQuality(
            sigma, side, math.nan, math.nan, math.nan, math.nan, det.refined
        )
    cell_px = side / cells
    profiles = min(16.0, max(6.0, side // 2))
    count = max(3.0, fit.inliers * profiles) if math.isfinite(fit.inliers) else 3.0
    residual = fit.residual_px if math.isfinite(fit.residual_px) else 0.1
    blur = fit.blur_px if math.isfinite(fit.blur_px) else 1.5
    missing = 1.0 - fit.inliers if math.isfinite(fit.inliers) else 0.5
    variance = (
        (2.0 * residual / math.sqrt(count)) ** 2
        + _CORNER_FLOOR_PX**2
        + (0.03 * max(0.0, blur - 1.0)) ** 2
        + (_SMALL_CELL_SIGMA_PX * max(0.0, _SMALL_CELL_PX - cell_px)) ** 2
        + (0.1 * fit.clipped) ** 2
        + (0.3 * missing) ** 2
    )
    return records.MeasurementQuality(
        math.sqrt(variance), side, residual, fit.inliers, fit.clipped, fit.blur_px, "edges"
    )
