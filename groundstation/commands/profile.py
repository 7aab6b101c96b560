"""``groundstation profile check FILE`` and ``groundstation profile schema``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "profile"
HELP = "Check a profile file, or write the profile JSON schema for editors."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="profile_command", required=True, metavar="ACTION")
    check = sub.add_parser("check", help="Validate one or more TOML profiles.")
    check.add_argument("files", nargs="+", type=Path, metavar="FILE")
    schema = sub.add_parser("schema", help="Print (or write) the profile JSON schema.")
    schema.add_argument("--out", type=Path, help="Write here instead of stdout.")


def run(args: argparse.Namespace) -> int:
    import json

    from groundstation.profile import ProfileError, load_profile, profile_schema

    if args.profile_command == "schema":
        text = json.dumps(profile_schema(), indent=2) + "\n"
        if args.out:
            args.out.write_text(text, encoding="utf-8")
        else:
            sys.stdout.write(text)
        return 0
    status = 0
    for path in args.files:
        try:
            profile = load_profile(path)
        except ProfileError as exc:
            print(exc, file=sys.stderr)
            status = 1
            continue
        problems = []
        if not profile.calibration_path.is_file():
            problems.append(
                f"camera.calibration = {str(profile.camera.calibration)!r}: "
                f"file not found ({profile.calibration_path})"
            )
        if problems:
            print(
                f"{path}: invalid profile\n" + "\n".join(f"  - {p}" for p in problems),
                file=sys.stderr,
            )
            status = 1
        else:
            print(f"{path}: ok (profile {profile.name!r})")
    return status
