"""Does the dashboard slow the control loop? The same seeded dry runs with and without it.

Two ways, both at real time (clock x1, the way an operator watches a dry run):

* ``inproc``: the pipeline alone (autostart) vs the pipeline under ``DashboardApp`` driven by
  its keys c, a, s (Textual headless driver: every widget is laid out and composited at the
  refresh rate, only the final write of escape codes to a terminal is skipped). Every PlannerTick is collected from the bus
  (``coalesce=False``), giving the planner rate and its tick-interval jitter, plus the event
  loop's lag measured by a 5 ms probe.
* ``pty``: the real command, ``groundstation fly --sim`` in a pseudo-terminal (dashboard fully
  drawn, keys c, a, s typed like an operator, q at the end) vs ``--headless``; the figure is
  the summary's ``setpoint_rate_hz``.

    python benchmarks/dashboard_rate.py [--runs 3] [--seed 0] [--mode inproc|pty|both] [--json FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


async def _lag_probe(samples: list[float], period_s: float = 0.005) -> None:
    """How late the loop wakes a task: what a blocking UI callback would cost the planner.

    Cancel it when the run has ended (app shutdown is not flight time)."""
    loop = asyncio.get_running_loop()
    while True:
        t0 = loop.time()
        await asyncio.sleep(period_s)
        samples.append(max(0.0, loop.time() - t0 - period_s))


async def _one_inproc(seed: int, with_dashboard: bool, timeout_s: float) -> dict:
    from groundstation.assembly import build_pipeline
    from groundstation.profile import load_profile
    from groundstation.records import PlannerTick

    profile = load_profile(None)
    profile = profile.model_copy(
        update={"logbook": profile.logbook.model_copy(update={"enabled": False})}
    )
    pipeline = build_pipeline(profile, simulate=True, seed=seed)
    ticks = pipeline.bus.subscribe(PlannerTick, coalesce=False, max_events=1_000_000)
    lag: list[float] = []
    probe = asyncio.create_task(_lag_probe(lag))
    refreshes = 0
    wall0 = time.monotonic()
    try:
        async with asyncio.timeout(timeout_s):
            if with_dashboard:
                from groundstation.dashboard.app import DashboardApp

                app = DashboardApp(pipeline)
                async with app.run_test(size=(130, 42)) as pilot:
                    # Like an operator: each key once the state allows it.
                    for key, state in (("c", "connected"), ("a", "armed"), ("s", "perching")):
                        await pilot.press(key)
                        while pipeline.state != state and app.pipeline_error is None:
                            await pilot.pause(0.02)
                    while app.summary is None and app.pipeline_error is None:
                        await pilot.pause(0.1)
                    probe.cancel()
                    refreshes = app.refreshes
                if app.pipeline_error is not None:
                    raise app.pipeline_error
                summary = app.summary
            else:
                summary = await pipeline.run(autostart=True)
                probe.cancel()
    finally:
        probe.cancel()
        await asyncio.wait([probe])
    wall_s = time.monotonic() - wall0
    times = []
    while (rec := ticks.get_nowait()) is not None:
        times.append(rec.time_s)
    scale = pipeline.clock.scale
    intervals_ms = [(b - a) * 1000.0 / scale for a, b in itertools.pairwise(times)]
    span_s = (times[-1] - times[0]) if len(times) > 1 else float("nan")
    return {
        "seed": seed,
        "dashboard": with_dashboard,
        "outcome": summary.outcome,
        "setpoint_rate_hz": summary.setpoint_rate_hz,
        "planner_rate_hz": (len(times) - 1) / span_s if len(times) > 1 else float("nan"),
        "tick_p50_ms": _pct(intervals_ms, 0.5),
        "tick_p99_ms": _pct(intervals_ms, 0.99),
        "tick_max_ms": max(intervals_ms, default=float("nan")),
        "loop_lag_p99_ms": _pct(lag, 0.99) * 1000.0,
        "loop_lag_max_ms": max(lag, default=float("nan")) * 1000.0,
        "ui_refresh_hz": refreshes / wall_s if with_dashboard else 0.0,
        "wall_s": wall_s,
    }


def _one_pty(seed: int, with_dashboard: bool, timeout_s: float) -> dict:
    """Run the real CLI; in a pseudo-terminal when the dashboard is wanted."""
    import pty
    import select
    import subprocess

    out = Path(tempfile.mkdtemp()) / "summary.json"
    cmd = [
        sys.executable,
        "-m",
        "groundstation",
        "fly",
        "--sim",
        "--seed",
        str(seed),
        "--no-log",
        "--summary-json",
        str(out),
    ]
    wall0 = time.monotonic()
    if not with_dashboard:
        subprocess.run(
            cmd + ["--headless"],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            timeout=timeout_s,
            check=False,
        )
    else:
        pid, fd = pty.fork()
        if pid == 0:  # child: the operator's terminal
            os.environ.update({"TERM": "xterm-256color", "COLUMNS": "130", "LINES": "42"})
            os.chdir(ROOT)
            os.execv(sys.executable, cmd)
        import fcntl
        import struct
        import termios

        fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 42, 130, 0, 0))
        # Type like an operator: each key once the header shows the state it is meant for.
        typed = [(b"state: disconnected", "c"), (b"state: connected", "a"), (b"state: armed", "s")]
        tail = b""
        quit_sent_s = None
        try:
            while time.monotonic() - wall0 < timeout_s:
                r, _, _ = select.select([fd], [], [], 0.1)
                if r:
                    try:
                        chunk = os.read(fd, 65536)
                    except OSError:
                        break
                    if not chunk:
                        break
                    tail = (tail + chunk)[-200_000:]
                now = time.monotonic() - wall0
                if typed and typed[0][0] in tail:
                    os.write(fd, typed.pop(0)[1].encode())
                    tail = b""
                # The dashboard stays open after the run ends (the operator reads it): quit then.
                if (
                    not typed
                    and b"RUN ENDED" in tail
                    and (quit_sent_s is None or now - quit_sent_s > 2.0)
                ):
                    os.write(fd, b"q")
                    quit_sent_s = now
                done, _ = os.waitpid(pid, os.WNOHANG)
                if done:
                    pid = 0
                    break
        finally:
            if pid:  # still running at the timeout
                os.kill(pid, 15)
                os.waitpid(pid, 0)
            os.close(fd)
    wall_s = time.monotonic() - wall0
    if not out.exists():
        return {
            "seed": seed,
            "dashboard": with_dashboard,
            "outcome": "no summary",
            "setpoint_rate_hz": float("nan"),
            "wall_s": wall_s,
        }
    s = json.loads(out.read_text())
    return {
        "seed": seed,
        "dashboard": with_dashboard,
        "outcome": s["outcome"],
        "setpoint_rate_hz": s["setpoint_rate_hz"],
        "wall_s": wall_s,
    }


def _table(rows: list[dict], keys: list[str]) -> str:
    head = " | ".join(f"{k:>15}" for k in keys)
    lines = [head, "-" * len(head)]
    for r in rows:
        cells = []
        for k in keys:
            v = r.get(k, "")
            cells.append(f"{v:15.2f}" if isinstance(v, float) else f"{v!s:>15}")
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def _mean(rows: list[dict], key: str, dash: bool) -> float:
    vals = [r[key] for r in rows if r["dashboard"] == dash and isinstance(r.get(key), float)]
    return statistics.fmean(vals) if vals else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="seeded runs per variant")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument("--mode", choices=("inproc", "pty", "both"), default="both")
    parser.add_argument("--timeout", type=float, default=240.0, help="per run, wall seconds")
    parser.add_argument("--json", type=Path, help="write the rows and means here")
    args = parser.parse_args(argv)
    result: dict[str, object] = {}
    seeds = range(args.seed, args.seed + args.runs)
    if args.mode in ("inproc", "both"):
        rows = []
        for seed in seeds:
            for dash in (False, True):
                rows.append(asyncio.run(_one_inproc(seed, dash, args.timeout)))
                print(
                    f"inproc seed {seed} dashboard={dash}: {rows[-1]['outcome']}", file=sys.stderr
                )
        keys = [
            "seed",
            "dashboard",
            "outcome",
            "setpoint_rate_hz",
            "planner_rate_hz",
            "tick_p50_ms",
            "tick_p99_ms",
            "tick_max_ms",
            "loop_lag_p99_ms",
            "loop_lag_max_ms",
            "ui_refresh_hz",
        ]
        print("in-process (Textual headless driver), clock x1\n" + _table(rows, keys))
        means = {
            f"{k}_{'dashboard' if d else 'headless'}": _mean(rows, k, d)
            for k in keys[3:]
            for d in (False, True)
        }
        print("means: " + ", ".join(f"{k}={v:.2f}" for k, v in means.items()) + "\n")
        result["inproc"] = {"rows": rows, "means": means}
    if args.mode in ("pty", "both"):
        rows = []
        for seed in seeds:
            for dash in (False, True):
                rows.append(_one_pty(seed, dash, args.timeout))
                print(f"pty seed {seed} dashboard={dash}: {rows[-1]['outcome']}", file=sys.stderr)
        keys = ["seed", "dashboard", "outcome", "setpoint_rate_hz", "wall_s"]
        print(
            "real command (groundstation fly --sim, dashboard in a pseudo-terminal)\n"
            + _table(rows, keys)
        )
        means = {
            f"setpoint_rate_hz_{'dashboard' if d else 'headless'}": _mean(
                rows, "setpoint_rate_hz", d
            )
            for d in (False, True)
        }
        print("means: " + ", ".join(f"{k}={v:.2f}" for k, v in means.items()))
        result["pty"] = {"rows": rows, "means": means}
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
