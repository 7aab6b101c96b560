"""A cflib CRTP link driver for ``sim://`` URIs: the simulated Crazyflie below cflib.

``install_sim_driver()`` puts :class:`SimDriver` first in ``cflib.crtp.CLASSES`` so that
``cflib.crtp.get_link_driver`` (and therefore ``Crazyflie.open_link`` and ``SyncCrazyflie``) reach
the simulator for ``sim://<name>`` and the real drivers for everything else. From cflib's side
it behaves like the Crazyradio driver: with safelink-like retries (``radio_loss_mode =
"retry"``) nothing is lost but ``send_packet`` blocks while the radio retries, and cflib need
not re-send; with ``"drop"`` packets vanish and ``needs_resending`` makes cflib re-send the
requests it expects answers to. Link statistics go through the
``radio_link_statistics_callback`` (link quality, uplink RSSI, rates), and a silent link ends in
``link_error_callback('Too many packets lost')`` after ``radio_link_error_after_s``. One drone,
one radio: a newer connection to the same world silences the older one.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import cflib.crtp
from cflib.crtp.crtpdriver import CRTPDriver
from cflib.crtp.crtpstack import CRTPPacket
from cflib.crtp.exceptions import WrongUriType

from groundstation.sim.registry import DEFAULT_NAME, SCHEME, registered_uris
from groundstation.sim.uri import world_for_uri

if TYPE_CHECKING:
    from groundstation.sim.faults import SimLink
    from groundstation.sim.world import SimWorld

StatsCallback = Callable[[dict[str, float]], None]
ErrorCallback = Callable[[str], None]

log = logging.getLogger(__name__)

STATS_PERIOD_CLOCK_S = 0.05
# One Crazyradio transaction (packet out, ack back). The Crazyradio driver's out-queue holds one
# packet; its radio thread takes it and sends it at the next transaction, unless ``close()``
# has begun by then.
RADIO_TRANSACTION_WALL_S = 0.001
SEND_TIMEOUT_WALL_S = 2.0  # the Crazyradio driver's out-queue put timeout
_active_lock = threading.Lock()
_active: dict[int, SimDriver] = {}  # id(world) -> the driver currently attached
#: When set (``python -m groundstation.sim.run --radio``), ``radio://`` URIs reach simulated
#: drones too: one world per URI, named after it, created with these settings' query.
_radio_as_sim: str | None = None
RADIO_SCHEME = "radio://"


def radio_world_uri(uri: str, query: str = "") -> str:
    """The ``sim://`` URI that stands for a ``radio://`` one (``--radio`` mode)."""
    name = "radio-" + re.sub(r"[^A-Za-z0-9._-]+", "-", uri[len(RADIO_SCHEME) :]).strip("-")
    return f"{SCHEME}{name}?{query}"


class SimDriver(CRTPDriver):  # type: ignore[misc]  # cflib has no type information
    """One connection to one SimWorld (cflib instantiates a driver per ``open_link``)."""

    def __init__(self) -> None:
        super().__init__()
        self.needs_resending = True
        self.uri = ""
        self.world: SimWorld | None = None
        self.link: SimLink | None = None
        self._stats_cb: StatsCallback | None = None
        self._error_cb: ErrorCallback | None = None
        self._closed = threading.Event()
        self._monitor: threading.Thread | None = None
        self._held_send_lock: Any = None  # cflib's Crazyflie._send_lock while we hold it
        self._cf_send_lock: Any = None
        self._cf_owner: Any = None  # the cflib Crazyflie this link belongs to
        self._radio_free_at = -float("inf")
        self.link_error: str | None = None

    # ---- CRTPDriver API -------------------------------------------------------------------

    def connect(
        self,
        uri: str,
        radio_link_statistics_callback: StatsCallback | None,
        link_error_callback: ErrorCallback | None,
    ) -> None:
        if isinstance(uri, str) and uri.startswith(RADIO_SCHEME) and _radio_as_sim is not None:
            world = world_for_uri(radio_world_uri(uri, _radio_as_sim))
        elif not isinstance(uri, str) or not uri.startswith(SCHEME):
            raise WrongUriType("Not a simulator URI")
        else:
            # UnknownWorldError names the URI and the registered worlds; SimUriError the key.
            world = world_for_uri(uri)
        world.start()
        self.uri, self.world, self.link = uri, world, world.link
        # With safelink-like retries nothing is lost, so cflib need not re-send (as with a
        # Crazyradio PA); with dropping loss it must.
        self.needs_resending = world.settings.radio_loss_mode != "retry"
        self._stats_cb, self._error_cb = radio_link_statistics_callback, link_error_callback
        owner = getattr(link_error_callback, "__self__", None)  # the cflib Crazyflie
        self._cf_owner = owner
        self._cf_send_lock = getattr(owner, "_send_lock", None)
        with _active_lock:
            previous = _active.get(id(world))
            _active[id(world)] = self
        if previous is not None and previous is not self:
            previous._closed.set()  # a newer connection to the same drone wins the radio
        world.link.attach()
        self._closed.clear()
        self._monitor = threading.Thread(target=self._monitor_loop, name="sim-radio", daemon=True)
        self._monitor.start()

    def send_packet(self, pk: CRTPPacket) -> bool:
        """Hand a packet to the radio; blocks while the radio is still retrying the previous
        one (the Crazyradio driver's out-queue holds one packet), as cflib's send does."""
        if self._closed.is_set() or self.link is None or self.world is None:
            return False
        clock = self.world.clock
        scale = max(float(getattr(clock, "scale", 1.0)), 1e-9)
        deadline = time.monotonic() + SEND_TIMEOUT_WALL_S
        while (busy := self._radio_free_at - clock.now()) > 0:
            if self._closed.wait(min(busy / scale, 0.05)):
                return False
            if time.monotonic() > deadline:
                return False
        _, self._radio_free_at = self.link.send_up(pk.header, bytes(pk.data))
        return True

    def receive_packet(self, wait: float | None = 0) -> CRTPPacket | None:
        if self.link is None:
            return None
        if self._closed.is_set():
            if wait and wait > 0:
                time.sleep(min(wait, 0.05))
            return None
        if wait == 0:
            timeout = 0.0
        elif wait is None or wait < 0:
            timeout = 0.5  # "forever" in slices, so close() is noticed
        else:
            timeout = float(wait)
        deadline = time.monotonic() + timeout
        while True:
            raw = self.link.recv_down(min(timeout, 0.25))
            if raw is not None:
                if self._closed.is_set():
                    return None
                header, data = raw
                return CRTPPacket(header, data)
            if self._closed.is_set():
                return None
            if wait is not None and wait >= 0 and time.monotonic() >= deadline:
                return None

    def close(self) -> None:
        """Close as the Crazyradio driver does: its radio thread stops and the out-queue is
        emptied, so the last packet handed over, if less than a radio transaction ago, never
        leaves. That is the fate of the zero-thrust setpoint ``Crazyflie.close_link`` sends
        just before it closes (and of a script's last packet when it closes right after it:
        Bitcraze's examples sleep before closing)."""
        self._closed.set()
        with _active_lock:
            mine = self.world is not None and _active.get(id(self.world)) is self
            if mine:
                del _active[id(self.world)]
        if mine and self.link is not None and self.world is not None:
            clock = self.world.clock
            scale = max(float(getattr(clock, "scale", 1.0)), 1e-9)
            self.link.take_back_last_up(clock.now() - RADIO_TRANSACTION_WALL_S * scale)
            self.link.detach()
        monitor, self._monitor = self._monitor, None
        if monitor is not None and monitor is not threading.current_thread():
            monitor.join(timeout=1.0)
        self._guard_cflib_link_reset()  # last: cflib drops its reference right after this

    def get_status(self) -> str:
        return "Simulated Crazyflie (groundstation.sim)"

    def get_name(self) -> str:
        return "sim"

    def scan_interface(self, address: int | None = None) -> list[list[str]]:
        """Every registered world, and the default one (always reachable: it is created on
        first connect, like a Crazyflie that is switched on)."""
        uris = registered_uris()
        default = SCHEME + DEFAULT_NAME
        if default not in uris:
            uris.append(default)
        if _radio_as_sim is not None:  # a simulated drone answers at its factory address
            uris.append(f"{RADIO_SCHEME}0/80/2M/{address if address else 0xE7E7E7E7E7:X}")
        return [[uri, "simulated Crazyflie"] for uri in uris]

    def enum(self) -> list[list[str]]:
        return self.scan_interface()

    def get_help(self) -> str:
        return (
            "sim://, sim://default, sim://<name> (registered) or sim://<name>?<setting>=<value>&..."
            " (a new world with those SimSettings), see docs/simulator.md"
        )

    # ---- the radio's own bookkeeping ---------------------------------------------------------

    def _monitor_loop(self) -> None:
        world, link = self.world, self.link
        if world is None or link is None:
            return
        clock = world.clock
        scale = max(float(getattr(clock, "scale", 1.0)), 1e-9)
        period_wall = min(max(STATS_PERIOD_CLOCK_S / scale, 0.002), 0.05)
        last = link.stats()
        last_wall = time.monotonic()
        while not self._closed.wait(period_wall):
            now = clock.now()
            down_since = link.down_since(now)
            if (
                down_since is not None
                and now - down_since >= world.settings.radio_link_error_after_s
            ):
                self.link_error = "Too many packets lost"
                self._closed.set()
                self._report_link_error(self.link_error)
                return
            stats = link.stats()
            wall = time.monotonic()
            span = max(wall - last_wall, 1e-6)
            report: dict[str, float] = {"link_quality": stats.quality_pct}
            if stats.up:
                report["uplink_rssi"] = abs(link.rssi_dbm)
            up = stats.up_sent - last.up_sent
            down = stats.down_sent - last.down_sent - (stats.down_lost - last.down_lost)
            report["uplink_rate"] = up / span
            report["downlink_rate"] = down / span
            report["uplink_congestion"] = 0.0
            report["downlink_congestion"] = 0.0
            last, last_wall = stats, wall
            if self._stats_cb is not None:
                try:
                    self._stats_cb(report)
                except Exception:
                    log.exception("link statistics callback failed")

    def _report_link_error(self, message: str) -> None:
        """Tell cflib the link is gone (it will close us from inside the callback)."""
        callback = self._error_cb
        if callback is None:
            return
        lock = self._cf_send_lock
        if lock is not None and lock.acquire(timeout=1.0):
            self._held_send_lock = lock
        try:
            callback(message)
        except Exception:  # cflib's handler must not kill the radio thread silently
            log.exception("link error callback failed")
        finally:
            held, self._held_send_lock = self._held_send_lock, None
            if held is not None:  # cflib did not close us: give the lock back
                held.release()

    def _guard_cflib_link_reset(self) -> None:
        """Keep cflib's senders out while it drops its reference to this driver.

        ``Crazyflie.close_link`` and ``Crazyflie._link_error_cb`` call ``link.close()`` and then
        set ``cf.link = None`` without holding cflib's ``_send_lock``. A thread inside
        ``Crazyflie.send_packet`` between its ``link is not None`` check and
        ``link.send_packet`` (a resend Timer starting there even yields the GIL) then raises
        and leaves the lock held for good, freezing every later send; the Crazyradio driver
        has the same race. So the lock is held from here until ``cf.link`` no longer refers to
        this driver (at most 2 s); waiting senders then see None and skip the send.
        """
        held, self._held_send_lock = self._held_send_lock, None
        lock, owner = self._cf_send_lock, self._cf_owner
        if held is None and lock is not None and lock.acquire(timeout=1.0):
            held = lock
        if held is None:
            return

        def release_when_dropped() -> None:
            deadline = time.monotonic() + 2.0
            while getattr(owner, "link", None) is self and time.monotonic() < deadline:
                time.sleep(0.002)
            held.release()

        threading.Thread(target=release_when_dropped, name="sim-radio-close", daemon=True).start()


_install_lock = threading.Lock()


def install_sim_driver(radio_as_sim: str | None = None) -> None:
    """Make cflib reach the simulator for ``sim://`` URIs (idempotent, first in the list).

    ``radio_as_sim`` (a settings query, ``""`` for defaults) also sends ``radio://`` URIs to
    simulated drones, one world per URI: for scripts whose URIs are written in their code.
    """
    global _radio_as_sim
    with _install_lock:
        if radio_as_sim is not None:
            _radio_as_sim = radio_as_sim
        if any(cls is SimDriver for cls in cflib.crtp.CLASSES):
            return
        cflib.crtp.CLASSES.insert(0, SimDriver)
