"""``groundstation logs list`` and ``groundstation logs show RUN``: a quick look at flight logs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "logs"
HELP = "List recorded runs, or show one run's summary, streams, phases and events."


def add_logs_dir_argument(parser: argparse.ArgumentParser) -> None:
    """``--logs-dir``, shared by every command that takes a RUN."""
    parser.add_argument(
        "--logs-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="Folder of run folders (default: logbook.directory of the default profile, logs/).",
    )


def logs_dir(args: argparse.Namespace) -> Path:
    if getattr(args, "logs_dir", None) is not None:
        return args.logs_dir
    from groundstation.logbook.settings import LogbookSettings

    return LogbookSettings().directory


def open_run_arg(args: argparse.Namespace):
    """The RunLog named by ``args.run`` (path, name, unique prefix or "latest")."""
    from groundstation.logbook.reader import open_run, resolve_run

    return open_run(resolve_run(args.run, logs_dir(args)))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="logs_command", required=True, metavar="ACTION")
    ls = sub.add_parser("list", help="One line per run folder, oldest first.")
    add_logs_dir_argument(ls)
    show = sub.add_parser("show", help="Meta, summary, stream sizes, phases, warnings of a run.")
    show.add_argument(
        "run", metavar="RUN", help="Run folder, its name, a unique prefix, or 'latest'."
    )
    show.add_argument(
        "--events",
        type=int,
        default=20,
        metavar="N",
        help="Show at most N warning/error events (default 20).",
    )
    add_logs_dir_argument(show)


def _fmt(value: object, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def _list(args: argparse.Namespace) -> int:
    from groundstation.logbook.reader import list_runs

    directory = logs_dir(args)
    runs = list_runs(directory)
    if not runs:
        print(f"no runs in {directory}")
        return 0
    width = max(len(r.name) for r in runs)
    print(
        f"{'RUN':<{width}}  {'START':<19}  {'PROFILE':<12}  {'MODE':<4}  {'OUTCOME':<10}  "
        f"{'DURATION':>9}  {'FRAMES':>6}"
    )
    for r in runs:
        start = (r.start_time or "-")[:19].replace("T", " ")
        mode = "-" if r.simulated is None else ("sim" if r.simulated else "real")
        print(
            f"{r.name:<{width}}  {start:<19}  {(r.profile_name or '-')[:12]:<12}  {mode:<4}  "
            f"{r.outcome:<10}  {_fmt(r.duration_s, ' s'):>9}  {_fmt(r.frames_recorded):>6}"
        )
    print(f"{len(runs)} run(s) in {directory}")
    return 0


def _show(args: argparse.Namespace) -> int:
    import numpy as np

    from groundstation.logbook.layout import stream_file
    from groundstation.logbook.series import estimate_series

    run = open_run_arg(args)
    meta, summary = run.meta, run.summary
    print(f"run      {run.path}")
    print(
        f"started  {meta.get('start_time', '-')}   profile {meta.get('profile_name', '-')!r}   "
        f"{'simulated' if run.simulated else 'real'}   uri {meta.get('uri', '-')}   "
        f"seed {meta.get('seed', '-')}"
    )
    versions = meta.get("versions") or {}
    if versions:
        print(
            "versions "
            + ", ".join(f"{k} {v}" for k, v in versions.items() if v and k != "platform")
        )
    if summary is None:
        print("summary  none: the run did not close (killed or still running)")
    else:
        keys = (
            "outcome",
            "reason",
            "final_error_cm",
            "time_to_perch_s",
            "attempts",
            "frames_seen",
            "frames_dropped",
            "setpoint_rate_hz",
            "duration_s",
        )
        print("summary  " + ", ".join(f"{k}={summary[k]}" for k in keys if k in summary))
        lb = summary.get("logbook") or {}
        if lb:
            print(
                f"logbook  frames recorded {lb.get('frames_recorded')}, dropped "
                f"{lb.get('frames_dropped')}, bus dropped {lb.get('bus_dropped')}, "
                f"write errors {lb.get('write_errors')}"
            )
    print("streams  " + ", ".join(f"{stream_file(s)} {run.count(s)}" for s in run.streams()))
    for cut in run.truncated.values():
        print(
            f"TRUNCATED {stream_file(cut.stream)} line {cut.line}: {cut.reason} "
            f"({cut.size_bytes} bytes skipped)"
        )
    phases = list(run.records("phases"))
    estimates = estimate_series(run.records("estimates"))
    t0 = meta.get("clock_start_s")
    if not isinstance(t0, (int, float)):  # older logs: the first record is time zero
        t0 = min([p.time_s for p in phases[:1]] + list(estimates.time_s[:1]) or [0.0])
    if phases:
        print("phases")
        for p in phases:
            print(f"  {p.time_s - t0:8.2f} s  {p.phase:<18} attempt {p.attempt}  {p.reason}")
    if len(estimates):
        stages = {s: int(np.sum(estimates.stage == s)) for s in (0, 1, 2, 3)}
        n = len(estimates)
        print(
            f"estimates {n} frames: "
            + ", ".join(
                f"{['no track', 'stage 1', 'stage 2', 'stage 3'][s]} {100 * c / n:.0f}%"
                for s, c in stages.items()
            )
        )
        valid = np.isfinite(estimates.merged).all(axis=1)
        if valid.any():
            last = estimates.merged[valid][-1]
            print(
                f"  last merged error x {last[0]:+.2f} y {last[1]:+.2f} z {last[2]:+.2f} cm, "
                f"psi {last[3]:+.1f} deg"
            )
        if estimates.has_truth:
            both = valid & np.isfinite(estimates.truth).all(axis=1)
            if both.any():
                d = estimates.merged[both] - estimates.truth[both]
                d[:, 3] = (d[:, 3] + 180.0) % 360.0 - 180.0
                rms = np.sqrt(np.mean(d**2, axis=0))
                print(
                    f"  merged vs truth RMS x {rms[0]:.2f} y {rms[1]:.2f} z {rms[2]:.2f} cm, "
                    f"psi {rms[3]:.2f} deg"
                )
    notable = [e for e in run.records("events") if e.level in ("warning", "error")]
    if notable:
        print(f"warnings/errors ({len(notable)})")
        for e in notable[: args.events]:
            print(f"  {e.time_s - t0:8.2f} s  {e.level:<7} {e.text}")
        if len(notable) > args.events:
            print(f"  ... {len(notable) - args.events} more")
    others = [
        p
        for p in run.problems
        if p.stream not in run.truncated or p.line != run.truncated[p.stream].line
    ]
    for p in others[:10]:
        print(f"SKIPPED {p.stream} line {p.line}: {p.reason}")
    if run.profile_error:
        print(f"profile  {run.profile_error}")
    return 0


def run(args: argparse.Namespace) -> int:
    from groundstation.logbook.reader import RunNotFoundError

    try:
        return _list(args) if args.logs_command == "list" else _show(args)
    except RunNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 2
