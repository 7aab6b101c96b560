"""Where the link stands, who waits for it, and what its loss means for the drone.

The connection facet moves the link between these states; commands ask here whether they may
go out (:meth:`LinkHealth.ready` waits out a ride-out, raises a final ``LinkLost`` once the
link was given up). The texts of the link's events are written here, once.

    DISCONNECTED -> CONNECTING -> UP <-> SILENT (no packet; cflib still holds the link)
                                  UP/SILENT -> RECONNECTING (cflib dropped it) -> UP
                                  SILENT/RECONNECTING -> LOST (no packet for the window)
"""

from __future__ import annotations

import asyncio
import enum
from collections.abc import Callable
from dataclasses import dataclass

from groundstation.radio.context import RadioContext
from groundstation.radio.errors import LinkLost, NotConnected
from groundstation.radio.settings import FIRMWARE_CUTOFF_S
from groundstation.vocabulary import EventLevel


class LinkStatus(enum.StrEnum):
    DISCONNECTED = "disconnected"
    CONNECTING = "connecting"
    UP = "up"
    #: No packet for ``link_timeout_s``; cflib still holds the link (the stream goes on).
    SILENT = "silent"
    #: cflib dropped the link; the radio is opening new ones within the window.
    RECONNECTING = "reconnecting"
    #: Given up: only ``reconnect()`` gets the link back (see ``LinkHealth.loss``).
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


class LinkHealth:
    def __init__(self, ctx: RadioContext, on_change: Callable[[], None]) -> None:
        self._ctx = ctx
        self._on_change = on_change  # publishes a LinkState
        self.status = LinkStatus.DISCONNECTED
        self.loss: LossReport | None = None
        self.link_lost = asyncio.Event()  # set while the link is down
        self.link_restored = asyncio.Event()
        self.last_rx_s: float | None = None  # clock time of the last packet from the drone
        self._loss_last_rx_s: float | None = None  # ... before the current outage
        self._loss_reason = ""
        self.carrying = False  # a new link answers during a ride-out: commands may go out
        self._gone = asyncio.Event()  # LOST
        self._settled = asyncio.Event()  # commands need not wait (up, lost, or carrying)

    # ---- questions ----------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.status not in (LinkStatus.DISCONNECTED, LinkStatus.CONNECTING)

    @property
    def usable(self) -> bool:
        return self.status == LinkStatus.UP

    @property
    def can_send(self) -> bool:
        """Up, or a link opened during a ride-out answers (its telemetry is not back yet)."""
        return self.usable or (self.status == LinkStatus.RECONNECTING and self.carrying)

    @property
    def riding_out(self) -> bool:
        outage = self.status in (LinkStatus.SILENT, LinkStatus.RECONNECTING)
        return outage and self._window_s > 0

    @property
    def _window_s(self) -> float:
        return self._ctx.settings.reconnect_window_s

    def past_window_s(self, now_s: float) -> float | None:
        """How far past ``reconnect_window_s`` without a packet (None: not past; never with
        the ride-out off)."""
        last_s = self._loss_last_rx_s if self.last_rx_s is None else self.last_rx_s
        if self._window_s <= 0 or last_s is None or now_s - last_s <= self._window_s:
            return None
        return now_s - last_s - self._window_s

    def require_connected(self, action: str) -> None:
        if not self.connected:
            raise NotConnected(self._ctx.uri, action)

    def check_link(self, action: str) -> None:
        """Raise if the link cannot carry ``action`` now and will not by itself."""
        lost = self.status == LinkStatus.LOST
        if lost or (self._window_s == 0 and self.status == LinkStatus.SILENT):
            raise self.lost_error()
        self.require_connected(action)

    async def ready(self, action: str) -> None:
        """Return once the link is up; wait out a ride-out; LinkLost once it is given up."""
        while True:
            self.check_link(action)
            if self.can_send:
                return
            if not self.riding_out:
                raise self.lost_error()
            await self._settled.wait()

    async def wait_gone(self) -> None:
        await self._gone.wait()

    def lost_error(self) -> LinkLost:
        uri, last_s = self._ctx.uri, self.last_rx_s
        silent_s = None if last_s is None else self._ctx.clock.now() - last_s
        loss = self.loss
        if loss is None:
            return LinkLost(uri, silent_s, self._loss_reason)
        return LinkLost(
            uri, silent_s, loss.reason, final=True, motors_off_by_s=loss.motors_off_by_s
        )

    # ---- transitions ----------------------------------------------------------------------------

    def connecting(self) -> None:
        self.status = LinkStatus.CONNECTING
        self.loss, self.last_rx_s, self._loss_reason = None, None, ""
        self.link_lost.clear()
        self._gone.clear()
        self._settled.set()

    def up(self) -> None:
        self.status = LinkStatus.UP
        self._settled.set()
        self.link_lost.clear()
        self.link_restored.set()
        self._on_change()

    def disconnected(self) -> None:
        self.status = LinkStatus.DISCONNECTED
        self._settled.set()

    def reconnecting(self, reason: str) -> None:
        """A reconnect by hand, from any connected state: the loss so far is forgotten."""
        self._lose(LinkStatus.RECONNECTING, reason)
        self.loss = None
        self._gone.clear()

    def answering(self, yes: bool) -> None:
        """A link opened during the ride-out answers (or that attempt failed)."""
        if self.status == LinkStatus.RECONNECTING:
            self.carrying = yes
            if yes:
                self._settled.set()
            else:
                self._settled.clear()

    def went_silent(self, reason: str) -> None:
        self._lose(LinkStatus.SILENT, reason)
        if self._window_s == 0:
            self._ctx.event(EventLevel.ERROR, f"link lost: {reason}")
        else:
            self._ctx.event(
                EventLevel.WARNING,
                f"link lost ({reason}): waiting for it up to {self._window_s:.2f} s after the "
                "last packet",
            )

    def dropped(self, reason: str) -> bool:
        """cflib dropped the link: True if the radio should ride the outage out."""
        if self._window_s == 0:
            self._lose(LinkStatus.LOST, reason)
            self._ctx.event(EventLevel.ERROR, f"link lost: {reason}")
            self._report(reason, streaming_stopped_s=self.last_rx_s)
            return False
        self._lose(LinkStatus.RECONNECTING, reason)
        self._ctx.event(EventLevel.WARNING, f"link lost ({reason}): reconnecting")
        return True

    def restored(self, reconnected: bool) -> None:
        now_s = self._ctx.clock.now()
        last_s = self._loss_last_rx_s
        outage_s = now_s - (last_s if last_s is not None else now_s)
        self._loss_reason = ""
        self.up()
        if reconnected:
            self._ctx.stats.outages_ridden_out += 1
        how = " (reconnected, TOC from the cache)" if reconnected else ""
        self._ctx.event(
            EventLevel.INFO, f"link restored after {outage_s:.2f} s{how}", outage_s=outage_s
        )

    def give_up(self, why: str) -> LossReport:
        """The window passed (the caller has stopped the stream): say what the drone does."""
        now_s, last_s = self._ctx.clock.now(), self.last_rx_s
        silent = "" if last_s is None else f"no packet for {now_s - last_s:.2f} s"
        cause = "" if self._loss_reason.startswith("no packet") else self._loss_reason
        reason = "; ".join(part for part in (silent, cause, why) if part)
        self._lose(LinkStatus.LOST, reason)
        loss = self._report(reason, streaming_stopped_s=now_s)
        self._ctx.event(
            EventLevel.ERROR,
            f"link lost for good ({reason}): {loss.describe()}",
            motors_off_by_s=loss.motors_off_by_s,
            last_packet_s=loss.last_packet_s,
        )
        return loss

    def window_text(self) -> str:
        return f"{self._window_s:.2f} s window"

    def _lose(self, status: LinkStatus, reason: str) -> None:
        was_up = self.status == LinkStatus.UP
        self.status = status
        self.carrying = False
        if status in (LinkStatus.SILENT, LinkStatus.RECONNECTING):
            self._settled.clear()
        else:
            self._settled.set()
        if was_up:
            self._ctx.stats.link_losses += 1
            self._loss_last_rx_s = self.last_rx_s
            self._loss_reason = reason
            self.link_restored.clear()
            self.link_lost.set()
        self._on_change()

    def _report(self, reason: str, streaming_stopped_s: float | None) -> LossReport:
        now_s = self._ctx.clock.now()
        stopped_s = now_s if streaming_stopped_s is None else streaming_stopped_s
        self.loss = LossReport(
            reason=reason,
            last_packet_s=self.last_rx_s,
            declared_s=now_s,
            streaming_stopped_s=stopped_s,
            motors_off_by_s=stopped_s + FIRMWARE_CUTOFF_S,
        )
        self._gone.set()
        return self.loss
