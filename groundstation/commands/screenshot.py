"""``groundstation screenshot OUT.svg``: the dashboard during a simulated perch, as SVG."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

NAME = "screenshot"
HELP = "Save the dashboard as SVG during a simulated perch (docs/dashboard.svg)."


def _size(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS, e.g. 120x36, got {text!r}") from None
    return cols, rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="the SVG file to write")
    parser.add_argument("--phase", default="ascend", help="phase to show (default ascend)")
    parser.add_argument("--after", type=float, default=2.0, help="seconds into the phase")
    parser.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    parser.add_argument(
        "--size", type=_size, default=(120, 36), metavar="COLSxROWS", help="terminal size"
    )


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.assembly import build_pipeline
    from groundstation.dashboard.screenshot import capture
    from groundstation.profile import apply_overrides, load_profile

    profile = apply_overrides(load_profile(None), {"logbook.enabled": False, "sim.seed": args.seed})
    pipeline = build_pipeline(profile, simulate=True, seed=args.seed)
    path = asyncio.run(
        capture(pipeline, args.out, phase=args.phase, after_s=args.after, size=args.size)
    )
    print(path)
    return 0
