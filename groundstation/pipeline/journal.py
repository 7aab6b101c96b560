"""What a run has decided and counted so far, shared by the pipeline's parts, and the summary
made of it at the end."""

from __future__ import annotations

import signal
from dataclasses import dataclass, field
from statistics import median

from groundstation.pipeline.rig import Rig
from groundstation.summary import RunSummary
from groundstation.vocabulary import Outcome


@dataclass
class RunStats:
    frames_seen: int = 0
    frames_processed: int = 0
    setpoints_sent: int = 0
    first_tick_s: float | None = None
    last_tick_s: float | None = None
    ticks: int = 0
    min_battery_v: float | None = None
    phases: list[str] = field(default_factory=list)


@dataclass
class Journal:
    """The run's outcome and reason as they are decided, and its counters."""

    stats: RunStats = field(default_factory=RunStats)
    #: Set by an operator decision or a safety action before the planner's own outcome.
    outcome: Outcome | None = None
    #: Why the run ended, when something other than the planner ended it (operator, error...).
    reason: str = ""
    #: The reason of the planner's first step out of the perch (landing, abort...).
    exit_reason: str = ""
    start_time_s: float | None = None
    perched_time_s: float | None = None
    #: Nothing can be sent any more: the firmware watchdog ends the flight.
    link_lost: bool = False
    #: False when the drone's end state could not be seen (the link was lost for good).
    end_observed: bool = True
    #: Ctrl+C (or a signal, or a script's interrupt()) asked for the end of the run.
    interrupted: bool = False
    #: The first signal that asked (signals.py), None for a call.
    signal_number: int | None = None

    def note_reason(self, reason: str) -> None:
        """Keep the first reason: the cause, not its consequences."""
        self.reason = self.reason or reason


def setpoint_rate_hz(intervals_s: list[float]) -> float:
    """Setpoints per clock second while streaming: the median interval, so that pauses
    (landing, stop) are not counted as part of the rate."""
    if not intervals_s:
        return 0.0
    mid = float(median(intervals_s))
    return 1.0 / mid if mid > 0 else 0.0


def make_summary(rig: Rig, journal: Journal, outcome: Outcome, now_s: float) -> RunSummary:
    st = journal.stats
    planner = rig.planner
    missed = int(getattr(rig.source, "frames_missed", 0) or 0)  # the camera's own drops
    final_error = None  # simulator truth only: a real flight has no ground truth
    if rig.world is not None and rig.world.attach_error_cm is not None:
        final_error = float(rig.world.attach_error_cm)
    start = journal.start_time_s
    return RunSummary(
        outcome=outcome,
        reason=journal.reason or journal.exit_reason or planner.reason,
        final_error_cm=final_error,
        time_to_perch_s=(journal.perched_time_s - start)
        if (journal.perched_time_s and start is not None)
        else None,
        attempts=int(planner.attempt or 0),
        # Both over the camera's frame slots: frames it delivered plus those it dropped
        # itself (a dropped frame takes no index, so st.frames_seen alone misses it and the
        # dropped share came out (missed + unprocessed) / delivered, e.g. 48 % for 32 %).
        frames_seen=st.frames_seen + missed,
        frames_dropped=max(0, st.frames_seen - st.frames_processed) + missed,
        frames_processed=st.frames_processed,
        setpoint_rate_hz=round(setpoint_rate_hz(list(rig.radio.setpoint_intervals_s)), 2),
        duration_s=round(now_s - (start if start is not None else now_s), 3),
        seed=rig.seed if rig.simulated else None,
        uri=rig.uri,
        simulated=rig.simulated,
        time_scale=rig.clock.scale,
        min_battery_v=st.min_battery_v,
        phases=st.phases,
        interrupted=journal.interrupted,
        signal=signal_name(journal.signal_number),
        end_observed=journal.end_observed and not journal.link_lost,
    )


def signal_name(number: int | None) -> str | None:
    if number is None:
        return None
    try:
        return signal.Signals(number).name
    except ValueError:
        return str(number)
