"""The connection facet: connect, teardown, the link watchdog, and riding out outages.

One :class:`~groundstation.radio.session.Session` (a cflib ``Crazyflie``) is current at a
time. The watchdog judges the link on the clock (:mod:`groundstation.radio.watchdog`) and
publishes :class:`~groundstation.records.LinkState` about 10 Hz; where the link stands is
:class:`~groundstation.radio.link_health.LinkHealth`. When the link goes, the radio rides the
outage out by itself if it can (docs/radio.md, "Outages"):

- silent but still held by cflib: the stream goes on into it, packets may come back;
- dropped by cflib ("Too many packets lost"): links are opened again and again (TOC from the
  cache); the first answer of a new link resumes the stream at once, and the link is restored
  once its log blocks run again;
- no packet for ``reconnect_window_s`` (inside the firmware's 2 s cut-off): lost for good. The
  stream stops, so the drone levels out and its watchdog stops the motors at the latest 2 s
  later; ``LinkHealth.loss`` says when, and every command raises a final ``LinkLost``.

With ``reconnect_window_s = 0`` the ride-out is off: a lost link stays lost until
:meth:`Connection.reconnect`.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any, Protocol

from groundstation.radio.context import RadioContext
from groundstation.radio.drivers import init_drivers
from groundstation.radio.errors import ConnectionFailed, RadioError
from groundstation.radio.link_health import LinkHealth, LinkStatus
from groundstation.radio.link_stats import LinkStatistics
from groundstation.radio.log_blocks import Telemetry
from groundstation.radio.sender import Setpoint
from groundstation.radio.session import ConnectStage, GaveUp, Session
from groundstation.radio.watchdog import SilenceWatch
from groundstation.records import LinkState
from groundstation.vocabulary import EventLevel

#: Clock seconds between two links opened while riding out an outage.
RETRY_S = 0.02


class StreamControl(Protocol):
    """What the connection needs from the setpoint stream (the commander provides it)."""

    def start_stream(self) -> None: ...
    async def stop_stream(self) -> None: ...
    def hold_stream(self) -> None: ...
    def resume_stream(self) -> None: ...
    def abandon_stream(self) -> None: ...
    def streamed_setpoint(self) -> Setpoint | None: ...
    def restore_setpoint(self, setpoint: Setpoint) -> None: ...
    def setpoint_rate_hz(self, now_s: float) -> float: ...


class Connection:
    """``radio.connection``: the one cflib link of a radio (cflib's ``open_link`` and link)."""

    def __init__(self, ctx: RadioContext, telemetry: Telemetry) -> None:
        self._ctx = ctx
        self._telemetry = telemetry
        self._stream: StreamControl | None = None
        self.health = LinkHealth(ctx, on_change=self._put_link_state)
        self.session: Session | None = None
        self.statistics = LinkStatistics(ctx, telemetry.pose_times_s)
        self._last_cf: Any = None
        self._watch: SilenceWatch | None = None
        self._monitor: asyncio.Task[None] | None = None
        self._ride_out: asyncio.Task[bool] | None = None
        self._closing: set[asyncio.Task[None]] = set()

    def bind_stream(self, stream: StreamControl) -> None:
        self._stream = stream

    @property
    def connected(self) -> bool:
        return self.health.connected

    @property
    def crazyflie(self) -> Any:
        """The current ``cflib.crazyflie.Crazyflie`` (the last one after a close)."""
        return self.session.cf if self.session is not None else self._last_cf

    @property
    def stage(self) -> ConnectStage:
        return self.session.stage if self.session is not None else ConnectStage.IDLE

    def link_state(self) -> LinkState:
        now_s = self._ctx.clock.now()
        rate_hz = self._stream.setpoint_rate_hz(now_s) if self._stream is not None else 0.0
        return self.statistics.state(now_s, self.health.usable, self.health.last_rx_s, rate_hz)

    # ---- connect, reconnect, teardown -------------------------------------------------------

    async def connect(self, deadline_s: float | None = None) -> None:
        """Open the link, load (or download) the TOCs, start the log blocks and the stream.

        ``deadline_s`` (clock) bounds the attempts as well as ``connect_timeout_s`` does: a
        link cflib keeps dropping during set-up is not retried past it (ConnectionFailed).
        Cancellable at once in every stage: the half-open link is closed and cflib's threads
        stopped before the cancellation propagates."""
        if self.health.status != LinkStatus.DISCONNECTED:
            raise RadioError(f"{self._ctx.uri}: already connected")
        self.health.connecting()
        try:
            await self._connect(deadline_s)
        except BaseException:
            self.health.disconnected()
            await asyncio.shield(self._drop_session())
            raise

    async def _connect(self, deadline_s: float | None) -> None:
        ctx, settings = self._ctx, self._ctx.settings
        clock = ctx.clock

        def past_deadline() -> bool:
            return deadline_s is not None and clock.now() >= deadline_s

        stream = self._require_stream()
        loop = ctx.bind_loop()
        await asyncio.to_thread(init_drivers)
        cache_dir = self._cache_dir()
        toc_items_before = ctx.stats.toc_item_requests
        started_wall_s = loop.time()
        deadline_wall_s = started_wall_s + settings.connect_timeout_s
        extend_until_wall_s = started_wall_s + max(
            settings.connect_max_s, settings.connect_timeout_s
        )

        def slow_download() -> None:
            items = ctx.stats.toc_item_requests - toc_items_before
            ctx.event(
                EventLevel.WARNING,
                f"slow link set-up: the TOC download is still answering after "
                f"{settings.connect_timeout_s:.1f} s ({items} items so far): waiting up to "
                f"radio.connect_max_s = {settings.connect_max_s:.0f} s; the TOC cache "
                f"({cache_dir}) makes later connects fast",
                toc_items=items,
            )

        try:
            while True:
                session = self._new_session(cache_dir)
                await session.open()
                try:
                    if await session.handshake(
                        deadline_wall_s,
                        give_up=past_deadline,
                        extend_until_wall_s=extend_until_wall_s,
                        on_extend=slow_download,
                    ):
                        break
                    # cflib's platform handshake (link source, protocol and firmware version)
                    # sends each request once: on a link that drops packets one lost request
                    # or answer stalls the connect for good. Opening the link again starts it
                    # over (the TOC cache keeps that cheap).
                    why = "connect stalled (a set-up packet was lost)"
                except ConnectionFailed as exc:
                    if not _link_quality_failure(exc):
                        raise  # no dongle, no driver, a bad URI: nothing to wait for
                    # A bad stretch of link (an outage, interference) during set-up: cflib
                    # gives this link up; the drone may be fine, so try a new one.
                    why = f"connect lost its link ({exc.reason})"
                    if past_deadline():
                        raise
                ctx.stats.connect_retries += 1
                ctx.event(EventLevel.WARNING, f"{why}: retrying")
                await self._drop_session()
        except GaveUp:
            raise ConnectionFailed(
                ctx.uri,
                f"no connection by the caller's deadline ({loop.time() - started_wall_s:.1f} s)",
            ) from None
        except TimeoutError:
            items = ctx.stats.toc_item_requests - toc_items_before
            if items:
                hint = (
                    f"the TOC download had fetched {items} items; a slow link needs a larger "
                    "radio.connect_timeout_s or radio.connect_max_s"
                )
            else:
                hint = "is the drone on, the Crazyradio plugged in, the channel/address right?"
            waited_s = loop.time() - started_wall_s
            raise ConnectionFailed(
                ctx.uri, f"no connection after {waited_s:.1f} s ({hint})"
            ) from None
        await self._start_telemetry(session, toc_items_before)
        stream.start_stream()
        self.health.up()
        check_s = min(0.05, settings.link_timeout_s / 5)
        self._watch = SilenceWatch(check_s, settings.link_timeout_s, ctx.clock.now())
        self._monitor = asyncio.create_task(self._monitor_link(), name=f"radio-link {ctx.uri}")
        ctx.event(EventLevel.INFO, f"connected to {ctx.uri}")

    async def _start_telemetry(self, session: Session, toc_items_before: int) -> None:
        stats = self._ctx.stats
        toc_items = stats.toc_item_requests - toc_items_before
        session.stage = ConnectStage.LOG_BLOCKS
        await self._telemetry.start(session.cf)
        session.stage = ConnectStage.CONNECTED
        stats.connects += 1
        stats.toc_item_requests_per_connect.append(toc_items)

    async def reconnect(self, timeout_s: float | None = None, retry_every_s: float = 0.25) -> None:
        """Get the link back by hand (without landing: this is for after a loss).

        While connected, new links are opened under the running stream, as a ride-out does:
        the streamed setpoint goes out again at the first answer (none after a loss for good:
        the radio stopped streaming then, and the firmware has stopped the motors). Otherwise
        the radio connects again. With ``timeout_s`` (clock seconds) failed attempts are
        retried until it runs out, and no attempt outlasts it (while connected, without it:
        until ``connect_timeout_s``); then ConnectionFailed, and the radio is disconnected."""
        clock = self._ctx.clock
        deadline_s = None if timeout_s is None else clock.now() + timeout_s
        if self.connected:
            if self._ride_out is not None:
                self._ride_out.cancel()
                await asyncio.wait([self._ride_out])
            self.health.reconnecting("reconnect requested")
            if await self._ride_out_outage(True, deadline_s, retry_every_s):
                return
            await self.teardown(close_streams=False)
            raise ConnectionFailed(self._ctx.uri, f"no connection within {timeout_s} s")
        stream = self._require_stream()
        resume = stream.streamed_setpoint()
        while True:
            try:
                await self.connect(deadline_s)
                break
            except ConnectionFailed:
                if deadline_s is None or clock.now() + retry_every_s > deadline_s:
                    raise
                await clock.sleep(retry_every_s)
        if resume is not None:
            stream.restore_setpoint(resume)

    async def teardown(self, close_streams: bool = True) -> None:
        """Stop the watchdog, the ride-out and the stream; close the link (no landing)."""
        self.health.disconnected()
        try:
            for task in (self._monitor, self._ride_out):
                if task is not None:
                    task.cancel()
                    await asyncio.wait([task])  # never re-raises the task's cancellation
            self._monitor = self._ride_out = None
            if self._stream is not None:
                await self._stream.stop_stream()
        finally:
            await self._drop_session()
            if self._closing:
                await asyncio.wait(set(self._closing))
            if close_streams:
                self._telemetry.close_streams()
            self._ctx.event(EventLevel.INFO, f"disconnected from {self._ctx.uri}")

    def _require_stream(self) -> StreamControl:
        if self._stream is None:
            raise RadioError(f"{self._ctx.uri}: no commander bound to the connection")
        return self._stream

    def _cache_dir(self) -> Path:
        cache_dir = Path(self._ctx.settings.toc_cache_dir).expanduser()
        try:
            cache_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConnectionFailed(self._ctx.uri, f"TOC cache folder {cache_dir}: {exc}") from exc
        return cache_dir

    def _new_session(self, cache_dir: Path) -> Session:
        session = Session(
            self._ctx,
            cache_dir,
            on_packet=self._on_packet,
            on_lost=self._on_dropped,
            on_answer=self._on_answer,
        )
        self.statistics.attach(session.cf)
        self.session = session
        self._last_cf = session.cf
        return session

    async def _drop_session(self, wait: bool = True) -> None:
        """Close the current session; the close finishes even if the caller is cancelled.

        ``wait=False`` (a ride-out) goes on at once: closing costs up to a few tenths of a
        second (cflib joins its receive thread), time the next link attempt must not lose.
        ``teardown`` waits for every close still running."""
        session, self.session = self.session, None
        if session is None:
            return
        self._telemetry.detach()
        task = asyncio.ensure_future(session.close())
        self._closing.add(task)
        task.add_done_callback(self._closing.discard)
        if wait:
            await asyncio.shield(task)

    def _put_link_state(self) -> None:
        self._telemetry.put_link(self.link_state())

    # ---- cflib threads and callbacks --------------------------------------------------------

    def _on_packet(self, session: Session) -> None:
        if session is self.session:
            self.health.last_rx_s = self._ctx.clock.now()

    def _on_answer(self, session: Session) -> None:
        if session is self.session and self.health.status == LinkStatus.RECONNECTING:
            self._require_stream().resume_stream()  # feed the firmware's watchdog at once
            self.health.answering(True)  # and let waiting commands (a land) go out on it

    def _on_dropped(self, session: Session, message: str) -> None:
        if session is self.session and self.health.status in (LinkStatus.UP, LinkStatus.SILENT):
            self._dropped(f"cflib: {message}")

    # ---- the watchdog -----------------------------------------------------------------------

    async def _monitor_link(self) -> None:
        """Clock-time watchdog on received packets; publishes LinkState about 10 Hz."""
        assert self._watch is not None
        health, link_timeout_s = self.health, self._ctx.settings.link_timeout_s
        publish_every = max(1, round(0.1 / self._watch.check_s))
        tick = 0
        while True:
            await self._ctx.clock.sleep(self._watch.check_s)
            verdict = self._watch.check(self._ctx.clock.now(), health.last_rx_s)
            dropped = self.session.dropped if self.session is not None else None
            if health.status in (LinkStatus.UP, LinkStatus.SILENT) and dropped is not None:
                self._dropped(f"cflib: {dropped}")
            elif health.status == LinkStatus.UP and verdict.silent:
                health.went_silent(f"no packet for {verdict.silent_s:.2f} s")
            elif health.status == LinkStatus.SILENT:
                if verdict.silent_s < link_timeout_s:
                    health.restored(reconnected=False)
                elif self._window_passed():
                    self._give_up(f"it stayed silent for the {health.window_text()}")
            tick += 1
            if tick % publish_every == 0:
                self._put_link_state()

    def _window_passed(self) -> bool:
        """The window passed, judged while the ground station itself has been running (a
        stall delays the verdict by at most the grace, so nothing waits on it for ever)."""
        now_s = self._ctx.clock.now()
        past_s = self.health.past_window_s(now_s)
        if past_s is None or self._watch is None:
            return past_s is not None
        return not self._watch.catching_up(now_s) or past_s > self._watch.grace_s

    def _dropped(self, reason: str) -> None:
        if self.health.dropped(reason) and (self._ride_out is None or self._ride_out.done()):
            self._ride_out = asyncio.create_task(self._ride_out_outage(), name="radio-ride-out")

    def _give_up(self, why: str) -> None:
        self._require_stream().abandon_stream()  # the firmware's watchdog ends the flight
        self.health.give_up(why)

    # ---- riding out a dropped link ------------------------------------------------------------

    async def _ride_out_outage(
        self, by_hand: bool = False, deadline_s: float | None = None, retry_s: float = RETRY_S
    ) -> bool:
        """Open new links until one carries telemetry again (True), or the window passes (an
        automatic ride-out: lost for good), or, by hand, ``deadline_s`` (clock) passes."""
        stream = self._require_stream()
        cache_dir = self._cache_dir()
        started_wall_s = time.monotonic()
        cap_wall_s = self._ctx.settings.connect_timeout_s
        clock = self._ctx.clock
        while True:
            stream.hold_stream()  # nothing to send into until a new link answers
            self.health.answering(False)
            await self._drop_session()
            if deadline_s is not None and clock.now() > deadline_s:
                return False
            if not by_hand and self._window_passed():
                window = self.health.window_text()
                self._give_up(f"reconnecting did not bring it back within the {window}")
                return False
            if time.monotonic() - started_wall_s > cap_wall_s:
                if not by_hand:
                    self._give_up(f"no connection after {cap_wall_s:.1f} s of reconnecting")
                return False
            self._ctx.stats.reconnect_attempts += 1
            try:
                if await self._reopen(self._new_session(cache_dir), by_hand):
                    self.health.restored(reconnected=True)
                    return True
            except (ConnectionFailed, GaveUp, TimeoutError):
                pass  # this link did not come up; the window decides whether to try again
            await clock.sleep(retry_s)

    async def _reopen(self, session: Session, by_hand: bool = False) -> bool:
        """One link: open, handshake (TOC from the cache), log blocks; bounded by the window
        (a reconnect by hand lets an attempt run its course, as a connect does)."""
        loop = asyncio.get_running_loop()

        def give_up() -> bool:
            return not by_hand and self._window_passed()

        toc_items_before = self._ctx.stats.toc_item_requests
        await session.open()
        deadline_wall_s = loop.time() + self._ctx.settings.connect_timeout_s
        if not await session.handshake(deadline_wall_s, give_up=give_up):
            return False
        start = asyncio.ensure_future(self._start_telemetry(session, toc_items_before))
        try:
            while not start.done():
                if give_up() or session.dropped is not None:
                    raise GaveUp
                await asyncio.wait({start}, timeout=0.05)
            start.result()
        finally:
            if not start.done():
                start.cancel()
                await asyncio.wait({start})
        return True


def _link_quality_failure(exc: ConnectionFailed) -> bool:
    """cflib gave a link up because too many packets were lost (the radio found the drone's
    channel, the packets did not get through): worth a new link within the connect time."""
    return "Too many packets lost" in str(exc)
