"""What every facet of the radio shares: URI, settings, clock, counters, events, the loop.

The facets (connection, telemetry, commander, params) sit over one cflib link and one event
loop. cflib calls back on its own threads; :meth:`RadioContext.threadsafe` is the one way those
callbacks reach the loop. Events go to a bounded deque (tests, the logbook), the logger and, if
given, the telemetry bus.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from groundstation.clock import Clock
from groundstation.radio.settings import RadioSettings
from groundstation.records import Event
from groundstation.vocabulary import LOG_LEVEL, EventLevel

logger = logging.getLogger("groundstation.radio")

# CRTP ports and TOC commands, for counting what a connect costs (cflib.crtp.crtpstack,
# cflib.crazyflie.toc).
PORT_PARAM = 2
PORT_LOGGING = 5
CHAN_TOC = 0
TOC_ITEM_COMMANDS = (0, 2)  # CMD_TOC_ELEMENT, CMD_GET_ITEM_V2
TOC_INFO_COMMANDS = (1, 3)  # CMD_TOC_INFO, CMD_GET_INFO_V2
PORT_LINK = 15
CHAN_NULL = 3  # empty/RSSI ack payloads


class Publisher(Protocol):
    """Where records and events go besides the radio's own slots (a TelemetryBus)."""

    def publish(self, record: Any) -> None: ...


@dataclass
class RadioStats:
    """Counters for tests, benchmarks and the logbook (packets, not timings)."""

    packets_sent: int = 0
    packets_received: int = 0
    toc_item_requests: int = 0
    toc_info_requests: int = 0
    connects: int = 0
    pose_records: int = 0
    status_records: int = 0
    link_losses: int = 0
    connect_retries: int = 0  # connects started over because a set-up packet was lost
    # Per connect: TOC item requests that connect needed (the TOC cache makes it 0).
    toc_item_requests_per_connect: list[int] = field(default_factory=list)
    reconnect_attempts: int = 0  # links opened while riding out an outage
    outages_ridden_out: int = 0  # losses that ended with the link restored in the window

    def count_sent(self, port: int, channel: int, data: bytes) -> bool:
        """Count one sent packet; True if it was a TOC request (the connect is downloading)."""
        self.packets_sent += 1
        if port in (PORT_LOGGING, PORT_PARAM) and channel == CHAN_TOC and data:
            if data[0] in TOC_ITEM_COMMANDS:
                self.toc_item_requests += 1
                return True
            if data[0] in TOC_INFO_COMMANDS:
                self.toc_info_requests += 1
                return True
        return False


class RadioContext:
    """The shared plumbing of one radio (no behaviour of its own)."""

    def __init__(
        self, uri: str, settings: RadioSettings, clock: Clock, bus: Publisher | None
    ) -> None:
        self.uri = uri
        self.settings = settings
        self.clock = clock
        self.bus = bus
        self.stats = RadioStats()
        self.events: deque[Event] = deque(maxlen=200)
        self.loop: asyncio.AbstractEventLoop | None = None

    def bind_loop(self) -> asyncio.AbstractEventLoop:
        self.loop = asyncio.get_running_loop()
        return self.loop

    def threadsafe(self, fn: Callable[..., object], *args: object) -> None:
        """Run ``fn(*args)`` on the event loop (from a cflib thread); dropped once it closed."""
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed between the check and the call
            pass

    def wall(self, clock_s: float) -> float:
        """Clock seconds as wall seconds (cflib's own timers and threads run on the wall)."""
        return clock_s / self.clock.scale

    def publish(self, record: object) -> None:
        if self.bus is not None:
            self.bus.publish(record)

    def event(self, level: EventLevel, text: str, **data: object) -> None:
        event = Event(
            time_s=self.clock.now(),
            level=level,
            text=f"radio: {text}",
            data={"uri": self.uri, **data},
        )
        self.events.append(event)
        logger.log(LOG_LEVEL[level], "%s", event.text)
        self.publish(event)
