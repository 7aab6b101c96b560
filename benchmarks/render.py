"""Synthetic camera benchmark: time per 640x480 frame and edge accuracy against the lens model.

Speed: median and p99 wall time of ``SyntheticCamera.render`` on one core (OpenCV limited to
one thread) at distances from 2 cm to 1.2 m, plain and with optical + motion blur, for each
shipped lens model; the default renderer and the earlier one (one texel per pixel,
``texels_per_px=1``) are timed frame by frame interleaved, so machine load hits both alike.

Edge accuracy: noise-free renders (``render_ideal``) of both markers' outer ink/paper edges
on random poses, half of them with the edges along the pixel grid (the worst case for a
phase-dependent bias) and half oblique, at random sub-pixel positions. Each image row (for an
edge running up the image) or column (running across) that crosses an edge is summed across
it: for samples of any symmetric blurred step the normalised sum is the distance from the
window's light end to the edge, exactly up to the sampling's aliasing, which is what is
measured. No interpolation of the image is involved. The truth is where
``CameraCalibration.project_points`` puts the (curved) edge on that row. Reported: the worst
per-edge mean (a bias that moves corners), the mean, the RMS and the worst single row.
Supersample 2 and 4 and the earlier renderer are measured the same way for reference.

    python benchmarks/render.py [--json FILE] [--frames N] [--poses N]
"""

from __future__ import annotations

import argparse
import json
import math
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
#: Lens-to-target distances (m) of the edge check, per marker (its cells 4-40 px wide).
EDGE_RANGES_M = {"large": (0.1, 0.9), "small": (0.06, 0.25)}
#: Renderers compared: label -> SyntheticCamera keyword arguments.
VARIANTS = {
    "default": {},
    "1 texel/px (before)": {"texels_per_px": 1.0},
    "supersample 2": {"supersample": 2},
    "supersample 4": {"supersample": 4},
}


def time_renders(cameras: dict[str, SyntheticCamera], frames: int) -> list[dict]:
    """Median / p99 ms per frame of each camera, timed alternately frame by frame."""
    rows = []
    rng = np.random.default_rng(0)
    target = ceiling_target_pose(0.0, 0.0, CEILING_Z_M, 30.0)
    for range_m in (0.02, 0.1, 0.3, 0.6, 1.2):
        drone = Pose.from_xyz_rpy(0.03, -0.02, CEILING_Z_M - 0.02 - range_m, 4.0, -3.0, 25.0)
        for label, kwargs in (
            ("plain", {}),
            ("blur+motion", {"blur_sigma_px": 0.8, "motion_blur_px": (6.0, 2.0)}),
        ):
            times: dict[str, list[float]] = {name: [] for name in cameras}
            for cam in cameras.values():
                cam.render(drone, target, rng=rng, **kwargs)  # build the texture level once
            for _ in range(frames):
                for name, cam in cameras.items():
                    t0 = time.perf_counter()
                    cam.render(drone, target, rng=rng, **kwargs)
                    times[name].append(time.perf_counter() - t0)
            rows.append(
                {
                    "range_m": range_m,
                    "effects": label,
                    **{
                        name: {
                            "median_ms": float(np.median(t) * 1e3),
                            "p99_ms": float(np.percentile(t, 99) * 1e3),
                        }
                        for name, t in times.items()
                    },
                }
            )
    return rows


def edge_offsets_px(
    camera: SyntheticCamera,
    img: np.ndarray,
    r: np.ndarray,
    t: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    half_window_px: float,
) -> np.ndarray:
    """Signed offset (px, + = outward) of the rendered edge a->b from the lens model, per row.

    ``a -> b`` runs clockwise round the marker (TL -> TR ...), so the paper is on its left
    (+y_T side for the top edge). Rows whose window does not reach settled ink and paper
    levels at its ends are skipped.
    """
    cal = camera.calibration
    s = np.linspace(0.0, 1.0, 401)
    q = a[None] + s[:, None] * (b - a)[None]
    tangent = (b - a) / np.linalg.norm(b - a)
    outward = np.array([-tangent[1], tangent[0], 0.0])
    px = cal.project_points(q @ r.T + t)
    out_px = cal.project_points((q + 1e-4 * outward) @ r.T + t)
    if not (np.all(np.isfinite(px)) and np.all(np.isfinite(out_px))):
        return np.array([])
    span = px[-1] - px[0]
    axis = 1 if abs(span[1]) > abs(span[0]) else 0  # 1: edge runs up the image -> scan rows
    across = 1 - axis
    sign = float(np.sign(np.mean(out_px[:, across] - px[:, across])))  # paper toward +across?
    inner = (s >= 0.15) & (s <= 0.85)
    order = np.argsort(px[:, axis])
    lines = np.arange(math.ceil(px[inner, axis].min()), math.floor(px[inner, axis].max()) + 1)
    contrast = camera.white_level - camera.black_level
    out = []
    for line in lines:
        edge = float(np.interp(line, px[order, axis], px[order, across]))
        lo, hi = math.floor(edge - half_window_px), math.ceil(edge + half_window_px)
        if lo < 0 or hi >= img.shape[across]:
            continue
        prof = img[int(line), lo : hi + 1] if axis == 1 else img[lo : hi + 1, int(line)]
        f = (prof.astype(np.float64) - camera.black_level) / contrast
        if sign < 0:
            f = f[::-1]  # ink first, paper last
        if abs(f[0]) > 0.02 or abs(f[-1] - 1.0) > 0.02:
            continue
        from_ink_end = (len(f) - f.sum()) - 0.5  # edge position from the first sample's centre
        measured = lo + from_ink_end if sign > 0 else hi - from_ink_end
        out.append((measured - edge) * sign)
    return np.array(out)


def edge_accuracy(camera: SyntheticCamera, poses: int) -> dict:
    rng = np.random.default_rng(1)
    result = {}
    for name, (near_m, far_m) in EDGE_RANGES_M.items():
        marker = camera.target.by_name(name)
        means, aligned_flags, points = [], [], []
        for i in range(poses):
            aligned = i % 2 == 1  # target yaw 0 and a level drone: edges along the pixel grid
            target = ceiling_target_pose(
                0.0, 0.0, CEILING_Z_M, 0.0 if aligned else float(rng.uniform(-180, 180))
            )
            tilt = (0.0, 0.0) if aligned else (float(rng.uniform(-8, 8)), float(rng.uniform(-8, 8)))
            drone = Pose.from_xyz_rpy(
                float(rng.uniform(-0.1, 0.1)),
                float(rng.uniform(-0.1, 0.1)),
                CEILING_Z_M - 0.02 - float(rng.uniform(near_m, far_m)),
                *tilt,
                0.0,
            )
            view = camera.marker_views(drone, target, margin_px=6)[name]
            if not view.fully_inside:
                continue
            r, t = camera.target_in_camera(drone, target)
            img = camera.render_ideal(r, t)
            half = min(4.0, 0.45 * view.side_px / marker.cells)  # stay inside the border cell
            pts = marker.object_points_m
            for k in range(4):
                e = edge_offsets_px(camera, img, r, t, pts[k], pts[(k + 1) % 4], half)
                if len(e) >= 3:
                    means.append(float(e.mean()))
                    aligned_flags.append(aligned)
                    points.append(e)
        means_a = np.array(means)
        flags = np.array(aligned_flags, bool)
        allp = np.concatenate(points)
        result[name] = {
            "edges": len(means),
            "rows": int(allp.size),
            "worst_edge_mean_px": float(np.abs(means_a).max()),
            "worst_aligned_edge_mean_px": float(np.abs(means_a[flags]).max())
            if flags.any()
            else None,
            "worst_oblique_edge_mean_px": float(np.abs(means_a[~flags]).max())
            if (~flags).any()
            else None,
            "mean_px": float(allp.mean()),
            "rms_px": float(np.sqrt(np.mean(allp**2))),
            "max_px": float(np.abs(allp).max()),
        }
    return result


def main(argv: list[str] | None = None) -> int:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, metavar="FILE", help="Also write the figures as JSON.")
    parser.add_argument(
        "--frames", type=int, default=100, help="Timed frames per row (default 100)."
    )
    parser.add_argument(
        "--poses", type=int, default=60, help="Random poses per marker for the edge check."
    )
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    target = NestedTarget.default()
    report: dict = {"lenses": {}}
    for name in LENSES:
        cal = load_calibration(PROFILES_DIR / "calibration" / name)
        cameras = {label: SyntheticCamera(cal, target, **kw) for label, kw in VARIANTS.items()}
        t0 = time.perf_counter()
        SyntheticCamera(cal.scaled(1.0), target)  # ray table of a fresh calibration
        setup_s = time.perf_counter() - t0
        speed = time_renders(
            {k: cameras[k] for k in ("default", "1 texel/px (before)")}, args.frames
        )
        edges = {label: edge_accuracy(cam, args.poses) for label, cam in cameras.items()}
        report["lenses"][name] = {
            "lens": cal.describe(),
            "setup_s": setup_s,
            "speed": speed,
            "edges": edges,
        }
        print(f"\n{name}: {cal.describe()}")
        print(f"  camera setup (ray table): {setup_s * 1e3:.0f} ms")
        print(
            f"  ms per frame, interleaved: {'range':>7} {'effects':<12} {'default med/p99':>16} {'before med/p99':>16}"
        )
        for row in speed:
            d, b = row["default"], row["1 texel/px (before)"]
            print(
                f"  {'':26s}{row['range_m']:>6.2f}m {row['effects']:<12} {d['median_ms']:>7.2f}/{d['p99_ms']:<7.2f}  "
                f"{b['median_ms']:>7.2f}/{b['p99_ms']:<7.2f}"
            )
        print(
            "  edge vs lens model (px; worst per-edge mean: all / pixel-aligned / oblique; mean, rms, worst row)"
        )
        for label, per_marker in edges.items():
            for marker, a in per_marker.items():
                print(
                    f"    {label:20s} {marker:5s} {a['edges']:3d} edges: worst {a['worst_edge_mean_px']:.3f} / "
                    f"{a['worst_aligned_edge_mean_px']:.3f} / {a['worst_oblique_edge_mean_px']:.3f}  "
                    f"mean {a['mean_px']:+.4f}  rms {a['rms_px']:.3f}  max {a['max_px']:.3f}"
                )
    for variant in ("default", "1 texel/px (before)"):
        medians = [
            r[variant]["median_ms"] for lens in report["lenses"].values() for r in lens["speed"]
        ]
        report[f"{variant} median_ms_overall"] = float(np.median(medians))
        report[f"{variant} worst_median_ms"] = float(max(medians))
        print(
            f"\n{variant}: median of medians {np.median(medians):.2f} ms/frame, worst row {max(medians):.2f} ms"
        )
    report["worst_edge_mean_px_default"] = max(
        a["worst_edge_mean_px"]
        for lens in report["lenses"].values()
        for a in lens["edges"]["default"].values()
    )
    print(
        f"default renderer, worst per-edge mean over both lenses and markers: "
        f"{report['worst_edge_mean_px_default']:.3f} px"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
