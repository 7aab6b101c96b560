"""``groundstation export RUN --mcap FILE`` (Foxglove) and ``--mp4 FILE`` (annotated video)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from groundstation.commands.logs import add_logs_dir_argument

NAME = "export"
HELP = "Export a run to MCAP (opens in Foxglove) and/or an MP4 with the detections drawn."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "run", metavar="RUN", help="Run folder, its name, a unique prefix, or 'latest'."
    )
    parser.add_argument("--mcap", type=Path, metavar="FILE", help="Write an MCAP file here.")
    parser.add_argument(
        "--no-images",
        action="store_true",
        help="Leave the camera frames out of the MCAP (much smaller).",
    )
    parser.add_argument(
        "--mp4",
        type=Path,
        metavar="FILE",
        help="Write the recorded frames with the detections drawn as MP4.",
    )
    add_logs_dir_argument(parser)


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.assembly import run_profile
    from groundstation.logbook.describe import format_problems
    from groundstation.logbook.export_mcap import ExportError, export_mcap
    from groundstation.logbook.export_mp4 import export_mp4
    from groundstation.logbook.reader import RunNotFoundError, find_run
    from groundstation.profile import ProfileError

    if args.mcap is None and args.mp4 is None:
        print("export: give --mcap FILE and/or --mp4 FILE", file=sys.stderr)
        return 2
    try:
        log = find_run(args.run, args.logs_dir)
    except RunNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 2
    try:
        profile = run_profile(log)
    except ProfileError:
        profile = None  # the export needs only its camera rate and gear: defaults then
    if args.mcap is not None:
        gear_b_m = profile.gear.position_m if profile is not None else (0.0, 0.0, 0.0)
        try:
            counts = export_mcap(log, args.mcap, images=not args.no_images, gear_b_m=gear_b_m)
        except ExportError as exc:
            print(f"export: {exc}", file=sys.stderr)
            return 2
        print(f"{args.mcap}: {sum(counts.values())} messages on {len(counts)} topics")
        for topic, n in sorted(counts.items()):
            print(f"  {topic:<32} {n}")
    if args.mp4 is not None:
        if not log.has_frames:
            print(
                f"{log.path}: no recorded frames (logbook.record_frames was off)", file=sys.stderr
            )
            return 2
        fps_hz = profile.camera.frame_rate_hz if profile is not None else 30.0
        try:
            n = export_mp4(log, args.mp4, fps_hz)
        except OSError as exc:
            print(exc, file=sys.stderr)
            return 2
        print(f"{args.mp4}: {n} frames")
    for line in format_problems(log):
        print(line, file=sys.stderr)
    return 0
