"""``groundstation fit-weights LOG_OR_CSV... --out profiles/NAME.toml [--write]``.

Fits the stage-2 merge weights from paired raw marker errors and ground truth (see
docs/estimation.md for the inputs), prints them beside the least-squares check and the residual
of every alternative, and only with ``--write`` puts them into the profile, leaving the rest of
the file as it was.
"""

from __future__ import annotations

import argparse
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


def _edited_text(text: str, weights: dict[str, float]) -> str:
    """The TOML text with its ``[estimation.weights]`` table replaced (or appended).

    Editing the text keeps the file's comments and layout, which a parse-and-dump would lose;
    the caller checks that the edit parses to exactly the intended data.
    """
    import re

    body = "".join(f"{k} = {float(v)!r}\n" for k, v in weights.items())
    lines = text.splitlines(keepends=True)
    header = re.compile(r"^\s*\[\s*estimation\s*\.\s*weights\s*\]\s*(#.*)?$")
    start = next((i for i, ln in enumerate(lines) if header.match(ln.rstrip("\r\n"))), None)
    if start is None:
        sep = "" if not text or text.endswith("\n") else "\n"
        return f"{text}{sep}\n[estimation.weights]\n{body}"
    end = start + 1
    while end < len(lines) and not lines[end].lstrip().startswith("["):
        end += 1
    # Keep trailing blank/comment lines that belong before the next table.
    keep_from = end
    while keep_from > start + 1 and (
        not lines[keep_from - 1].strip() or lines[keep_from - 1].lstrip().startswith("#")
    ):
        keep_from -= 1
    return "".join(lines[: start + 1]) + body + "".join(lines[keep_from:])


def write_weights(path: Path, weights: dict[str, float]) -> None:
    """Set ``[estimation.weights]`` in the TOML at ``path``, keep everything else, validate.

    The new text is validated with the profile loader before it replaces the file, so a
    failure leaves the original untouched.
    """
    import os
    import tempfile
    import tomllib

    import tomli_w

    from groundstation.profile import load_profile

    text = path.read_text(encoding="utf-8") if path.exists() else ""
    data = tomllib.loads(text) if text else {"name": path.stem}
    estimation = data.setdefault("estimation", {})
    if not isinstance(estimation, dict):
        raise ValueError(f"{path}: 'estimation' is not a table")  # noqa: TRY004 - bad file
    estimation["weights"] = {k: float(v) for k, v in weights.items()}
    new_text = _edited_text(text, weights) if text else tomli_w.dumps(data)
    try:
        same = tomllib.loads(new_text) == data
    except tomllib.TOMLDecodeError:
        same = False
    if not same:  # an unusual layout (e.g. inline tables): fall back to a clean dump
        new_text = tomli_w.dumps(data)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".toml", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(new_text)
        load_profile(tmp)  # raises ProfileError naming the key if the result is unusable
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def run(args: argparse.Namespace) -> int:
    import json

    from groundstation.estimation.fit import AXES, FitInputError, fit_weights, read_inputs
    from groundstation.estimation.settings import MergeWeights
    from groundstation.profile import ProfileError, load_profile

    markers = tuple(m.strip() for m in args.markers.split(","))
    if len(markers) != 2 or not all(markers):
        print(f"--markers {args.markers!r}: give two names, LARGE,SMALL", file=sys.stderr)
        return 2
    try:
        samples, counts = read_inputs(args.inputs, markers)  # type: ignore[arg-type]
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
        write_weights(args.out, fitted.model_dump())
    except (ProfileError, ValueError, OSError) as exc:
        print(f"fit-weights: not written: {exc}", file=sys.stderr)
        return 1
    print(f"\nwrote [estimation.weights] to {args.out}: {summary}")
    return 0
