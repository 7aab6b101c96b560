"""Many seeded dry runs of the whole pipeline (cflib included) against the simulator.

A thin call of the campaign engine (``groundstation campaign``, docs/campaign.md) on the
nominal or hard conditions of ``examples/dry_runs_nominal.toml`` / ``dry_runs_hard.toml``: each
run is one ``Pipeline`` on the built-in simulator, exactly what ``groundstation fly --sim`` runs,
with a seeded random start (0.5 to 1.0 m below the target, up to 0.3 m off to the side, any
heading) and seeded conditions, in its own process on a local Dask cluster (one worker per core
by default), each on a ``ScaledClock`` (``--time-scale``); the table reports the aggregate
speed-up actually achieved, and how many runs were flagged because the simulator fell behind
its clock (a loaded machine), which are not counted as planner failures.

``--engine pool`` flies the very same plan (runs, seeds, profiles) in the process pool this
benchmark used before the engine (``ProcessPoolExecutor`` on forkserver, runs one after another
in each worker process, no per-run fork), and ``--engine both`` runs the engine and then the pool
in one invocation and prints the two side by side (issue 15's "no slower than the pool").

    python benchmarks/dry_runs.py --runs 200 --conditions nominal --json out.json
    python benchmarks/dry_runs.py --runs 50 --conditions hard
    python benchmarks/dry_runs.py --runs 200 --engine both
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from groundstation.campaign.engine import run_campaign
from groundstation.campaign.plan import CampaignPlan, plan_campaign
from groundstation.campaign.spec import load_spec, spec_from_dict
from groundstation.campaign.status import RunStatus
from groundstation.vocabulary import Outcome

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
CONDITIONS = {
    "nominal": EXAMPLES / "dry_runs_nominal.toml",
    "hard": EXAMPLES / "dry_runs_hard.toml",
}


def campaign_spec(conditions: str, runs: int, time_scale: float, first_seed: int, loss_mode):
    """The example spec with this benchmark's run count, clock, seeds and loss model."""
    path = CONDITIONS[conditions]
    data = load_spec(path).model_dump(mode="json")
    data.update(runs_per_cell=runs, time_scale=time_scale, first_seed=first_seed)
    if loss_mode:
        data["fixed"]["sim.radio_loss_mode"] = loss_mode
    return spec_from_dict(data, path)


def _pool_run(task: dict) -> dict:
    """One run in a pool worker process, as the old benchmark flew it (one thread for OpenCV)."""
    import cv2

    from groundstation.campaign.execute import execute_run

    cv2.setNumThreads(1)
    return execute_run(task)


def run_pool(plan: CampaignPlan, workers: int) -> list[dict]:
    """Every run of ``plan`` in the old process pool; rows as the engine finishes them."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    by_key = {run.key: run for run in plan.runs}
    rows = []
    context = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        futures = [pool.submit(_pool_run, run.task()) for run in plan.runs]
        for fut in as_completed(futures):
            raw = fut.result()
            run = by_key[raw["key"]]
            row = run.finish(raw, plan.spec.time_scale)
            rows.append(row)
            print(f"[{len(rows)}/{len(plan.runs)}] seed {row['seed']}: {row.get('outcome')}")
    return rows


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def summarise(
    results: list[dict], wall_s: float, conditions: str, workers: int, scale: float
) -> dict:
    n = len(results)
    counted = [r for r in results if r.get("counted")]
    perched = [r for r in results if r.get("outcome") == Outcome.PERCHED]
    perched_counted = [r for r in counted if r.get("outcome") == Outcome.PERCHED]
    errors = [r["final_error_cm"] for r in perched if r.get("final_error_cm") is not None]
    ttp = [r["time_to_perch_s"] for r in perched if r.get("time_to_perch_s") is not None]
    sim_s = sum(r.get("duration_s") or 0.0 for r in results)
    outcomes: dict[str, int] = {}
    for r in results:
        what = r.get("outcome") or r.get("status")
        outcomes[what] = outcomes.get(what, 0) + 1
    attempts: dict[int, int] = {}
    for r in perched:
        attempts[r.get("attempts") or 0] = attempts.get(r.get("attempts") or 0, 0) + 1
    return {
        "conditions": conditions,
        "runs": n,
        "success_rate": len(perched) / n if n else 0.0,
        "counted": len(counted),
        "success_rate_counted": len(perched_counted) / len(counted) if counted else None,
        "flagged_sim_behind": sum(1 for r in results if r.get("sim_ok") is False),
        "timeouts": sum(1 for r in results if r.get("status") == RunStatus.TIMEOUT),
        "outcomes": outcomes,
        "crashes": outcomes.get(Outcome.CRASHED, 0),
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
        "setpoint_rate_hz_median": _pct([r.get("setpoint_rate_hz") or 0.0 for r in results], 50),
        "frames_dropped_fraction": (
            sum(r.get("frames_dropped") or 0 for r in results)
            / max(1, sum(r.get("frames_seen") or 0 for r in results))
        ),
        "wall_s": wall_s,
        "simulated_s": sim_s,
        "speedup_vs_real_time": sim_s / wall_s if wall_s > 0 else float("nan"),
        "workers": workers,
        "time_scale": scale,
        "load_1m": [r.get("load_start") for r in results if r.get("load_start") is not None],
        "failures": [
            {k: r.get(k) for k in ("seed", "outcome", "status", "reason", "sim_ok", "replay")}
            for r in results
            if r.get("outcome") != Outcome.PERCHED
        ],
    }


def print_table(s: dict) -> None:
    fe, tp = s["final_error_cm"], s["time_to_perch_s"]
    loads = s["load_1m"]
    counted = s["success_rate_counted"]
    rows = [
        ("conditions", s["conditions"]),
        ("runs", str(s["runs"])),
        ("perch success", f"{100 * s['success_rate']:.1f} %"),
        (
            "perch success (counted runs)",
            f"{100 * counted:.1f} % of {s['counted']}" if counted is not None else "-",
        ),
        ("flagged: simulator behind", str(s["flagged_sim_behind"])),
        ("timeouts", str(s["timeouts"])),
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
        ("load (1 min) at run starts", f"{min(loads):.2f} - {max(loads):.2f}" if loads else "-"),
    ]
    width = max(len(k) for k, _ in rows)
    print()
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    for f in s["failures"][:20]:
        flag = "" if f["sim_ok"] is not False else " [flagged: simulator behind]"
        what = f["outcome"] or f["status"]
        print(f"  not perched: seed {f['seed']}: {what} ({f['reason']}){flag}")


def print_side_by_side(engine: dict, pool: dict) -> None:
    """The two engines on the same plan: wall time, throughput, per-run cost."""

    def per_run_s(s: dict) -> float:
        return s["wall_s"] * s["workers"] / max(1, s["runs"])

    print("\n  | engine | wall | simulated | throughput | wall x workers per run | perched |")
    print("  |---|---|---|---|---|---|")
    for name, s in (("process pool", pool), ("campaign engine (Dask)", engine)):
        print(
            f"  | {name} | {s['wall_s']:.0f} s | {s['simulated_s']:.0f} s | "
            f"{s['speedup_vs_real_time']:.2f}x real time | {per_run_s(s):.1f} s | "
            f"{100 * s['success_rate']:.1f} % |"
        )
    print(f"  engine / pool wall time: {engine['wall_s'] / pool['wall_s']:.3f}")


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
    p.add_argument("--out", type=Path, help="keep the campaign table and report here")
    p.add_argument(
        "--engine",
        choices=["campaign", "pool", "both"],
        default="campaign",
        help="the campaign engine, the old process pool, or both in turn on the same plan",
    )
    args = p.parse_args(argv)
    sets = list(CONDITIONS) if args.conditions == "both" else [args.conditions]
    engines = ["campaign", "pool"] if args.engine == "both" else [args.engine]
    report: dict[str, dict] = {}
    for conditions in sets:
        spec = campaign_spec(
            conditions, args.runs, args.time_scale, args.first_seed, args.loss_mode
        )
        plan = plan_campaign(spec)
        for engine in engines:
            t0 = time.monotonic()
            if engine == "pool":
                rows = run_pool(plan, args.workers)
                wall_s = time.monotonic() - t0
            else:
                with tempfile.TemporaryDirectory(prefix="dry-runs-") as tmp:
                    out = args.out / conditions if args.out else Path(tmp)
                    rows = run_campaign(plan, out, workers=args.workers).rows
                    wall_s = time.monotonic() - t0
                    if args.out:
                        from groundstation.campaign.report import write_report

                        write_report(plan, rows, out)
            s = summarise(
                sorted(rows, key=lambda r: r["seed"]),
                wall_s,
                conditions,
                args.workers,
                args.time_scale,
            )
            s["engine"] = engine
            print(f"\n  engine: {engine}")
            print_table(s)
            report[conditions if len(engines) == 1 else f"{conditions}/{engine}"] = s
        if len(engines) == 2:
            print_side_by_side(report[f"{conditions}/campaign"], report[f"{conditions}/pool"])
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
