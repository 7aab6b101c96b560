"""The telemetry bus: many subscribers, and none of them can slow the publisher.

``publish`` never blocks and never awaits. Each subscriber owns a small buffer: a record whose
type has ``coalesce = True`` replaces the pending record of the same type (so a slow dashboard
sees only the newest estimate), while the others (events, phase changes) queue up to a bound,
beyond which the oldest is dropped and counted.

A subscriber that must see every record (the logbook) subscribes with ``coalesce=False``: then
nothing is replaced, every record queues in publication order up to ``max_events`` and only an
overflow drops (the oldest, counted in ``dropped``). ``publish`` stays O(1) per subscriber, so
even that subscriber cannot slow the publisher; it can only lose records if it falls behind by
more than its bound, and then it knows how many.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict, deque
from collections.abc import AsyncIterator
from typing import Any, Self


class Subscription:
    """One subscriber's buffer. Iterate it with ``async for``."""

    def __init__(
        self,
        bus: TelemetryBus,
        types: tuple[type, ...] | None,
        max_events: int,
        coalesce: bool = True,
    ):
        if max_events < 1:
            raise ValueError(f"max_events must be >= 1, got {max_events}")
        self._bus = bus
        self._types = types
        self._latest: OrderedDict[type, Any] = OrderedDict()
        self._events: deque[tuple[int, Any]] = deque()
        self._max_events = max_events
        self.coalesce = coalesce
        self._wakeup = asyncio.Event()
        self._seq = 0
        self._latest_seq: dict[type, int] = {}
        self.dropped = 0
        self.closed = False

    def wants(self, record: Any) -> bool:
        return self._types is None or isinstance(record, self._types)

    def offer(self, record: Any) -> None:
        self._seq += 1
        if self.coalesce and getattr(record, "coalesce", False):
            kind = type(record)
            self._latest.pop(kind, None)
            self._latest[kind] = record
            self._latest_seq[kind] = self._seq
        else:
            if len(self._events) >= self._max_events:
                self._events.popleft()
                self.dropped += 1
            self._events.append((self._seq, record))
        self._wakeup.set()

    def pending(self) -> int:
        return len(self._latest) + len(self._events)

    def _pop(self) -> Any:
        # Deliver in publication order across both buffers.
        latest_seq = min(self._latest_seq[k] for k in self._latest) if self._latest else None
        if self._events and (latest_seq is None or self._events[0][0] < latest_seq):
            return self._events.popleft()[1]
        kind = min(self._latest, key=lambda k: self._latest_seq[k])
        self._latest_seq.pop(kind)
        return self._latest.pop(kind)

    def get_nowait(self) -> Any | None:
        return self._pop() if self.pending() else None

    async def get(self) -> Any:
        while not self.pending():
            if self.closed:
                raise StopAsyncIteration
            self._wakeup.clear()
            await self._wakeup.wait()
        return self._pop()

    def __aiter__(self) -> AsyncIterator[Any]:
        return self

    async def __anext__(self) -> Any:
        return await self.get()

    def close(self) -> None:
        self.closed = True
        self._wakeup.set()
        self._bus._remove(self)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TelemetryBus:
    """Fan-out of pipeline records to the dashboard, the logbook and scripts."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self.published = 0

    def subscribe(
        self, *types: type, max_events: int = 1000, coalesce: bool = True
    ) -> Subscription:
        """Subscribe to the given record types (all when none). Call on the event loop.

        ``coalesce=False`` queues every record (none replaced), bounded by ``max_events``.
        """
        sub = Subscription(self, types or None, max_events, coalesce)
        self._subs.append(sub)
        return sub

    def publish(self, record: Any) -> None:
        """Hand a record to every subscriber; O(subscribers), never blocks."""
        self.published += 1
        for sub in self._subs:
            if sub.wants(record):
                sub.offer(record)

    def close(self) -> None:
        for sub in list(self._subs):
            sub.close()

    def _remove(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)
