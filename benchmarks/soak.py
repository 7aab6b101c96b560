"""The fault soak (issue 12): many seeded dry runs, each with several faults drawn from the
fault matrix (docs/faults.md), and a count of the runs that ended unsafe.

Each run is one whole dry run (cflib, the firmware-faithful simulator, the rendered camera,
the flight log), in its own forked process from the campaign engine's template
(``groundstation.campaign.isolation``), with a seeded random start and 2-4 faults drawn by
its seed, scheduled at random times of the flight (so they fall in every phase):
radio outages (0.3, 1, 1.5 or 3 s), a permanent radio loss, packet loss up to 30 %, latency
up to 150 ms, camera drop bursts, frozen frames, heavy noise and dropped frames, a battery that
runs low mid-flight, a magnet that does not hold, gusts. Unsafe (``campaign/verdict.py``):
left flying, motors cut in the air by anything but an emergency stop or the firmware watchdog
after a link loss that could not be ridden out, a wrong outcome, a truncated log, or a hang
(the run's time limit).

    python benchmarks/soak.py --runs 1000 --workers 2 --time-scale 1.5 --rows soak.jsonl

``--rows`` appends each run's row as it ends and skips the seeds already in the file, so the
1000 runs (about 3.7 hours on 2 cores) can be flown in several sittings or after a kill;
``--report soak.jsonl`` prints the tables of what is there (each row names its commit).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.campaign.isolation import run_isolated
from groundstation.campaign.status import RunStatus
from groundstation.profile import apply_overrides, load_profile

FAULTS = (
    "outage",
    "permanent_loss",
    "packet_loss",
    "latency",
    "drop_bursts",
    "freeze",
    "noise",
    "low_battery",
    "weak_magnet",
    "gusts",
)


def draw_faults(seed: int) -> tuple[dict[str, Any], list[str]]:
    """The profile overrides of one run and a description of its faults (seeded)."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi)
    off = rng.uniform(0.0, 0.3)
    over: dict[str, Any] = {
        "sim.start_flying": False,
        "sim.start_position_m": [float(off * np.cos(angle)), float(off * np.sin(angle)), 0.0],
        "sim.start_yaw_deg": float(rng.uniform(-180, 180)),
        "sim.camera_noise_sigma": float(rng.uniform(1.5, 3.0)),
        "sim.radio_loss_rate": 0.02,
        "sim.wind_mean_mps": [
            float(rng.uniform(-0.05, 0.05)),
            float(rng.uniform(-0.05, 0.05)),
            0.0,
        ],
    }
    picked = rng.choice(len(FAULTS), size=int(rng.integers(2, 5)), replace=False)
    described: list[str] = []
    for i in sorted(picked):
        name = FAULTS[i]
        if name == "outage":
            outages = []
            for _ in range(int(rng.integers(1, 3))):
                start_s = float(rng.uniform(5.0, 40.0))
                length_s = float(rng.choice([0.3, 1.0, 1.5, 3.0]))
                outages.append([round(start_s, 2), length_s])  # (start_s, duration_s)
            over["sim.radio_outages_s"] = sorted(outages)
            described.append(f"outages {outages}")
        elif name == "permanent_loss":
            at_s = round(float(rng.uniform(8.0, 40.0)), 2)
            over["sim.radio_permanent_loss_at_s"] = at_s
            described.append(f"permanent loss at {at_s} s")
        elif name == "packet_loss":
            rate = round(float(rng.uniform(0.05, 0.3)), 3)
            over["sim.radio_loss_rate"] = rate
            described.append(f"packet loss {rate}")
        elif name == "latency":
            ms = round(float(rng.uniform(20.0, 150.0)), 1)
            over["sim.radio_latency_ms"] = ms
            described.append(f"latency {ms} ms")
        elif name == "drop_bursts":
            over["sim.camera_drop_burst_rate"] = 0.03
            frames = int(rng.choice([8, 30, 90]))
            over["sim.camera_drop_burst_frames"] = frames
            described.append(f"drop bursts of {frames}")
        elif name == "freeze":
            over["sim.camera_freeze_rate"] = 0.02
            over["sim.camera_freeze_frames"] = int(rng.choice([5, 30]))
            described.append(f"freezes of {over['sim.camera_freeze_frames']}")
        elif name == "noise":
            over["sim.camera_noise_sigma"] = 6.0
            over["sim.camera_drop_rate"] = 0.2
            described.append("noise 6, 20 % dropped")
        elif name == "low_battery":
            fraction = round(float(rng.uniform(0.08, 0.2)), 3)
            over["sim.battery_start_fraction"] = fraction
            described.append(f"battery {fraction}")
        elif name == "weak_magnet":
            over["sim.magnet_force_n"] = 0.0
            described.append("magnet never holds")
        elif name == "gusts":
            gust = round(float(rng.uniform(0.15, 0.4)), 2)
            over["sim.wind_gust_std_mps"] = gust
            described.append(f"gusts {gust} m/s")
    return over, described


def make_task(seed: int, time_scale: float, time_limit_s: float, logs: Path) -> dict[str, Any]:
    overrides, faults = draw_faults(seed)
    overrides.update(
        {
            "sim.time_scale": time_scale,
            "logbook.directory": str(logs / f"run-{seed}"),
            "logbook.record_frames": False,
        }
    )
    profile = apply_overrides(load_profile(), overrides)
    return {
        "key": f"soak:{seed}",
        "seed": seed,
        "profile": profile.model_dump(mode="json"),
        "base_dir": str(profile.base_dir or Path.cwd()),
        "time_limit_s": time_limit_s,
        "check_safety": True,
        "log_runs": True,
        "faults": faults,
    }


def unsafe_reason(row: dict[str, Any]) -> str:
    if row.get("status") == RunStatus.TIMEOUT:
        return f"hang: {row.get('reason')}"
    if row.get("status") != RunStatus.COMPLETED:
        return f"harness: {row.get('error') or row.get('reason')}"
    return str(row.get("unsafe") or "")


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=False,
        )
        dirty = subprocess.run(
            ["git", "-C", str(Path(__file__).resolve().parent), "status", "--porcelain", "-uno"],
            capture_output=True,
            text=True,
            check=False,
        ).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else "?"
    except OSError:
        return "?"


def read_rows(paths: list[Path]) -> list[dict[str, Any]]:
    """Rows of earlier (or killed) soaks: one JSON object per line; a cut last line skipped."""
    rows: list[dict[str, Any]] = []
    for path in paths:
        if not path.exists():
            continue
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a soak killed mid-line
    return rows


def report(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Print the tables; returns the unsafe rows."""
    unsafe = [r for r in rows if r["unsafe"]]
    outcomes: dict[str, int] = {}
    for r in rows:
        what = str(r.get("outcome") or r.get("status"))
        outcomes[what] = outcomes.get(what, 0) + 1
    by_fault: dict[str, list[int]] = {}
    for r in rows:
        for f in r["faults"]:
            key = f.split(" ")[0]
            cell = by_fault.setdefault(key, [0, 0, 0])
            cell[0] += 1
            cell[1] += int(r.get("outcome") == "perched")
            cell[2] += int(bool(r["unsafe"]))
    commits = sorted({str(r.get("commit", "?")) for r in rows})
    seeds = sorted(int(r["seed"]) for r in rows if r.get("seed") is not None)
    print(
        f"\n{len(rows)} runs, seeds {seeds[0] if seeds else '-'}-{seeds[-1] if seeds else '-'}, "
        f"code {', '.join(commits)}"
    )
    print("\n| outcome | runs |\n|---|---|")
    for what, n in sorted(outcomes.items()):
        print(f"| {what} | {n} |")
    print("\n| fault (in the run) | runs | perched | unsafe |\n|---|---|---|---|")
    for key, (n, p, u) in sorted(by_fault.items()):
        print(f"| {key} | {n} | {p} | {u} |")
    print(f"\n**unsafe runs: {len(unsafe)} of {len(rows)}**")
    for r in unsafe:
        print(f"- seed {r.get('seed')}: {r['unsafe']} ({'; '.join(r['faults'])})")
    return unsafe


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--first-seed", type=int, default=20000)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--time-scale", type=float, default=1.5)
    ap.add_argument("--time-limit-s", type=float, default=240.0, help="wall seconds per run")
    ap.add_argument("--json", type=Path, help="write every row here (a JSON list, at the end)")
    ap.add_argument(
        "--rows",
        type=Path,
        help="append each row here as it finishes (JSON lines); seeds already in it are not "
        "flown again, so a soak split over several sittings (or killed) goes on where it was",
    )
    ap.add_argument(
        "--report",
        type=Path,
        nargs="+",
        help="fly nothing: print the tables of these --rows files together",
    )
    args = ap.parse_args()

    if args.report:
        return 1 if report(read_rows(args.report)) else 0
    seeds = [args.first_seed + i for i in range(args.runs)]
    earlier = read_rows([args.rows]) if args.rows else []
    done = {int(r["seed"]) for r in earlier if r.get("seed") is not None}
    todo = [seed for seed in seeds if seed not in done]
    if done:
        print(
            f"{len(seeds) - len(todo)} of {len(seeds)} seeds already in {args.rows}",
            file=sys.stderr,
        )
    commit = _commit()
    logs = Path(tempfile.mkdtemp(prefix="soak-logs-"))
    tasks = [make_task(seed, args.time_scale, args.time_limit_s, logs) for seed in todo]
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    load_start = os.getloadavg()[0]
    loads = [load_start]
    recorded: set[int] = set()

    def record(fut: Any, task: dict[str, Any]) -> None:
        row = fut.result()
        row["faults"] = task["faults"]
        row["unsafe"] = unsafe_reason(row)
        row["commit"] = commit
        row.pop("state_after", None)
        row.pop("output_tail", None)
        rows.append(row)
        recorded.add(int(task["seed"]))
        loads.append(os.getloadavg()[0])
        if args.rows:
            with open(args.rows, "a", encoding="utf-8") as fh:
                fh.write(json.dumps(row, default=str) + "\n")
        flag = f"UNSAFE: {row['unsafe']}" if row["unsafe"] else ""
        print(
            f"[{len(rows):4d}/{len(tasks)}] seed {row.get('seed')} "
            f"{row.get('outcome') or row.get('status')} {flag}  ({'; '.join(task['faults'])})",
            file=sys.stderr,
            flush=True,
        )

    def stop(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    # SIGTERM too (kill, a scheduler), and SIGINT set explicitly: a sitting started in the
    # background (nohup ... &) inherits SIGINT ignored.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    pool = ThreadPoolExecutor(max_workers=args.workers)
    futures = {pool.submit(run_isolated, t): t for t in tasks}
    try:
        for fut in as_completed(futures):
            record(fut, futures[fut])
    except KeyboardInterrupt:  # Ctrl+C, SIGTERM: no new runs; the ones in flight end, kept
        print("interrupted: finishing the runs in flight", file=sys.stderr, flush=True)
        pool.shutdown(wait=True, cancel_futures=True)
        for fut, task in futures.items():
            if fut.done() and not fut.cancelled() and int(task["seed"]) not in recorded:
                record(fut, task)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    wall_s = time.monotonic() - t0
    print(
        f"\nfault soak: {len(rows)} runs flown now, {args.workers} workers, clock x{args.time_scale:g}"
    )
    print(
        f"wall {wall_s:.0f} s, load 1-min at start {load_start:.2f}, "
        f"min / max {min(loads):.2f} / {max(loads):.2f}, at end {os.getloadavg()[0]:.2f}"
    )
    unsafe = report(earlier + rows)
    if args.json:
        args.json.write_text(json.dumps(earlier + rows, indent=1, default=str) + "\n")
    return 1 if unsafe else 0


if __name__ == "__main__":
    sys.exit(main())
