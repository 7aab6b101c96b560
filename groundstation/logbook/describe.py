"""Readable views of runs: the list of runs and one run's report (``groundstation logs``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation.logbook.layout import stream_file
from groundstation.logbook.reader import RunInfo, RunLog
from groundstation.logbook.series import estimate_series
from groundstation.vocabulary import TruthSource


def _fmt(value: object, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def format_run_list(runs: list[RunInfo], directory: Path) -> list[str]:
    """``groundstation logs list``: one line per run, oldest first."""
    if not runs:
        return [f"no runs in {directory}"]
    lines: list[str] = []
    add = lines.append
    width = max(len(r.name) for r in runs)
    add(
        f"{'RUN':<{width}}  {'START':<19}  {'PROFILE':<12}  {'MODE':<4}  {'OUTCOME':<10}  "
        f"{'DURATION':>9}  {'FRAMES':>6}"
    )
    for r in runs:
        start = (r.start_time or "-")[:19].replace("T", " ")
        mode = "-" if r.simulated is None else ("sim" if r.simulated else "real")
        add(
            f"{r.name:<{width}}  {start:<19}  {(r.profile_name or '-')[:12]:<12}  {mode:<4}  "
            f"{r.outcome:<10}  {_fmt(r.duration_s, ' s'):>9}  {_fmt(r.frames_recorded):>6}"
        )
        if r.problem:
            add(f"{'':<{width}}  unreadable: {r.problem}")
    add(f"{len(runs)} run(s) in {directory}")
    return lines


def format_problems(run: RunLog, limit: int = 10) -> list[str]:
    """What the readers skipped or refused so far (truncated last lines aside): the first
    ``limit`` with their reason, then how many in all."""
    others = [
        p
        for p in run.problems
        if p.stream not in run.truncated or p.line != run.truncated[p.stream].line
    ]
    out = [
        f"SKIPPED {p.stream}" + (f" line {p.line}" if p.line else "") + f": {p.reason}"
        for p in others[:limit]
    ]
    if others:
        out.append(
            f"SKIPPED {len(others)} record(s) in all (wrong shape, refused path or missing file)"
        )
    return out


def describe_run(run: RunLog, *, events: int = 20, profile_problem: str | None = None) -> list[str]:
    """``groundstation logs show``: meta, summary, streams, phases, estimates and warnings.

    Every stream is decoded (and every frame file checked), so that the SKIPPED lines at the
    end list every record of the wrong shape, refused path or missing file.
    ``profile_problem``: why the run's profile copy does not load (the caller loads it: the
    logbook knows no profile), or None.
    """
    lines: list[str] = []
    add = lines.append
    meta, summary = run.meta, run.summary
    add(f"run      {run.path}")
    add(
        f"started  {meta.get('start_time', '-')}   profile {meta.get('profile_name', '-')!r}   "
        f"{'simulated' if run.simulated else 'real'}   uri {meta.get('uri', '-')}   "
        f"seed {meta.get('seed', '-')}"
    )
    versions = meta.get("versions") or {}
    if versions:
        add(
            "versions "
            + ", ".join(f"{k} {v}" for k, v in versions.items() if v and k != "platform")
        )
    if summary is None:
        add("summary  none: the run did not close (killed or still running)")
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
        add("summary  " + ", ".join(f"{k}={summary[k]}" for k in keys if k in summary))
        lb = summary.get("logbook") or {}
        if lb:
            add(
                f"logbook  frames recorded {lb.get('frames_recorded')}, dropped "
                f"{lb.get('frames_dropped')}, bus dropped {lb.get('bus_dropped')}, "
                f"write errors {lb.get('write_errors')}"
            )
    add("streams  " + ", ".join(f"{stream_file(s)} {run.count(s)}" for s in run.streams()))
    for cut in run.truncated.values():
        add(
            f"TRUNCATED {stream_file(cut.stream)} line {cut.line}: {cut.reason} "
            f"({cut.size_bytes} bytes skipped)"
        )
    phases = list(run.records("phases"))
    estimates = estimate_series(run.records("estimates"))
    t0 = meta.get("clock_start_s")
    if not isinstance(t0, (int, float)):  # older logs: the first record is time zero
        t0 = min([p.time_s for p in phases[:1]] + list(estimates.time_s[:1]) or [0.0])
    if phases:
        add("phases")
        for p in phases:
            add(f"  {p.time_s - t0:8.2f} s  {p.phase:<18} attempt {p.attempt}  {p.reason}")
    if len(estimates):
        stages = {s: int(np.sum(estimates.stage == s)) for s in (0, 1, 2, 3)}
        n = len(estimates)
        add(
            f"estimates {n} frames: "
            + ", ".join(
                f"{['no track', 'stage 1', 'stage 2', 'stage 3'][s]} {100 * c / n:.0f}%"
                for s, c in stages.items()
            )
        )
        valid = np.isfinite(estimates.merged).all(axis=1)
        if valid.any():
            last = estimates.merged[valid][-1]
            add(
                f"  last merged error x {last[0]:+.2f} y {last[1]:+.2f} z {last[2]:+.2f} cm, "
                f"psi {last[3]:+.1f} deg"
            )
        if estimates.has_truth:
            both = valid & np.isfinite(estimates.truth).all(axis=1)
            if both.any():
                d = estimates.merged[both] - estimates.truth[both]
                d[:, 3] = (d[:, 3] + 180.0) % 360.0 - 180.0
                rms = np.sqrt(np.mean(d**2, axis=0))
                source = next((t.source for t in run.records("truth")), None)
                truth = "motion-capture truth" if source == TruthSource.MOCAP else "truth"
                add(
                    f"  merged vs {truth} RMS x {rms[0]:.2f} y {rms[1]:.2f} z {rms[2]:.2f} cm, "
                    f"psi {rms[3]:.2f} deg ({int(both.sum())} frames)"
                )
    notable = [e for e in run.records("events") if e.level in ("warning", "error")]
    if notable:
        add(f"warnings/errors ({len(notable)})")
        for e in notable[:events]:
            add(f"  {e.time_s - t0:8.2f} s  {e.level:<7} {e.text}")
        if len(notable) > events:
            add(f"  ... {len(notable) - events} more")
    for stream in run.streams():  # decode the rest too: every bad record is found and counted
        if stream == "frames":
            for _ in run.frame_files():
                pass
        elif stream not in ("phases", "estimates", "events"):
            for _ in run.records(stream):
                pass
    run.attachment("calibration_file")
    lines.extend(format_problems(run))
    if profile_problem:
        add(f"profile  {profile_problem}")
    return lines
