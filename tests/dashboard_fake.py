"""A stand-in for groundstation.pipeline.Pipeline with the same operator surface.

It uses the real pipeline's table of which action makes sense in which state
(``vocabulary.available_actions``), publishes on a
real TelemetryBus and records every request, so the dashboard is tested without a simulator.
"""

from __future__ import annotations

import asyncio

from groundstation.bus import TelemetryBus
from groundstation.clock import ManualClock
from groundstation.frames import PoseError
from groundstation.profile import Profile
from groundstation.records import (
    BatteryState,
    EstimateRecord,
    Event,
    FrameDetections,
    LinkState,
    PhaseChange,
    PlannerTick,
    SupervisorState,
    TrackState,
    TrackStatus,
)
from groundstation.summary import RunSummary
from groundstation.vocabulary import (
    EventLevel,
    OperatorAction,
    Outcome,
    Phase,
    PipelineState,
    available_actions,
)


class FakePipeline:
    def __init__(self, profile: Profile | None = None):
        self.profile = profile or Profile()
        self.bus = TelemetryBus()
        self.clock = ManualClock(100.0)
        self.uri = "fake://"
        self.state = PipelineState.DISCONNECTED
        self.phase: Phase | None = None
        self.requests: list[OperatorAction | str] = []
        self.estops = 0
        self.motors_on = False
        self.run_calls: list[bool] = []
        self._done = asyncio.Event()
        self._outcome = Outcome.LANDED
        self._reason = ""

    # ---- the operator surface (same as Pipeline) --------------------------------------------

    def available_actions(self) -> frozenset[OperatorAction]:
        return available_actions(self.state, holding=self.phase == Phase.HOLD)

    def request(self, action: OperatorAction | str) -> bool:
        self.requests.append(action)
        t = self.clock.now()
        if action not in self.available_actions():
            self.bus.publish(
                Event(
                    t,
                    EventLevel.WARNING,
                    f"action {str(action)!r} not available while {self.state}",
                )
            )
            return False
        action = OperatorAction(action)
        self.bus.publish(Event(t, EventLevel.INFO, f"operator: {action}"))
        if action is OperatorAction.CONNECT:
            self.state = PipelineState.CONNECTED
        elif action is OperatorAction.ARM:
            self.state = PipelineState.ARMED
        elif action is OperatorAction.START:
            self.state = PipelineState.PERCHING
            self.motors_on = True
            self.set_phase(Phase.APPROACH, "operator start")
        elif action is OperatorAction.HOLD:
            self.set_phase(Phase.HOLD, "operator hold")
        elif action is OperatorAction.RESUME:
            self.set_phase(Phase.POSE_ESTIMATION, "operator resume")
        elif action is OperatorAction.LAND:
            self.set_phase(Phase.LANDING, "operator land")
        elif action is OperatorAction.ESTOP:
            # Accepted in every state, as by the pipeline (a no-op when nothing is powered).
            self.estops += 1
            self.motors_on = False
            self.finish(Outcome.ABORTED, "operator emergency stop")
        elif action is OperatorAction.QUIT:
            if self.state == PipelineState.PERCHING:
                self.set_phase(Phase.LANDING, "operator quit")
                asyncio.get_running_loop().call_later(
                    0.05, self.finish, Outcome.LANDED, "operator quit"
                )
            else:
                self.finish(Outcome.NEVER_FLEW, "quit before flight")
        return True

    async def run(self, *, autostart: bool = True) -> RunSummary:
        self.run_calls.append(autostart)
        await self._done.wait()
        self.state = PipelineState.FINISHED
        return RunSummary(outcome=self._outcome, reason=self._reason, attempts=1)

    # ---- test helpers ---------------------------------------------------------------------

    def finish(self, outcome: Outcome | str, reason: str) -> None:
        outcome = Outcome(outcome)
        self._outcome, self._reason = outcome, reason
        self.motors_on = False
        if outcome in (Outcome.LANDED, Outcome.PERCHED, Outcome.ABORTED):
            self.set_phase(Phase(outcome.value), reason)
        self._done.set()

    def set_phase(self, phase: Phase | str, reason: str, attempt: int = 1) -> None:
        phase = Phase(phase)
        self.bus.publish(PhaseChange(self.clock.now(), phase, self.phase, reason, attempt))
        self.phase = phase

    def go_to(self, state: PipelineState | str) -> None:
        """Put the fake straight into a pipeline state (for per-state key tests)."""
        self.state = PipelineState(state)
        if self.state == PipelineState.PERCHING:
            self.set_phase(Phase.ALIGNMENT, "stable estimate")

    def publish_tick(
        self, phase: str, time_in_phase_s: float, error: PoseError | None, attempt: int = 1
    ) -> None:
        t = self.clock.now()
        self.bus.publish(PlannerTick(t, phase, time_in_phase_s, attempt, None, error, 0.03))

    def publish_estimate(
        self,
        error: PoseError | None,
        stage: int | None,
        statuses: dict[str, TrackStatus],
        index: int = 1,
    ) -> None:
        t = self.clock.now()
        tracks = {
            name: TrackState(
                name,
                st,
                None,
                None if st is TrackStatus.LOST else error,
                2 if st is TrackStatus.COASTING else 0,
            )
            for name, st in statuses.items()
        }
        self.bus.publish(EstimateRecord(index, t, stage, tracks, error))

    def publish_frames(
        self, n: int, rate_hz: float, detected: bool = True, start_index: int = 1
    ) -> None:
        """n processed frames at rate_hz ending now (clock advanced accordingly)."""
        for i in range(n):
            self.clock.advance(1.0 / rate_hz)
            self.bus.publish(
                FrameDetections(start_index + i, self.clock.now(), (object(),) if detected else ())
            )

    def publish_link(
        self,
        connected: bool = True,
        quality_pct: float = 100.0,
        latency_ms: float = 10.0,
        rate_hz: float = 50.0,
        rssi_dbm: float = -50.0,
        packet_age_s: float = 0.01,
    ) -> None:
        self.bus.publish(
            LinkState(
                self.clock.now(),
                connected,
                quality_pct,
                rssi_dbm,
                latency_ms,
                rate_hz,
                packet_age_s,
            )
        )

    def publish_power(
        self, voltage_v: float = 3.9, low: bool = False, locked: bool = False
    ) -> None:
        t = self.clock.now()
        self.bus.publish(BatteryState(t, voltage_v, "low_power" if low else "battery", low))
        self.bus.publish(
            SupervisorState(t, True, True, False, True, self.motors_on, False, locked, False)
        )
