"""The planner alone in closed loop: seeded perches of the point drone in tests/planner_kit.py.

Not the dry-run benchmark (that one flies the whole pipeline against the simulator): this
isolates the planner's logic and default gates from vision and flight dynamics. The drone follows
position setpoints with a first-order lag and drifts in an Ornstein-Uhlenbeck gust; the estimate
is the true error at capture time (so it is late by the frame age) plus Gaussian noise, with a
share of frames lost; the magnet sometimes fails to catch. Reported per condition: outcome
counts, final horizontal miss at attachment, time to perch, attempts.

    python benchmarks/planner_kinematic.py [--runs 200] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from planner_kit import DelayedNoisyWorld, fly

from groundstation import records
from groundstation.planner import Planner, PlannerSettings

CONDITIONS = {
    "nominal": {
        "noise_cm": 0.3,
        "noise_deg": 0.5,
        "drop_rate": 0.05,
        "estimate_age_s": 0.05,
        "tau_s": 0.25,
        "gust_mps": 0.03,
        "magnet_fail_p": 0.05,
    },
    "hard": {
        "noise_cm": 0.8,
        "noise_deg": 1.5,
        "drop_rate": 0.20,
        "estimate_age_s": 0.15,
        "tau_s": 0.4,
        "gust_mps": 0.05,
        "magnet_fail_p": 0.20,
    },
    # Beyond what the drone can hold (~4 cm of wander): shows every run still ends safely.
    "extreme": {
        "noise_cm": 0.8,
        "noise_deg": 1.5,
        "drop_rate": 0.20,
        "estimate_age_s": 0.15,
        "tau_s": 0.4,
        "gust_mps": 0.10,
        "magnet_fail_p": 0.20,
    },
}
#: Share of --runs flown per condition (the extreme runs last until the perch time limit).
RUN_SHARE = {"nominal": 1.0, "hard": 1.0, "extreme": 0.25}


def one_run(seed: int, cond: dict) -> dict:
    rng = np.random.default_rng(seed)
    c = dict(cond)
    fail_p = c.pop("magnet_fail_p")
    world = DelayedNoisyWorld(
        seed=seed,
        pos_m=np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0]),
        yaw_deg=float(rng.uniform(-180, 180)),
        target_yaw_deg=float(rng.uniform(-180, 180)),
        magnet_works=[bool(rng.random() >= fail_p) for _ in range(5)],
        **c,
    )
    planner = Planner(PlannerSettings())
    fly(world, planner, 200.0)
    decisive = [
        e.reason
        for e in planner.drain_events()
        if isinstance(e, records.PhaseChange) and e.phase in ("landing", "aborted", "crashed")
    ]
    return {
        "seed": seed,
        "outcome": planner.outcome,
        "miss_cm": world.horizontal_miss_m() * 100 if world.attached else None,
        "time_s": world.now_s,
        "attempts": planner.attempt,
        "reason": decisive[0] if decisive else planner.reason,
    }


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))] if s else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    results = {}
    print(
        f"{'condition':10s} {'runs':>5s} {'perched':>8s} {'landed':>7s} {'other':>6s} "
        f"{'miss med':>9s} {'p95':>6s} {'max':>6s} {'t med s':>8s} {'t p95':>6s} "
        f"{'att>1':>6s} {'wall s':>7s}"
    )
    for name, cond in CONDITIONS.items():
        t0 = time.perf_counter()
        n = max(1, int(args.runs * RUN_SHARE[name]))
        runs = [one_run(seed, cond) for seed in range(n)]
        wall_s = time.perf_counter() - t0
        perched = [r for r in runs if r["outcome"] == "perched"]
        miss = [r["miss_cm"] for r in perched]
        times = [r["time_s"] for r in perched]
        row = {
            "runs": len(runs),
            "perched": len(perched),
            "landed": sum(r["outcome"] == "landed" for r in runs),
            "other": sum(r["outcome"] not in ("perched", "landed") for r in runs),
            "miss_median_cm": statistics.median(miss) if miss else None,
            "miss_p95_cm": pct(miss, 0.95),
            "miss_max_cm": max(miss) if miss else None,
            "time_median_s": statistics.median(times) if times else None,
            "time_p95_s": pct(times, 0.95),
            "runs_with_retries": sum(r["attempts"] > 1 for r in runs),
            "wall_s": wall_s,
            "failures": [r for r in runs if r["outcome"] != "perched"][:5],
            "outcomes_safe": all(
                r["outcome"] in ("perched", "landed", "aborted", "crashed") for r in runs
            ),
        }
        results[name] = row

        def f(v, spec):
            return (
                format(v, spec)
                if v is not None
                else format("-", spec.rstrip("f").split(".")[0] + "s")
            )

        print(
            f"{name:10s} {row['runs']:5d} {row['perched']:8d} {row['landed']:7d} "
            f"{row['other']:6d} {f(row['miss_median_cm'], '9.2f')} {f(row['miss_p95_cm'], '6.2f')} "
            f"{f(row['miss_max_cm'], '6.2f')} {f(row['time_median_s'], '8.1f')} "
            f"{f(row['time_p95_s'], '6.1f')} {row['runs_with_retries']:6d} {wall_s:7.1f}"
        )
        for r in row["failures"]:
            print(
                f"    seed {r['seed']}: {r['outcome']} after {r['attempts']} attempt(s): {r['reason']}"
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
