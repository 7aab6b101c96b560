"""Simulator real-time factor: how fast the simulated Crazyflie can run, alone and under cflib.

Two figures:

- ``ceiling``: ``SimWorld.advance`` steps physics + firmware as fast as one core allows (a
  hovering drone holding a position setpoint): simulated seconds per wall second, CPU-bound.
- ``scaled xK``: a threaded world on ``ScaledClock(K)`` with cflib connected through the
  ``sim://`` driver, a 100 Hz log block (state estimate, battery, supervisor) and position
  setpoints streamed at 50 simulated Hz. Reported: the real-time factor achieved (simulated
  seconds per wall second; K if the simulator keeps up), physics lag skips, the log and setpoint
  rates seen per *simulated* second (100 and 50 if nothing is starved) and the process CPU share.

    python benchmarks/sim_realtime.py [--scales 1,2,5,10,20] [--wall-s 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

from groundstation.clock import ScaledClock
from groundstation.sim import protocol as P
from groundstation.sim.settings import SimSettings
from groundstation.sim.world import SimWorld


def ceiling(sim_s: float) -> dict:
    world = SimWorld(SimSettings(start_position_m=(0.0, 0.0, 1.0), start_flying=True))
    step = 0.02
    t0 = time.perf_counter()
    for _ in range(int(sim_s / step)):
        world.send_crtp(P.Port.COMMANDER_GENERIC, 0, P.encode_position(0.0, 0.0, 1.0, 0.0))
        world.advance(step)
    wall = time.perf_counter() - t0
    return {
        "mode": "ceiling",
        "scale": None,
        "rtf": sim_s / wall,
        "lag_skips": 0,
        "log_hz_sim": None,
        "setpoint_hz_sim": None,
        "cpu_share": 1.0,
    }


def scaled(scale: float, wall_s: float, cache_dir: str) -> dict:
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    from groundstation.sim.driver import install_sim_driver
    from groundstation.sim.registry import register_world

    install_sim_driver()
    clock = ScaledClock(scale)
    world = SimWorld(SimSettings(start_position_m=(0.0, 0.0, 1.0), start_flying=True), clock=clock)
    uri = register_world(world, f"rtf-x{scale:g}")
    logs = [0]
    try:
        with SyncCrazyflie(uri, cf=Crazyflie(rw_cache=cache_dir)) as scf:
            cf = scf.cf
            conf = LogConfig("rtf", 10)
            for name in (
                "stateEstimate.x",
                "stateEstimate.y",
                "stateEstimate.z",
                "stateEstimate.yaw",
                "pm.vbat",
                "supervisor.info",
            ):
                conf.add_variable(name)
            conf.data_received_cb.add_callback(lambda *_: logs.__setitem__(0, logs[0] + 1))
            cf.log.add_config(conf)
            conf.start()
            stop = threading.Event()

            def stream() -> None:
                next_s = clock.now()
                while not stop.is_set():
                    cf.commander.send_position_setpoint(0.0, 0.0, 1.0, 0.0)
                    next_s += 0.02
                    clock.sleep_blocking(next_s - clock.now())

            sender = threading.Thread(target=stream, daemon=True)
            sender.start()
            time.sleep(0.5)  # settle
            logs0, sp0 = logs[0], world.firmware.packets_by_port.get(P.Port.COMMANDER_GENERIC, 0)
            lag0, sim0, wall0, cpu0 = (
                world.stats.lag_skips,
                world.time_s,
                time.monotonic(),
                time.process_time(),
            )
            time.sleep(wall_s)
            sim1, wall1, cpu1 = world.time_s, time.monotonic(), time.process_time()
            logs1, sp1 = logs[0], world.firmware.packets_by_port.get(P.Port.COMMANDER_GENERIC, 0)
            lag1 = world.stats.lag_skips
            stop.set()
            sender.join()
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop()
    finally:
        world.close()
    sim_elapsed = sim1 - sim0
    return {
        "mode": f"scaled x{scale:g}",
        "scale": scale,
        "rtf": sim_elapsed / (wall1 - wall0),
        "lag_skips": lag1 - lag0,
        "log_hz_sim": (logs1 - logs0) / sim_elapsed,
        "setpoint_hz_sim": (sp1 - sp0) / sim_elapsed,
        "cpu_share": (cpu1 - cpu0) / (wall1 - wall0),
    }


def main(argv: list[str] | None = None) -> int:
    import tempfile

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", default="1,2,5,10,20")
    parser.add_argument("--wall-s", type=float, default=3.0)
    parser.add_argument("--ceiling-sim-s", type=float, default=30.0)
    parser.add_argument("--json", type=Path, metavar="FILE")
    args = parser.parse_args(argv)
    results = [ceiling(args.ceiling_sim_s)]
    with tempfile.TemporaryDirectory() as cache:
        for scale in (float(s) for s in args.scales.split(",")):
            results.append(scaled(scale, args.wall_s, cache))
    print(f"{'mode':>14} {'RTF':>7} {'lag skips':>9} {'log Hz':>7} {'setpoint Hz':>11} {'CPU':>6}")
    for r in results:
        fmt = lambda v, f: "-" if v is None else format(v, f)
        print(
            f"{r['mode']:>14} {fmt(r['rtf'], '7.2f')} {r['lag_skips']:>9d} {fmt(r['log_hz_sim'], '7.1f')}"
            f" {fmt(r['setpoint_hz_sim'], '11.1f')} {fmt(r['cpu_share'], '6.0%')}"
        )
    if args.json:
        args.json.write_text(
            json.dumps({"benchmark": "sim_realtime", "results": results}, indent=2) + "\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
