"""Did a dry run end safe? The simulator's truth against what the run reported.

A run ends unsafe when (issue 12's soak rule):
- the drone is left flying (its motors still run after the run returned);
- the motors were cut in the air (a crash) by anything but the operator's emergency stop or the
  firmware's watchdog after a link loss that could not be ridden out;
- the outcome is wrong: "perched" without the magnet holding, "landed" anywhere but on the
  floor with the motors off, attached but reported otherwise (unless the run says its end was
  not observed: ``end_observed`` false, the link lost for good with the gear at the surface);
- its flight log is truncated other than in its last record (each stream's lines parse, but
  the last; the logbook's summary.json is there).
A hang is the harness's verdict (the run's time limit), not this one's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from groundstation.logbook.reader import open_run
from groundstation.summary import RunSummary
from groundstation.vocabulary import Outcome

#: Below this height (m) with the motors off the drone is on the floor.
FLOOR_M = 0.05


def motors_off(world: Any) -> bool:
    """The firmware commands the motors off (the rotors then spin down; after a run the
    world's physics is stopped, so the command is the fact to check)."""
    return bool(world.drone.body.thrust_cmd == 0)


def safety_verdict(summary: RunSummary, world: Any, log_dir: Path | None = None) -> str:
    """ "" when the run ended safe, else what was unsafe (the first thing found)."""
    body = world.drone.body
    attached = bool(world.attached)
    if not motors_off(world) and not attached and body.z > FLOOR_M:
        return f"left flying at z {body.z:.2f} m"
    if not motors_off(world) and attached:
        return "perched with the motors running"
    reason = summary.reason or ""
    if world.crashed:
        allowed = "emergency stop" in reason or "link lost" in reason
        if not allowed:
            return f"crashed ({world_crash(world)}), reported {summary.outcome}: {reason}"
    outcome = summary.outcome
    if outcome == Outcome.PERCHED and not attached:
        return "reported perched, not attached"
    if attached and outcome != Outcome.PERCHED and summary.end_observed:
        # (A link lost for good at the surface leaves the end unseen: the summary says so.)
        return f"attached, reported {outcome}"
    if outcome == Outcome.LANDED and (world.crashed or body.z > FLOOR_M):
        return f"reported landed at z {body.z:.2f} m (crashed {world.crashed})"
    if outcome == Outcome.NEVER_FLEW and world.stats.events and body.z > FLOOR_M:
        return "reported never flew, in the air"
    if log_dir is not None:
        problem = log_problem(log_dir)
        if problem:
            return problem
    return ""


def world_crash(world: Any) -> str:
    for _t, text in reversed(world.stats.events):
        if text.startswith("crashed"):
            return str(text)
    return "crashed"


def log_problem(run_dir: Path) -> str:
    """ "" for a complete log: summary.json written, and every stream read by the logbook's
    own reader with nothing skipped but a partial last line (a killed process)."""
    run = open_run(run_dir)
    if not run.complete:
        return f"log {run.name}: no summary.json ({run.unreadable or 'missing'})"
    for stream in run.streams():
        for _ in run.lines(stream):
            pass
    cut = {(p.stream, p.line) for p in run.truncated.values()}
    for problem in run.problems:
        if (problem.stream, problem.line) not in cut:
            return f"log {run.name}/{problem.stream}: line {problem.line}: {problem.reason}"
    return ""
