"""Perception benchmark: accuracy, detection range, speed and corner accuracy (issue 2).

Renders the nested target with the package's synthetic camera through the profile's
wide-angle lens (fisheye model, 110 deg HFOV) and runs the real ``Perception`` on it, frame
after frame as in flight (tracking state carried between frames). Prints tables; ``--json
FILE`` also writes every figure.

* accuracy: the paper's Table I positions and Table II headings plus tilted poses out to
  120 cm; 100 frames each with sensor noise, blur, exposure changes and a hovering wobble
  (position and attitude), the attitude passed to ``process`` as the state estimate would.
  Errors are the merged, unfiltered error (stage rule and weights of ``estimate``) minus the
  true error of each frame. Goal per frame: |position error| <= max(0.3 cm, 0.5 % of range)
  and |heading error| <= 1.5 deg.
* range: straight under the target at lens-to-target distances 6-300 cm; per marker, the
  fraction of frames in which the shipped ``Perception`` detects it (identified, at the right
  place, before the pose gate) and accepts it (a measurement that passed the pose gate), the
  detected fraction for the naive baseline on the same frames, and the farthest (nearest)
  distance with >= 95 %.
* speed: a 10 s approach from 150 cm to 10 cm at 30 fps, repeated; per frame detect+pose of
  ``Perception`` vs the naive baseline (one ``detectMarkers`` per dictionary on the full
  frame with OpenCV's defaults, then IPPE on the configured markers), interleaved in one
  run on one pinned core with ``cv2.setNumThreads(1)``.
* corners: corner error against the renderer's true corners, with the edge fit (ours) and
  with cornerSubPix, and the resulting depth and lateral error of the marker pose.

The renderer's own edges sit within 0.021 px (worst per-edge mean) of the lens model at its
default supersample 1 and 0.009 px at 4 (``benchmarks/render.py``); accuracy and corner
figures render at supersample 4 (``--supersample``) so that what is measured is ours.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from groundstation import records
from groundstation.estimation.merge import merge_pair
from groundstation.frames import (
    Pose,
    ceiling_target_pose,
    matrix_to_rpy,
    rot_z,
    rpy_to_matrix,
    true_error,
)
from groundstation.profile import PROFILES_DIR, load_profile
from groundstation.vision.calibration import load_calibration
from groundstation.vision.perception import Perception
from groundstation.vision.render import SyntheticCamera
from groundstation.vision.settings import DetectionSettings
from groundstation.vision.target import NestedTarget, aruco_dictionary

TABLE_I = [(0, 0, 24), (4, 6, 16), (5, -7, 11), (-10, 11, 7), (-6, -3, 18)]
TABLE_II = [175, -165, 125, -90, 30, -15, 5, 1]
#: Own poses: (e_x, e_y, e_z cm, e_psi deg, roll, pitch deg).
OWN = [
    (8, -6, 35, 60, 4, -3),
    (-12, 9, 50, -120, -5, 6),
    (15, 10, 70, 150, 8, 0),
    (0, -20, 90, -30, 3, -8),
    (20, 0, 105, 95, -6, 4),
    (-18, -15, 120, -175, 5, 5),
    (0, 0, 120, 0, 0, 0),
]
CEILING_Z_M = 2.5
TARGET_YAW_DEG = 35.0
FPS = 30.0
NOISE = {"noise_sigma": 2.5}


@dataclass
class Scene:
    profile: object
    camera: SyntheticCamera
    target: Pose
    gear: np.ndarray

    def drone(self, ex, ey, ez, psi, roll=0.0, pitch=0.0, wobble=None) -> Pose:
        """The drone whose true error is (ex, ey, ez cm, psi deg), plus a hover wobble."""
        yaw = TARGET_YAW_DEG - psi
        dx = np.zeros(3)
        if wobble is not None:
            t, phase = wobble
            dx = 0.002 * np.sin(2 * math.pi * np.array([0.7, 0.9, 0.5]) * t + phase[:3])
            roll += 0.5 * math.sin(2 * math.pi * 1.1 * t + phase[3])
            pitch += 0.5 * math.sin(2 * math.pi * 0.8 * t + phase[4])
            yaw += 0.3 * math.sin(2 * math.pi * 0.6 * t + phase[5])
        rotation = rpy_to_matrix(roll, pitch, yaw)
        gear_w = (
            self.target.position_m
            - rot_z(math.radians(yaw)) @ (np.array([ex, ey, ez]) / 100.0)
            + dx
        )
        return Pose(gear_w - rotation @ self.gear, rotation)

    def render(self, drone: Pose, rng: np.random.Generator) -> np.ndarray:
        return self.camera.render(
            drone,
            self.target,
            rng=rng,
            noise_sigma=NOISE["noise_sigma"],
            blur_sigma_px=float(rng.uniform(0.5, 0.9)),
            exposure_gain=float(rng.uniform(0.85, 1.15)),
        )


def make_scene(calibration_path: Path, supersample: int) -> Scene:
    profile = load_profile()
    camera = SyntheticCamera(
        load_calibration(calibration_path),
        NestedTarget.from_settings(profile.target),
        profile.camera.mount.camera_mount(),
        supersample=supersample,
    )
    return Scene(
        profile,
        camera,
        ceiling_target_pose(0.3, -0.2, CEILING_Z_M, TARGET_YAW_DEG),
        np.asarray(profile.gear.position_m, float),
    )


def _variances(by: dict, rule: str):
    """Both measurements' own variances per axis, when the profile merges by uncertainty
    (the merged, unfiltered error of one frame: the measurement covariance is its variance)."""
    if rule != "uncertainty" or "large" not in by or "small" not in by:
        return None
    covs = [by[n].covariance for n in ("large", "small")]
    if any(c is None for c in covs):
        return None
    return tuple(np.diag(c) for c in covs)


def make_perception(scene: Scene, detection: DetectionSettings | None = None) -> Perception:
    """Perception from its parts, as the composition layer builds it."""
    return Perception(
        calibration=scene.camera.calibration,
        target=scene.camera.target,
        mount=scene.camera.mount,
        gear_b_m=scene.gear,
        detection=detection or scene.profile.detection,
    )


def wrap(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


# ---- accuracy ----------------------------------------------------------------------------


def accuracy_row(
    scene: Scene, perception: Perception, label: str, pose, frames: int, seed: int
) -> dict:
    ex, ey, ez, psi, roll, pitch = pose
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * math.pi, 6)
    views = scene.camera.marker_views(scene.drone(*pose), scene.target, margin_px=1.0)
    in_view = [n for n, v in views.items() if v.fully_inside]
    rng_cm = math.sqrt(ex * ex + ey * ey + ez * ez)
    bound = max(0.3, 0.005 * rng_cm)
    row = {
        "pose": label,
        "error_cm_deg": [ex, ey, ez, psi],
        "attitude_deg": [roll, pitch],
        "range_cm": round(rng_cm, 2),
        "in_view": in_view,
        "frames": frames,
        "bound_cm": round(bound, 3),
    }
    if not in_view:
        row.update(out_of_fov=True, detected=0)
        return row
    perception.reset()
    merged, per_marker, stages = [], {}, []
    weights = scene.profile.estimation.weights
    for k in range(frames):
        drone = scene.drone(*pose, wobble=(k / FPS, phase))
        truth = true_error(drone, scene.target, scene.gear)
        r, p, _ = matrix_to_rpy(drone.rotation)
        out = perception.process(records.Frame(scene.render(drone, rng), k / FPS, k), r, p)
        by = out.by_marker()
        for name, m in by.items():
            per_marker.setdefault(name, []).append(m.error.as_array() - truth.as_array())
        stage, err = merge_pair(
            by["large"].error if "large" in by else None,
            by["small"].error if "small" in by else None,
            weights,
            _variances(by, scene.profile.estimation.merge_rule),
        )
        stages.append(stage)
        if err is not None:
            merged.append(err.as_array() - truth.as_array())
    row["detected"] = len(merged)
    row["stages"] = {
        str(s): stages.count(s) for s in sorted(set(stages), key=lambda s: (s is None, s))
    }
    if merged:
        e = np.array(merged)
        e[:, 3] = wrap(e[:, 3])
        pos = np.linalg.norm(e[:, :3], axis=1)
        row.update(
            mean=np.round(e.mean(axis=0), 3).tolist(),
            p2p=np.round(np.ptp(e, axis=0), 3).tolist(),
            max_abs=np.round(np.abs(e).max(axis=0), 3).tolist(),
            max_pos_cm=round(float(pos.max()), 3),
            max_psi_deg=round(float(np.abs(e[:, 3]).max()), 3),
            goal_met=bool(
                pos.max() <= bound and np.abs(e[:, 3]).max() <= 1.5 and len(merged) == frames
            ),
        )
    row["per_marker"] = {}
    for name, errs in per_marker.items():
        e = np.array(errs)
        e[:, 3] = wrap(e[:, 3])
        row["per_marker"][name] = {
            "frames": len(e),
            "mean": np.round(e.mean(axis=0), 3).tolist(),
            "p2p": np.round(np.ptp(e, axis=0), 3).tolist(),
            "max_pos_cm": round(float(np.linalg.norm(e[:, :3], axis=1).max()), 3),
        }
    return row


def run_accuracy(frames: int, supersample: int, quick: bool) -> dict:
    out = {}
    for lens_name, path, poses in (
        ("fisheye", PROFILES_DIR / "calibration/fpv_wide_640x480.yaml", None),
        ("standard", PROFILES_DIR / "calibration/fpv_wide_640x480_rational.yaml", "table1"),
    ):
        scene = make_scene(path, supersample)
        perception = make_perception(scene)
        rows = []
        plan = [(f"T1 ({x},{y},{z})", (x, y, z, 0, 0, 0)) for x, y, z in TABLE_I]
        if poses is None:
            plan += [(f"T2 psi {h}", (0, 0, 24, h, 0, 0)) for h in TABLE_II]
            plan += [
                (f"own ({x},{y},{z}) psi {h} att ({r},{p})", (x, y, z, h, r, p))
                for x, y, z, h, r, p in OWN
            ]
        n = frames if poses is None else max(10, frames // 3)
        if quick:
            plan = plan[::3]
        for i, (label, pose) in enumerate(plan):
            rows.append(accuracy_row(scene, perception, label, pose, n, seed=100 + i))
            print(f"  accuracy [{lens_name}] {label}: done", file=sys.stderr)
        out[lens_name] = rows
    return out


# ---- detection range ---------------------------------------------------------------------


class Baseline:
    """The naive detector: one full-dictionary detectMarkers per dictionary, whole frame."""

    def __init__(self, scene: Scene):
        self.markers = scene.camera.target.markers
        self.detectors = [
            cv2.aruco.ArucoDetector(aruco_dictionary(m.dictionary)) for m in self.markers
        ]
        cal = scene.camera.calibration
        self.k, self.d, self.fisheye = cal.camera_matrix, cal.dist_coeffs, cal.is_fisheye

    def detect(self, gray: np.ndarray) -> dict[str, np.ndarray]:
        found = {}
        for m, det in zip(self.markers, self.detectors):
            corners, ids, _ = det.detectMarkers(gray)
            if ids is not None:
                for c, i in zip(corners, ids.ravel()):
                    if int(i) == m.id:
                        found[m.name] = c.reshape(4, 2)
        return found

    def detect_and_pose(self, gray: np.ndarray) -> dict[str, tuple]:
        poses = {}
        for name, c in self.detect(gray).items():
            m = next(mm for mm in self.markers if mm.name == name)
            if self.fisheye:
                xy = cv2.fisheye.undistortPoints(
                    c.reshape(-1, 1, 2).astype(np.float64), self.k, self.d
                )
                ok, rv, tv = cv2.solvePnP(
                    m.local_object_points_m(), xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
            else:
                ok, rv, tv = cv2.solvePnP(
                    m.local_object_points_m(), c, self.k, self.d, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
            if ok:
                poses[name] = (rv, tv)
        return poses


RANGE_BANDS_CM = [(5, 15), (15, 30), (30, 60), (60, 100), (100, 150), (150, 200), (200, 301)]


def _correct(corners_px: np.ndarray, truth_px: np.ndarray) -> bool:
    """A detection is of the right marker at the right place: every corner within
    max(1.5 px, 10 % of the side) of the rendered truth (a misplaced 'detection' is not one)."""
    side = float(np.mean(np.linalg.norm(np.roll(truth_px, -1, axis=0) - truth_px, axis=1)))
    err = float(np.abs(np.asarray(corners_px, float).reshape(4, 2) - truth_px).max())
    return err <= max(1.5, 0.1 * side)


def run_range(frames: int, supersample: int, quick: bool) -> dict:
    """Per distance: frames in which each marker is detected (identified at the right place,
    before the pose gate) and accepted (a measurement the pipeline gets), by the shipped
    ``Perception``, and detected by the naive baseline, on the same frames."""
    scene = make_scene(PROFILES_DIR / "calibration/fpv_wide_640x480.yaml", supersample)
    perception = make_perception(scene)
    baseline = Baseline(scene)
    lens_z = scene.profile.camera.mount.position_m[2]
    offset_cm = (scene.gear[2] - lens_z) * 100.0  # e_z = lens distance - (gear above lens)
    distances = list(range(6, 40, 2)) + list(range(40, 150, 10)) + list(range(150, 301, 10))
    if quick:
        distances = distances[::3]
    rows = []
    names = [m.name for m in scene.camera.target.markers]
    keys = ("detected", "accepted", "baseline")
    for i, d in enumerate(distances):
        rng = np.random.default_rng(500 + i)
        phase = rng.uniform(0, 2 * math.pi, 6)
        psi = float(rng.uniform(-180, 180))
        perception.reset()
        counts = {key: {n: 0 for n in names} for key in keys}
        misplaced = {"ours": 0, "baseline": 0}
        via: dict[str, int] = {}
        for k in range(frames):
            drone = scene.drone(0.5, -0.5, d - offset_cm, psi, wobble=(k / FPS, phase))
            r, p, _ = matrix_to_rpy(drone.rotation)
            img = scene.render(drone, rng)
            truth = scene.camera.marker_corners_px(drone, scene.target)
            out = perception.process(records.Frame(img, k / FPS, k), r, p)
            for det in perception.last_detections:
                if _correct(det.corners_px, truth[det.marker]):
                    counts["detected"][det.marker] += 1
                    key = f"{det.marker}:{det.via}"
                    via[key] = via.get(key, 0) + 1
                else:
                    misplaced["ours"] += 1
            for n in out.by_marker():
                counts["accepted"][n] += 1
            for n, c in baseline.detect(img).items():
                if _correct(c, truth[n]):
                    counts["baseline"][n] += 1
                else:
                    misplaced["baseline"] += 1
        rows.append(
            {
                "distance_cm": d,
                **{k: {n: v / frames for n, v in c.items()} for k, c in counts.items()},
                "misplaced": misplaced,
                "detected_via": via,
            }
        )
    summary = {}
    for n in names:
        for key in keys:
            ok = [r["distance_cm"] for r in rows if r[key][n] >= 0.95]
            summary[f"{n}_{key}"] = {
                "nearest_cm": min(ok) if ok else None,
                "farthest_cm": max(ok) if ok else None,
            }
    bands = []
    for lo, hi in RANGE_BANDS_CM:
        sel = [r for r in rows if lo <= r["distance_cm"] < hi]
        if not sel:
            continue
        band = {"band_cm": [lo, hi - 1 if hi == 301 else hi]}
        for key in keys:
            band[key] = {n: round(float(np.mean([r[key][n] for r in sel])), 3) for n in names}
        # The criterion: markers correctly identified per frame, ours vs the baseline.
        band["detected_no_worse"] = all(
            band["detected"][n] >= band["baseline"][n] - 1e-9 for n in names
        )
        bands.append(band)
    return {
        "frames_per_distance": frames,
        "rows": rows,
        "summary": summary,
        "bands": bands,
        "misplaced": {k: sum(r["misplaced"][k] for r in rows) for k in ("ours", "baseline")},
        "distance": "lens to target centre along the optical axis",
    }


# ---- speed -------------------------------------------------------------------------------


def approach_sequence(scene: Scene, n: int, seed: int) -> list[tuple[np.ndarray, float, float]]:
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * math.pi, 6)
    frames = []
    for k in range(n):
        s = k / (n - 1)
        ez = 150.0 + (10.0 - 150.0) * s
        ex, ey = 25.0 * (1 - s) * math.cos(3 * s), -20.0 * (1 - s) * math.sin(2 * s)
        psi = 120.0 - 150.0 * s
        roll, pitch = 4.0 * math.sin(5 * s), -3.0 * math.cos(4 * s)
        drone = scene.drone(ex, ey, ez, psi, roll, pitch, wobble=(k / FPS, phase))
        r, p, _ = matrix_to_rpy(drone.rotation)
        frames.append((scene.render(drone, rng), r, p))
    return frames


def run_speed(repeats: int, quick: bool) -> dict:
    cv2.setNumThreads(1)
    pinned = None
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        pinned = cpus[-1]
        os.sched_setaffinity(0, {pinned})
    scene = make_scene(PROFILES_DIR / "calibration/fpv_wide_640x480.yaml", 1)
    perception = make_perception(scene)
    baseline = Baseline(scene)
    seq = approach_sequence(scene, 100 if quick else 300, seed=7)
    # Warm-up outside the timing: the first call loads the compiled kernels from numba's
    # on-disk cache (~0.5 s once per process; a first run ever compiles them, ~20 s), and
    # warm_up runs every detection path once (three frames of this sequence reach only some:
    # a kernel first met in the timed loop put its compile into the mean).
    perception.warm_up()  # ends with reset(): no track or counter carries over
    for img, r, p in seq[:3]:
        perception.process(records.Frame(img, 0.0, 0), r, p)
        baseline.detect_and_pose(img)
    load_before = os.getloadavg()
    ours_dp, ours_full, base = [], [], []
    found = {"ours": {}, "ours_detected": {}, "baseline": {}}
    for rep in range(repeats):
        perception.reset()
        for k, (img, r, p) in enumerate(seq):
            f = records.Frame(img, k / FPS, k)
            order = (0, 1) if k % 2 == 0 else (1, 0)
            for which in order:
                if which == 0:
                    out = perception.process(f, r, p)
                    st = perception.stats
                    ours_dp.append(st.last_detect_s + st.last_pose_s)
                    ours_full.append(out.processing_time_s)
                    if rep == 0:
                        for n in out.by_marker():
                            found["ours"][n] = found["ours"].get(n, 0) + 1
                        for det in perception.last_detections:
                            found["ours_detected"][det.marker] = (
                                found["ours_detected"].get(det.marker, 0) + 1
                            )
                else:
                    t0 = time.perf_counter()
                    poses = baseline.detect_and_pose(img)
                    base.append(time.perf_counter() - t0)
                    if rep == 0:
                        for n in poses:
                            found["baseline"][n] = found["baseline"].get(n, 0) + 1
    load_after = os.getloadavg()
    ours_dp_ms, ours_full_ms, base_ms = (np.array(x) * 1000 for x in (ours_dp, ours_full, base))
    med = float(np.median(ours_dp_ms))
    return {
        "frames": len(seq),
        "repeats": repeats,
        "pinned_cpu": pinned,
        "opencv_threads": cv2.getNumThreads(),
        "median_ms": round(med, 4),
        "p99_ms": round(float(np.percentile(ours_dp_ms, 99)), 4),
        "mean_ms": round(float(ours_dp_ms.mean()), 4),
        "process_median_ms": round(float(np.median(ours_full_ms)), 4),
        "process_p99_ms": round(float(np.percentile(ours_full_ms, 99)), 4),
        "baseline_median_ms": round(float(np.median(base_ms)), 4),
        "baseline_p99_ms": round(float(np.percentile(base_ms, 99)), 4),
        "baseline_mean_ms": round(float(base_ms.mean()), 4),
        "speedup_vs_baseline": round(float(np.median(base_ms)) / med, 2),
        "speedup_mean_vs_baseline": round(float(base_ms.mean() / ours_dp_ms.mean()), 2),
        "speedup_process_vs_baseline": round(
            float(np.median(base_ms) / np.median(ours_full_ms)), 2
        ),
        "frames_with_marker": found,
        "search_frames": perception.stats.searches,
        "via": dict(perception.stats.via),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in load_after],
    }


# ---- corners -----------------------------------------------------------------------------


def run_corners(frames: int, supersample: int) -> dict:
    scene = make_scene(PROFILES_DIR / "calibration/fpv_wide_640x480.yaml", supersample)
    lens_z = scene.profile.camera.mount.position_m[2]
    offset_cm = (scene.gear[2] - lens_z) * 100.0
    rows = []
    for name, d in (
        ("large", 50),
        ("large", 115),
        ("large", 150),
        ("small", 15),
        ("small", 25),
        ("small", 30),
    ):
        for method in ("edges", "subpix"):
            per = make_perception(
                scene, DetectionSettings(corner_refinement=method, min_pose_cell_px=0.0)
            )
            rng = np.random.default_rng(900 + d)
            phase = rng.uniform(0, 2 * math.pi, 6)
            errs, inward, dz, dlat = [], [], [], []
            for k in range(frames):
                drone = scene.drone(1.0, -1.0, d - offset_cm, 25.0, wobble=(k / FPS, phase))
                r, p, _ = matrix_to_rpy(drone.rotation)
                out = per.process(records.Frame(scene.render(drone, rng), k / FPS, k), r, p)
                m = out.by_marker().get(name)
                if m is None:
                    continue
                truth = scene.camera.marker_corners_px(drone, scene.target)[name]
                c = truth.mean(axis=0)
                u = (c - truth) / np.linalg.norm(c - truth, axis=1, keepdims=True)
                errs.append(np.linalg.norm(m.corners_px - truth, axis=1))
                inward.append(np.sum((m.corners_px - truth) * u, axis=1))
                r_ct, t_ct = scene.camera.target_in_camera(drone, scene.target)
                mk = scene.camera.target.by_name(name)
                t_true = r_ct @ mk.offset_m + t_ct
                dz.append((m.tvec_m[2] - t_true[2]) * 1000)
                dlat.append(np.hypot(*(m.tvec_m[:2] - t_true[:2])) * 1000)
            if not errs:
                rows.append({"marker": name, "distance_cm": d, "method": method, "frames": 0})
                continue
            e, inw = np.array(errs), np.array(inward)
            rows.append(
                {
                    "marker": name,
                    "distance_cm": d,
                    "method": method,
                    "frames": len(e),
                    "side_px": round(
                        float(
                            np.mean(
                                [
                                    scene.camera.marker_views(
                                        scene.drone(1.0, -1.0, d - offset_cm, 25.0), scene.target
                                    )[name].side_px
                                ]
                            )
                        ),
                        1,
                    ),
                    "corner_rms_px": round(float(np.sqrt(np.mean(e**2))), 4),
                    "corner_inward_bias_px": round(float(inw.mean()), 4),
                    "depth_error_mean_mm": round(float(np.mean(dz)), 3),
                    "depth_error_std_mm": round(float(np.std(dz)), 3),
                    "lateral_error_rms_mm": round(float(np.sqrt(np.mean(np.square(dlat)))), 3),
                }
            )
        print(f"  corners {name} {d} cm: done", file=sys.stderr)
    # The physical limit the issue quotes: 0.1 px Gaussian corner noise, large marker, 115 cm.
    cal = scene.camera.calibration
    from groundstation.vision.lens import Lens
    from groundstation.vision.pose import solve_marker_pose

    lens = Lens(cal)
    mk = scene.camera.target.large
    r = np.diag([1.0, -1.0, -1.0])
    t = np.array([0.0, 0.0, 1.15])
    clean = lens.project_points(mk.local_object_points_m() @ r.T + t)
    rng = np.random.default_rng(1)
    depth = []
    for _ in range(2000):
        pose = solve_marker_pose(
            clean + rng.normal(0, 0.1, clean.shape),
            mk.local_object_points_m(),
            lens,
            np.array([0.0, 0.0, -1.0]),
            5.0,
        )
        depth.append((pose.tvec_m[2] - t[2]) * 1000)
    return {"rows": rows, "limit_0p1px_large_115cm_depth_std_mm": round(float(np.std(depth)), 3)}


# ---- printing ----------------------------------------------------------------------------


def _fmt(v, w=6, d=2):
    return f"{v:{w}.{d}f}"


def print_report(res: dict) -> None:
    if "accuracy" in res:
        for lens, rows in res["accuracy"].items():
            print(
                f"\nAccuracy, {lens} lens model (merged error minus truth; mean / peak-to-peak; cm, deg)"
            )
            print(
                f"{'pose':44s} {'view':11s} {'det':>7s} {'mean x y z psi':>27s} {'p2p x y z psi':>27s} "
                f"{'max|dp|':>7s} {'bound':>5s} goal"
            )
            for r in rows:
                view = "+".join(r["in_view"]) or "none"
                if r.get("out_of_fov"):
                    print(
                        f"{r['pose']:44s} {'OUT OF FOV':11s} {'-':>7s}   (no marker wholly inside the lens's field of view)"
                    )
                    continue
                if "mean" not in r:
                    print(
                        f"{r['pose']:44s} {view:11s} {r['detected']:>3d}/{r['frames']:<3d} nothing detected"
                    )
                    continue
                mean = " ".join(_fmt(v, 6, 2) for v in r["mean"])
                p2p = " ".join(_fmt(v, 6, 2) for v in r["p2p"])
                print(
                    f"{r['pose']:44s} {view:11s} {r['detected']:>3d}/{r['frames']:<3d} {mean} {p2p} "
                    f"{r['max_pos_cm']:7.3f} {r['bound_cm']:5.2f} {'yes' if r['goal_met'] else 'NO'}"
                )
    if "range" in res:
        rg = res["range"]
        print(
            f"\nDetection range ({rg['frames_per_distance']} frames per distance; {rg['distance']})"
        )
        s = rg["summary"]
        for n in ("large", "small"):
            if f"{n}_detected" not in s:
                continue
            span = {
                k: f"{s[f'{n}_{k}']['nearest_cm']}-{s[f'{n}_{k}']['farthest_cm']} cm"
                for k in ("detected", "accepted", "baseline")
            }
            print(
                f"  {n:5s}: ours detected {span['detected']}, accepted {span['accepted']}; "
                f"baseline detected {span['baseline']} (>= 95 % of frames)"
            )
        print(
            "  rate per band, large/small. detected = identified at the right place (corners within"
        )
        print(
            "  max(1.5 px, 10 % of the side) of the truth), the criterion for ours and the baseline alike;"
        )
        print(
            "  accepted = also passed the pose gate (min_pose_cell_px etc.): what the pipeline gets"
        )
        print(
            f"  {'band cm':>10s}  {'ours detected':>13s}  {'baseline':>13s}  {'ours accepted':>13s}  detected no worse"
        )
        for b in rg["bands"]:
            o, dc, bl = b["accepted"], b["detected"], b["baseline"]
            print(
                f"  {b['band_cm'][0]:>4d}-{b['band_cm'][1]:<5d}  {dc.get('large', 0):6.2f}/{dc.get('small', 0):<6.2f}  "
                f"{bl.get('large', 0):6.2f}/{bl.get('small', 0):<6.2f}  {o.get('large', 0):6.2f}/{o.get('small', 0):<6.2f}  "
                f"{'yes' if b['detected_no_worse'] else 'NO'}"
            )
        print(
            f"  misplaced detections (not counted above): ours {rg['misplaced']['ours']}, "
            f"baseline {rg['misplaced']['baseline']}"
        )
    if "speed" in res:
        sp = res["speed"]
        print(
            f"\nSpeed per 640x480 frame, one core (cpu {sp['pinned_cpu']}, OpenCV threads {sp['opencv_threads']}), "
            f"{sp['frames']} frames x {sp['repeats']}"
        )
        print(
            f"  ours detect+pose : median {sp['median_ms']:.3f} ms  p99 {sp['p99_ms']:.3f} ms  mean {sp['mean_ms']:.3f} ms"
        )
        print(
            f"  ours process()   : median {sp['process_median_ms']:.3f} ms  p99 {sp['process_p99_ms']:.3f} ms "
            f"(adds error conversion and records)"
        )
        print(
            f"  naive baseline   : median {sp['baseline_median_ms']:.3f} ms  p99 {sp['baseline_p99_ms']:.3f} ms  "
            f"mean {sp['baseline_mean_ms']:.3f} ms"
        )
        print(
            f"  speed-up (median): {sp['speedup_vs_baseline']:.1f}x detect+pose, "
            f"{sp['speedup_process_vs_baseline']:.1f}x whole process(); mean {sp['speedup_mean_vs_baseline']:.1f}x"
        )
        fw = sp["frames_with_marker"]
        print(
            f"  frames with a marker: ours detected {fw['ours_detected']}, accepted {fw['ours']}; "
            f"baseline detected and posed {fw['baseline']}"
        )
        print(
            f"  paths of accepted measurements {sp['via']}; whole-frame searches {sp['search_frames']}"
        )
        print(
            f"  load average before {sp['loadavg_before']} after {sp['loadavg_after']} (2 cores shared)"
        )
    if "corners" in res:
        co = res["corners"]
        print("\nCorner accuracy vs rendered truth, and the pose error it causes")
        print(
            f"  {'marker':6s} {'dist':>5s} {'side':>6s} {'method':7s} {'rms px':>7s} {'inward px':>9s} "
            f"{'depth mm mean/std':>18s} {'lateral mm rms':>14s}"
        )
        for r in co["rows"]:
            if not r["frames"]:
                print(
                    f"  {r['marker']:6s} {r['distance_cm']:5d} {'':6s} {r['method']:7s}  not detected"
                )
                continue
            print(
                f"  {r['marker']:6s} {r['distance_cm']:5d} {r['side_px']:6.1f} {r['method']:7s} {r['corner_rms_px']:7.3f} "
                f"{r['corner_inward_bias_px']:9.3f} {r['depth_error_mean_mm']:9.2f}/{r['depth_error_std_mm']:<8.2f} "
                f"{r['lateral_error_rms_mm']:14.2f}"
            )
        print(
            f"  limit: 0.1 px corner noise, large marker at 115 cm: depth std "
            f"{co['limit_0p1px_large_115cm_depth_std_mm']:.2f} mm"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, help="Also write every figure to this JSON file.")
    parser.add_argument(
        "--frames", type=int, default=100, help="Frames per accuracy pose (default 100)."
    )
    parser.add_argument("--range-frames", type=int, default=40, help="Frames per range distance.")
    parser.add_argument("--repeats", type=int, default=3, help="Passes over the speed sequence.")
    parser.add_argument(
        "--supersample", type=int, default=4, help="Renderer supersampling for accuracy."
    )
    parser.add_argument(
        "--only", choices=["accuracy", "range", "speed", "corners"], action="append"
    )
    parser.add_argument(
        "--quick", action="store_true", help="A fraction of everything (smoke run)."
    )
    args = parser.parse_args(argv)
    parts = args.only or ["speed", "accuracy", "range", "corners"]
    res: dict = {
        "machine": {
            "python": platform.python_version(),
            "opencv": cv2.__version__,
            "cpus": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in os.getloadavg()],
        }
    }
    started = time.time()
    if "speed" in parts:  # first, before the renders heat up the shared machine further
        res["speed"] = run_speed(args.repeats, args.quick)
    if "accuracy" in parts:
        res["accuracy"] = run_accuracy(
            args.frames if not args.quick else 10, args.supersample, args.quick
        )
    if "range" in parts:
        res["range"] = run_range(
            args.range_frames if not args.quick else 8, 2 if args.supersample > 1 else 1, args.quick
        )
    if "corners" in parts:
        res["corners"] = run_corners(40 if not args.quick else 6, args.supersample)
    res["machine"]["wall_s"] = round(time.time() - started, 1)
    if "speed" in res:  # the headline figures at the top level, as the issue names them
        for key in ("speedup_vs_baseline", "median_ms", "p99_ms"):
            res[key] = res["speed"][key]
    if "accuracy" in res:
        res["accuracy_rows"] = res["accuracy"]["fisheye"]
    print_report(res)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
