"""Latest-value slots: the newest value of one telemetry stream, read as an async generator.

cflib calls back on its own threads; the radio hands every value to the event loop, which puts
it here. A slow reader skips to the newest value (telemetry is state, not a queue), and every
reader's ``async for`` ends when the radio closes the slot.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Generic, TypeVar

T = TypeVar("T")


class Latest(Generic[T]):
    """Newest value of one stream, with a version so async readers see each update once."""

    def __init__(self) -> None:
        self.value: T | None = None
        self.version = 0
        self.closed = False
        self._waiter: asyncio.Future[None] | None = None

    def put(self, value: T) -> None:
        self.value = value
        self.version += 1
        self._wake()

    def close(self) -> None:
        self.closed = True
        self._wake()

    def reopen(self) -> None:
        self.closed = False

    def _wake(self) -> None:
        waiter, self._waiter = self._waiter, None
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    async def next(self, seen_version: int) -> tuple[T, int] | None:
        """The newest value after ``seen_version``; None once closed."""
        if self.closed:
            return None
        while self.version <= seen_version or self.value is None:
            if self.closed:
                return None
            if self._waiter is None or self._waiter.done():
                self._waiter = asyncio.get_running_loop().create_future()
            await asyncio.shield(self._waiter)
        value = self.value
        assert value is not None  # the loop above only ends with a value
        return value, self.version


async def stream(slot: Latest[T]) -> AsyncIterator[T]:
    """Every new value of ``slot`` (skipping to the newest when the reader is slow)."""
    seen = 0
    while True:
        item = await slot.next(seen)
        if item is None:
            return
        value, seen = item
        yield value
