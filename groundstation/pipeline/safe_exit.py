"""The way out: however a run ended, leave the drone landed, perched with its motors off, or
stopped, close every part of the rig, and write the summary.

``finish`` runs to its end even when the task running it is cancelled meanwhile, any number of
times: a cancelled perch still lands (or stops the motors on the ceiling), and only then is
the cancellation passed on.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable
from typing import TypeVar

from groundstation.errors import GroundStationError
from groundstation.pipeline.desk import OperatorDesk
from groundstation.pipeline.events import Events
from groundstation.pipeline.journal import Journal, make_summary
from groundstation.pipeline.rig import Rig
from groundstation.planner.transition import Cause
from groundstation.records import DroneState, PositionSetpoint
from groundstation.summary import RunSummary
from groundstation.vocabulary import EventLevel, Outcome, Phase, PipelineState

log = logging.getLogger(__name__)

T = TypeVar("T")

#: The Crazyflie firmware cuts the motors when no setpoint arrived for this long.
WATCHDOG_CUTOFF_S = 2.0
#: Longest any one cleanup step may take before the next one runs (clock-independent).
STEP_TIMEOUT_S = 10.0


async def run_to_completion(awaitable: Awaitable[T]) -> T:
    """Await ``awaitable`` to its end even if the calling task is cancelled meanwhile (any
    number of times); a cancellation that arrived is raised once it has finished."""
    task = asyncio.ensure_future(awaitable)
    cancelled = False
    while True:
        try:
            result = await asyncio.shield(task)
            break
        except asyncio.CancelledError:
            if task.cancelled():  # the work itself was cancelled (event loop shutdown)
                raise
            cancelled = True
    if cancelled:
        raise asyncio.CancelledError
    return result


class SafeExit:
    def __init__(self, rig: Rig, journal: Journal, desk: OperatorDesk, events: Events):
        self.rig = rig
        self.journal = journal
        self.desk = desk
        self.events = events

    async def finish(self, error: BaseException | None) -> RunSummary:
        """The safe end of the run and its summary (see the module docstring)."""
        return await run_to_completion(self._finish(error))

    async def _finish(self, error: BaseException | None) -> RunSummary:
        rig, journal = self.rig, self.journal
        outcome = journal.outcome or rig.planner.outcome
        radio = rig.radio
        try:
            if outcome is None and self.desk.state == PipelineState.PERCHING:
                outcome = await self._emergency_landing()
            elif outcome == Outcome.PERCHED:
                await quietly(radio.stop_motors(), "stop motors")
            # Never "lands" a perched drone off the ceiling; lands one still flying.
            await quietly(radio.close(perched=outcome == Outcome.PERCHED), "close radio")
            await quietly(rig.source.__aexit__(None, None, None), "close camera")
        finally:
            if rig.world is not None:
                if rig.world.crashed:
                    outcome = Outcome.CRASHED
                rig.world.stop()
            rig.release()
        if (
            outcome == Outcome.LANDED
            and self.journal.link_lost
            and rig.planner.cause == Cause.NO_STATE_AT_THE_DEADLINE
        ):
            # "Landed" by the clock alone, the link gone for good: nobody saw where it is.
            outcome = Outcome.ABORTED
            self.journal.end_observed = False
        if outcome is None:
            # The planner never started: the motors never ran (set-up failed, quit before
            # flight). Otherwise the safe exit put it down.
            outcome = Outcome.NEVER_FLEW if rig.planner.phase is None else Outcome.LANDED
        summary = make_summary(rig, journal, outcome, rig.clock.now())
        if error is not None and not isinstance(error, asyncio.CancelledError):
            summary.error = f"{type(error).__name__}: {error}"
        self.events(
            EventLevel.INFO if outcome == Outcome.PERCHED else EventLevel.WARNING,
            f"run ended: {outcome} ({summary.reason})",
        )
        self._close_log(summary)
        self.desk.state = PipelineState.FINISHED
        return summary

    def _close_log(self, summary: RunSummary) -> None:
        """Finish the flight log; a disk that fails here (full, the folder deleted) is an
        event and ``summary.log_error``, never the flight's outcome."""
        writer = self.rig.writer
        if writer is None or writer.path is None:
            return
        summary.log_dir = str(writer.path)
        try:
            writer.close(summary.as_dict())
        except (OSError, GroundStationError) as exc:
            summary.log_error = f"the flight log could not be completed: {exc}"
        else:
            first = writer.stats().get("first_error")
            if first:
                summary.log_error = f"the flight log misses records: {first}"
        if summary.log_error is not None:
            self.events(EventLevel.ERROR, summary.log_error)

    async def _emergency_landing(self) -> Outcome:
        """The run stopped mid-flight (exception, Ctrl+C, cancellation): hold, then land where
        it is; if the drone is already attached, stop the motors instead."""
        rig = self.rig
        radio = rig.radio
        if rig.planner.phase == Phase.PERCHED:
            await quietly(radio.stop_motors(), "stop motors")
            return Outcome.PERCHED
        state = radio.state
        link = radio.link_state
        if self.journal.link_lost or (link is not None and not link.connected):
            # Nothing can be sent: the firmware watchdog levels out after 0.5 s and cuts the
            # motors after 2 s. Wait that out so the run ends with the motors known stopped.
            self.events(
                EventLevel.ERROR, "link lost: the firmware watchdog stops the motors within 2 s"
            )
            await rig.clock.sleep(WATCHDOG_CUTOFF_S + 0.5)
            self.journal.note_reason("link lost")
            self.journal.end_observed = False
            at_surface = _phase_at_link_loss(self.journal.stats.phases, rig.planner.cause)
            if at_surface in (Phase.PERCH_EXECUTION, Phase.COMPLETION):
                self.events(
                    EventLevel.WARNING,
                    f"the link was lost with the gear at the surface ({at_surface}): the watchdog "
                    "stops the motors there; the drone is perched if the magnet holds, else it "
                    "fell (not observed)",
                )
            return Outcome.ABORTED
        if state is not None:
            radio.set_setpoint(PositionSetpoint(state.x_m, state.y_m, state.z_m, state.yaw_deg))
            await rig.clock.sleep(0.5)
        # The hold streams on until the land is sent (land clears the setpoint): no gap for the
        # firmware watchdog while the radio readies the high-level commander.
        ok = await quietly(radio.land(height_m=0.0, duration_s=land_duration_s(state)), "land")
        if not ok:
            await quietly(radio.stop_motors(), "stop motors")
            return Outcome.ABORTED
        return Outcome.LANDED


def land_duration_s(state: DroneState | None) -> float:
    if state is None:
        return 3.0
    return max(1.5, min(6.0, state.z_m / 0.3))


async def quietly(awaitable: Awaitable[object], what: str) -> bool:
    """Run a cleanup step; a failure is logged, never hides the original outcome."""
    try:
        async with asyncio.timeout(STEP_TIMEOUT_S):
            await awaitable
        return True
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # noqa: BLE001 - cleanup must go on
        log.warning("%s failed during safe exit: %s", what, exc)
        return False


def _phase_at_link_loss(phases: list[str], cause: Cause | None) -> Phase | None:
    """The phase the drone was in when the link went: the last one, or the one before the
    landing the planner started because of the loss."""
    known = [Phase(p) for p in phases if p in Phase.__members__.values()]
    if not known:
        return None
    if known[-1] == Phase.LANDING and cause == Cause.LINK_LOST and len(known) > 1:
        return known[-2]
    return known[-1]
