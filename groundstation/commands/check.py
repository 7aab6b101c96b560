"""``groundstation check``: the preflight table (pass / warn / fail per row); exit 0 only when
nothing fails."""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from pathlib import Path

NAME = "check"
HELP = (
    "Preflight: profile, calibration, camera (rate, exposure, latency, target), radio, link, "
    "firmware, battery, supervisor, positioning and drift, parameters; exit 1 if a row fails."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--profile", type=Path, help="profile TOML, or a shipped profile's name (default: default)"
    )
    parser.add_argument(
        "--uri", help="cflib URI (default: the profile's radio.uri); sim:// checks the simulator"
    )
    parser.add_argument("--sim", action="store_true", help="same as --uri sim://")
    parser.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile key (repeatable), e.g. --set camera.source=/dev/video2",
    )
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument(
        "--drift-s", type=float, default=5.0, help="seconds the estimate is watched (default 5)"
    )
    parser.add_argument(
        "--timeout-s",
        type=float,
        default=8.0,
        help="wall seconds a row may wait for hardware beyond its window (default 8)",
    )
    parser.add_argument("--seed", type=int, help="simulator seed (sim:// only)")


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser; the preflight pulls in cflib, OpenCV, numba).
    from groundstation.preflight import PreflightOptions, run_preflight

    if args.drift_s <= 0 or args.timeout_s <= 0:
        print("check: --drift-s and --timeout-s must be positive", file=sys.stderr)
        return 2
    uri = "sim://" if args.sim and not args.uri else args.uri
    # cflib logs a traceback for a missing Crazyradio: the radio row says it in one line.
    logging.getLogger("cflib").setLevel(logging.CRITICAL)
    options = PreflightOptions(
        drift_window_s=args.drift_s, row_timeout_s=args.timeout_s, seed=args.seed
    )
    report = asyncio.run(
        run_preflight(args.profile, uri=uri, assignments=tuple(args.assignments), options=options)
    )
    print(report.to_json() if args.json else report.table())
    return report.exit_status
