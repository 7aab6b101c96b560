"""``groundstation logs list`` and ``groundstation logs show RUN``: a quick look at flight logs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "logs"
HELP = "List recorded runs, or show one run's summary, streams, phases and events."


def add_logs_dir_argument(parser: argparse.ArgumentParser) -> None:
    """``--logs-dir``, shared by every command that takes a RUN."""
    parser.add_argument(
        "--logs-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="Folder of run folders (default: logbook.directory of the default profile, logs/).",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="logs_command", required=True, metavar="ACTION")
    ls = sub.add_parser("list", help="One line per run folder, oldest first.")
    add_logs_dir_argument(ls)
    show = sub.add_parser("show", help="Meta, summary, stream sizes, phases, warnings of a run.")
    show.add_argument(
        "run", metavar="RUN", help="Run folder, its name, a unique prefix, or 'latest'."
    )
    show.add_argument(
        "--events",
        type=int,
        default=20,
        metavar="N",
        help="Show at most N warning/error events (default 20).",
    )
    add_logs_dir_argument(show)


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.assembly import run_profile_problem
    from groundstation.logbook.describe import describe_run, format_run_list
    from groundstation.logbook.reader import (
        RunNotFoundError,
        default_directory,
        find_run,
        list_runs,
    )

    if args.logs_command == "list":
        directory = args.logs_dir or default_directory()
        print("\n".join(format_run_list(list_runs(directory), directory)))
        return 0
    try:
        log = find_run(args.run, args.logs_dir)
    except RunNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 2
    problem = run_profile_problem(log)
    print("\n".join(describe_run(log, events=args.events, profile_problem=problem)))
    return 0
