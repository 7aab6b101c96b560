"""``groundstation replay RUN [--profile P]``: re-run vision and estimation on recorded frames."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from groundstation.commands.logs import add_logs_dir_argument

NAME = "replay"
HELP = (
    "Re-run detection, filtering and merging on a run's recorded frames (or a video/frame "
    "folder) and report how the estimates differ from the log."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "run", metavar="RUN", help="Run folder, its name, a unique prefix, or 'latest'."
    )
    parser.add_argument(
        "--profile",
        type=Path,
        metavar="P",
        help="Replay with this profile instead of the run's own copy.",
    )
    parser.add_argument(
        "--frames",
        type=Path,
        metavar="PATH",
        help="A video file or image folder instead of the run's recorded frames.",
    )
    parser.add_argument(
        "--all-frames",
        action="store_true",
        help="Process every frame, also those the live pipeline skipped.",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="FILE",
        help="Write the replayed estimates here (estimates.jsonl line shape).",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="Write the report as JSON.")
    parser.add_argument(
        "--check",
        action="store_true",
        help="Exit 1 unless the replay reproduces the recorded estimates exactly.",
    )
    add_logs_dir_argument(parser)


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.assembly import replay, run_profile
    from groundstation.logbook.describe import format_problems
    from groundstation.logbook.reader import RunNotFoundError, find_run
    from groundstation.logbook.replay import (
        ReplayError,
        iter_frame_source,
        write_estimates_jsonl,
        write_report_json,
    )
    from groundstation.profile import ProfileError, load_profile

    try:
        log = find_run(args.run, args.logs_dir)
        profile = load_profile(args.profile) if args.profile else None
        frames = None
        if args.frames:
            try:
                fps = (profile or run_profile(log)).camera.frame_rate_hz
            except ProfileError:
                fps = 30.0  # the replay itself then says why the run's profile is unusable
            frames = iter_frame_source(args.frames, fps)
        _, estimates, report = replay(log, profile, frames=frames, all_frames=args.all_frames)
    except (RunNotFoundError, ProfileError, ReplayError) as exc:
        print(exc, file=sys.stderr)
        return 2
    print(report.format())
    if args.out:
        n = write_estimates_jsonl(args.out, estimates)
        print(f"{args.out}: {n} replayed estimates")
    if args.json:
        write_report_json(args.json, report)
    for line in format_problems(log):
        print(line, file=sys.stderr)
    if args.check and not report.identical:
        if report.frames_missing:
            print(
                f"replay --check: {report.frames_missing} frame(s) named by the log are missing "
                "or refused: not every frame was replayed",
                file=sys.stderr,
            )
        return 1
    return 0
