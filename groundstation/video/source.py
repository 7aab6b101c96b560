"""Frame sources: one small interface for real cameras, files and the simulated camera.

A source grabs on its own thread and keeps only the newest frame, so a slow consumer drops
stale frames instead of queueing them. Consumers await ``next_frame`` with the index of the
last frame they handled and always get the newest one after it.
"""

from __future__ import annotations

import asyncio
import threading
from abc import ABC, abstractmethod
from typing import Self

import numpy as np

from groundstation.clock import Clock, MonotonicClock
from groundstation.errors import GroundStationError
from groundstation.records import Frame


class FrameSourceError(GroundStationError, RuntimeError):
    """A source that cannot open or has failed (message names the device or file)."""


class LatestFrameSlot:
    """Thread-safe slot holding the newest frame; wakes asyncio waiters on the owning loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None
        self.frames_put = 0
        self.frames_taken = 0
        self.closed = False
        self._taken = threading.Condition()  # lets a lock-step replay wait for its consumer

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        # A consumer may already wait on the event (the pipeline's vision task starts before the
        # operator connects): re-binding to the same loop must keep that event, or it never wakes.
        if self._loop is loop and self._event is not None:
            return
        self._loop = loop
        self._event = asyncio.Event()

    def put(self, frame: Frame) -> None:
        """Called from the capture thread."""
        with self._lock:
            self._frame = frame
            self.frames_put += 1
        self._notify()

    def close(self) -> None:
        self.closed = True
        self._notify()
        with self._taken:
            self._taken.notify_all()

    def wait_taken(self, count: int, timeout_s: float) -> bool:
        """Block (capture thread) until ``count`` frames were taken or the slot closed."""
        with self._taken:
            return self._taken.wait_for(
                lambda: self.frames_taken >= count or self.closed, timeout=timeout_s
            )

    def _count_taken(self) -> None:
        with self._taken:
            self.frames_taken += 1
            self._taken.notify_all()

    def _notify(self) -> None:
        loop, event = self._loop, self._event
        if loop is not None and event is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # loop shut down between the check and the call
                pass

    def latest(self) -> Frame | None:
        with self._lock:
            return self._frame

    async def next_after(self, index: int) -> Frame:
        """The newest frame with ``frame.index > index``; raises EOFError once closed."""
        if self._event is None:
            self.bind(asyncio.get_running_loop())
        assert self._event is not None
        while True:
            frame = self.latest()
            if frame is not None and frame.index > index:
                self._count_taken()
                return frame
            if self.closed:
                raise EOFError("frame source closed")
            self._event.clear()
            frame = self.latest()
            if frame is not None and frame.index > index:
                continue
            await self._event.wait()


class FrameSource(ABC):
    """Base for every camera: a capture thread feeding a :class:`LatestFrameSlot`.

    Subclasses implement ``_open``, ``_grab`` and ``_close``; ``_grab`` returns an image and its
    capture time on ``self.clock`` (or None at end of stream) and may block until the next frame.
    """

    name: str = "camera"

    def __init__(self, clock: Clock | None = None):
        self.clock = clock or MonotonicClock()
        self.slot = LatestFrameSlot()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._index = 0
        self.frames_captured = 0
        self.frames_missed = 0  # frames the source itself failed to deliver (drops, errors)
        self.error: BaseException | None = None

    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _grab(self) -> tuple[np.ndarray, float] | None: ...

    def _close(self) -> None:
        pass

    def _make_frame(self, image: np.ndarray, capture_time_s: float) -> Frame:
        """Hook for sources that attach more to a frame (the simulator attaches truth)."""
        return Frame(
            image=image, capture_time_s=capture_time_s, index=self._index, source=self.name
        )

    def start(self) -> None:
        if self._thread is not None:
            return
        self._open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"frames-{self.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                grabbed = self._grab()
                if grabbed is None:
                    break
                image, t = grabbed
                self._index += 1
                self.frames_captured += 1
                self.slot.put(self._make_frame(image, t))
        except BaseException as exc:  # noqa: BLE001 - surfaced to the consumer, never lost
            self.error = exc
        finally:
            self.slot.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close()
        self.slot.close()

    async def __aenter__(self) -> Self:
        self.slot.bind(asyncio.get_running_loop())
        await asyncio.to_thread(self.start)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.to_thread(self.stop)

    async def next_frame(self, after_index: int = 0) -> Frame:
        """Newest frame after ``after_index``; raises the capture error or EOFError at the end."""
        try:
            return await self.slot.next_after(after_index)
        except EOFError:
            if self.error is not None:
                raise FrameSourceError(f"{self.name}: {self.error}") from self.error
            raise

    def latest(self) -> Frame | None:
        return self.slot.latest()
