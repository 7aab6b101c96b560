"""``groundstation profile check FILE``, ``profile list``, ``profile copy`` and ``profile schema``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "profile"
HELP = "Check, list or copy profiles, or write the profile JSON schema for editors."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="profile_command", required=True, metavar="ACTION")
    check = sub.add_parser("check", help="Validate one or more TOML profiles.")
    check.add_argument(
        "files", nargs="+", type=Path, metavar="FILE", help="a path, or a shipped profile's name"
    )
    sub.add_parser("list", help="List the profiles shipped with the package.")
    copy = sub.add_parser("copy", help="Copy a shipped profile to start your own.")
    copy.add_argument("name", help="shipped profile name, e.g. default")
    copy.add_argument("dest", type=Path, help="where to write it, e.g. profiles/my_rig.toml")
    schema = sub.add_parser("schema", help="Print (or write) the profile JSON schema.")
    schema.add_argument("--out", type=Path, help="Write here instead of stdout.")


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.profile import (
        PROFILES_DIR,
        ProfileError,
        load_profile,
        profile_schema,
        shipped_profile_names,
    )
    from groundstation.vision.calibration import CalibrationError, load_calibration

    if args.profile_command == "list":
        for name in shipped_profile_names():
            print(f"{name:12s} {PROFILES_DIR / (name + '.toml')}")
        return 0
    if args.profile_command == "copy":
        return _copy(args.name, args.dest, PROFILES_DIR, shipped_profile_names())
    if args.profile_command == "schema":
        text = json.dumps(profile_schema(), indent=2) + "\n"
        if args.out:
            try:
                args.out.write_text(text, encoding="utf-8")
            except OSError as exc:
                print(f"{args.out}: cannot write: {exc.strerror}", file=sys.stderr)
                return 4
        else:
            sys.stdout.write(text)
        return 0
    # 2 for a profile that is not valid: the CLI's "bad input" status, as `fly` gives for it.
    status = 0
    for path in args.files:
        try:
            profile = load_profile(path)
        except ProfileError as exc:
            print(exc, file=sys.stderr)
            status = 2
            continue
        problems = []
        if not profile.calibration_path.is_file():
            problems.append(
                f"camera.calibration = {str(profile.camera.calibration)!r}: "
                f"file not found ({profile.calibration_path})"
            )
        else:
            try:
                load_calibration(profile.calibration_path)
            except CalibrationError as exc:
                problems.append(f"camera.calibration = {str(profile.camera.calibration)!r}: {exc}")
        if problems:
            print(
                f"{path}: invalid profile\n" + "\n".join(f"  - {p}" for p in problems),
                file=sys.stderr,
            )
            status = 2
        else:
            print(f"{path}: ok (profile {profile.name!r})")
    return status


def _copy(name: str, dest: Path, profiles_dir: Path, shipped: list[str]) -> int:
    """Write a shipped profile to ``dest`` with its calibration path made absolute (the copy
    lives elsewhere, the calibration file stays in the package)."""
    source = profiles_dir / f"{name}.toml"
    if name not in shipped:
        known = ", ".join(shipped)
        print(f"{name!r}: no such shipped profile (shipped: {known})", file=sys.stderr)
        return 2
    if dest.exists():
        print(f"{dest}: already exists; not overwritten", file=sys.stderr)
        return 2
    text = source.read_text(encoding="utf-8")
    calibration_dir = (profiles_dir / "calibration").as_posix()
    text = text.replace('calibration = "calibration/', f'calibration = "{calibration_dir}/')
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(text, encoding="utf-8")
    except OSError as exc:
        print(f"{dest}: cannot write: {exc.strerror}", file=sys.stderr)
        return 4
    print(f"{dest}: copied from {source}")
    return 0
