"""What logging costs: time per record on the event loop, frame encoding on the worker thread,
disk per second of flight, and how fast the tools read a run back.

Records come from the seeded synthetic perch (groundstation/logbook/synthetic.py) with the
real simulator camera's frames (640x480 grey, rendered by vision.render) substituted for the
synthetic images, so sizes and PNG times are those of a dry run.

    python benchmarks/logbook.py [--seconds 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path


def _sim_images(profile, n: int):
    import numpy as np

    from groundstation.frames import Pose, ceiling_target_pose
    from groundstation.vision.calibration import load_calibration
    from groundstation.vision.render import SyntheticCamera
    from groundstation.vision.target import NestedTarget

    camera = SyntheticCamera(
        load_calibration(profile.calibration_path),
        NestedTarget.from_settings(profile.target),
        profile.camera.mount.camera_mount(),
        seed=1,
    )
    target = ceiling_target_pose(0.0, 0.0, 2.0, 0.0)
    rng = np.random.default_rng(1)
    return [
        camera.render(
            Pose.from_xyz_rpy(0.02, -0.01, 1.2 + 0.6 * i / n, 1.0, -1.0, 10.0), target, rng=rng
        )
        for i in range(n)
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="synthetic flight length")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()

    from groundstation.assembly import profile_copy
    from groundstation.logbook.export_mcap import export_mcap
    from groundstation.logbook.plots import plot_run
    from groundstation.logbook.reader import open_run
    from groundstation.logbook.synthetic import synthetic_run
    from groundstation.logbook.writer import RunWriter
    from groundstation.profile import load_profile
    from groundstation.records import Frame

    profile = load_profile()
    profile.logbook.frame_queue_max_frames = 1_000_000
    records = synthetic_run(duration_s=args.seconds, with_frames=True, image_shape=(2, 2))
    frames = [r for r in records if type(r) is Frame]
    images = _sim_images(profile, len(frames))
    lookup = {f.index: img for f, img in zip(frames, images)}
    records = [replace(r, image=lookup[r.index]) if type(r) is Frame else r for r in records]

    per_type: dict[str, list[float]] = defaultdict(list)
    with tempfile.TemporaryDirectory() as tmp:
        writer = RunWriter(
            Path(tmp), profile_copy(profile), meta={"simulated": True}, record_frames=True
        )
        writer.open()
        for r in records:
            t = time.perf_counter()
            writer.write(r)
            per_type[type(r).__name__].append(time.perf_counter() - t)
        t = time.perf_counter()
        writer.close({})
        drain_s = time.perf_counter() - t
        sink = writer._sink
        size = sum(p.stat().st_size for p in writer.path.rglob("*") if p.is_file())
        jsonl = sum(p.stat().st_size for p in writer.path.glob("*.jsonl"))

        t = time.perf_counter()
        run = open_run(writer.path)
        n_read = sum(1 for s in run.streams() if s != "frames" for _ in run.records(s))
        read_s = time.perf_counter() - t
        t = time.perf_counter()
        n_frames = sum(1 for _ in run.frames())
        frames_read_s = time.perf_counter() - t
        t = time.perf_counter()
        plot_run(run, Path(tmp) / "plots")
        plot_s = time.perf_counter() - t
        t = time.perf_counter()
        export_mcap(run, Path(tmp) / "run.mcap")
        mcap_s = time.perf_counter() - t
        assert sink is not None and sink.frames_written == len(frames)

    rows = {
        name: {
            "n": len(v),
            "median_us": statistics.median(v) * 1e6,
            "p99_us": sorted(v)[math.ceil(0.99 * (len(v) - 1))] * 1e6,
        }
        for name, v in sorted(per_type.items())
    }
    loop_s = sum(sum(v) for name, v in per_type.items() if name != "Frame")
    figures = {
        "flight_s": args.seconds,
        "records": len(records) - len(frames),
        "frames": len(frames),
        "write_on_loop_per_flight_s_ms": 1e3 * loop_s / args.seconds,
        "png_encode_ms_per_frame": 1e3 * drain_s / len(frames),  # upper bound: drained at close
        "disk_mb_per_flight_s": size / 1e6 / args.seconds,
        "jsonl_mb_per_flight_s": jsonl / 1e6 / args.seconds,
        "read_records_per_s": n_read / read_s,
        "read_frames_per_s": n_frames / frames_read_s,
        "plot_s": plot_s,
        "mcap_export_s": mcap_s,
        "per_type": rows,
    }
    print(
        f"synthetic perch of {args.seconds:.0f} s: {figures['records']} records + "
        f"{figures['frames']} frames (640x480 grey, simulator camera)"
    )
    print(f"{'record type':<18}{'n':>7}{'median us':>12}{'p99 us':>10}")
    for name, row in rows.items():
        print(f"{name:<18}{row['n']:>7}{row['median_us']:>12.1f}{row['p99_us']:>10.1f}")
    print(
        f"event-loop time writing records : {figures['write_on_loop_per_flight_s_ms']:.1f} ms "
        "per second of flight"
    )
    print(
        f"PNG encoding (worker thread)    : {figures['png_encode_ms_per_frame']:.1f} ms per frame"
    )
    print(
        f"disk                            : {figures['disk_mb_per_flight_s']:.2f} MB per second "
        f"of flight ({figures['jsonl_mb_per_flight_s']:.3f} MB/s of it JSONL)"
    )
    print(
        f"read back                       : {figures['read_records_per_s']:.0f} records/s, "
        f"{figures['read_frames_per_s']:.0f} frames/s"
    )
    print(f"plot / MCAP export              : {plot_s:.2f} s / {mcap_s:.2f} s")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
