"""Does the Foxglove live view slow the control loop? Dry runs with and without it, one run.

    python benchmarks/live_view_rate.py [--runs 2] [--seed 0]

Each pair flies the same seeded dry run twice in real time: once plain, once with
``LiveView`` streaming and a WebSocket client (the tests' Foxglove protocol client) subscribed
to every topic, images included. Prints the setpoint rate the radio's sender thread achieved
and the planner tick interval p50 / p99 (from the pipeline's own tick times), plus the load.

The client runs in its own process (``--client process``, the default), as Foxglove does on an
operator's machine; ``--client inline`` runs it on the pipeline's own event loop, which then
also pays for decoding every message.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from groundstation.assembly import build_pipeline
from groundstation.profile import load_profile
from groundstation.records import PlannerTick


def _client_process(url: str, stop: Any, out: Any) -> None:
    """A Foxglove client in a process of its own: message counts per topic into ``out``."""
    from foxglove_client import FoxgloveClient

    async def main() -> None:
        client = FoxgloveClient(url)
        done = asyncio.Event()
        loop = asyncio.get_running_loop()

        def wait() -> None:
            stop.wait()
            loop.call_soon_threadsafe(done.set)

        threading.Thread(target=wait, daemon=True).start()
        await client.run(300, done)
        out.put({topic: len(msgs) for topic, msgs in client.messages.items()})

    asyncio.run(main())


async def fly(seed: int, live: bool, client_mode: str = "process") -> dict[str, float]:
    profile = load_profile()
    profile.logbook.enabled = False
    pipeline = build_pipeline(profile, simulate=True, seed=seed, log_runs=False)
    ticks: list[float] = []
    sub = pipeline.bus.subscribe(PlannerTick, coalesce=False, max_events=100_000)
    tasks = []
    view = client = None
    if live:
        from foxglove_client import FoxgloveClient

        from groundstation.live.foxglove_view import LiveView

        view = LiveView(pipeline.bus, port=0, gear_b_m=profile.gear.position_m)
        tasks = [asyncio.create_task(view.run())]
        if client_mode == "inline":
            client = FoxgloveClient(view.url)
            stop = asyncio.Event()
            tasks.append(asyncio.create_task(client.run(300, stop)))
        else:
            ctx = mp.get_context("spawn")
            stop_mp, counts_q = ctx.Event(), ctx.Queue()
            proc = ctx.Process(target=_client_process, args=(view.url, stop_mp, counts_q))
            proc.start()

    async def collect() -> None:
        async for tick in sub:
            ticks.append(tick.time_s)

    collector = asyncio.create_task(collect())
    summary = await pipeline.run(autostart=True)
    sub.close()
    await collector
    counts: dict[str, int] = {}
    if live:
        if client is not None:
            stop.set()
            await tasks[1]
            counts = {topic: len(msgs) for topic, msgs in client.messages.items()}
        else:
            stop_mp.set()
            counts = await asyncio.to_thread(counts_q.get, True, 30.0)
            await asyncio.to_thread(proc.join, 30.0)
        tasks[0].cancel()
        await asyncio.gather(tasks[0], return_exceptions=True)
    d = np.diff(np.asarray(ticks)) * 1e3
    return {
        "rate_hz": float(summary.setpoint_rate_hz),
        "p50_ms": float(np.percentile(d, 50)) if d.size else float("nan"),
        "p99_ms": float(np.percentile(d, 99)) if d.size else float("nan"),
        "messages": float(sum(counts.values())),
        "images": float(counts.get("/camera/image", 0)),
        "outcome": str(summary.outcome),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--client", choices=("process", "inline"), default="process")
    args = ap.parse_args()
    print(f"client {args.client}; load average at start {os.getloadavg()}")
    print("| run | live view | outcome | setpoint rate | tick p50 / p99 | messages (images) |")
    print("|---|---|---|---|---|---|")
    for i in range(args.runs):
        for live in (False, True):
            r = asyncio.run(fly(args.seed + i, live, args.client))
            print(
                f"| {i + 1} | {'on' if live else 'off'} | {r['outcome']} | {r['rate_hz']:.2f} Hz | "
                f"{r['p50_ms']:.1f} / {r['p99_ms']:.1f} ms | {r['messages']:.0f} "
                f"({r['images']:.0f}) |",
                flush=True,
            )
    print(f"load average at end {os.getloadavg()}")


if __name__ == "__main__":
    main()
