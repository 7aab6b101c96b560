"""Radio benchmark: how steady the setpoint stream is while perception loads the CPU.

A simulated Crazyflie hovers under the ceiling target (``sim://`` through the real cflib
``Crazyflie``) while the radio streams position setpoints (a slow circle) at the profile's
``setpoint_rate_hz``. Two conditions, same duration:

- ``idle``: the radio alone;
- ``loaded``: the simulated FPV camera renders the target at the camera rate on its thread and
  the real perception detects and solves every frame through ``asyncio.to_thread``, as the
  pipeline does;
- ``stress``: on top of that, a thread renders and perceives frames back to back as fast as it
  can, forgetting its tracks each frame so every detection is a whole-frame search (the
  perception's worst case), to show the stream under a saturated core and a busy GIL.

Reported per condition: the achieved setpoint rate, the interval between consecutive setpoints
(p50 / p99 / max, clock ms; the firmware levels out after 500 ms without one), the state-
estimate rate read back, frames rendered and perceived per second with the perception time,
the simulator's real-time factor (simulated seconds per wall second achieved, and the
CPU-bound ceiling: simulated seconds one wall second of stepping could produce), and, to read
the jitter against, how far a thread that only sleeps 5 ms at a time oversleeps (the stalls the
machine and the GIL impose on any thread) and the machine's load average.

    python benchmarks/radio.py [--duration-s 10] [--time-scale 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from groundstation.clock import MonotonicClock, ScaledClock
from groundstation.profile import load_profile
from groundstation.radio import Radio
from groundstation.records import PositionSetpoint

HOVER_M = (0.0, 0.0, 1.2)
CIRCLE_RADIUS_M = 0.15
CIRCLE_PERIOD_S = 8.0


async def perceive(
    camera, perception, radio, stop: asyncio.Event, times_ms: list[float], seen: list[int]
) -> int:
    """The pipeline's load: every newest frame through the real perception, off the loop."""
    last, n = 0, 0
    while not stop.is_set():
        try:
            frame = await asyncio.wait_for(camera.next_frame(last), timeout=1.0)
        except (TimeoutError, EOFError):
            continue
        last = frame.index
        state = radio.state
        roll, pitch = (state.roll_deg, state.pitch_deg) if state else (0.0, 0.0)
        t0 = time.perf_counter()
        detections = await asyncio.to_thread(perception.process, frame, roll, pitch)
        times_ms.append(1000.0 * (time.perf_counter() - t0))
        seen[0] += bool(detections.measurements)
        n += 1
    return n


def stress(camera, perception, world, stop, counter: list[int]) -> None:
    """Render + whole-frame search back to back until told to stop (a worst-case CPU hog)."""
    from groundstation.records import Frame

    while not stop.is_set():
        t = world.time_s
        image = camera.render_at(t)
        perception.reset()
        perception.process(Frame(image=image, capture_time_s=t, index=counter[0] + 1))
        counter[0] += 1


async def stream(radio: Radio, duration_s: float) -> None:
    """A slow circle at hover height, updated at 20 Hz; the sender streams it at its own rate."""
    clock = radio.clock
    t0 = clock.now()
    while (t := clock.now() - t0) < duration_s:
        a = 2 * math.pi * t / CIRCLE_PERIOD_S
        radio.set_setpoint(
            PositionSetpoint(
                HOVER_M[0] + CIRCLE_RADIUS_M * math.cos(a),
                HOVER_M[1] + CIRCLE_RADIUS_M * math.sin(a),
                HOVER_M[2],
                0.0,
            )
        )
        await clock.sleep(0.05)


WARMUP_S = 2.0  # load running, not measured: first renders and detections build their caches


def canary(stop, gaps_ms: list[float]) -> None:
    """A thread that only sleeps 5 ms at a time: its worst oversleep is the stall the machine
    (other processes, the GIL) imposed on any thread, so the sender's jitter can be read
    against it."""
    last = time.perf_counter()
    while not stop.is_set():
        time.sleep(0.005)
        now = time.perf_counter()
        gaps_ms.append(1000.0 * (now - last) - 5.0)
        last = now


async def run_condition(radio: Radio, world, profile, condition: str, duration_s: float) -> dict:
    import contextlib
    import threading

    clock = radio.clock
    perception_ms: list[float] = []
    hog_frames, with_markers = [0], [0]
    stop, hog_stop = asyncio.Event(), threading.Event()
    async with contextlib.AsyncExitStack() as stack:
        camera = task = hog = None
        if condition != "idle":
            from groundstation.assembly import build_perception
            from groundstation.sim.camera import SimCamera

            camera = await stack.enter_async_context(SimCamera.from_profile(world, profile))
            task = asyncio.create_task(
                perceive(
                    camera,
                    build_perception(profile),
                    radio,
                    stop,
                    perception_ms,
                    with_markers,
                )
            )
        if condition == "stress":
            hog = threading.Thread(
                target=stress,
                daemon=True,
                args=(
                    SimCamera.from_profile(world, profile),
                    build_perception(profile),
                    world,
                    hog_stop,
                    hog_frames,
                ),
            )
            hog.start()
        canary_stop, canary_ms = threading.Event(), []
        canary_thread = threading.Thread(target=canary, args=(canary_stop, canary_ms), daemon=True)
        try:
            await stream(radio, WARMUP_S)
            # ---- measured window ----
            canary_thread.start()
            load_avg = os.getloadavg()[0]
            radio.sender.reset_statistics()
            perception_ms.clear()
            marks = (
                radio.stats.pose_records,
                hog_frames[0],
                with_markers[0],
                camera.frames_captured if camera else 0,
            )
            sim_before, wall_before = world.time_s, time.monotonic()
            steps_before, busy_before = world.stats.steps, world.stats.busy_wall_s
            t_start = clock.now()
            await stream(radio, duration_s)
            canary_stop.set()
            t_end = clock.now()
            elapsed_s = t_end - t_start
            # Only the sends of the measured window: stopping the load below can take long on
            # a busy machine, and the sender streams on meanwhile.
            sent_s = np.asarray(radio.sender.sent_times_s, dtype=float)
            sent_s = sent_s[(sent_s >= t_start) & (sent_s <= t_end)]
            wall_s = time.monotonic() - wall_before
            frames = (camera.frames_captured if camera else 0) - marks[3]
            perceived = len(perception_ms)
            seen = with_markers[0] - marks[2]
            hog_n = hog_frames[0] - marks[1]
            states = radio.stats.pose_records - marks[0]
            steps = world.stats.steps - steps_before
            busy_s = world.stats.busy_wall_s - busy_before
        finally:
            canary_stop.set()
            stop.set()
            hog_stop.set()
            if task is not None:
                await task
            if hog is not None:
                await asyncio.to_thread(hog.join)
    intervals_ms = 1000.0 * np.diff(sent_s)
    step_s = world.settings.physics_step_s
    return {
        "condition": condition,
        "duration_s": elapsed_s,
        "setpoints_sent": int(sent_s.size),
        "setpoint_rate_hz": sent_s.size / elapsed_s,
        "interval_p50_ms": float(np.percentile(intervals_ms, 50)),
        "interval_p99_ms": float(np.percentile(intervals_ms, 99)),
        "interval_max_ms": float(intervals_ms.max()),
        "state_rate_hz": states / elapsed_s,
        "frames_rendered_hz": frames / elapsed_s,
        "frames_perceived_hz": perceived / elapsed_s,
        "frames_with_marker_pct": 100.0 * seen / perceived if perceived else None,
        "perception_p50_ms": float(np.median(perception_ms)) if perception_ms else None,
        "stress_frames_hz": hog_n / elapsed_s,
        "sim_real_time_factor": (world.time_s - sim_before) / wall_s,
        "sim_rtf_ceiling": steps * step_s / busy_s if busy_s > 0 else math.inf,
        "sim_lag_skips": world.stats.lag_skips,
        "link_quality_pct": radio.link_state.link_quality_pct,
        "thread_oversleep_p99_ms": float(np.percentile(canary_ms, 99)) if canary_ms else None,
        "thread_oversleep_max_ms": float(max(canary_ms)) if canary_ms else None,
        "load_average_1min": load_avg,
    }


async def bench(args: argparse.Namespace) -> list[dict]:
    from groundstation.sim.driver import install_sim_driver
    from groundstation.sim.registry import register_world
    from groundstation.sim.world import SimWorld

    install_sim_driver()  # the radio knows only cflib: sim:// needs the simulator's driver

    profile = load_profile(args.profile) if args.profile else load_profile()
    clock = ScaledClock(args.time_scale) if args.time_scale != 1.0 else MonotonicClock()
    sim = profile.sim.model_copy(update={"start_flying": True, "start_position_m": HOVER_M})
    profile = profile.model_copy(update={"sim": sim})
    world = SimWorld.from_profile(profile, clock=clock, seed=args.seed)
    uri = register_world(world, "radio-benchmark")
    results = []
    try:
        async with Radio(uri, profile.radio, clock) as radio:
            for condition in ("idle", "loaded", "stress"):
                results.append(
                    await run_condition(radio, world, profile, condition, args.duration_s)
                )
            radio.set_setpoint(PositionSetpoint(*HOVER_M, 0.0))
    finally:
        world.close()
    for r in results:
        r["requested_rate_hz"] = profile.radio.setpoint_rate_hz
    return results


def print_table(results: list[dict], args: argparse.Namespace) -> None:
    print(
        f"radio benchmark: {args.duration_s:.0f} s per condition, clock x{args.time_scale:g}, "
        f"setpoints requested at {results[0]['requested_rate_hz']:.0f} Hz"
    )
    rows = [
        ("setpoint rate (Hz)", "setpoint_rate_hz", "{:.1f}"),
        ("interval p50 (ms)", "interval_p50_ms", "{:.1f}"),
        ("interval p99 (ms)", "interval_p99_ms", "{:.1f}"),
        ("interval max (ms)", "interval_max_ms", "{:.1f}"),
        ("state estimates (Hz)", "state_rate_hz", "{:.1f}"),
        ("frames rendered (Hz)", "frames_rendered_hz", "{:.1f}"),
        ("frames perceived (Hz)", "frames_perceived_hz", "{:.1f}"),
        ("frames with a marker (%)", "frames_with_marker_pct", "{:.0f}"),
        ("perception p50 (ms wall)", "perception_p50_ms", "{:.1f}"),
        ("extra render+search (Hz)", "stress_frames_hz", "{:.1f}"),
        ("sim real-time factor", "sim_real_time_factor", "{:.2f}"),
        ("sim RTF ceiling (CPU)", "sim_rtf_ceiling", "{:.1f}"),
        ("link quality (%)", "link_quality_pct", "{:.0f}"),
        ("5 ms sleeper oversleep p99", "thread_oversleep_p99_ms", "{:.1f}"),
        ("5 ms sleeper oversleep max", "thread_oversleep_max_ms", "{:.1f}"),
        ("machine load average", "load_average_1min", "{:.1f}"),
    ]
    header = f"{'':26}" + "".join(f"{r['condition']:>12}" for r in results)
    print(header)
    for label, key, fmt in rows:
        cells = "".join(
            f"{(fmt.format(r[key]) if r[key] is not None else '-'):>12}" for r in results
        )
        print(f"{label:26}{cells}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=10.0, help="per condition (clock s)")
    parser.add_argument("--time-scale", type=float, default=1.0, help="clock seconds per wall s")
    parser.add_argument("--profile", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, metavar="FILE")
    args = parser.parse_args(argv)
    results = asyncio.run(bench(args))
    print_table(results, args)
    if args.json:
        args.json.write_text(
            json.dumps(
                {"benchmark": "radio", "time_scale": args.time_scale, "results": results}, indent=2
            )
            + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
