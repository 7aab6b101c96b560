"""Synthetic camera benchmark: time per 640x480 frame and edge accuracy against the lens model.

Speed: median and p99 wall time of ``SyntheticCamera.render`` on one core (OpenCV limited to
one thread) at distances from 2 cm to 1.2 m, plain and with optical + motion blur, for each
shipped lens model. Accuracy: the rendered ink/paper edge of the large marker, measured
across the edge at 12 points per side by integrating the normalised profile, against where
``CameraCalibration.project_points`` puts it, on random poses with pixel-aligned and oblique
edges; reported as the worst per-edge mean (a bias would move the corners) and per-point RMS.

    python benchmarks/render.py [--json FILE] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from groundstation.frames import Pose, ceiling_target_pose
from groundstation.profile import PROFILES_DIR
from groundstation.vision.calibration import load_calibration
from groundstation.vision.render import SyntheticCamera
from groundstation.vision.target import NestedTarget

LENSES = ("fpv_wide_640x480.yaml", "fpv_wide_640x480_rational.yaml")
CEILING_Z_M = 1.0


def time_renders(camera: SyntheticCamera, frames: int) -> list[dict]:
    rows = []
    rng = np.random.default_rng(0)
    target = ceiling_target_pose(0.0, 0.0, CEILING_Z_M, 30.0)
    for range_m in (0.02, 0.1, 0.3, 0.6, 1.2):
        drone = Pose.from_xyz_rpy(0.03, -0.02, CEILING_Z_M - 0.02 - range_m, 4.0, -3.0, 25.0)
        for label, kwargs in (("plain", {}), ("blur+motion", {"blur_sigma_px": 0.8, "motion_blur_px": (6.0, 2.0)})):
            camera.render(drone, target, rng=rng, **kwargs)  # warm the texture level
            times = []
            for _ in range(frames):
                t0 = time.perf_counter()
                camera.render(drone, target, rng=rng, **kwargs)
                times.append(time.perf_counter() - t0)
            rows.append({
                "range_m": range_m, "effects": label,
                "median_ms": float(np.median(times) * 1e3), "p99_ms": float(np.percentile(times, 99) * 1e3),
            })
    return rows


def edge_offsets_px(camera: SyntheticCamera, img: np.ndarray, r: np.ndarray, t: np.ndarray,
                    a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import cv2

    cal = camera.calibration
    tangent = (b - a) / np.linalg.norm(b - a)
    outward = np.array([-tangent[1], tangent[0], 0.0])
    out = []
    for s in np.linspace(0.15, 0.85, 12):
        q = a + s * (b - a)
        pc = cal.project_points(np.array([q, q + 1e-4 * outward]) @ r.T + t)
        d = (pc[1] - pc[0]) / np.linalg.norm(pc[1] - pc[0])
        ts = np.arange(-3.0, 3.0001, 0.02)
        pts = (pc[0][None] + ts[:, None] * d[None]).astype(np.float32)
        if pts.min() < 1 or pts[:, 0].max() > cal.width_px - 2 or pts[:, 1].max() > cal.height_px - 2:
            continue
        prof = cv2.remap(img, pts[:, None, 0].copy(), pts[:, None, 1].copy(), cv2.INTER_LINEAR).ravel()
        f = (prof - camera.black_level) / (camera.white_level - camera.black_level)
        out.append(3.0 - np.trapezoid(f, ts))
    return np.array(out)


def edge_accuracy(camera: SyntheticCamera, poses: int) -> dict:
    rng = np.random.default_rng(1)
    edge_means, points = [], []
    for i in range(poses):
        target = ceiling_target_pose(0.0, 0.0, CEILING_Z_M, 0.0 if i % 2 else float(rng.uniform(-180, 180)))
        drone = Pose.from_xyz_rpy(rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), rng.uniform(0.1, 0.8),
                                  rng.uniform(-8, 8), rng.uniform(-8, 8), 0.0)
        if not camera.marker_views(drone, target, margin_px=4)["large"].fully_inside:
            continue
        r, t = camera.target_in_camera(drone, target)
        img = camera.render_ideal(r, t)
        pts = camera.target.large.object_points_m
        for k in range(4):
            e = edge_offsets_px(camera, img, r, t, pts[k], pts[(k + 1) % 4])
            if len(e):
                edge_means.append(float(e.mean()))
                points.append(e)
    allp = np.concatenate(points)
    return {
        "edges": len(edge_means),
        "worst_edge_mean_px": float(np.abs(edge_means).max()),
        "mean_px": float(allp.mean()),
        "rms_px": float(np.sqrt(np.mean(allp**2))),
        "max_px": float(np.abs(allp).max()),
    }


def main(argv: list[str] | None = None) -> int:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, metavar="FILE", help="Also write the figures as JSON.")
    parser.add_argument("--frames", type=int, default=100, help="Timed frames per row (default 100).")
    parser.add_argument("--poses", type=int, default=40, help="Random poses for the edge check.")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    target = NestedTarget.default()
    report: dict = {"lenses": {}}
    for name in LENSES:
        cal = load_calibration(PROFILES_DIR / "calibration" / name)
        camera = SyntheticCamera(cal, target)
        t0 = time.perf_counter()
        SyntheticCamera(cal.scaled(1.0), target)  # ray table of a fresh calibration
        setup_s = time.perf_counter() - t0
        speed = time_renders(camera, args.frames)
        accuracy = edge_accuracy(camera, args.poses)
        report["lenses"][name] = {"lens": cal.describe(), "setup_s": setup_s, "speed": speed, "edges": accuracy}
        print(f"\n{name}: {cal.describe()}")
        print(f"  camera setup (ray table): {setup_s * 1e3:.0f} ms")
        print(f"  {'range':>7} {'effects':<12} {'median':>8} {'p99':>8}")
        for row in speed:
            print(f"  {row['range_m']:>6.2f}m {row['effects']:<12} {row['median_ms']:>6.2f}ms {row['p99_ms']:>6.2f}ms")
        a = accuracy
        print(f"  edge vs lens model over {a['edges']} edges: worst edge mean {a['worst_edge_mean_px']:.3f} px, "
              f"mean {a['mean_px']:+.4f} px, rms {a['rms_px']:.3f} px, max {a['max_px']:.3f} px")
    all_medians = [r["median_ms"] for lens in report["lenses"].values() for r in lens["speed"]]
    report["median_ms_overall"] = float(np.median(all_medians))
    report["worst_median_ms"] = float(max(all_medians))
    print(f"\nmedian of medians {report['median_ms_overall']:.2f} ms/frame, worst row {report['worst_median_ms']:.2f} ms")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
