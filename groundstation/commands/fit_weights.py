"""``groundstation fit-weights LOG_OR_CSV... --out profiles/NAME.toml [--write]``.

Fits the stage-2 merge weights from paired raw marker errors and ground truth (see
docs/estimation.md for the inputs), prints them beside the least-squares check and the residual
of every alternative, and only with ``--write`` puts them into the profile, leaving the rest of
the file as it was.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "fit-weights"
HELP = "Fit the stage-2 merge weights (LMS) from flight logs or a CSV with ground truth."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "inputs",
        nargs="+",
        type=Path,
        metavar="LOG_OR_CSV",
        help="CSV files, estimates.jsonl files, or run folders holding <run>/estimates.jsonl.",
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="Profile TOML to update (created if missing, with --write).",
    )
    parser.add_argument(
        "--write",
        action="store_true",
        help="Write the LMS weights into --out (otherwise only print them).",
    )
    parser.add_argument(
        "--markers",
        default="large,small",
        metavar="LARGE,SMALL",
        help="Profile names of the large and small marker (default large,small).",
    )
    parser.add_argument(
        "--step",
        type=float,
        default=0.1,
        help="LMS initial step (normalised by the input power; decays as 1/k).",
    )
    parser.add_argument("--epochs", type=int, default=10, help="LMS passes over the data.")
    parser.add_argument("--json", type=Path, metavar="FILE", help="Also write the figures as JSON.")


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    from groundstation.estimation.fit import AXES, FitInputError, fit_weights, read_inputs
    from groundstation.estimation.settings import MergeWeights
    from groundstation.logbook.reader import open_run
    from groundstation.profile import ProfileError, load_profile, write_table

    markers = tuple(m.strip() for m in args.markers.split(","))
    if len(markers) != 2 or not all(markers):
        print(f"--markers {args.markers!r}: give two names, LARGE,SMALL", file=sys.stderr)
        return 2
    try:
        samples, counts = read_inputs(
            args.inputs,
            (markers[0], markers[1]),
            # Run folders are read through the logbook (estimation does not know it).
            run_records=lambda run: open_run(run).records("EstimateRecord"),
        )
    except FitInputError as exc:
        print(f"fit-weights: {exc}", file=sys.stderr)
        return 1
    for source, n in counts:
        print(f"{source}: {n} frames with both markers and truth")
    paper = MergeWeights()
    current = None
    if args.out.exists():
        try:
            current = load_profile(args.out).estimation.weights
        except ProfileError as exc:
            print(exc, file=sys.stderr)
            return 1
    try:
        result = fit_weights(samples, paper=paper, step=args.step, epochs=args.epochs)
    except FitInputError as exc:
        print(f"fit-weights: {exc}", file=sys.stderr)
        return 1
    print(f"\nfitted on {result.samples} frames (large marker's weight per axis)")
    print(result.table())
    fitted = result.weights()
    if args.json:
        figures = result.as_dict()
        if current is not None:
            figures["weights"]["profile"] = current.model_dump()
        args.json.write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    summary = ", ".join(f"{a} = {getattr(fitted, a):.4f}" for a in AXES)
    if not args.write:
        print(f"\nnot written (add --write to set [estimation.weights] in {args.out}): {summary}")
        return 0
    try:
        write_table(args.out, "estimation.weights", fitted.model_dump())
    except (ProfileError, ValueError, OSError) as exc:
        print(f"fit-weights: not written: {exc}", file=sys.stderr)
        return 1
    print(f"\nwrote [estimation.weights] to {args.out}: {summary}")
    return 0
