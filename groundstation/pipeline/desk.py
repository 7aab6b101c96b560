"""The operator's side of a run: its state (disconnected -> connected -> armed -> perching ->
finished), which actions make sense in it (the shared table in ``vocabulary``), and the queue
the control loop takes them from."""

from __future__ import annotations

import asyncio

from groundstation.pipeline.events import Events
from groundstation.planner import Planner
from groundstation.vocabulary import (
    EventLevel,
    OperatorAction,
    Phase,
    PipelineState,
    available_actions,
)


class OperatorDesk:
    def __init__(self, planner: Planner, events: Events):
        self.state = PipelineState.DISCONNECTED
        self.actions: asyncio.Queue[OperatorAction] = asyncio.Queue()
        self._planner = planner
        self._events = events

    @property
    def holding(self) -> bool:
        return self._planner.phase == Phase.HOLD

    def available(self) -> frozenset[OperatorAction]:
        return available_actions(self.state, holding=self.holding)

    def accept(self, action: OperatorAction | str) -> OperatorAction | None:
        """The action, if it makes sense now; None (and a warning event) if not."""
        try:
            parsed = OperatorAction(action)
        except ValueError:
            self._events(EventLevel.WARNING, f"unknown operator action {str(action)!r}")
            return None
        if parsed not in self.available():
            self._events(
                EventLevel.WARNING, f"action {str(parsed)!r} not available while {self.state}"
            )
            return None
        self._events(EventLevel.INFO, f"operator: {parsed}")
        return parsed
