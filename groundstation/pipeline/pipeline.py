"""The flight pipeline: one asyncio TaskGroup from camera frames to radio setpoints.

    camera thread -> [newest frame] -> vision (worker thread) -> estimation -> [newest estimate]
    planner clock (50 Hz) -> predict estimate to now -> planner -> setpoint sender thread -> cflib

``Pipeline`` is a thin facade over one object per concern: the operator desk (state and
actions), the control loop, the feeds (vision, telemetry, truth) and the safe exit. Everything
is published on the telemetry bus, which never blocks. However the run ends (done, operator,
exception, Ctrl+C, cancellation, lost link, lost target, low battery) ``run`` finishes with a
defined safe action and a :class:`RunSummary`. A pipeline flies its rig once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Coroutine
from typing import Any, Protocol

from groundstation.bus import TelemetryBus
from groundstation.errors import GroundStationError
from groundstation.pipeline.control import ControlLoop
from groundstation.pipeline.desk import OperatorDesk
from groundstation.pipeline.events import Events
from groundstation.pipeline.feeds import Feeds
from groundstation.pipeline.journal import Journal, RunStats
from groundstation.pipeline.rig import Rig
from groundstation.pipeline.safe_exit import SafeExit
from groundstation.summary import RunSummary
from groundstation.vocabulary import EventLevel, OperatorAction, Outcome, PipelineState

log = logging.getLogger(__name__)


class PipelineError(GroundStationError, RuntimeError):
    """A pipeline used out of order (e.g. run twice: a rig is flown once)."""


class Pipeline:
    """Wires a built :class:`Rig` (camera, vision, estimation, planner, radio) for one flight.

    Use ``await Pipeline(rig).run(autostart=True)`` headless, or drive it with the operator
    surface (``request``/``available_actions``/``interrupt``/``emergency_stop``) from the
    dashboard. ``groundstation.assembly.build_pipeline(profile, ...)`` builds both.
    """

    def __init__(self, rig: Rig, *, bus: TelemetryBus | None = None):
        self.rig = rig
        self.bus = bus or TelemetryBus()
        self.clock = rig.clock
        self.profile: Any = rig.profile  # for the dashboard and the api (see Rig.profile)
        self.journal = Journal()
        self._events = Events(self.bus, self.clock)
        self.desk = OperatorDesk(rig.planner, self._events)
        self.control = ControlLoop(rig, self.bus, self.journal, self.desk, self._events)
        self.feeds = Feeds(rig, self.bus, self.journal.stats, self._events)
        self.safe_exit = SafeExit(rig, self.journal, self.desk, self._events)
        self._interrupts = 0
        self._ran = False
        self._background: set[asyncio.Task[None]] = set()

    # ---- the parts (read-only views of the rig) ---------------------------------------

    @property
    def state(self) -> PipelineState:
        return self.desk.state

    @property
    def stats(self) -> RunStats:
        return self.journal.stats

    @property
    def interrupted(self) -> bool:
        return self.journal.interrupted

    @property
    def uri(self) -> str:
        return self.rig.uri

    @property
    def world(self) -> Any:
        """The simulated world of a dry run (None on a real drone); tests inject faults here."""
        return self.rig.world

    @property
    def source(self) -> Any:
        return self.rig.source

    @property
    def perception(self) -> Any:
        return self.rig.perception

    @property
    def radio(self) -> Any:
        return self.rig.radio

    @property
    def planner(self) -> Any:
        return self.rig.planner

    # ---- operator surface (call on the event loop) ------------------------------------

    def available_actions(self) -> frozenset[OperatorAction]:
        return self.desk.available()

    def request(self, action: OperatorAction | str) -> bool:
        """Queue an operator action; False (and an event) when it makes no sense now."""
        accepted = self.desk.accept(action)
        if accepted is None:
            return False
        if accepted == OperatorAction.ESTOP:
            # Emergency stop bypasses the queue: acted on at once.
            self._spawn(self.emergency_stop("operator emergency stop"))
        else:
            self.desk.actions.put_nowait(accepted)
        return True

    def interrupt(self, reason: str = "interrupted", sig: int | None = None) -> None:
        """First interrupt (Ctrl+C, a signal, a script's call): land, or quit before flight;
        a second one: emergency stop. ``sig`` is the signal that asked (signals.py)."""
        self.journal.interrupted = True
        if self.journal.signal_number is None and sig is not None:
            self.journal.signal_number = int(sig)
        if self._interrupts > 0:
            self._spawn(self.emergency_stop(f"{reason}, twice"))
            return
        self._interrupts += 1
        self.journal.reason = reason
        if self.desk.state == PipelineState.PERCHING:
            self._events(EventLevel.WARNING, f"{reason}: landing")
            self.rig.planner.request_land(reason)
        else:
            self._events(EventLevel.WARNING, f"{reason}: no take-off")
            self.desk.actions.put_nowait(OperatorAction.QUIT)
            self.control.halt_bring_up()

    async def emergency_stop(self, reason: str) -> None:
        """Cut the motors now, from any state; the run then ends as "aborted"."""
        if self.desk.state == PipelineState.FINISHED:
            self._events(
                EventLevel.INFO, f"emergency stop ({reason}): run already finished, nothing to stop"
            )
            return
        planner = self.rig.planner
        if planner.phase is not None:
            planner.emergency_stop(reason)
        self.journal.outcome = self.journal.outcome or Outcome.ABORTED
        self.journal.note_reason(reason)
        if self.desk.state != PipelineState.DISCONNECTED:
            try:
                await self.rig.radio.emergency_stop()
            except Exception as exc:  # noqa: BLE001 - the link may be gone: the watchdog stops the motors
                self._events(
                    EventLevel.ERROR,
                    f"emergency stop not sent ({exc}): firmware watchdog cuts the motors",
                )
        self._events(EventLevel.ERROR, f"emergency stop: {reason}")
        self.control.stopped = True
        self.desk.actions.put_nowait(OperatorAction.ESTOP)  # wakes a loop waiting for a key

    # ---- the run ------------------------------------------------------------------------

    async def run(self, *, autostart: bool = True) -> RunSummary:
        """Fly once. Returns the summary; never leaves the drone without a defined state.

        Cancelling the task running this (once or many times) lands the drone (or stops its
        motors when perched) before the cancellation propagates.
        """
        if self._ran:
            raise PipelineError("this pipeline has already flown its rig: build a new one")
        self._ran = True
        rig = self.rig
        error: BaseException | None = None
        try:
            if rig.writer is not None:  # first: an unusable log folder fails at once
                rig.writer.open()
            # Compile the vision hot loops before the link is up; an interrupt ends it at once.
            await self.control.bring_up(_warm_up(rig.perception))
            self.journal.start_time_s = self.clock.now()
            log_subscription = None
            if rig.writer is not None:
                rig.writer.update_meta(clock_start_s=self.journal.start_time_s)
                log_subscription = rig.writer.subscribe(self.bus)  # bounded by the profile
            if rig.world is not None:
                rig.world.start()
            async with asyncio.TaskGroup() as tg:
                aux: list[asyncio.Task[Any]] = []
                if rig.mocap is not None:
                    # From before the connect: the drone has its pose before it arms (and a
                    # system that is down ends the run before take-off). Its truth is the
                    # log's, as on a real flight.
                    aux.append(
                        tg.create_task(rig.mocap.run(self.bus.publish, self._events), name="mocap")
                    )
                if autostart:
                    control = self.control
                    if await control.bring_up(control.connect()) and await control.bring_up(
                        control.arm()
                    ):
                        control.start_perch()
                aux += [
                    tg.create_task(self.feeds.telemetry(), name="telemetry"),
                    tg.create_task(self.feeds.vision(), name="vision"),
                ]
                if rig.mocap is None and rig.world is not None:
                    aux.append(tg.create_task(self.feeds.truth(rig.world), name="sim-truth"))
                if rig.writer is not None and log_subscription is not None:
                    aux.append(tg.create_task(rig.writer.run(log_subscription), name="logbook"))
                await tg.create_task(self.control.run(), name="control")
                for task in aux:
                    task.cancel()
        except* asyncio.CancelledError:
            self.journal.note_reason("cancelled")
            error = asyncio.CancelledError()
        except* Exception as group:
            error = group.exceptions[0]
            self.journal.note_reason(f"error: {type(error).__name__}: {error}")
            if isinstance(error, GroundStationError):  # typed: the message says it all
                log.error("%s", error)
            else:  # a bug: one line here, the traceback at debug level (fly --debug)
                log.error("pipeline task failed: %s: %s", type(error).__name__, error)
            log.debug("traceback", exc_info=error)
        finally:
            # Runs to its end even if cancelled meanwhile, then raises that cancellation.
            summary = await self.safe_exit.finish(error)
        if isinstance(error, asyncio.CancelledError):
            raise error
        return summary

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._background.add(task)
        task.add_done_callback(self._background.discard)


class _WarmsUp(Protocol):
    def warm_up(self) -> None: ...


async def _warm_up(perception: _WarmsUp) -> None:
    """``perception.warm_up()`` on a daemon thread, awaited.

    WHY a thread: on a fresh install the numba compile takes minutes on a small laptop; on the
    event loop it would hold Ctrl+C and SIGTERM until it ends. WHY a daemon thread: a run
    cancelled meanwhile exits at once (nothing has flown), without joining the compile.
    """
    loop = asyncio.get_running_loop()
    done: asyncio.Future[None] = loop.create_future()

    def finish(exc: BaseException | None) -> None:
        if done.cancelled():
            return
        if exc is None:
            done.set_result(None)
        else:
            done.set_exception(exc)

    def work() -> None:
        failure: BaseException | None = None
        try:
            perception.warm_up()
        except BaseException as exc:  # noqa: BLE001 - handed to the awaiting task
            failure = exc
        with contextlib.suppress(RuntimeError):  # the loop closed: the run ended meanwhile
            loop.call_soon_threadsafe(finish, failure)

    threading.Thread(target=work, name="vision-warm-up", daemon=True).start()
    await done
