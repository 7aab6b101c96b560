"""Events of a run: published on the telemetry bus (dashboard, log) and logged, in one call."""

from __future__ import annotations

import logging
from typing import Any

from groundstation.bus import TelemetryBus
from groundstation.clock import Clock
from groundstation.records import Event
from groundstation.vocabulary import LOG_LEVEL, EventLevel

log = logging.getLogger("groundstation.pipeline")


class Events:
    def __init__(self, bus: TelemetryBus, clock: Clock):
        self._bus = bus
        self._clock = clock

    def __call__(self, level: EventLevel, text: str, **data: Any) -> None:
        self._bus.publish(Event(self._clock.now(), level, text, data))
        log.log(LOG_LEVEL[level], "%s", text)
