"""``groundstation target --out target.png|target.pdf``: the printable perching target."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "target"
HELP = "Write the printable perching target (PNG or PDF by extension) at true physical size."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("target.png"),
        help="Output file, .png or .pdf (default target.png).",
    )
    parser.add_argument(
        "--profile", type=Path, help="Profile whose [target] to print (default: shipped)."
    )
    parser.add_argument(
        "--dpi", type=float, default=300.0, help="PNG resolution in dots per inch (default 300)."
    )
    parser.add_argument(
        "--page",
        default="A4",
        help="Paper size: A5, A4, A3, A2, letter, legal, tabloid (default A4).",
    )
    parser.add_argument("--landscape", action="store_true", help="Turn the page sideways.")


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.profile import ProfileError, load_profile
    from groundstation.vision.printable import PrintError, write_target
    from groundstation.vision.target import NestedTarget, TargetError

    try:
        profile = load_profile(args.profile)
        target = NestedTarget.from_settings(profile.target)
        sheet = write_target(
            args.out, target, page=args.page, dpi=args.dpi, landscape=args.landscape
        )
    except (ProfileError, TargetError, PrintError) as exc:
        print(f"groundstation target: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"groundstation target: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
        return 1
    w, h = sheet.page_mm
    what = f"{args.dpi:g} dpi PNG" if args.out.suffix.lower() == ".png" else "vector PDF"
    print(f"wrote {args.out}: {what} on {sheet.page_name} ({w:g} x {h:g} mm)")
    for m in target.markers:
        print(f"  {m.name}: {m.dictionary} id {m.id}, {m.side_length_m * 1000:g} mm")
    print("Print at 100 % (actual size) and check the 100 mm scale bar with a ruler.")
    return 0
