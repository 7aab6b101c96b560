"""The ``groundstation`` command: a thin dispatcher over ``groundstation/commands/``.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
Building the parser imports every command module, so a command module imports only the standard
library at its top and its own heavy dependencies inside ``run`` (which says so), keeping
``groundstation --help`` fast; the work itself lives in the library, not in the command.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

#: Command modules under groundstation.commands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "fly",
    "check",
    "target",
    "calibrate",
    "estimate",
    "profile",
    "fit_weights",
    "logs",
    "replay",
    "plot",
    "export",
    "campaign",
    "screenshot",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="Perch a Crazyflie under a ceiling target with nested ArUco markers.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        module = importlib.import_module(f"groundstation.commands.{name}")
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `groundstation logs show RUN | head`: the reader left
        # Python would complain again flushing stdout at exit: point it at /dev/null.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
