"""Estimation benchmark: Kalman tracks, staged merge and fitted weights against truth.

A drone flies under the ceiling target through the stage-1 (large only), stage-2 (both) and
stage-3 (small only) ranges and back, its heading crossing +-180 deg, with frame timestamps
jittered like a real capture, bursts of 1-12 dropped frames and a 1 s outage at t = 18 s like
the paper's figure 6. Frames are rendered by the synthetic camera and measured by the real
perception (``--source render``, the default when available); ``--source sim`` adds Gaussian
noise to the true error instead (fast, for development).

Reported: RMS and max error per axis of raw, filtered and merged estimates vs truth, frames
where the output was missing (none allowed in a gap up to n_max frames), the error during gaps,
the error of ``predict(now)`` vs a stale estimate, a k1/k2 (and process-noise model) sweep on the
same measurements, and merge weights fitted with LMS from simulator truth vs the paper's.

    python benchmarks/estimation.py [--source render|sim] [--json FILE] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation import records
from groundstation.estimation.estimator import Estimator
from groundstation.estimation.fit import PairedSamples, fit_weights
from groundstation.estimation.merge import merge_pair
from groundstation.estimation.settings import EstimationSettings, MergeWeights
from groundstation.frames import Pose, PoseError, ceiling_target_pose, true_error, wrap_deg
from groundstation.profile import Profile, load_profile
from groundstation.records import TrackStatus

FRAME_RATE_HZ = 30.0
DURATION_S = 32.0
OUTAGE_START_S, OUTAGE_S = 18.0, 1.0
AXES = ("x_cm", "y_cm", "z_cm", "psi_deg")


# ---- the flight ------------------------------------------------------------------------------


def _smooth(t: float, t0: float, t1: float, a: float, b: float) -> float:
    """a before t0, b after t1, a smooth (cosine) ramp between."""
    if t <= t0:
        return a
    if t >= t1:
        return b
    s = 0.5 - 0.5 * math.cos(math.pi * (t - t0) / (t1 - t0))
    return a + (b - a) * s


def gap_height_cm(t: float) -> float:
    """Camera-to-target range profile: stage 1 far, down through stage 2 into stage 3, back up."""
    if t < 12.0:
        return _smooth(t, 2.0, 12.0, 110.0, 26.0)
    if t < 24.0:
        return _smooth(t, 13.0, 22.0, 26.0, 5.0)
    return _smooth(t, 26.0, 31.0, 5.0, 45.0)


def drone_pose(t: float, ceiling_m: float) -> Pose:
    """World pose of the drone at time t: descending, weaving, turning through 180 deg."""
    amp = 0.25 * min(1.0, gap_height_cm(t) / 40.0)  # lateral weave shrinks close to the target
    x = 0.06 * math.cos(0.5 * t) * amp / 0.25 + amp * 0.3 * math.sin(1.1 * t)
    y = -0.04 * math.sin(0.4 * t) * amp / 0.25 + amp * 0.2 * math.sin(0.7 * t + 1.0)
    # Heading of the drone: the target's x_T sits at yaw 0, so e_psi = -yaw; sweep 165 -> 195.
    yaw = wrap_deg(_smooth(t, 4.0, 14.0, 165.0, 195.0) + 6.0 * math.sin(0.8 * t))
    # Roll/pitch that a drone accelerating like this would show (small, a few degrees).
    roll = 3.0 * math.sin(1.1 * t + 0.3)
    pitch = 2.0 * math.sin(0.7 * t)
    z = ceiling_m - gap_height_cm(t) / 100.0 - 0.055  # camera/gear about 5 cm above the body origin
    return Pose.from_xyz_rpy(x, y, z, roll, pitch, yaw)


def frame_times(rng: np.random.Generator) -> np.ndarray:
    """Capture timestamps at ~30 Hz with jitter (a real camera is not a metronome)."""
    n = int(DURATION_S * FRAME_RATE_HZ)
    dt = rng.normal(1.0 / FRAME_RATE_HZ, 0.004, size=n).clip(0.02, 0.05)
    return np.cumsum(dt)


def dropped_mask(
    times: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Frames lost in transmission: bursts of 1-12 frames and the 1 s outage at 18 s."""
    drop = np.zeros(len(times), bool)
    bursts = []
    k = 30
    lengths = list(range(1, 13))
    while k < len(times) - 20:
        length = lengths[len(bursts) % len(lengths)]
        t = times[k]
        if not (OUTAGE_START_S - 1.0 < t < OUTAGE_START_S + OUTAGE_S + 1.0):
            drop[k : k + length] = True
            bursts.append((k, length))
        k += length + int(rng.integers(25, 50))
    outage = (times >= OUTAGE_START_S) & (times < OUTAGE_START_S + OUTAGE_S)
    drop |= outage
    idx = np.flatnonzero(outage)
    bursts.append((int(idx[0]), len(idx)))
    return drop, bursts


# ---- measurement sources ---------------------------------------------------------------------


@dataclass
class Sequence:
    times: np.ndarray
    truth: list[PoseError]
    detections: list[records.FrameDetections]
    dropped: np.ndarray
    bursts: list[tuple[int, int]]
    source: str
    perception_ms: float | None = None
    truth_at: Callable[[float], PoseError] | None = None  # truth at any time (for predict)


def _measurement(marker: str, error: PoseError, t: float) -> records.MarkerMeasurement:
    return records.MarkerMeasurement(
        marker=marker,
        dictionary="",
        id=0,
        corners_px=np.zeros((4, 2)),
        rvec=np.zeros(3),
        tvec_m=np.zeros(3),
        reprojection_error_px=0.0,
        error=error,
        vision_tilt_deg=0.0,
        capture_time_s=t,
    )


def simulated_measurements(
    truth: PoseError, t: float, rng: np.random.Generator
) -> tuple[records.MarkerMeasurement, ...]:
    """A noise model of the two markers vs range (development stand-in for rendering)."""
    d = max(truth.z_cm, 1.0)
    out = []
    if 12.0 <= d <= 150.0:
        s = np.array([0.05 + 0.003 * d, 0.05 + 0.003 * d, 0.05 + 0.006 * d, 0.3])
        out.append(("large", s))
    if d <= 32.0:
        s = np.array([0.03 + 0.012 * d, 0.03 + 0.012 * d, 0.05 + 0.03 * d, 1.2])
        out.append(("small", s))
    ms = []
    for name, sigma in out:
        v = truth.as_array() + rng.normal(size=4) * sigma
        ms.append(_measurement(name, PoseError.from_array(v), t))
    return tuple(ms)


def build_sequence(profile: Profile, source: str, seed: int = 7) -> Sequence:
    rng = np.random.default_rng(seed)
    times = frame_times(rng)
    dropped, bursts = dropped_mask(times, rng)
    ceiling = profile.sim.ceiling_height_m
    target = ceiling_target_pose(
        *profile.sim.target_position_m, ceiling, profile.sim.target_yaw_deg
    )
    gear = np.asarray(profile.gear.position_m)
    poses = [drone_pose(float(t), ceiling) for t in times]
    truth = [true_error(p, target, gear) for p in poses]
    detections: list[records.FrameDetections] = []
    perception_ms = None
    if source == "render":
        detections, perception_ms = rendered_detections(
            profile, poses, target, times, truth, dropped, seed
        )
    else:
        for k, (t, e) in enumerate(zip(times, truth)):
            ms = () if dropped[k] else simulated_measurements(e, float(t), rng)
            detections.append(records.FrameDetections(k, float(t), ms, truth=e))
    return Sequence(times, truth, detections, dropped, bursts, source, perception_ms)


def rendered_detections(profile, poses, target, times, truth, dropped, seed):
    """Render every frame that is not dropped and run the real perception on it.

    Sensor noise, a little blur and slow exposure changes come from the synthetic camera; motion
    blur follows the drone's image-plane speed. Returns the detections and the median
    perception time per frame (ms).
    """
    from groundstation.assembly import build_perception
    from groundstation.vision.calibration import load_calibration
    from groundstation.vision.render import SyntheticCamera
    from groundstation.vision.target import NestedTarget

    calibration = load_calibration(profile.calibration_path)
    camera = SyntheticCamera(
        calibration,
        NestedTarget.from_settings(profile.target),
        profile.camera.mount.camera_mount(),
        seed=seed,
        noise_seed=seed,
    )
    perception = build_perception(profile, calibration)
    rng = np.random.default_rng(seed + 1)
    out = []
    spent = []
    for k, (pose, t, e) in enumerate(zip(poses, times, truth)):
        if dropped[k]:
            out.append(records.FrameDetections(k, float(t), (), truth=e))
            continue
        gain = 1.0 + 0.15 * math.sin(0.3 * float(t))
        image = camera.render(
            pose, target, rng=rng, noise_sigma=2.5, blur_sigma_px=0.3, exposure_gain=gain
        )
        frame = records.Frame(image=image, capture_time_s=float(t), index=k, source="sim", truth=e)
        roll, pitch = _roll_pitch(pose)
        t0 = time.perf_counter()
        det = _perceive(perception, frame, roll, pitch)
        spent.append(time.perf_counter() - t0)
        out.append(det)
    return out, 1000.0 * float(np.median(spent)) if spent else None


def _perceive(perception, frame, roll_deg: float, pitch_deg: float) -> records.FrameDetections:
    det = perception.process(frame, roll_deg=roll_deg, pitch_deg=pitch_deg)
    if det.truth is None:  # make sure truth rides along for the figures
        from dataclasses import replace

        det = replace(det, truth=frame.truth)
    return det


def _roll_pitch(pose: Pose) -> tuple[float, float]:
    from groundstation.frames import matrix_to_rpy

    roll, pitch, _ = matrix_to_rpy(pose.rotation)
    return roll, pitch


# ---- running estimators ----------------------------------------------------------------------


def _err(a: PoseError, b: PoseError) -> np.ndarray:
    d = a.as_array() - b.as_array()
    d[3] = wrap_deg(float(d[3]))
    return d


def _stats(errors: list[np.ndarray]) -> dict:
    if not errors:
        return {"n": 0, "rms": [math.nan] * 4, "max": [math.nan] * 4}
    a = np.abs(np.array(errors))
    return {
        "n": len(a),
        "rms": np.sqrt(np.mean(a**2, axis=0)).tolist(),
        "max": a.max(axis=0).tolist(),
    }


def run_estimator(seq: Sequence, settings: EstimationSettings, latency_s: float = 0.04) -> dict:
    """Feed the sequence through an Estimator; collect every figure of the table."""
    est = Estimator(settings)
    buckets: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "raw large",
            "raw small",
            "raw merged",
            "filtered large",
            "filtered small",
            "merged",
            "merged in gaps",
            "merged stale",
            "merged predicted",
        )
    }
    missing_raw = missing_out = missing_short_gap = 0
    gap_run = 0
    stage_counts = {1: 0, 2: 0, 3: 0, None: 0}
    rejected = 0
    steps = []
    prev = None
    merged_err: list[np.ndarray | None] = []
    for k, det in enumerate(seq.detections):
        truth = seq.truth[k]
        found = det.by_marker()
        raw_l = found["large"].error if "large" in found else None
        raw_s = found["small"].error if "small" in found else None
        if raw_l is not None:
            buckets["raw large"].append(_err(raw_l, truth))
        if raw_s is not None:
            buckets["raw small"].append(_err(raw_s, truth))
        _, raw_m = merge_pair(raw_l, raw_s, settings.weights)
        if raw_m is None:
            missing_raw += 1
            gap_run += 1
        else:
            buckets["raw merged"].append(_err(raw_m, truth))
            gap_run = 0
        rec = est.update(det)
        stage_counts[rec.stage] += 1
        for name in ("large", "small"):
            tr = rec.tracks[name]
            if tr.filtered is not None and tr.status is TrackStatus.MEASURED:
                buckets[f"filtered {name}"].append(_err(tr.filtered, truth))
        merged_err.append(_err(rec.merged, truth) if rec.merged is not None else None)
        if rec.merged is None:
            missing_out += 1
            if 0 < gap_run <= settings.n_max:
                missing_short_gap += 1
        else:
            buckets["merged"].append(_err(rec.merged, truth))
            if raw_m is None:
                buckets["merged in gaps"].append(_err(rec.merged, truth))
            if prev is not None:
                steps.append(np.abs(_err(rec.merged, prev)))
        prev = rec.merged
        # Latency: the planner acts latency_s after capture; compare stale vs predicted.
        if rec.merged is not None and k + 1 < len(seq.detections) and seq.truth_at is not None:
            now = det.capture_time_s + latency_s
            truth_now = seq.truth_at(now)
            buckets["merged stale"].append(_err(rec.merged, truth_now))
            pred = est.predict(now)
            if pred is not None:
                buckets["merged predicted"].append(_err(pred.merged, truth_now))
    for tr in est.tracks.values():
        rejected += tr.rejected
    gaps = []
    for start, length in seq.bursts:
        errs = [merged_err[i] for i in range(start, start + length)]
        present = [e for e in errs if e is not None]
        gaps.append(
            {
                "start_s": float(seq.times[start]),
                "frames": length,
                "missing_frames": sum(e is None for e in errs),
                "max_pos_err_cm": float(max(np.linalg.norm(e[:3]) for e in present))
                if present
                else None,
                "max_psi_err_deg": float(max(abs(e[3]) for e in present)) if present else None,
            }
        )
    return {
        "errors": {k: _stats(v) for k, v in buckets.items()},
        "frames": len(seq.detections),
        "missing_raw_frames": missing_raw,
        "missing_output_frames": missing_out,
        "missing_output_in_gaps_up_to_n_max": missing_short_gap,
        "stage_frames": {str(k): v for k, v in stage_counts.items()},
        "rejected_measurements": rejected,
        "gaps": gaps,
        "max_step": np.max(np.array(steps), axis=0).tolist() if steps else None,
    }


def score(result: dict) -> float:
    """One number for the sweep: merged 3-D position RMS (cm) over all output frames."""
    rms = result["errors"]["merged"]["rms"]
    return float(math.sqrt(rms[0] ** 2 + rms[1] ** 2 + rms[2] ** 2))


def sweep(seq: Sequence, base: EstimationSettings, quick: bool) -> list[dict]:
    """The same measurements through every (model, k1, k2 or acceleration) on a grid."""
    k1s = (0.001, 0.01, 0.05, 0.2, 1.0) if not quick else (0.01, 0.05)
    k2s = (0.01, 0.1, 1.0, 10.0) if not quick else (0.01, 1.0)
    accels = (50.0, 100.0, 200.0, 400.0, 800.0) if not quick else (200.0,)
    rows = []
    for k1 in k1s:
        for k2 in k2s:
            s = base.model_copy(update={"k1": k1, "k2": k2, "process_noise": "paper"})
            rows.append(_sweep_row(s, run_estimator(seq, s)))
    for k1 in k1s:
        for accel in accels:
            s = base.model_copy(
                update={
                    "k1": k1,
                    "process_noise": "white_acceleration",
                    "accel_std_cm_s2": accel,
                    "yaw_accel_std_deg_s2": accel,
                }
            )
            rows.append(_sweep_row(s, run_estimator(seq, s)))
    return rows


def _sweep_row(s: EstimationSettings, r: dict) -> dict:
    gaps = r["errors"]["merged in gaps"]
    return {
        "process_noise": s.process_noise,
        "k1": s.k1,
        "k2": s.k2 if s.process_noise == "paper" else None,
        "accel_std_cm_s2": s.accel_std_cm_s2 if s.process_noise != "paper" else None,
        "merged_pos_rms_cm": score(r),
        "merged_psi_rms_deg": r["errors"]["merged"]["rms"][3],
        "gap_pos_rms_cm": float(math.sqrt(sum(v**2 for v in gaps["rms"][:3]))),
        "rejected": r["rejected_measurements"],
        "missing_short_gap": r["missing_output_in_gaps_up_to_n_max"],
    }


# ---- weights ----------------------------------------------------------------------------------


def weight_fit(
    seq_fit: Sequence, seq_eval: Sequence, seq_flight: Sequence, paper: MergeWeights
) -> dict:
    """LMS weights from static stage-2 frames; residuals on held-out poses and on the flight."""

    def paired(seq: Sequence) -> PairedSamples:
        rows = []
        for det, truth in zip(seq.detections, seq.truth):
            f = det.by_marker()
            if "large" in f and "small" in f:
                rows.append(
                    np.concatenate(
                        [f["large"].error.as_array(), f["small"].error.as_array(), truth.as_array()]
                    )
                )
        a = np.array(rows).reshape(-1, 12)
        return PairedSamples(a[:, :4], a[:, 4:8], a[:, 8:])

    from groundstation.estimation.fit import residual_rms

    train = paired(seq_fit)
    fit = fit_weights(train, paper=paper)
    out = fit.as_dict()
    for key, seq in (("held_out", seq_eval), ("flight", seq_flight)):
        test = paired(seq)
        res = {
            "lms": residual_rms(test, fit.lms),
            "least_squares": residual_rms(test, fit.least_squares),
            "paper": residual_rms(test, fit.paper),
            "large_only": residual_rms(test, np.ones(4)),
            "small_only": residual_rms(test, np.zeros(4)),
        }
        out[f"{key}_samples"] = len(test)
        out[f"{key}_residual_rms"] = {
            k: dict(zip(("x", "y", "z", "psi"), map(float, v))) for k, v in res.items()
        }
    return out


def static_poses_sequence(
    profile: Profile, source: str, seed: int, poses_n: int = 10, frames_each: int = 100
) -> Sequence:
    """The paper's protocol: random static poses in the stage-2 range, 100 frames each."""
    rng = np.random.default_rng(seed)
    ceiling = profile.sim.ceiling_height_m
    target = ceiling_target_pose(
        *profile.sim.target_position_m, ceiling, profile.sim.target_yaw_deg
    )
    gear = np.asarray(profile.gear.position_m)
    poses, times = [], []
    t = 0.0
    for _ in range(poses_n):
        gap_cm = rng.uniform(14.0, 28.0)
        x, y = rng.uniform(-0.06, 0.06, size=2)
        yaw = rng.uniform(-180, 180)
        roll, pitch = rng.uniform(-3, 3, size=2)
        z = ceiling - gap_cm / 100.0 - 0.055
        for _ in range(frames_each):
            t += 1.0 / FRAME_RATE_HZ
            poses.append(Pose.from_xyz_rpy(x, y, z, roll, pitch, yaw))
            times.append(t)
    times_a = np.array(times)
    truth = [true_error(p, target, gear) for p in poses]
    dropped = np.zeros(len(times), bool)
    if source == "render":
        dets, ms = rendered_detections(profile, poses, target, times_a, truth, dropped, seed)
    else:
        dets = [
            records.FrameDetections(
                k, float(tt), simulated_measurements(e, float(tt), rng), truth=e
            )
            for k, (tt, e) in enumerate(zip(times_a, truth))
        ]
        ms = None
    return Sequence(times_a, truth, dets, dropped, [], source, ms)


def write_fit_csv(path: Path, seq: Sequence) -> None:
    """Paired raw errors and simulator truth in the CSV format ``fit-weights`` reads."""
    cols = ["t_s"] + [f"{p}_{a}" for p in ("large", "small", "truth") for a in AXES]
    lines = ["# simulator truth; empty cells: marker not detected in that frame", ",".join(cols)]
    for det, truth in zip(seq.detections, seq.truth):
        f = det.by_marker()
        cells = [f"{det.capture_time_s:.4f}"]
        for name in ("large", "small"):
            e = f[name].error.as_array() if name in f else None
            cells += [f"{v:.5f}" for v in e] if e is not None else [""] * 4
        cells += [f"{v:.5f}" for v in truth.as_array()]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


# ---- report -------------------------------------------------------------------------------------


def _fmt_row(label: str, st: dict) -> str:
    r, m = st["rms"], st["max"]
    cells = "".join(f"{v:7.2f}" for v in r) + "  |" + "".join(f"{v:7.2f}" for v in m)
    return f"{label:20s}{st['n']:6d}  {cells}"


def print_report(res: dict) -> None:
    main = res["main"]
    print(
        f"\nsource: {res['source']}; {main['frames']} frames over {DURATION_S:.0f} s "
        f"(~{FRAME_RATE_HZ:.0f} Hz, jittered), stage frames {main['stage_frames']}"
    )
    print(f"settings: {res['settings']}")
    print(f"dropped-frame bursts (frames): {res['burst_lengths']}")
    print(
        "\nerror vs truth            RMS x_cm   y_cm   z_cm psi_deg |  max x_cm   y_cm   z_cm psi_deg"
    )
    print(f"{'':20s}{'frames':>6s}")
    for label in (
        "raw large",
        "raw small",
        "raw merged",
        "filtered large",
        "filtered small",
        "merged",
        "merged in gaps",
        "merged stale",
        "merged predicted",
    ):
        print(_fmt_row(label, main["errors"][label]))
    print(
        "  (filtered rows: frames where that marker was measured; 'merged in gaps': frames with no"
    )
    print(
        "   measurement at all, coasted; 'stale'/'predicted': the merged error 40 ms after capture,"
    )
    print("   as is vs Estimator.predict(now), both against the truth at that later time)")
    print(
        f"\nmissing output: raw merged {main['missing_raw_frames']} frames, filtered+merged "
        f"{main['missing_output_frames']} frames (all beyond n_max in long gaps); in gaps up to "
        f"n_max: {main['missing_output_in_gaps_up_to_n_max']}"
    )
    print("\nerror of the merged output during each dropped-frame burst (max over the burst):")
    print(f"{'burst frames':>14s}{'missing':>9s}{'max 3-D cm':>12s}{'max psi deg':>13s}")
    for g in sorted(main["gaps"], key=lambda g: (g["frames"], g["start_s"])):
        pos = f"{g['max_pos_err_cm']:12.2f}" if g["max_pos_err_cm"] is not None else f"{'-':>12s}"
        psi = f"{g['max_psi_err_deg']:13.2f}" if g["max_psi_err_deg"] is not None else f"{'-':>13s}"
        print(f"{g['frames']:14d}{g['missing_frames']:9d}{pos}{psi}   (t = {g['start_s']:.1f} s)")
    print(
        f"gate rejections: {main['rejected_measurements']}; largest frame-to-frame step of the "
        f"merged output: {', '.join(f'{v:.2f}' for v in main['max_step'])} (cm, cm, cm, deg)"
    )
    print(
        "\nk1/k2 sweep (same measurements): merged 3-D position RMS, heading RMS, 3-D RMS in gaps"
    )
    print(
        f"{'model':20s}{'k1':>7s}{'k2/accel':>10s}{'pos cm':>9s}{'psi deg':>9s}{'gap cm':>9s}{'rejected':>10s}"
    )
    for row in res["sweep"]:
        q = row["k2"] if row["k2"] is not None else row["accel_std_cm_s2"]
        print(
            f"{row['process_noise']:20s}{row['k1']:7.3f}{q:10.3f}{row['merged_pos_rms_cm']:9.3f}"
            f"{row['merged_psi_rms_deg']:9.3f}{row['gap_pos_rms_cm']:9.3f}{row['rejected']:10d}"
        )
    w = res["weights"]
    print(
        f"\nmerge weights fitted (LMS) on {w['samples']} stage-2 frames of 10 static poses x 100 frames;"
    )
    print(
        f"residual RMS of the merged raw error vs truth on {w['held_out_samples']} frames of 10 other "
        f"poses and on the {w['flight_samples']} stage-2 frames of the flight above"
    )
    print(
        f"{'':20s}{'w_x':>7s}{'w_y':>7s}{'w_z':>7s}{'w_psi':>7s}   held-out x,y,z cm / psi deg"
        f"       flight x,y,z cm / psi deg"
    )
    rows = (
        ("lms", "LMS (fitted)"),
        ("least_squares", "least squares"),
        ("paper", "paper"),
        ("large_only", "large marker only"),
        ("small_only", "small marker only"),
    )
    for key, label in rows:
        ww = w["weights"].get(key)
        wcells = "".join(f"{ww[a]:7.3f}" for a in ("x", "y", "z", "psi")) if ww else " " * 28
        h = w["held_out_residual_rms"][key]
        f = w["flight_residual_rms"][key]
        print(
            f"{label:20s}{wcells}   "
            + "".join(f"{h[a]:7.4f}" for a in ("x", "y", "z", "psi"))
            + "   "
            + "".join(f"{f[a]:7.4f}" for a in ("x", "y", "z", "psi"))
        )
    if res.get("perception_median_ms") is not None:
        print(
            f"\nperception median {res['perception_median_ms']:.2f} ms/frame; "
            f"Estimator.update median {res['update_median_us']:.0f} us/frame"
        )
    else:
        print(f"\nEstimator.update median {res['update_median_us']:.0f} us/frame")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", choices=("auto", "render", "sim"), default="auto")
    parser.add_argument("--profile", type=Path, default=None)
    parser.add_argument("--json", type=Path, metavar="FILE")
    parser.add_argument("--quick", action="store_true", help="Smaller sweep.")
    parser.add_argument(
        "--csv",
        type=Path,
        metavar="FILE",
        help="Write the static-pose frames as a fit-weights CSV (docs/estimation.md).",
    )
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument(
        "--process-noise",
        choices=("paper", "white_acceleration"),
        help="Override the profile's model for the main table.",
    )
    parser.add_argument("--k1", type=float, help="Override the profile's k1 for the main table.")
    parser.add_argument("--k2", type=float, help="Override the profile's k2 for the main table.")
    parser.add_argument(
        "--accel",
        type=float,
        help="Override accel_std_cm_s2 and yaw_accel_std_deg_s2 for the main table.",
    )
    args = parser.parse_args(argv)
    profile = load_profile(args.profile)
    source = args.source
    if source == "auto":
        try:
            import groundstation.vision.perception
            import groundstation.vision.render  # noqa: F401

            source = "render"
        except ImportError:
            source = "sim"
            print(
                "rendering/perception not available: using simulated measurements", file=sys.stderr
            )
    t0 = time.perf_counter()
    seq = build_sequence(profile, source, seed=args.seed)
    ceiling = profile.sim.ceiling_height_m
    target = ceiling_target_pose(
        *profile.sim.target_position_m, ceiling, profile.sim.target_yaw_deg
    )
    gear = np.asarray(profile.gear.position_m)
    seq.truth_at = lambda t: true_error(drone_pose(t, ceiling), target, gear)
    overrides = {
        k: v
        for k, v in (
            ("process_noise", args.process_noise),
            ("k1", args.k1),
            ("k2", args.k2),
            ("accel_std_cm_s2", args.accel),
            ("yaw_accel_std_deg_s2", args.accel),
        )
        if v is not None
    }
    settings = profile.estimation.model_copy(update=overrides)
    main_result = run_estimator(seq, settings)
    sweep_rows = sweep(seq, settings, args.quick)
    fit_seq = static_poses_sequence(profile, source, seed=args.seed + 100)
    eval_seq = static_poses_sequence(profile, source, seed=args.seed + 200)
    weights = weight_fit(fit_seq, eval_seq, seq, settings.weights)
    if args.csv:
        write_fit_csv(args.csv, fit_seq)
    est = Estimator(settings)
    spent = []
    for det in seq.detections:
        t0 = time.perf_counter()
        est.update(det)
        spent.append(time.perf_counter() - t0)
    res = {
        "update_median_us": 1e6 * float(np.median(spent)),
        "source": source,
        "settings": settings.model_dump(),
        "burst_lengths": [n for _, n in seq.bursts],
        "main": main_result,
        "sweep": sweep_rows,
        "weights": weights,
        "perception_median_ms": seq.perception_ms,
        "wall_s": time.perf_counter() - t0,
    }
    print_report(res)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=float) + "\n", encoding="utf-8")
    short_gap_misses = main_result["missing_output_in_gaps_up_to_n_max"]
    if short_gap_misses:
        print(f"\nFAIL: the output was missing on {short_gap_misses} frames of gaps up to n_max")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
