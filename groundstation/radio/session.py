"""One cflib ``Crazyflie`` on one link attempt: open, handshake, close without side effects.

cflib keeps per-link state (TOCs, log blocks, resend timers, its threads) in the ``Crazyflie``
object, so every attempt gets a new one; the TOC cache folder makes a repeated connect cheap.
Everything here may be cancelled at any await: :meth:`Session.close` waits for an
``open_link`` still running in its thread (so the link it opens is closed too), cancels cflib's
resend timers and stops its threads, and never sends cflib's parting zero-thrust setpoint.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cflib.crazyflie import Crazyflie

from groundstation.radio.context import CHAN_NULL, PORT_LINK, RadioContext
from groundstation.radio.drivers import no_driver_hint
from groundstation.radio.errors import ConnectionFailed

logger = logging.getLogger(__name__)

#: Wall seconds without an answer after which a connect counts as stalled and is started over.
HANDSHAKE_STALL_WALL_S = 1.0
#: How long a cancelled connect waits for an ``open_link`` still running in its thread.
OPEN_WAIT_WALL_S = 0.4
#: How often the handshake looks at the stall rule and its caller's give-up rule (wall).
POLL_WALL_S = 0.05


class ConnectStage(enum.StrEnum):
    """Where a connect is (events, tests that cancel in each stage)."""

    IDLE = "idle"
    OPENING = "opening the link"
    HANDSHAKE = "platform handshake"
    TOC = "TOC download"
    LOG_BLOCKS = "starting the log blocks"
    CONNECTED = "connected"
    CLOSED = "closed"


class GaveUp(Exception):
    """The caller's give-up rule ended a handshake (e.g. the ride-out window passed)."""


class Session:
    """A fresh ``Crazyflie`` with callbacks that reach the loop only through the context."""

    def __init__(
        self,
        ctx: RadioContext,
        cache_dir: Path,
        *,
        on_packet: Callable[[Session], None],
        on_lost: Callable[[Session, str], None],
        on_answer: Callable[[Session], None] | None = None,
    ) -> None:
        self.ctx = ctx
        self.cf: Any = Crazyflie(rw_cache=str(cache_dir))
        self.stage = ConnectStage.IDLE
        self.dropped: str | None = None  # cflib's message once it dropped this link
        self.answered = False  # a packet came back on this link
        self.last_progress_wall_s = time.monotonic()
        loop = ctx.bind_loop() if ctx.loop is None else ctx.loop
        self.connected: asyncio.Future[None] = loop.create_future()
        self.fully_connected: asyncio.Future[None] = loop.create_future()
        self._opening: asyncio.Future[None] | None = None
        self._on_packet = on_packet
        self._on_lost = on_lost
        self._on_answer = on_answer
        self._close_lock = threading.Lock()
        cf = self.cf
        cf.connected.add_callback(lambda _uri: ctx.threadsafe(_settle, self.connected, None))
        cf.fully_connected.add_callback(
            lambda _uri: ctx.threadsafe(_settle, self.fully_connected, None)
        )
        cf.connection_failed.add_callback(self._cflib_failed)
        cf.connection_lost.add_callback(
            lambda _uri, msg: ctx.threadsafe(self._lost, _first_line(msg, "link lost"))
        )
        cf.packet_received.add_callback(self._cflib_received)
        cf.packet_sent.add_callback(self._cflib_sent)

    # ---- cflib callbacks (cflib threads) ------------------------------------------------

    def _cflib_failed(self, _uri: str, msg: object) -> None:
        text = _first_line(msg, "no answer")
        if text.startswith("No driver found"):
            text = f"{text} ({no_driver_hint(self.ctx.uri)})"
        self.ctx.threadsafe(_settle, self.connected, ConnectionFailed(self.ctx.uri, text))

    def _cflib_received(self, pk: Any) -> None:
        self.ctx.stats.packets_received += 1
        if not (pk.port == PORT_LINK and pk.channel == CHAN_NULL):  # idle acks are no answer
            self.last_progress_wall_s = time.monotonic()
        self._on_packet(self)
        if not self.answered:
            self.answered = True
            if self._on_answer is not None:
                self.ctx.threadsafe(self._on_answer, self)

    def _cflib_sent(self, pk: Any) -> None:
        toc_request = self.ctx.stats.count_sent(pk.port, pk.channel, bytes(pk.data))
        if toc_request and self.stage == ConnectStage.HANDSHAKE:
            self.stage = ConnectStage.TOC

    def _lost(self, message: str) -> None:
        if self.dropped is None:
            self.dropped = message
            self._on_lost(self, message)

    # ---- open, handshake, close (event loop) ----------------------------------------------

    async def open(self) -> None:
        """``open_link`` in a thread. Cancelling returns at once; :meth:`close` cleans up."""
        self.stage = ConnectStage.OPENING
        self.last_progress_wall_s = time.monotonic()
        self._opening = asyncio.ensure_future(asyncio.to_thread(self.cf.open_link, self.ctx.uri))
        await asyncio.shield(self._opening)
        if self.stage == ConnectStage.OPENING:
            self.stage = ConnectStage.HANDSHAKE

    async def handshake(
        self,
        deadline_wall_s: float,
        *,
        stall_wall_s: float = HANDSHAKE_STALL_WALL_S,
        give_up: Callable[[], bool] | None = None,
        extend_until_wall_s: float | None = None,
        on_extend: Callable[[], None] | None = None,
    ) -> bool:
        """Wait for cflib's ``connected`` (TOCs known): True once there, False when the set-up
        stalled (no answer for ``stall_wall_s``; cflib re-sends TOC requests every 0.2 s, so a
        healthy download never goes that quiet). TimeoutError past the deadline (loop time),
        ConnectionFailed when cflib gives up, :class:`GaveUp` when ``give_up()`` says so.

        With ``extend_until_wall_s`` a TOC download still answering at the deadline may go on
        until then (``on_extend`` is called once): cflib fetches one TOC item per round trip,
        so a cold cache on a slow link takes items x round trip, and that is no dead link."""
        loop = asyncio.get_running_loop()
        extended = False
        while True:
            remaining = deadline_wall_s - loop.time()
            if remaining <= 0:
                if not self._may_extend(loop.time(), extend_until_wall_s, stall_wall_s):
                    raise TimeoutError
                if not extended and on_extend is not None:
                    on_extend()
                extended = True
                remaining = POLL_WALL_S
            if give_up is not None and give_up():
                raise GaveUp
            try:
                async with asyncio.timeout(min(remaining, POLL_WALL_S)):
                    await asyncio.shield(self.connected)
                return True
            except TimeoutError:
                if self.connected.done():
                    self.connected.result()  # raises the ConnectionFailed cflib reported
                if time.monotonic() - self.last_progress_wall_s > stall_wall_s:
                    return False

    def _may_extend(
        self, now_wall_s: float, until_wall_s: float | None, stall_wall_s: float
    ) -> bool:
        return (
            until_wall_s is not None
            and now_wall_s < until_wall_s
            and self.stage == ConnectStage.TOC
            and time.monotonic() - self.last_progress_wall_s <= stall_wall_s
        )

    async def close(self) -> None:
        """Close without cflib's parting zero-thrust setpoint (safe to call twice)."""
        opening = self._opening
        if opening is not None and not opening.done():
            await asyncio.wait({opening}, timeout=OPEN_WAIT_WALL_S)
            if not opening.done():
                # open_link is stuck in the driver: close the link the moment it returns.
                opening.add_done_callback(lambda _f: _in_thread(self._close_blocking))
                self.stage = ConnectStage.CLOSED
                return
        self.stage = ConnectStage.CLOSED
        for fut in (self.connected, self.fully_connected):
            if fut.done() and not fut.cancelled():
                fut.exception()  # a failure nobody awaits any more is not "never retrieved"
        try:
            await asyncio.to_thread(self._close_blocking)
        except Exception as exc:  # noqa: BLE001 - the link may already be gone; nothing more to do
            logger.debug("%s: close_link: %s", self.ctx.uri, exc)

    def _close_blocking(self) -> None:
        """``Crazyflie.close_link`` sends ``send_setpoint(0, 0, 0, 0)`` while its link is set.
        The safe close has already landed or stopped the drone; on a reconnect after a silent
        spell the link may have come back while the drone still flies, and that packet would
        cut its motors. So the driver is detached (under cflib's send lock, so no send races
        it) and closed first; ``close_link`` then only tears down cflib's threads and state."""
        cf = self.cf
        with self._close_lock:
            lock = getattr(cf, "_send_lock", None)
            if lock is not None:
                with lock:
                    link, cf.link = cf.link, None
            else:
                link, cf.link = cf.link, None
            # cflib forgets its resend timers without cancelling them; each would fire once.
            for timer in list(getattr(cf, "_answer_patterns", {}).values()):
                timer.cancel()
            try:
                if link is not None:
                    link.close()
                    # cflib's receive thread may sit in the driver's queue for up to 1 s:
                    # wake it, so close_link's join does not wait that long.
                    inbox = getattr(link, "in_queue", None)
                    if inbox is not None:
                        with contextlib.suppress(queue.Full):
                            inbox.put_nowait(None)
            finally:
                cf.close_link()


def _settle(fut: asyncio.Future[None], exc: BaseException | None) -> None:
    if not fut.done():
        if exc is None:
            fut.set_result(None)
        else:
            fut.set_exception(exc)


def _first_line(msg: object, default: str) -> str:
    lines = str(msg).strip().splitlines()
    return lines[0] if lines else default


def _in_thread(fn: Callable[[], None]) -> None:
    threading.Thread(target=fn, name="radio-late-close", daemon=True).start()
