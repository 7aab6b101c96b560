"""``groundstation fly``: a perch on the simulator (``--sim``) or a real drone (``--uri``)."""

from __future__ import annotations

import argparse
import asyncio
import functools
import logging
import sys
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from groundstation.bus import TelemetryBus
    from groundstation.live.foxglove_view import LiveView
    from groundstation.pipeline import Pipeline
    from groundstation.summary import RunSummary

NAME = "fly"
HELP = "Fly a whole perch: --sim for a dry run on the built-in simulator, --uri for a real drone."

#: Convenience flags for simulator conditions -> dotted profile keys (all also settable with --set).
SIM_FLAGS = {
    "start": ("sim.start_position_m", "X,Y,Z", "start position of the drone in W (m)"),
    "start_yaw_deg": ("sim.start_yaw_deg", "DEG", "start heading (deg)"),
    "wind_mps": ("sim.wind_mean_mps", "VX,VY,VZ", "steady wind in W (m/s)"),
    "gust_mps": ("sim.wind_gust_std_mps", "M/S", "gust strength (std)"),
    "camera_noise": ("sim.camera_noise_sigma", "SIGMA", "sensor noise (grey levels)"),
    "frame_drop_rate": ("sim.camera_drop_rate", "P", "fraction of frames dropped"),
    "radio_loss": ("sim.radio_loss_rate", "P", "fraction of radio packets lost"),
    "radio_latency_ms": ("sim.radio_latency_ms", "MS", "added radio latency"),
    "estimate_noise_m": ("sim.estimate_position_noise_m", "M", "state-estimate position noise"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    target = parser.add_mutually_exclusive_group(required=True)
    target.add_argument("--sim", action="store_true", help="dry run against the simulator")
    target.add_argument(
        "--uri", help="cflib URI of a real Crazyflie, e.g. radio://0/80/2M/E7E7E7E7E7"
    )
    parser.add_argument(
        "--profile", type=Path, help="profile TOML, or a shipped profile's name (default: default)"
    )
    parser.add_argument(
        "--sim-profile",
        type=Path,
        help="TOML (or shipped profile name, e.g. sim_hard) whose [sim] table overrides the profile's",
    )
    parser.add_argument("--headless", action="store_true", help="no dashboard: progress lines only")
    parser.add_argument(
        "--seed", type=_seed, help="simulator seed, 0 or more (start pose, noise, faults)"
    )
    parser.add_argument(
        "--debug", action="store_true", help="debug logging, with the traceback of any error"
    )
    parser.add_argument(
        "--time-scale", type=float, help="simulated seconds per wall second (dry runs)"
    )
    parser.add_argument("--summary-json", type=Path, help="write the run summary here")
    parser.add_argument("--no-log", action="store_true", help="do not write a flight log")
    parser.add_argument(
        "--foxglove",
        nargs="?",
        const=8765,
        type=int,
        metavar="PORT",
        help="stream a live view to Foxglove (ws://127.0.0.1:PORT, default 8765)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any profile key, e.g. --set planner.search_time_s=5 (TOML value syntax)",
    )
    sim = parser.add_argument_group("simulator conditions")
    for flag, (key, metavar, text) in SIM_FLAGS.items():
        sim.add_argument(
            "--" + flag.replace("_", "-"), dest=flag, metavar=metavar, help=f"{text} ({key})"
        )


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"{value} is not in 0 .. 2**63 - 1")
    return value


def profile_options(args: argparse.Namespace) -> dict[str, Any]:
    """The arguments of ``groundstation.profile.load_with_overrides`` these flags ask for."""
    return {
        "path": args.profile,
        "sim_profile": args.sim_profile,
        "assignments": _assignments(args),
        "overrides": _typed_overrides(args),
    }


def _assignments(args: argparse.Namespace) -> list[str]:
    """The simulator flags and every ``--set``, as ``KEY=VALUE`` text (later ones win)."""
    flags = [
        f"{key}={value}"
        for flag, (key, _, _) in SIM_FLAGS.items()
        if (value := getattr(args, flag, None)) is not None
    ]
    return flags + list(args.set)


def _typed_overrides(args: argparse.Namespace) -> dict[str, object]:
    overrides: dict[str, object] = {}
    if args.seed is not None:
        overrides["sim.seed"] = args.seed
    if args.time_scale is not None:
        overrides["sim.time_scale"] = args.time_scale
    if args.uri:
        overrides["radio.uri"] = args.uri
    if args.no_log:
        overrides["logbook.enabled"] = False
    return overrides


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.assembly import build_pipeline
    from groundstation.errors import GroundStationError
    from groundstation.headless import format_summary, run_headless
    from groundstation.profile import load_with_overrides

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if getattr(args, "debug", False):  # ours only: cflib and numba at debug drown the rest
        logging.getLogger("groundstation").setLevel(logging.DEBUG)
    else:  # one line per problem (cflib logs a missing Crazyradio with two tracebacks)
        for handler in logging.getLogger().handlers:
            handler.addFilter(_without_traceback)
    try:
        profile = load_with_overrides(**profile_options(args))
        pipeline = build_pipeline(profile, uri=None if args.sim else args.uri, simulate=args.sim)
    except GroundStationError as exc:  # a profile, calibration or world that cannot be used
        print(exc, file=sys.stderr)
        return 2
    runner: Callable[[Pipeline], Awaitable[RunSummary]] = run_headless
    if not args.headless and sys.stdin.isatty() and sys.stdout.isatty():
        from groundstation.dashboard.run import run_dashboard  # textual only when it is shown

        runner = run_dashboard
    live_view: Callable[[TelemetryBus], LiveView] | None = None
    if args.foxglove is not None:
        from groundstation.live.foxglove_view import LiveView  # the `live` extra, when asked for

        live_view = functools.partial(
            LiveView, port=args.foxglove, gear_b_m=profile.gear.position_m
        )
    try:
        summary = asyncio.run(_fly(pipeline, runner, live_view))
    except GroundStationError as exc:  # the live view could not start (its port is taken...)
        if type(exc).__name__ != "LiveViewError":
            raise
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _say("interrupted: the drone was landed (see the log)", sys.stderr)
        return 130
    # The flight is over: nothing below changes its exit status (a terminal gone with SIGHUP,
    # a summary file that cannot be written).
    _say(format_summary(summary), sys.stdout)
    if summary.log_error:
        _say(f"groundstation fly: {summary.log_error}", sys.stderr)
    if args.summary_json:
        _write_summary(summary, args.summary_json)
    return summary.process_exit_status


def _without_traceback(record: logging.LogRecord) -> bool:
    """A logging filter: the message stays, its traceback goes (``--debug`` keeps it)."""
    record.exc_info = None
    record.exc_text = None
    record.stack_info = None
    text = record.getMessage()
    first = text.split("\n", 1)[0].rstrip()
    if first != text:  # cflib formats its tracebacks into the message itself
        record.msg, record.args = f"{first} (--debug for details)", None
    return True


def _say(text: str, stream: TextIO) -> None:
    """Print, unless the terminal is gone (SIGHUP from a dropped SSH session, a closed pipe)."""
    try:
        print(text, file=stream, flush=True)
    except (OSError, ValueError):
        pass


def _write_summary(summary: RunSummary, path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        summary.write_json(path)
    except OSError as exc:
        _say(f"groundstation fly: --summary-json {path}: {exc}", sys.stderr)


async def _fly(
    pipeline: Pipeline,
    runner: Callable[[Pipeline], Awaitable[RunSummary]],
    live_view: Callable[[TelemetryBus], LiveView] | None = None,
) -> RunSummary:
    from groundstation.pipeline.signals import landing_on_signals  # deferred: see run()

    # Ctrl+C, SIGTERM, SIGHUP, SIGQUIT land through the planner (a second: emergency stop).
    with landing_on_signals(pipeline.interrupt):
        return await _fly_with_signals(pipeline, runner, live_view)


async def _fly_with_signals(
    pipeline: Pipeline,
    runner: Callable[[Pipeline], Awaitable[RunSummary]],
    live_view: Callable[[TelemetryBus], LiveView] | None,
) -> RunSummary:
    live_task = None
    if live_view is not None:
        try:
            live = live_view(pipeline.bus)
        except BaseException:
            pipeline.rig.release()  # never flown: forget its simulated world
            raise
        print(f"live view: open {live.url} in Foxglove", file=sys.stderr)
        live_task = asyncio.create_task(live.run())
    try:
        return await runner(pipeline)
    finally:
        if live_task is not None:
            live_task.cancel()
            await asyncio.wait({live_task})
