"""Many seeded dry runs of the whole pipeline (cflib included) against the simulator.

Each run is one ``Pipeline`` on the built-in simulator, exactly what ``groundstation fly --sim``
runs, with a seeded random start (0.5 to 1.0 m below the target, up to 0.3 m off to the side,
any heading) and seeded conditions. Runs go side by side in worker processes (one per core by
default), each on a ``ScaledClock`` (``--time-scale``) so that simulated time passes faster than
the wall; the table reports the aggregate speed-up actually achieved.

    python benchmarks/dry_runs.py --runs 200 --conditions nominal --json out.json
    python benchmarks/dry_runs.py --runs 50 --conditions hard
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

CONDITIONS = {
    # The nominal set: camera noise, bursts of dropped frames, 5% radio loss, 30 ms
    # latency (one way, each way), light wind.
    "nominal": {
        "camera_noise_sigma": (1.5, 4.0),
        "camera_drop_burst_rate": 0.03,
        "camera_drop_burst_frames": 4,
        "radio_loss_rate": 0.05,
        # A Crazyradio PA re-sends an unacknowledged packet (ARC), so 5% loss per attempt shows
        # as retries, delay and lower link quality; "drop" (no retries) is --loss-mode drop.
        "radio_loss_mode": "retry",
        "radio_latency_ms": 30.0,
        "wind_mean_mps": 0.10,
        "wind_gust_std_mps": 0.05,
    },
    # Harder: stronger gusts, 20% dropped frames, 150 ms latency.
    "hard": {
        "camera_noise_sigma": (2.0, 5.0),
        "camera_drop_rate": 0.20,
        "camera_drop_burst_rate": 0.03,
        "camera_drop_burst_frames": 6,
        "radio_loss_rate": 0.05,
        "radio_loss_mode": "retry",
        "radio_latency_ms": 150.0,
        "wind_mean_mps": 0.25,
        "wind_gust_std_mps": 0.20,
    },
}


def run_overrides(
    seed: int, conditions: str, time_scale: float, loss_mode: str | None = None
) -> dict[str, object]:
    """The seeded random start and conditions of one run, as dotted profile overrides."""
    from groundstation.profile import load_profile

    base = load_profile()
    rng = np.random.default_rng(seed)
    c = CONDITIONS[conditions]
    ceiling = base.sim.ceiling_height_m
    tx, ty = base.sim.target_position_m
    below_m = rng.uniform(0.5, 1.0)
    r_m = 0.3 * math.sqrt(rng.uniform())
    a = rng.uniform(-math.pi, math.pi)
    gear_z = base.gear.position_m[2]
    wind_dir = rng.uniform(-math.pi, math.pi)
    wind = c["wind_mean_mps"] * rng.uniform(0.5, 1.0)
    lo, hi = c["camera_noise_sigma"]
    o: dict[str, object] = {
        "sim.seed": seed,
        "sim.time_scale": time_scale,
        "sim.start_flying": True,
        "sim.start_position_m": [
            tx + r_m * math.cos(a),
            ty + r_m * math.sin(a),
            ceiling - below_m - gear_z,
        ],
        "sim.start_yaw_deg": float(rng.uniform(-180.0, 180.0)),
        "sim.camera_noise_sigma": float(rng.uniform(lo, hi)),
        "sim.camera_drop_burst_rate": c["camera_drop_burst_rate"],
        "sim.camera_drop_burst_frames": c["camera_drop_burst_frames"],
        "sim.radio_loss_rate": c["radio_loss_rate"],
        "sim.radio_loss_mode": loss_mode or c["radio_loss_mode"],
        "sim.radio_latency_ms": c["radio_latency_ms"],
        "sim.wind_mean_mps": [wind * math.cos(wind_dir), wind * math.sin(wind_dir), 0.0],
        "sim.wind_gust_std_mps": c["wind_gust_std_mps"],
        "planner.approach_position_m": None,  # search where it starts
        "logbook.enabled": False,
    }
    if "camera_drop_rate" in c:
        o["sim.camera_drop_rate"] = c["camera_drop_rate"]
    return o


def one_run(seed: int, conditions: str, time_scale: float, loss_mode: str | None = None) -> dict:
    """Worker: one whole dry run; returns its summary plus the wall time it took."""
    import cv2

    cv2.setNumThreads(1)
    from groundstation.commands.fly import apply_overrides
    from groundstation.pipeline import Pipeline
    from groundstation.profile import load_profile

    profile = apply_overrides(
        load_profile(), run_overrides(seed, conditions, time_scale, loss_mode)
    )
    t0 = time.monotonic()
    try:
        summary = asyncio.run(Pipeline(profile, simulate=True, seed=seed, log_runs=False).run())
        out = summary.as_dict()
    except Exception as exc:  # noqa: BLE001 - a crash of the harness is a result too, never hidden
        out = {"outcome": "error", "reason": f"{type(exc).__name__}: {exc}", "duration_s": 0.0}
    out["wall_s"] = time.monotonic() - t0
    out["seed"] = seed
    return out


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def summarise(
    results: list[dict], wall_s: float, conditions: str, workers: int, scale: float
) -> dict:
    n = len(results)
    perched = [r for r in results if r["outcome"] == "perched"]
    errors = [r["final_error_cm"] for r in perched if r.get("final_error_cm") is not None]
    ttp = [r["time_to_perch_s"] for r in perched if r.get("time_to_perch_s") is not None]
    sim_s = sum(r.get("duration_s", 0.0) for r in results)
    outcomes: dict[str, int] = {}
    for r in results:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    attempts: dict[int, int] = {}
    for r in perched:
        attempts[r.get("attempts", 0)] = attempts.get(r.get("attempts", 0), 0) + 1
    return {
        "conditions": conditions,
        "runs": n,
        "success_rate": len(perched) / n if n else 0.0,
        "outcomes": outcomes,
        "crashes": outcomes.get("crashed", 0),
        "final_error_cm": {
            "median": _pct(errors, 50),
            "p95": _pct(errors, 95),
            "max": max(errors, default=float("nan")),
        },
        "time_to_perch_s": {
            "median": _pct(ttp, 50),
            "p95": _pct(ttp, 95),
            "max": max(ttp, default=float("nan")),
        },
        "attempts_when_perched": dict(sorted(attempts.items())),
        "setpoint_rate_hz_median": _pct([r.get("setpoint_rate_hz", 0.0) for r in results], 50),
        "frames_dropped_fraction": (
            sum(r.get("frames_dropped", 0) for r in results)
            / max(1, sum(r.get("frames_seen", 0) for r in results))
        ),
        "wall_s": wall_s,
        "simulated_s": sim_s,
        "speedup_vs_real_time": sim_s / wall_s if wall_s > 0 else float("nan"),
        "workers": workers,
        "time_scale": scale,
        "failures": [
            {k: r.get(k) for k in ("seed", "outcome", "reason", "final_error_cm", "attempts")}
            for r in results
            if r["outcome"] != "perched"
        ],
    }


def print_table(s: dict) -> None:
    fe, tp = s["final_error_cm"], s["time_to_perch_s"]
    rows = [
        ("conditions", s["conditions"]),
        ("runs", str(s["runs"])),
        ("perch success", f"{100 * s['success_rate']:.1f} %"),
        ("outcomes", ", ".join(f"{k} {v}" for k, v in sorted(s["outcomes"].items()))),
        ("crashes", str(s["crashes"])),
        (
            "final error median / p95 / max",
            f"{fe['median']:.2f} / {fe['p95']:.2f} / {fe['max']:.2f} cm",
        ),
        (
            "time to perch median / p95 / max",
            f"{tp['median']:.1f} / {tp['p95']:.1f} / {tp['max']:.1f} s",
        ),
        (
            "attempts (perched runs)",
            ", ".join(f"{k}: {v}" for k, v in s["attempts_when_perched"].items()),
        ),
        ("setpoint rate (median run)", f"{s['setpoint_rate_hz_median']:.1f} Hz"),
        ("frames dropped", f"{100 * s['frames_dropped_fraction']:.1f} %"),
        ("wall time", f"{s['wall_s']:.0f} s for {s['simulated_s']:.0f} simulated s"),
        (
            "speed-up vs real time",
            f"{s['speedup_vs_real_time']:.2f}x ({s['workers']} workers, clock x{s['time_scale']:g})",
        ),
    ]
    width = max(len(k) for k, _ in rows)
    print()
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    for f in s["failures"][:20]:
        print(f"  not perched: seed {f['seed']}: {f['outcome']} ({f['reason']})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--conditions", choices=[*CONDITIONS, "both"], default="nominal")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    p.add_argument(
        "--time-scale", type=float, default=2.0, help="simulated seconds per wall second per run"
    )
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--loss-mode", choices=["retry", "drop"], help="override the radio loss model")
    p.add_argument("--json", type=str, help="write the figures here")
    args = p.parse_args(argv)
    sets = list(CONDITIONS) if args.conditions == "both" else [args.conditions]
    report = {}
    ctx = multiprocessing.get_context("forkserver")
    for conditions in sets:
        seeds = range(args.first_seed, args.first_seed + args.runs)
        results = []
        t0 = time.monotonic()
        # (No max_tasks_per_child: on Python 3.11 replacing workers can deadlock the pool.)
        with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
            futures = [
                pool.submit(one_run, s, conditions, args.time_scale, args.loss_mode) for s in seeds
            ]
            for i, fut in enumerate(as_completed(futures), 1):
                r = fut.result()
                results.append(r)
                print(
                    f"  [{i:3d}/{args.runs}] seed {r['seed']:4d} {r['outcome']:<8} "
                    f"err {r.get('final_error_cm') if r.get('final_error_cm') is None else round(r['final_error_cm'], 2)} cm  "
                    f"{r.get('duration_s', 0):5.1f} sim-s in {r['wall_s']:5.1f} s",
                    file=sys.stderr,
                    flush=True,
                )
        s = summarise(
            sorted(results, key=lambda r: r["seed"]),
            time.monotonic() - t0,
            conditions,
            args.workers,
            args.time_scale,
        )
        print_table(s)
        report[conditions] = s
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
