"""``groundstation plot RUN``: PNG figures of a run (raw vs filtered, stage, trajectory, phases)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from groundstation.commands.logs import add_logs_dir_argument

NAME = "plot"
HELP = "Write PNG figures of a run: raw vs filtered errors, stage, trajectory, phase timeline."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "run", metavar="RUN", help="Run folder, its name, a unique prefix, or 'latest'."
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="Where to write the PNGs (default: RUN/plots/).",
    )
    add_logs_dir_argument(parser)


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.logbook.describe import format_problems
    from groundstation.logbook.plots import PlotError, plot_run
    from groundstation.logbook.reader import RunNotFoundError, find_run

    try:
        log = find_run(args.run, args.logs_dir)
        out = args.out or (log.path / "plots")
        written = plot_run(log, out)
    except (RunNotFoundError, PlotError) as exc:
        print(exc, file=sys.stderr)
        return 2
    for path in written:
        print(path)
    for line in format_problems(log):
        print(line, file=sys.stderr)
    return 0
