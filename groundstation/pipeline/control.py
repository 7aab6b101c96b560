"""The control loop: bring-up on the operator's keys, then the planner and setpoint clock.

Each tick the planner gets its inputs (the estimate predicted to now, the drone's telemetry and
whether the link is up) and returns a command the radio executes. A lost link reaches the
planner once, as ``link_ok`` in its inputs; the loop announces it when it first sees it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any

from groundstation.bus import TelemetryBus
from groundstation.pipeline.desk import OperatorDesk
from groundstation.pipeline.events import Events
from groundstation.pipeline.journal import Journal
from groundstation.pipeline.rig import Rig
from groundstation.planner import PlannerInputs
from groundstation.radio.errors import LinkLost
from groundstation.records import (
    AttitudeSetpoint,
    Command,
    Land,
    PhaseChange,
    PlannerTick,
    PositionSetpoint,
    StopMotors,
)
from groundstation.vocabulary import (
    EXIT_PHASES,
    EventLevel,
    OperatorAction,
    Outcome,
    PipelineState,
)


class ControlLoop:
    def __init__(
        self, rig: Rig, bus: TelemetryBus, journal: Journal, desk: OperatorDesk, events: Events
    ):
        self.rig = rig
        self.bus = bus
        self.journal = journal
        self.desk = desk
        self.events = events
        #: Set (by an emergency stop) to end the loop at its next tick.
        self.stopped = False
        self._last_command: Command | None = None
        self._link_announced = False
        #: An interrupt before take-off ends the bring-up (halt_bring_up).
        self.halted = False
        self._bringing_up: asyncio.Task[None] | None = None

    # ---- bring-up -----------------------------------------------------------------------

    async def bring_up(self, step: Coroutine[Any, Any, None]) -> bool:
        """Run one set-up step (connect, arm) as a task an interrupt can end at once: False
        when :meth:`halt_bring_up` did (a cancellation of the run itself propagates)."""
        if self.halted:
            step.close()
            return False
        task = asyncio.ensure_future(step)
        self._bringing_up = task
        try:
            await task
            return True
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if self.halted and current is not None and not current.cancelling():
                return False
            raise
        finally:
            self._bringing_up = None

    def halt_bring_up(self) -> None:
        """No take-off any more: end a connect or arm in progress now (Ctrl+C, a signal)."""
        self.halted = True
        if self._bringing_up is not None:
            self._bringing_up.cancel()

    async def connect(self) -> None:
        await self.rig.radio.__aenter__()
        await self.rig.source.__aenter__()
        self.desk.state = PipelineState.CONNECTED
        self.events(EventLevel.INFO, f"connected to {self.rig.uri}")

    async def arm(self) -> None:
        if self.rig.mocap is not None:  # the drone's estimator needs its pose before take-off
            await self.rig.mocap.wait_streaming()
            self.events(EventLevel.INFO, "motion capture: the drone receives its pose")
        await self.rig.radio.arm()
        self.desk.state = PipelineState.ARMED
        self.events(EventLevel.INFO, "armed")

    def start_perch(self) -> None:
        self.desk.state = PipelineState.PERCHING
        self._publish(self.rig.planner.start(self._inputs()))

    # ---- the loop -----------------------------------------------------------------------

    async def run(self) -> None:
        """Wait for connect / arm / start (unless already done), then tick until the planner
        is done, the link is lost or an emergency stop ended the run."""
        if not await self._until_perching():
            return
        planner, clock = self.rig.planner, self.rig.clock
        period_s = 1.0 / self.rig.control_rate_hz
        stats = self.journal.stats
        next_tick = clock.now()
        while not planner.done and not self.stopped:
            while not self.desk.actions.empty():
                self._apply(self.desk.actions.get_nowait())
            tick = planner.step(self._inputs())
            self._publish(tick)
            try:
                await self._execute(tick.command)
            except LinkLost as exc:
                # Nothing more can be sent; the safe exit waits out the firmware watchdog.
                self._announce_link_lost(str(exc))
                self.journal.note_reason(f"link lost: {exc}")
                self.journal.link_lost = True
                break
            stats.ticks += 1
            now = clock.now()
            stats.first_tick_s = stats.first_tick_s or now
            stats.last_tick_s = now
            next_tick += period_s
            delay = next_tick - clock.now()
            if delay < -period_s:  # fell behind: do not burst to catch up
                next_tick = clock.now()
                delay = 0.0
            await clock.sleep(delay)
        if planner.outcome == Outcome.PERCHED:
            self.journal.perched_time_s = clock.now()

    async def _until_perching(self) -> bool:
        """Operator-driven bring-up; False when the run ended before the perch started."""
        while self.desk.state != PipelineState.PERCHING:
            action = await self.desk.actions.get()
            if action == OperatorAction.ESTOP or self.stopped:
                return False
            if action == OperatorAction.QUIT or self.halted:
                self.journal.outcome = self.journal.outcome or Outcome.NEVER_FLEW
                self.journal.note_reason("quit before flight")
                return False
            if action == OperatorAction.CONNECT:
                await self.bring_up(self.connect())
            elif action == OperatorAction.ARM:
                await self.bring_up(self.arm())
            elif action == OperatorAction.START:
                self.start_perch()
        return True

    def _inputs(self) -> PlannerInputs:
        rig = self.rig
        now = rig.clock.now()
        radio = rig.radio
        link = radio.link_state
        link_ok = bool(link is None or link.connected)
        riding_out = not link_ok and radio.riding_out
        if link_ok:
            self._link_announced = False  # restored: a next loss is announced again
        elif self.desk.state == PipelineState.PERCHING:
            # Surfaced at once either way; while the radio rides it out, the planner holds.
            self._announce_link_lost("the radio is reconnecting" if riding_out else "")
        return PlannerInputs(
            now_s=now,
            drone=radio.state,
            estimate=rig.estimator.predict(now),
            battery=radio.battery_state,
            supervisor=radio.supervisor_state,
            link_ok=link_ok,
            link_riding_out=riding_out,
        )

    def _announce_link_lost(self, detail: str = "") -> None:
        """The first sign of a loss (the link telemetry or a failed send) is announced once."""
        if not self._link_announced:
            self._link_announced = True
            self.events(EventLevel.ERROR, f"link lost: {detail}" if detail else "link lost")

    def _publish(self, tick: PlannerTick) -> None:
        self.bus.publish(tick)
        stats, journal = self.journal.stats, self.journal
        for ev in self.rig.planner.drain_events():
            self.bus.publish(ev)
            if isinstance(ev, PhaseChange):
                stats.phases.append(ev.phase)
                # Why the flight ended is the reason of its first step out of the perch.
                if ev.phase in EXIT_PHASES and not journal.exit_reason:
                    journal.exit_reason = f"{ev.phase}: {ev.reason}"

    def _apply(self, action: OperatorAction) -> None:
        planner = self.rig.planner
        if action == OperatorAction.HOLD:
            planner.request_hold("operator hold")
        elif action == OperatorAction.RESUME:
            planner.request_resume()
        elif action in (OperatorAction.LAND, OperatorAction.QUIT):
            planner.request_land(f"operator {action}")

    async def _execute(self, command: Command | None) -> None:
        radio = self.rig.radio
        if command is None:
            return
        if isinstance(command, (PositionSetpoint, AttitudeSetpoint)):
            radio.set_setpoint(command)
        elif isinstance(command, StopMotors):
            if not isinstance(self._last_command, StopMotors):
                await radio.stop_motors()
        elif isinstance(command, Land) and not isinstance(self._last_command, Land):
            state = radio.state
            if not isinstance(self._last_command, PositionSetpoint) and state is not None:
                radio.set_setpoint(PositionSetpoint(state.x_m, state.y_m, state.z_m, state.yaw_deg))
            # Streaming goes on until the land itself is sent (land clears the setpoint): a
            # gap would leave the firmware without setpoints while the radio readies the
            # high-level commander, and its watchdog cuts the motors 2 s into the gap. The
            # planner's landing phase watches the descent; the loop keeps ticking.
            await radio.land(height_m=command.height_m, duration_s=command.duration_s, wait=False)
        self._last_command = command
