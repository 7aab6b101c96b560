"""``groundstation fly``: a perch on the simulator (``--sim``) or a real drone (``--uri``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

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
    parser.add_argument("--seed", type=int, help="simulator seed (start pose, noise, faults)")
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


def _parse_value(text: str):
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if "," in text:
            return [_parse_value(t) for t in text.split(",")]
        return text


def apply_overrides(profile, overrides: dict[str, object]):
    """Apply dotted-key overrides through validation (errors name the key and value)."""
    from groundstation.profile import profile_from_dict

    data = profile.model_dump(mode="json")
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
    return profile_from_dict(data, "command line", base_dir=profile.base_dir)


def build_profile(args: argparse.Namespace):
    import tomllib

    from groundstation.profile import ProfileError, find_profile, load_profile

    profile = load_profile(args.profile)
    overrides: dict[str, object] = {}
    if args.sim_profile:
        sim_path = find_profile(args.sim_profile)
        try:
            sim_table = tomllib.loads(sim_path.read_text(encoding="utf-8")).get("sim", {})
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ProfileError(sim_path, [str(exc)]) from None
        overrides.update({f"sim.{k}": v for k, v in sim_table.items()})
    for flag, (key, _, _) in SIM_FLAGS.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = _parse_value(value)
    for item in args.set:
        if "=" not in item:
            raise ProfileError("command line", [f"--set {item!r}: expected KEY=VALUE"])
        key, value = item.split("=", 1)
        overrides[key.strip()] = _parse_value(value.strip())
    if args.seed is not None:
        overrides["sim.seed"] = args.seed
    if args.time_scale is not None:
        overrides["sim.time_scale"] = args.time_scale
    if args.uri:
        overrides["radio.uri"] = args.uri
    if args.no_log:
        overrides["logbook.enabled"] = False
    return apply_overrides(profile, overrides) if overrides else profile


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from groundstation.profile import ProfileError

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        profile = build_profile(args)
    except ProfileError as exc:
        print(exc, file=sys.stderr)
        return 2
    use_dashboard = not args.headless and sys.stdin.isatty() and sys.stdout.isatty()
    from groundstation.errors import GroundStationError

    try:
        summary = asyncio.run(_fly(profile, args, use_dashboard))
    except GroundStationError as exc:
        if type(exc).__name__ != "LiveViewError":
            raise
        print(f"groundstation fly: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: the drone was landed (see the log)", file=sys.stderr)
        return 130
    from groundstation.headless import format_summary

    print(format_summary(summary))
    if args.summary_json:
        summary.write_json(args.summary_json)
    from groundstation.vocabulary import Outcome

    interrupted = summary.interrupted and summary.outcome != Outcome.PERCHED
    return 130 if interrupted else summary.exit_status


async def _fly(profile, args, use_dashboard: bool):
    import asyncio
    import signal

    from groundstation.pipeline import Pipeline

    pipeline = Pipeline(profile, uri=None if args.sim else args.uri, simulate=bool(args.sim))
    loop = asyncio.get_running_loop()
    try:  # Ctrl+C lands through the planner (a second one is an emergency stop)
        loop.add_signal_handler(signal.SIGINT, pipeline.interrupt)
    except (NotImplementedError, RuntimeError):
        pass
    live_task = None
    if getattr(args, "foxglove", None) is not None:
        from groundstation.live.foxglove_view import LiveView

        live = LiveView(pipeline.bus, port=args.foxglove, gear_b_m=profile.gear.position_m)
        print(f"live view: open {live.url} in Foxglove", file=sys.stderr)
        live_task = asyncio.create_task(live.run())
    try:
        return await _fly_inner(pipeline, use_dashboard)
    finally:
        if live_task is not None:
            live_task.cancel()
            try:
                await live_task
            except asyncio.CancelledError:
                pass


async def _fly_inner(pipeline, use_dashboard: bool):
    import asyncio

    if use_dashboard:
        from groundstation.dashboard.run import run_dashboard

        return await run_dashboard(pipeline)
    from groundstation.headless import ProgressPrinter

    printer = ProgressPrinter(pipeline.bus, pipeline.clock)
    printer_task = asyncio.create_task(printer.run())
    try:
        return await pipeline.run(autostart=True)
    finally:
        printer_task.cancel()
        try:
            await printer_task
        except asyncio.CancelledError:
            pass
