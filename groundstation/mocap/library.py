"""A real motion-capture system through the ``motioncapture`` library (the ``mocap`` extra).

The library's ``waitForNextFrame`` blocks, so one thread reads the system and hands the newest
frame to the event loop; a reader that falls behind skips frames instead of queueing them (a
pose is worth nothing once a newer one exists). The library gives no capture time: a frame is
stamped when it arrives, minus the system's known latency.
"""

from __future__ import annotations

import asyncio
import importlib
import threading
from collections.abc import AsyncGenerator, Mapping
from typing import Any

from groundstation.clock import Clock
from groundstation.mocap.source import BodyPose, MocapError, MocapFrame

INSTALL_HINT = "pip install 'crazyflie-perching-groundstation[mocap]'"


def _library() -> Any:
    try:
        return importlib.import_module("motioncapture")
    except ImportError as exc:
        raise MocapError(
            f"motion capture needs the motioncapture library ({exc}): {INSTALL_HINT}"
        ) from None


def body_pose(rigid_body: Any) -> BodyPose:
    """The library's RigidBody (``position`` array, ``rotation`` quaternion) as a BodyPose."""
    p, q = rigid_body.position, rigid_body.rotation
    return BodyPose(
        (float(p[0]), float(p[1]), float(p[2])),
        (float(q.x), float(q.y), float(q.z), float(q.w)),
    )


class LibrarySource:
    """``LibrarySource("qualisys", {"hostname": "192.168.5.21"}, clock)``."""

    def __init__(
        self,
        system: str,
        options: Mapping[str, str],
        clock: Clock,
        latency_s: float = 0.0,
        connect_timeout_s: float = 5.0,
    ) -> None:
        self.system = system
        self.options = dict(options)
        self.clock = clock
        self.latency_s = latency_s
        self.connect_timeout_s = connect_timeout_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def name(self) -> str:
        host = self.options.get("hostname")
        return f"{self.system} at {host}" if host else self.system

    async def frames(self) -> AsyncGenerator[MocapFrame, None]:
        library = _library()
        loop = asyncio.get_running_loop()
        newest: asyncio.Queue[MocapFrame | BaseException] = asyncio.Queue(maxsize=1)

        def put(item: MocapFrame | BaseException) -> None:  # on the loop
            if newest.full():
                newest.get_nowait()
            newest.put_nowait(item)

        connected = threading.Event()

        def read() -> None:  # the reader thread
            try:
                system = library.connect(self.system, self.options)
                connected.set()
                while not self._stop.is_set():
                    system.waitForNextFrame()
                    t_s = self.clock.now() - self.latency_s
                    bodies = {name: body_pose(b) for name, b in system.rigidBodies.items()}
                    loop.call_soon_threadsafe(put, MocapFrame(t_s, bodies))
            except Exception as exc:  # noqa: BLE001 - handed to the reader as a typed error
                error = MocapError(f"motion capture {self.name}: {type(exc).__name__}: {exc}")
                if not loop.is_closed():
                    loop.call_soon_threadsafe(put, error)

        self._stop.clear()
        self._thread = threading.Thread(target=read, name="mocap-reader", daemon=True)
        self._thread.start()
        try:
            while True:
                try:
                    async with asyncio.timeout(
                        None if connected.is_set() else self.connect_timeout_s
                    ):
                        item = await newest.get()
                except TimeoutError:
                    raise MocapError(
                        f"motion capture {self.name}: no connection within "
                        f"{self.connect_timeout_s:.0f} s"
                    ) from None
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            self._stop.set()

    async def aclose(self) -> None:
        """Stop the reader; it ends after the library's current wait for a frame."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            await asyncio.to_thread(thread.join, 1.0)
