"""``groundstation campaign SPEC.toml``: many seeded dry runs over a grid of conditions, on Dask."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "campaign"
HELP = (
    "Run a dry-run campaign (seeded simulated perches over a grid of conditions) on a local "
    "Dask cluster or an existing one, and write its table and report; run it again to resume."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", type=Path, metavar="SPEC.toml", help="the campaign spec")
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="local workers, one run at a time each (default: one per core)",
    )
    where.add_argument(
        "--scheduler",
        metavar="tcp://HOST:8786",
        help="an existing Dask scheduler (its workers need this package installed)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="folder for results.csv, report.md and report.png (default: campaigns/<name>)",
    )
    parser.add_argument(
        "--report-only", action="store_true", help="only (re)write the report from the table"
    )
    parser.add_argument(
        "--figure", type=Path, metavar="PNG", help="also write the report's picture here"
    )


def run(args: argparse.Namespace) -> int:
    # Deferred: the CLI imports every command module to build its parser; `--help` stays fast.
    import importlib.util
    import shutil
    import signal

    from groundstation.campaign.engine import (
        CampaignInterrupted,
        existing_rows,
        run_campaign,
    )
    from groundstation.campaign.plan import plan_campaign
    from groundstation.campaign.report import PICTURE, write_report
    from groundstation.campaign.spec import CampaignSpecError, load_spec

    if args.workers is not None and args.workers < 1:
        print("--workers must be at least 1", file=sys.stderr)
        return 2
    if args.scheduler is not None and "://" not in args.scheduler:
        print(
            f"--scheduler {args.scheduler!r}: expected an address like tcp://HOST:8786",
            file=sys.stderr,
        )
        return 2
    try:
        spec = load_spec(args.spec)
        plan = plan_campaign(spec, args.spec)
        out = args.out or Path("campaigns") / spec.name
        if args.report_only:
            rows = existing_rows(plan, out)
        elif importlib.util.find_spec("distributed") is None:
            print(
                "groundstation campaign runs on Dask, which is not installed: "
                "pip install 'crazyflie-perching-groundstation[campaign]' "
                "(from a checkout: pip install -e '.[campaign]')",
                file=sys.stderr,
            )
            return 2
        else:
            print(
                f"campaign {spec.name}: {len(plan.runs)} runs ({len(plan.cells)} cells x "
                f"{spec.runs_per_cell}), spec hash {plan.spec_hash}, results in {out}",
                file=sys.stderr,
            )

            def terminate(signum: int, frame: object) -> None:  # SIGTERM, SIGHUP: like Ctrl+C
                raise KeyboardInterrupt

            for sig in (signal.SIGTERM, signal.SIGHUP):
                signal.signal(sig, terminate)
            try:
                result = run_campaign(plan, out, workers=args.workers, scheduler=args.scheduler)
            except CampaignInterrupted as exc:
                print(f"interrupted: {exc}", file=sys.stderr)
                return 130
            rows = result.rows
            print(
                f"{result.new_runs} runs in {result.wall_s:.0f} s on {result.workers} workers "
                f"({result.skipped} already done)",
                file=sys.stderr,
            )
    except CampaignSpecError as exc:
        print(exc, file=sys.stderr)
        return 2
    page = write_report(plan, rows, out)
    if args.figure:
        args.figure.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(out / PICTURE, args.figure)
    print(f"report: {page}")
    return 0
