"""One dry run, inside its own process: the pipeline's public surface, a time limit, one row.

The row says how the run went as a job (:class:`RunStatus`), how the flight ended (the
summary's ``Outcome``), the figures of the summary, and the simulator's own health: the world's
``lag_skips`` (physics fell behind the clock, so the planner flew a world that jumped) and the
machine's load around the run. A run whose world skipped is flagged (``sim_ok`` false) and not
counted against the planner.
"""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path
from typing import Any

from groundstation.campaign.status import RunStatus

#: Summary fields copied into the row.
SUMMARY_FIELDS = (
    "outcome",
    "reason",
    "final_error_cm",
    "time_to_perch_s",
    "attempts",
    "frames_seen",
    "frames_dropped",
    "setpoint_rate_hz",
    "duration_s",
    "error",
)


def _load_1m() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def execute_run(task: dict[str, Any]) -> dict[str, Any]:
    """Fly ``task`` (a ``PlannedRun.task()``) once and describe it as a table row."""
    # Deferred: the forked template imports the flight stack once, before any run (isolation).
    from groundstation.assembly import build_pipeline
    from groundstation.campaign.verdict import safety_verdict
    from groundstation.profile import profile_from_dict
    from groundstation.summary import RunSummary

    row: dict[str, Any] = {"key": task["key"], "seed": task["seed"], "load_start": _load_1m()}
    t0 = time.monotonic()
    pipeline = None
    try:
        profile = profile_from_dict(task["profile"], "campaign run", Path(task["base_dir"]))
        log_runs = bool(task.get("log_runs", False))  # the soak checks its runs' logs
        pipeline = build_pipeline(profile, simulate=True, seed=task["seed"], log_runs=log_runs)

        async def fly() -> RunSummary:
            async with asyncio.timeout(task["time_limit_s"]):
                return await pipeline.run()

        summary = asyncio.run(fly())
        row["status"] = RunStatus.COMPLETED
        data = summary.as_dict()
        row.update({k: data.get(k) for k in SUMMARY_FIELDS})
        if task.get("check_safety") and pipeline.world is not None:
            log_dir = Path(summary.log_dir) if (log_runs and summary.log_dir) else None
            row["unsafe"] = safety_verdict(summary, pipeline.world, log_dir)
    except TimeoutError:
        row["status"] = RunStatus.TIMEOUT
        row["reason"] = f"time limit: {task['time_limit_s']:g} s of wall time"
    except Exception as exc:  # noqa: BLE001 - a harness failure is a result too, never lost
        row["status"] = RunStatus.FAILED
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["reason"] = row["error"]
    row["wall_s"] = round(time.monotonic() - t0, 3)
    world = getattr(pipeline, "world", None)
    if world is not None:
        row["sim_lag_skips"] = int(world.stats.lag_skips)
        sim_s = world.time_s - (world.stats.started_sim_s or world.time_s)
        if row.get("duration_s") is None:
            row["duration_s"] = round(sim_s, 3)
    row["load_end"] = _load_1m()
    return row
