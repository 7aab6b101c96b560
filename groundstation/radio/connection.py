"""The connection facet: connect, teardown, the link watchdog, and riding out outages.

One :class:`~groundstation.radio.session.Session` (a cflib ``Crazyflie``) is current at a
time. The watchdog judges the link on the clock (:mod:`groundstation.radio.watchdog`) and
publishes :class:`~groundstation.records.LinkState` about 10 Hz. When the link goes, the radio
rides the outage out by itself if it can (docs/radio.md, "Outages"):

- silent but still held by cflib: the stream goes on into it, packets may come back;
- dropped by cflib ("Too many packets lost"): links are opened again and again (TOC from the
  cache); the first answer of a new link resumes the stream at once, and the link is restored
  once its log blocks run again;
- no packet for ``reconnect_window_s`` (inside the firmware's 2 s cut-off): lost for good. The
  stream stops, so the drone levels out and its watchdog stops the motors at the latest 2 s
  later; :attr:`Connection.loss` says when, and every command raises a final ``LinkLost``.

With ``reconnect_window_s = 0`` the ride-out is off: a lost link stays lost until
:meth:`Connection.reconnect`.
"""

from __future__ import annotations

import asyncio
import enum
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from groundstation.radio.context import RadioContext
from groundstation.radio.drivers import init_drivers
from groundstation.radio.errors import ConnectionFailed, LinkLost, NotConnected, RadioError
from groundstation.radio.link_stats import LinkStatistics
from groundstation.radio.log_blocks import Telemetry
from groundstation.radio.sender import Setpoint
from groundstation.radio.session import ConnectStage, GaveUp, Session
from groundstation.radio.settings import FIRMWARE_CUTOFF_S
from groundstation.radio.watchdog import SilenceWatch
from groundstation.records import LinkState
from groundstation.vocabulary import EventLevel

#: Clock seconds between two links opened while riding out an outage.
RETRY_S = 0.02


class LinkStatus(enum.StrEnum):
    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    UP = "up"
    #: No packet for ``link_timeout_s``; cflib still holds the link (the stream goes on).
    SILENT = "silent"
    #: cflib dropped the link; the radio is opening new ones within the window.
    RECONNECTING = "reconnecting"
    #: Given up: only ``reconnect()`` gets the link back (see ``Connection.loss``).
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class LossReport:
    """How a link was lost for good, and what the drone does about it (clock times)."""

    reason: str
    last_packet_s: float | None  # the last packet from the drone
    declared_s: float  # when the radio gave up
    streaming_stopped_s: float  # the last setpoint the drone can have received was sent by then
    motors_off_by_s: float  # the firmware watchdog has stopped the motors by then

    def describe(self) -> str:
        return (
            "the drone levels out and its watchdog stops the motors by "
            f"t={self.motors_off_by_s:.2f} s, 2 s after the last setpoint it can have received"
        )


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
        self.status = LinkStatus.DISCONNECTED
        self.session: Session | None = None
        self.statistics = LinkStatistics(ctx, telemetry.pose_times_s)
        self.loss: LossReport | None = None
        self.link_lost = asyncio.Event()
        self.link_restored = asyncio.Event()
        self._gone = asyncio.Event()  # LOST
        self._settled = asyncio.Event()  # not in the middle of an outage
        self._last_cf: Any = None
        self._last_rx_s: float | None = None
        self._loss_last_rx_s: float | None = None  # the last packet before the current outage
        self._loss_reason = ""
        self._watch: SilenceWatch | None = None
        self._monitor: asyncio.Task[None] | None = None
        self._ride_out: asyncio.Task[None] | None = None
        self._closing: set[asyncio.Task[None]] = set()

    def bind_stream(self, stream: StreamControl) -> None:
        self._stream = stream

    # ---- what the other facets ask ----------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.status not in (LinkStatus.DISCONNECTED, LinkStatus.CONNECTING)

    @property
    def usable(self) -> bool:
        return self.status == LinkStatus.UP

    @property
    def riding_out(self) -> bool:
        outage = self.status in (LinkStatus.SILENT, LinkStatus.RECONNECTING)
        return outage and self._ctx.settings.reconnect_window_s > 0

    @property
    def crazyflie(self) -> Any:
        """The current ``cflib.crazyflie.Crazyflie`` (the last one after a close)."""
        return self.session.cf if self.session is not None else self._last_cf

    @property
    def stage(self) -> ConnectStage:
        return self.session.stage if self.session is not None else ConnectStage.IDLE

    @property
    def last_packet_s(self) -> float | None:
        return self._last_rx_s

    def require_connected(self, action: str) -> None:
        if not self.connected:
            raise NotConnected(self._ctx.uri, action)

    def check_link(self, action: str) -> None:
        """Raise if the link cannot carry ``action`` now and will not by itself."""
        off = self._ctx.settings.reconnect_window_s == 0
        if self.status == LinkStatus.LOST or (off and self.status == LinkStatus.SILENT):
            raise self.lost_error()
        self.require_connected(action)

    async def ready(self, action: str) -> None:
        """Return once the link is up; wait out a ride-out; LinkLost once it is given up."""
        while True:
            self.check_link(action)
            if self.usable:
                return
            if not self.riding_out:
                raise self.lost_error()
            await self._settled.wait()

    async def wait_gone(self) -> None:
        await self._gone.wait()

    def lost_error(self) -> LinkLost:
        uri = self._ctx.uri
        silent_s = None if self._last_rx_s is None else self._ctx.clock.now() - self._last_rx_s
        if self.loss is not None:
            return LinkLost(
                uri,
                silent_s,
                self.loss.reason,
                final=True,
                motors_off_by_s=self.loss.motors_off_by_s,
            )
        return LinkLost(uri, silent_s, self._loss_reason)

    def link_state(self) -> LinkState:
        now_s = self._ctx.clock.now()
        rate_hz = self._stream.setpoint_rate_hz(now_s) if self._stream is not None else 0.0
        return self.statistics.state(now_s, self.usable, self._last_rx_s, rate_hz)

    # ---- connect, reconnect, teardown -------------------------------------------------------

    async def connect(self) -> None:
        """Open the link, load (or download) the TOCs, start the log blocks and the stream.

        Cancellable at once in every stage: the half-open link is closed and cflib's threads
        stopped before the cancellation propagates."""
        if self.status != LinkStatus.DISCONNECTED:
            raise RadioError(f"{self._ctx.uri}: already connected")
        self.status = LinkStatus.CONNECTING
        try:
            await self._connect()
        except BaseException:
            self.status = LinkStatus.DISCONNECTED
            await asyncio.shield(self._drop_session())
            raise

    async def _connect(self) -> None:
        ctx, settings = self._ctx, self._ctx.settings
        stream = self._require_stream()
        loop = ctx.bind_loop()
        await asyncio.to_thread(init_drivers)
        cache_dir = self._cache_dir()
        self.loss, self._last_rx_s, self._loss_reason = None, None, ""
        self.link_lost.clear()
        self._gone.clear()
        self._settled.set()
        toc_items_before = ctx.stats.toc_item_requests
        deadline_wall_s = loop.time() + settings.connect_timeout_s
        try:
            while True:
                session = self._new_session(cache_dir)
                await session.open()
                if await session.handshake(deadline_wall_s):
                    break
                # cflib's platform handshake (link source, protocol and firmware version)
                # sends each request once: on a link that drops packets one lost request or
                # answer stalls the connect for good. Opening the link again starts it over
                # (the TOC cache keeps that cheap).
                ctx.stats.connect_retries += 1
                ctx.event(
                    EventLevel.WARNING, "connect stalled (a set-up packet was lost): retrying"
                )
                await self._drop_session()
        except TimeoutError:
            raise ConnectionFailed(
                ctx.uri,
                f"no connection after {settings.connect_timeout_s:.1f} s (is the drone on, "
                "the Crazyradio plugged in, the channel/address right?)",
            ) from None
        ctx.stats.connects += 1
        ctx.stats.toc_item_requests_per_connect.append(
            ctx.stats.toc_item_requests - toc_items_before
        )
        session.stage = ConnectStage.LOG_BLOCKS
        await self._telemetry.start(session.cf)
        session.stage = ConnectStage.CONNECTED
        stream.start_stream()
        self.status = LinkStatus.UP
        self.link_lost.clear()
        self.link_restored.set()
        self._put_link_state()
        check_s = min(0.05, settings.link_timeout_s / 5)
        self._watch = SilenceWatch(check_s, settings.link_timeout_s, ctx.clock.now())
        self._monitor = asyncio.create_task(self._monitor_link(), name=f"radio-link {ctx.uri}")
        ctx.event(EventLevel.INFO, f"connected to {ctx.uri}")

    async def reconnect(self, timeout_s: float | None = None, retry_every_s: float = 0.25) -> None:
        """Drop the current link (without landing: this is for after a loss) and connect again.

        With ``timeout_s`` (clock seconds) failed attempts are retried until it runs out. The
        setpoint that was being streamed is streamed again at once (none after a loss for
        good: the radio stopped streaming then, and the firmware has stopped the motors)."""
        stream = self._require_stream()
        resume = stream.streamed_setpoint()
        if self.connected:
            await self.teardown(close_streams=False)
        deadline_s = None if timeout_s is None else self._ctx.clock.now() + timeout_s
        while True:
            try:
                await self.connect()
                break
            except ConnectionFailed:
                if deadline_s is None or self._ctx.clock.now() + retry_every_s > deadline_s:
                    raise
                await self._ctx.clock.sleep(retry_every_s)
        if resume is not None:
            stream.restore_setpoint(resume)

    async def teardown(self, close_streams: bool = True) -> None:
        """Stop the watchdog, the ride-out and the stream; close the link (no landing)."""
        self.status = LinkStatus.DISCONNECTED
        self._settled.set()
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

    async def _drop_session(self) -> None:
        """Close the current session; the close finishes even if the caller is cancelled."""
        session, self.session = self.session, None
        if session is None:
            return
        self._telemetry.detach()
        task = asyncio.ensure_future(session.close())
        self._closing.add(task)
        task.add_done_callback(self._closing.discard)
        await asyncio.shield(task)

    # ---- cflib threads and callbacks --------------------------------------------------------

    def _on_packet(self, session: Session) -> None:
        if session is self.session:
            self._last_rx_s = self._ctx.clock.now()

    def _on_answer(self, session: Session) -> None:
        if session is self.session and self.status == LinkStatus.RECONNECTING:
            self._require_stream().resume_stream()  # feed the firmware's watchdog at once

    def _on_dropped(self, session: Session, message: str) -> None:
        if session is self.session and self.status in (LinkStatus.UP, LinkStatus.SILENT):
            self._dropped(f"cflib: {message}")

    # ---- the watchdog -----------------------------------------------------------------------

    async def _monitor_link(self) -> None:
        """Clock-time watchdog on received packets; publishes LinkState about 10 Hz."""
        assert self._watch is not None
        check_s = self._watch.check_s
        publish_every = max(1, round(0.1 / check_s))
        tick = 0
        while True:
            await self._ctx.clock.sleep(check_s)
            verdict = self._watch.check(self._ctx.clock.now(), self._last_rx_s)
            session = self.session
            dropped = session.dropped if session is not None else None
            if self.status == LinkStatus.UP:
                if dropped is not None:
                    self._dropped(f"cflib: {dropped}")
                elif verdict.silent:
                    self._went_silent(f"no packet for {verdict.silent_s:.2f} s")
            elif self.status == LinkStatus.SILENT:
                if dropped is not None:
                    self._dropped(f"cflib: {dropped}")
                elif verdict.silent_s < self._ctx.settings.link_timeout_s:
                    self._restored(reconnected=False)
                elif self._window_passed():
                    self._give_up(f"it stayed silent for the {self._window_text()}")
            tick += 1
            if tick % publish_every == 0:
                self._put_link_state()

    def _window_passed(self) -> bool:
        window_s = self._ctx.settings.reconnect_window_s
        last_s = self._loss_last_rx_s if self._last_rx_s is None else self._last_rx_s
        if window_s <= 0 or last_s is None:
            return False
        now_s = self._ctx.clock.now()
        catching_up = self._watch is not None and self._watch.catching_up(now_s)
        return now_s - last_s > window_s and not catching_up

    def _window_text(self) -> str:
        return f"{self._ctx.settings.reconnect_window_s:.2f} s window"

    def _went_silent(self, reason: str) -> None:
        self._lose(LinkStatus.SILENT, reason)
        window_s = self._ctx.settings.reconnect_window_s
        if window_s == 0:
            self._ctx.event(EventLevel.ERROR, f"link lost: {reason}")
        else:
            self._ctx.event(
                EventLevel.WARNING,
                f"link lost ({reason}): waiting for it up to {window_s:.2f} s after the last "
                "packet",
            )

    def _dropped(self, reason: str) -> None:
        if self._ctx.settings.reconnect_window_s == 0:
            self._lose(LinkStatus.LOST, reason)
            self._ctx.event(EventLevel.ERROR, f"link lost: {reason}")
            self._report_loss(reason, streaming_stopped_s=self._last_rx_s)
            return
        self._lose(LinkStatus.RECONNECTING, reason)
        self._ctx.event(EventLevel.WARNING, f"link lost ({reason}): reconnecting")
        if self._ride_out is None or self._ride_out.done():
            self._ride_out = asyncio.create_task(self._ride_out_outage(), name="radio-ride-out")

    def _lose(self, status: LinkStatus, reason: str) -> None:
        was_up = self.status == LinkStatus.UP
        self.status = status
        if status in (LinkStatus.SILENT, LinkStatus.RECONNECTING):
            self._settled.clear()
        else:
            self._settled.set()
        if was_up:
            self._ctx.stats.link_losses += 1
            self._loss_last_rx_s = self._last_rx_s
            self._loss_reason = reason
            self.link_restored.clear()
            self.link_lost.set()
        self._put_link_state()

    def _restored(self, reconnected: bool) -> None:
        now_s = self._ctx.clock.now()
        outage_s = now_s - (self._loss_last_rx_s if self._loss_last_rx_s is not None else now_s)
        self.status = LinkStatus.UP
        self._settled.set()
        self._loss_reason = ""
        self.link_lost.clear()
        self.link_restored.set()
        self._put_link_state()
        if reconnected:
            self._ctx.stats.outages_ridden_out += 1
        how = " (reconnected, TOC from the cache)" if reconnected else ""
        self._ctx.event(
            EventLevel.INFO, f"link restored after {outage_s:.2f} s{how}", outage_s=outage_s
        )

    def _give_up(self, why: str) -> None:
        """The window passed: stop streaming and say what the drone does now."""
        self._require_stream().abandon_stream()
        last_s = self._last_rx_s
        silent = "" if last_s is None else f"no packet for {self._ctx.clock.now() - last_s:.2f} s"
        cause = "" if self._loss_reason.startswith("no packet") else self._loss_reason
        reason = "; ".join(part for part in (silent, cause, why) if part)
        self._lose(LinkStatus.LOST, reason)
        loss = self._report_loss(reason, streaming_stopped_s=self._ctx.clock.now())
        self._ctx.event(
            EventLevel.ERROR,
            f"link lost for good ({reason}): {loss.describe()}",
            motors_off_by_s=loss.motors_off_by_s,
            last_packet_s=loss.last_packet_s,
        )

    def _report_loss(self, reason: str, streaming_stopped_s: float | None) -> LossReport:
        now_s = self._ctx.clock.now()
        stopped_s = now_s if streaming_stopped_s is None else streaming_stopped_s
        self.loss = LossReport(
            reason=reason,
            last_packet_s=self._last_rx_s,
            declared_s=now_s,
            streaming_stopped_s=stopped_s,
            motors_off_by_s=stopped_s + FIRMWARE_CUTOFF_S,
        )
        self._gone.set()
        return self.loss

    def _put_link_state(self) -> None:
        self._telemetry.put_link(self.link_state())

    # ---- riding out a dropped link ------------------------------------------------------------

    async def _ride_out_outage(self) -> None:
        """Open new links until one carries telemetry again, or the window passes."""
        stream = self._require_stream()
        cache_dir = self._cache_dir()
        started_wall_s = time.monotonic()
        cap_wall_s = self._ctx.settings.connect_timeout_s
        while True:
            stream.hold_stream()  # nothing to send into until a new link answers
            await self._drop_session()
            if self._window_passed():
                self._give_up(
                    f"reconnecting did not bring it back within the {self._window_text()}"
                )
                return
            if time.monotonic() - started_wall_s > cap_wall_s:
                self._give_up(f"no connection after {cap_wall_s:.1f} s of reconnecting")
                return
            self._ctx.stats.reconnect_attempts += 1
            try:
                if await self._reopen(self._new_session(cache_dir)):
                    self._restored(reconnected=True)
                    return
            except (ConnectionFailed, GaveUp, TimeoutError):
                pass  # this link did not come up; the window decides whether to try again
            await self._ctx.clock.sleep(RETRY_S)

    async def _reopen(self, session: Session) -> bool:
        """One link: open, handshake (TOC from the cache), log blocks; bounded by the window."""
        stats = self._ctx.stats
        loop = asyncio.get_running_loop()
        toc_items_before = stats.toc_item_requests
        await session.open()
        deadline_wall_s = loop.time() + self._ctx.settings.connect_timeout_s
        if not await session.handshake(deadline_wall_s, give_up=self._window_passed):
            return False
        session.stage = ConnectStage.LOG_BLOCKS
        start = asyncio.ensure_future(self._telemetry.start(session.cf))
        try:
            while not start.done():
                if self._window_passed() or session.dropped is not None:
                    raise GaveUp
                await asyncio.wait({start}, timeout=0.05)
            start.result()
        finally:
            if not start.done():
                start.cancel()
                await asyncio.wait({start})
        session.stage = ConnectStage.CONNECTED
        stats.connects += 1
        stats.toc_item_requests_per_connect.append(stats.toc_item_requests - toc_items_before)
        return True
