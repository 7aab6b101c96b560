"""Run any cflib script against the simulator, unchanged: ``python -m groundstation.sim.run``.

    python -m groundstation.sim.run [--uri URI] [--radio [QUERY]] SCRIPT.py [ARGS...]

cflib finds link drivers only in ``cflib.crtp.CLASSES``, and a script fills that list itself
(``cflib.crtp.init_drivers()``), so a plain ``python SCRIPT.py`` can reach ``sim://`` only if
something puts the simulator's driver there first. This runner does, in this process, then runs
the script as ``__main__`` with its own arguments (``sys.argv`` and ``sys.path[0]`` as Python
would set them). It adds nothing else: the script's cflib calls go through cflib as on a real
drone.

- ``--uri URI`` sets ``CFLIB_URI``, which Bitcraze's examples read through
  ``cflib.utils.uri_helper.uri_from_env`` (a URI given on the script's own command line works
  too);
- ``--radio [QUERY]`` also sends ``radio://`` URIs to simulated drones (one world per URI, with
  the settings in QUERY, e.g. ``estimator=flow``): for scripts whose URIs are written in code,
  such as swarm examples.

See docs/simulator.md ("Running cflib scripts").
"""

from __future__ import annotations

import argparse
import os
import runpy
import sys
from pathlib import Path

from groundstation.sim.driver import install_sim_driver
from groundstation.sim.uri import SimUriError, parse, settings_from


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m groundstation.sim.run",
        description="Run a cflib script with sim:// URIs reaching simulated Crazyflies.",
    )
    p.add_argument("--uri", help="set CFLIB_URI for the script (e.g. sim://default)")
    p.add_argument(
        "--radio",
        nargs="?",
        const="",
        default=None,
        metavar="QUERY",
        help="radio:// URIs reach simulated drones too (QUERY: their settings, key=value&...)",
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
        if args.radio:
            settings_from(f"sim://radio?{args.radio}")
    except SimUriError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.uri is not None:
        os.environ["CFLIB_URI"] = args.uri
    install_sim_driver(radio_as_sim=args.radio)
    sys.argv = [str(script), *args.args]
    sys.path.insert(0, str(script.resolve().parent))
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:  # the script's own exit status
        code = exc.code
        if code is None or isinstance(code, int):
            return code or 0
        print(code, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
