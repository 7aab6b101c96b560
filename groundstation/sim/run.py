"""Run any cflib script against the simulator, unchanged: ``python -m groundstation.sim.run``.

    python -m groundstation.sim.run [--uri URI] [--radio [--radio-settings Q]] [--report]
                                    SCRIPT.py [ARGS...]

cflib finds link drivers only in ``cflib.crtp.CLASSES``, and a script fills that list itself
(``cflib.crtp.init_drivers()``), so a plain ``python SCRIPT.py`` can reach ``sim://`` only if
something puts the simulator's driver there first. This runner does, in this process, then runs
the script as ``__main__`` with its own arguments (``sys.argv`` and ``sys.path[0]`` as Python
would set them). It adds nothing else: the script's cflib calls go through cflib as on a real
drone.

- ``--uri URI`` sets ``CFLIB_URI``, which Bitcraze's examples read through
  ``cflib.utils.uri_helper.uri_from_env`` (a URI given on the script's own command line works
  too);
- ``--radio`` also sends ``radio://`` URIs to simulated drones (one world per URI, with the
  settings of ``--radio-settings``, e.g. ``estimator=flow``): for scripts whose URIs are
  written in code, such as swarm examples;
- ``--report`` prints, at exit, what each simulated drone did (time airborne, height, path,
  end state, events, console text).

See docs/simulator.md ("Running cflib scripts").
"""

from __future__ import annotations

import argparse
import math
import os
import runpy
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from groundstation.sim.driver import install_sim_driver
from groundstation.sim.registry import lookup, registered_uris
from groundstation.sim.uri import SimUriError, parse, settings_from
from groundstation.sim.world import SimWorld

REPORT_PERIOD_S = 0.05
SETTLE_MAX_S = 8.0  # how long --report lets the firmware finish (landed 2 s + reset 3 s + checks)
# Supervisor states a drone passes through on its own (landing, reset, level-out, free fall).
TRANSIENT_STATES = {
    "PRE_FLIGHT_CHECKS_NOT_PASSED",  # after a reset (it stays there only while tumbled)
    "PRE_FLIGHT_CHECKS_PASSED",
    "ARMING",
    "LANDED",
    "RESET",
    "WARNING_LEVEL_OUT",
    "EXCEPT_FREE_FALL",
}


@dataclass
class Track:
    """What one simulated drone did while the script ran (for ``--report``)."""

    samples: int = 0
    airborne_s: float = 0.0
    last_time_s: float | None = None  # simulated time of the last sample
    max_z_m: float = 0.0
    path_m: float = 0.0
    last: tuple[float, float, float] | None = None
    xy_min: list[float] = field(default_factory=lambda: [math.inf, math.inf])
    xy_max: list[float] = field(default_factory=lambda: [-math.inf, -math.inf])


class Reporter:
    """Samples every registered world's truth while the script runs; prints what each did."""

    def __init__(self) -> None:
        self.tracks: dict[str, Track] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-run-report", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(REPORT_PERIOD_S):
            for uri in registered_uris():
                try:
                    world = lookup(uri)
                except LookupError:
                    continue
                if isinstance(world, SimWorld):
                    self._sample(uri, world)

    def _sample(self, uri: str, world: SimWorld) -> None:
        t = world.truth()
        track = self.tracks.setdefault(uri, Track())
        pos = (t.x_m, t.y_m, t.z_m)
        if track.last is not None:
            track.path_m += math.dist(pos, track.last)
        track.last = pos
        track.samples += 1
        # Simulated time between samples: this thread may be starved on a loaded machine.
        airborne = t.z_m > 0.02 and not t.attached
        if airborne and track.last_time_s is not None:
            track.airborne_s += max(0.0, t.time_s - track.last_time_s)
        track.last_time_s = t.time_s if airborne else None
        track.max_z_m = max(track.max_z_m, t.z_m)
        for i in (0, 1):
            track.xy_min[i] = min(track.xy_min[i], pos[i])
            track.xy_max[i] = max(track.xy_max[i], pos[i])

    def print(self, out: TextIO) -> None:
        worlds = [(uri, w) for uri in registered_uris() if isinstance(w := lookup(uri), SimWorld)]
        at_exit = {uri: world.firmware.supervisor.state for uri, world in worlds}
        # As a real drone's firmware, the simulated one goes on after the script ends (landed
        # -> reset -> ready, or a stream that stopped -> level-out -> locked): report where it
        # settles, not a snapshot of the way there.
        deadline = time.monotonic() + SETTLE_MAX_S
        while any(_transient(w) for _, w in worlds) and time.monotonic() < deadline:
            time.sleep(REPORT_PERIOD_S)
        self._stop.set()
        self._thread.join(timeout=1.0)
        for uri, world in worlds:
            track = self.tracks.get(uri, Track())
            t, fw = world.truth(), world.firmware
            state = fw.supervisor.state
            then = "" if at_exit[uri] == state else f" ({at_exit[uri].name.lower()} at exit)"
            end = (
                "crashed"
                if world.crashed
                else "perched"
                if world.attached
                else "flying"
                if t.z_m > 0.02 and world.drone.body.thrust_cmd > 0
                else "falling"
                if t.z_m > 0.02
                else "on the floor"
            )
            span = [hi - lo for lo, hi in zip(track.xy_min, track.xy_max)]
            print(
                f"[sim] {uri}: {track.airborne_s:.1f} s airborne, max height {track.max_z_m:.2f}"
                f" m, path {track.path_m:.2f} m, x/y span {span[0]:.2f} x {span[1]:.2f} m; "
                f"end: {end} at ({t.x_m:.2f}, {t.y_m:.2f}, {t.z_m:.2f}), supervisor "
                f"{state.name.lower()}{then}, motors "
                f"{'on' if world.drone.body.thrust_cmd > 0 else 'off'}",
                file=out,
            )
            stats = world.stats
            if stats.lag_skips:
                flying_s = stats.lag_skipped_flying_s
                effect = (
                    f"{flying_s:.2f} s of it with the motors on: this flight is not what a real "
                    "drone would fly"
                    if flying_s > 0
                    else "all with the motors off"
                )
                print(
                    f"[sim]   physics fell behind the clock {stats.lag_skips} times (the machine "
                    f"is too loaded for real time) and skipped {stats.lag_skipped_s:.2f} s, "
                    f"{effect}",
                    file=out,
                )
            for when, text in world.stats.events:
                print(
                    f"[sim]   {when - (world.stats.started_sim_s or 0.0):7.2f} s  {text}", file=out
                )
            for line in fw.console.history:
                print(f"[sim]   console: {line.rstrip()}", file=out)


def _transient(world: SimWorld) -> bool:
    """The firmware is still on its way somewhere (see TRANSIENT_STATES): flying with the
    motors off, a stream that stopped, or one of those states."""
    fw = world.firmware
    state = fw.supervisor.state.name
    if state in TRANSIENT_STATES:
        return True
    if state == "FLYING":
        stream_stopped = fw.commander.setpoint_age_s(world.clock.now()) > 0.3
        return world.drone.body.thrust_cmd <= 0 or stream_stopped
    return False


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m groundstation.sim.run",
        description="Run a cflib script with sim:// URIs reaching simulated Crazyflies.",
    )
    p.add_argument("--uri", help="set CFLIB_URI for the script (e.g. sim://default)")
    p.add_argument(
        "--radio",
        action="store_true",
        help="radio:// URIs reach simulated drones too (one world per URI)",
    )
    p.add_argument(
        "--radio-settings",
        default="",
        metavar="QUERY",
        help="settings of those worlds, as in a sim:// URI query (key=value&...)",
    )
    p.add_argument(
        "--report",
        action="store_true",
        help="print what each simulated drone did (height, path, events, end state) at exit",
    )
    p.add_argument("script", help="the Python script to run")
    p.add_argument("args", nargs=argparse.REMAINDER, help="the script's own arguments")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    script = Path(args.script)
    if not script.is_file():
        print(f"{script}: no such script", file=sys.stderr)
        return 2
    try:
        # A bad key or value fails here, before the script starts.
        if args.uri is not None and args.uri.startswith("sim://") and parse(args.uri).configures:
            settings_from(args.uri)
        if args.radio_settings:
            settings_from(f"sim://radio?{args.radio_settings}")
    except SimUriError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.uri is not None:
        os.environ["CFLIB_URI"] = args.uri
    install_sim_driver(radio_as_sim=args.radio_settings if args.radio else None)
    sys.argv = [str(script), *args.args]
    sys.path.insert(0, str(script.resolve().parent))
    reporter = Reporter() if args.report else None
    if reporter is not None:
        reporter.start()
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:  # the script's own exit status
        code = exc.code
        if code is None or isinstance(code, int):
            return code or 0
        print(code, file=sys.stderr)
        return 1
    finally:
        if reporter is not None:
            reporter.print(sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
