"""Take off, fly a square with streamed position setpoints, land, print what the drone reported.

The same script flies the simulated Crazyflie and a real one; only the URI differs:

    python examples/fly_square.py --uri sim://square
    python examples/fly_square.py --uri radio://0/80/2M/E7E7E7E7E7 --side-m 0.5 --height-m 0.5

For ``sim://`` URIs the script builds the simulated world (from the profile's ``[sim]`` section)
and registers it under that name before connecting; from there on everything goes through cflib
exactly as with a Crazyradio. A real flight needs an absolute position estimate on board (Flow
deck, Lighthouse or motion capture) and a clear 1 m x 1 m area: see docs/radio.md.
Exit status: 0 after a completed flight and landing, 1 on any radio error.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import statistics
import sys
from pathlib import Path

from groundstation.clock import MonotonicClock, ScaledClock
from groundstation.profile import load_profile
from groundstation.radio import Radio, RadioError
from groundstation.records import DroneState, PositionSetpoint


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--uri", default="sim://square", help="cflib URI (radio://..., usb://0, sim://name)"
    )
    p.add_argument(
        "--profile", type=Path, help="profile TOML or shipped profile name (default: default)"
    )
    p.add_argument("--side-m", type=float, default=0.5, help="side of the square (m)")
    p.add_argument("--height-m", type=float, default=0.5, help="flight height above take-off (m)")
    p.add_argument("--tolerance-m", type=float, default=0.05, help="corner reached within (m)")
    p.add_argument("--corner-timeout-s", type=float, default=8.0, help="give up on a corner after")
    p.add_argument(
        "--time-scale",
        type=float,
        default=None,
        help="simulated seconds per wall second (sim:// only; default: the profile's "
        "sim.time_scale)",
    )
    return p.parse_args(argv)


async def reach(radio: Radio, target: PositionSetpoint, tol_m: float, timeout_s: float) -> float:
    """Stream ``target`` until the estimate is within ``tol_m`` (or time is up); the distance."""
    radio.set_setpoint(target)
    deadline_s = radio.clock.now() + timeout_s
    while True:
        s = radio.state
        dist = math.dist((s.x_m, s.y_m, s.z_m), (target.x_m, target.y_m, target.z_m))
        if dist <= tol_m or radio.clock.now() >= deadline_s:
            return dist
        await radio.clock.sleep(0.05)


async def record(radio: Radio, into: list[DroneState]) -> None:
    async for state in radio.state_estimates():
        into.append(state)


async def fly(args: argparse.Namespace) -> int:
    profile = load_profile(args.profile) if args.profile else load_profile()
    settings = profile.radio.model_copy(update={"uri": args.uri})
    world = None
    if args.uri.startswith("sim://"):
        from groundstation.sim.driver import install_sim_driver
        from groundstation.sim.registry import register_world
        from groundstation.sim.world import SimWorld

        install_sim_driver()  # cflib then reaches the simulated Crazyflie for sim:// URIs

        scale = profile.sim.time_scale if args.time_scale is None else args.time_scale
        clock = ScaledClock(scale) if scale != 1.0 else MonotonicClock()
        world = SimWorld.from_profile(profile, clock=clock)
        register_world(world, args.uri[len("sim://") :].strip("/") or None)
    else:
        clock = MonotonicClock()

    states: list[DroneState] = []
    corners: list[tuple[PositionSetpoint, float]] = []
    try:
        async with Radio(args.uri, settings, clock) as radio:
            recorder = asyncio.create_task(record(radio, states))
            try:
                await radio.arm()
                start = radio.state
                battery_start = radio.battery_state
                z = start.z_m + args.height_m
                print(
                    f"connected to {args.uri}: start ({start.x_m:.2f}, {start.y_m:.2f}, "
                    f"{start.z_m:.2f}) m, battery {battery_start.voltage_v:.2f} V"
                )
                await radio.takeoff(z, duration_s=max(1.0, args.height_m / 0.3))
                x0, y0, yaw = start.x_m, start.y_m, start.yaw_deg
                side = args.side_m
                for dx, dy in ((side, 0.0), (side, side), (0.0, side), (0.0, 0.0)):
                    target = PositionSetpoint(x0 + dx, y0 + dy, z, yaw)
                    await reach(radio, target, args.tolerance_m, args.corner_timeout_s)
                    await radio.clock.sleep(0.5)  # settle on the corner
                    s = radio.state
                    corners.append(
                        (target, math.dist((s.x_m, s.y_m, s.z_m), (target.x_m, target.y_m, z)))
                    )
                link = radio.link_state
                await radio.land(start.z_m, duration_s=max(1.5, args.height_m / 0.3))
                landed = radio.state
                battery_end = radio.battery_state
                supervisor = radio.supervisor_state
            finally:
                recorder.cancel()
                await asyncio.wait([recorder])
    except RadioError as exc:
        print(f"radio error: {exc}", file=sys.stderr)
        return 1
    finally:
        if world is not None:
            world.close()

    report(states, corners, link, landed, battery_start, battery_end, supervisor, args)
    return 0


def report(states, corners, link, landed, battery_start, battery_end, supervisor, args) -> None:
    span_s = states[-1].time_s - states[0].time_s if len(states) > 1 else 0.0
    rate_hz = (len(states) - 1) / span_s if span_s > 0 else 0.0
    print(
        f"\ntelemetry read back: {len(states)} state estimates over {span_s:.1f} s "
        f"({rate_hz:.0f} Hz)"
    )
    print(f"{'corner':>6} {'target x,y,z (m)':>22} {'error after 0.5 s (cm)':>20}")
    for i, (target, dist) in enumerate(corners, start=1):
        print(
            f"{i:>6} {target.x_m:>7.2f}{target.y_m:>7.2f}{target.z_m:>7.2f}   {dist * 100:>14.1f}"
        )
    heights = [s.z_m for s in states]
    print(
        f"max height {max(heights):.2f} m; landed at ({landed.x_m:.2f}, {landed.y_m:.2f}, "
        f"{landed.z_m:.2f}) m"
    )
    print(
        f"battery {battery_start.voltage_v:.2f} V -> {battery_end.voltage_v:.2f} V "
        f"({battery_end.power_state})"
    )
    latency = f"{link.latency_ms:.1f} ms" if link.latency_ms is not None else "n/a"
    rssi = f"{link.uplink_rssi_dbm:.0f} dBm" if link.uplink_rssi_dbm is not None else "n/a"
    print(
        f"link: quality {link.link_quality_pct:.0f} %, uplink RSSI {rssi}, latency {latency}, "
        f"setpoints sent {link.setpoint_rate_hz:.0f} Hz"
    )
    yaw_spread = statistics.pstdev(s.yaw_deg for s in states) if states else 0.0
    print(
        f"yaw held within {yaw_spread:.1f} deg (std); supervisor after landing: "
        f"armed={supervisor.armed} flying={supervisor.flying} locked={supervisor.locked} "
        f"crashed={supervisor.crashed}"
    )


def main(argv: list[str] | None = None) -> int:
    # cflib logs its own tracebacks for failures the radio re-raises as typed, one-line errors.
    logging.getLogger("cflib").setLevel(logging.CRITICAL)
    return asyncio.run(fly(parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
