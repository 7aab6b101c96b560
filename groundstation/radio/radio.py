"""The ground station's radio: cflib's real ``Crazyflie`` with an asyncio face.

One code path for real flights and dry runs: a ``radio://`` URI goes to the Crazyradio, a
``sim://`` URI to the simulated Crazyflie that sits below cflib as a CRTP driver. Above cflib
nothing differs.

Threads: cflib calls back on its own threads; every callback only stamps the pipeline clock and
hands the value to the event loop with ``call_soon_threadsafe``, into latest-value slots. Every
commander packet goes out from one :class:`SetpointSender` thread, so the loop never blocks on
the radio. Link loss is the absence of any packet from the drone for ``link_timeout_s`` of
clock time (log blocks arrive at ``telemetry_rate_hz``, so silence means the link is gone).

Safety (what the firmware needs; docs/radio.md): setpoints are streamed steadily, well inside
the 0.5 s level-out / 2 s motor cut-off watchdog; stopping is "stop setpoint, then
notify-setpoint-stop", which keeps the supervisor out of the locked state; high-level commands
after streaming are preceded by notify-setpoint-stop (a streamed setpoint outranks them); and
the link is never closed while flying, because cflib's ``close_link`` sends a zero-thrust
setpoint: the radio lands (or, when perched, stops the motors) first.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Literal, Self, TypeVar

from groundstation.clock import Clock, MonotonicClock
from groundstation.radio import telemetry
from groundstation.radio.errors import (
    ArmRejected,
    CommandTimeout,
    ConnectionFailed,
    FirmwareLocked,
    LinkLost,
    LogConfigError,
    NotConnected,
    ParamError,
    RadioError,
)
from groundstation.radio.sender import Setpoint, SetpointSender
from groundstation.radio.settings import RadioSettings
from groundstation.records import (
    AttitudeSetpoint,
    BatteryState,
    DroneState,
    Event,
    LinkState,
    PositionSetpoint,
    SupervisorState,
)
from groundstation.vocabulary import LOG_LEVEL, EventLevel

logger = logging.getLogger(__name__)

T = TypeVar("T")

ExitAction = Literal["land", "stop_motors"]

# CRTP ports and TOC commands, for counting what a connect costs (cflib.crtp.crtpstack,
# cflib.crazyflie.toc).
_PORT_PARAM = 2
_PORT_LOGGING = 5
_CHAN_TOC = 0
_TOC_ITEM_COMMANDS = (0, 2)  # CMD_TOC_ELEMENT, CMD_GET_ITEM_V2
_TOC_INFO_COMMANDS = (1, 3)  # CMD_TOC_INFO, CMD_GET_INFO_V2
_PORT_LINK = 15
_CHAN_NULL = 3  # empty/RSSI ack payloads
#: Wall seconds without an answer after which a connect counts as stalled and is started over.
HANDSHAKE_STALL_WALL_S = 1.0

# Link watchdog: a check that comes this many periods late means the ground station stalled;
# the silence is then judged only after this many on-schedule checks (docs/radio.md).
STALL_CHECK_PERIODS = 3
RESUME_GRACE_CHECKS = 5

_drivers_lock = threading.Lock()
_drivers_ready = False
_sim_driver_ready = False


def _init_drivers(uri: str | None) -> None:
    """cflib's ``init_drivers`` appends to a global list, so call it once per process."""
    global _drivers_ready, _sim_driver_ready
    with _drivers_lock:
        if not _drivers_ready:
            import cflib.crtp

            cflib.crtp.init_drivers()
            _drivers_ready = True
        if uri is not None and uri.startswith("sim://") and not _sim_driver_ready:
            try:
                from groundstation.sim.driver import install_sim_driver
            except ImportError as exc:
                raise ConnectionFailed(
                    uri, f"the simulator driver is not available ({exc})"
                ) from exc
            install_sim_driver()
            _sim_driver_ready = True


class _Latest(Generic[T]):
    """Newest value of one telemetry stream, with a version so async readers see each update."""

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
        assert self.value is not None
        return self.value, self.version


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


class Radio:
    """``async with Radio(uri, settings, clock) as radio:`` connects; leaving it closes safely."""

    def __init__(
        self,
        uri: str | None = None,
        settings: RadioSettings | None = None,
        clock: Clock | None = None,
        *,
        bus: Any | None = None,
        on_exit: ExitAction = "land",
    ):
        self.settings = settings or RadioSettings()
        self.uri = uri or self.settings.uri
        self.clock: Clock = clock or MonotonicClock()
        self.bus = bus  # optional TelemetryBus: telemetry records and radio events are published
        #: What a safe close does if the drone is flying: "land" (high-level land) or
        #: "stop_motors" (the drone is perched: landing would pull it off the ceiling).
        self.on_exit: ExitAction = on_exit
        self.stats = RadioStats()
        self.events: deque[Event] = deque(maxlen=200)

        self._cf: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._sender: SetpointSender | None = None
        self._monitor: asyncio.Task[None] | None = None
        self._log_configs: list[Any] = []
        self._connected = False
        self._connecting = False
        self._lost = False
        self._lost_reason = ""
        self._cflib_lost = False  # cflib itself dropped the link: only reconnect helps
        self._last_rx_s: float | None = None
        self._last_progress_wall_s = 0.0  # wall time of the last answer (connect stall check)
        self._streamed = False  # low-level setpoints were streamed since the last notify-stop
        self._airborne = False  # we commanded a flight and have not landed/stopped since
        self._rpyt_unlock_pending = False  # next attitude setpoint goes after a zero-thrust one
        self._high_level_checked = False  # commander.enHighLevel checked on this connection
        self._motors_stopped = False  # stop_motors/emergency_stop since the last flight command
        self._fully_connected: asyncio.Future[None] | None = None

        self._state = _Latest[DroneState]()
        self._battery = _Latest[BatteryState]()
        self._supervisor = _Latest[SupervisorState]()
        self._link = _Latest[LinkState]()
        self.link_lost = asyncio.Event()
        self.link_restored = asyncio.Event()

        # Link statistics as cflib reports them (None until it does; the sim may never).
        self._link_quality_pct: float | None = None
        self._uplink_rssi_dbm: float | None = None
        self._latency_ms: float | None = None
        self._pose_times_s: deque[float] = deque(maxlen=256)
        self._velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # cflib thread writes

    # ---- discovery ----------------------------------------------------------------------

    @staticmethod
    async def scan(address: int | None = None, include_sim: bool = True) -> list[str]:
        """URIs of every reachable Crazyflie (radio, USB, registered simulated worlds)."""

        def scan() -> list[str]:
            import cflib.crtp

            _init_drivers(None)
            if include_sim:
                try:
                    _init_drivers("sim://")
                except ConnectionFailed:
                    pass
            found = cflib.crtp.scan_interfaces(address)
            return [entry[0] if isinstance(entry, (list, tuple)) else str(entry) for entry in found]

        return await asyncio.to_thread(scan)

    # ---- lifecycle ----------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        try:
            await self.close()
        except RadioError as close_error:
            if exc is None:
                raise
            logger.error("%s: safe close failed while handling %r: %s", self.uri, exc, close_error)

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def crazyflie(self) -> Any:
        """The underlying ``cflib.crazyflie.Crazyflie`` (for what this class does not cover)."""
        return self._cf

    async def connect(self) -> None:
        """Open the link, download (or load cached) TOCs, start the log blocks and the sender."""
        if self._connected or self._connecting:
            raise RadioError(f"{self.uri}: already connected")
        self._connecting = True
        try:
            await self._connect()
        finally:
            self._connecting = False

    async def _connect(self) -> None:
        from cflib.crazyflie import Crazyflie

        self._loop = asyncio.get_running_loop()
        await asyncio.to_thread(_init_drivers, self.uri)
        cache_dir = Path(self.settings.toc_cache_dir).expanduser()
        try:
            cache_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConnectionFailed(self.uri, f"TOC cache folder {cache_dir}: {exc}") from exc

        loop = self._loop
        toc_items_before = self.stats.toc_item_requests

        def settle(fut: asyncio.Future, exc: BaseException | None = None) -> None:
            if not fut.done():
                if exc is None:
                    fut.set_result(None)
                else:
                    fut.set_exception(exc)

        def new_crazyflie() -> tuple[Any, asyncio.Future[None]]:
            cf = Crazyflie(rw_cache=str(cache_dir))
            self._cf = cf
            connected: asyncio.Future[None] = loop.create_future()
            self._fully_connected = loop.create_future()
            fully = self._fully_connected
            cf.connected.add_callback(lambda uri: self._threadsafe(settle, connected))
            cf.fully_connected.add_callback(lambda uri: self._threadsafe(settle, fully))
            cf.connection_failed.add_callback(
                lambda uri, msg: self._threadsafe(
                    settle, connected, ConnectionFailed(self.uri, str(msg).splitlines()[0])
                )
            )
            cf.connection_lost.add_callback(  # only this attempt's link counts
                lambda uri, msg: cf is self._cf and self._threadsafe(self._on_cflib_lost, str(msg))
            )
            cf.packet_received.add_callback(self._on_packet_received)
            cf.packet_sent.add_callback(self._on_packet_sent)
            stats = cf.link_statistics
            stats.link_quality_updated.add_callback(self._on_link_quality)
            stats.uplink_rssi_updated.add_callback(self._on_uplink_rssi)
            stats.latency_updated.add_callback(self._on_latency)
            return cf, connected

        self._lost = False
        self._cflib_lost = False
        self._high_level_checked = False
        self._lost_reason = ""
        self._last_rx_s = None
        self.link_lost.clear()
        deadline_wall_s = loop.time() + self.settings.connect_timeout_s
        try:
            while True:
                cf, connected = new_crazyflie()
                self._last_progress_wall_s = time.monotonic()
                await asyncio.to_thread(cf.open_link, self.uri)
                if await self._handshake(connected, deadline_wall_s):
                    break
                # cflib's platform handshake (link source, protocol and firmware version)
                # sends each request once: on a link that drops packets one lost request or
                # answer stalls the connect for good. Opening the link again starts it over
                # (the TOC cache keeps that cheap).
                self.stats.connect_retries += 1
                self._event(
                    EventLevel.WARNING, "connect stalled (a set-up packet was lost): retrying"
                )
                await self._close_link_quietly()
        except TimeoutError:
            await self._close_link_quietly()
            raise ConnectionFailed(
                self.uri,
                f"no connection after {self.settings.connect_timeout_s:.1f} s (is the drone on, "
                "the Crazyradio plugged in, the channel/address right?)",
            ) from None
        except BaseException:
            await self._close_link_quietly()
            raise
        self.stats.connects += 1
        self.stats.toc_item_requests_per_connect.append(
            self.stats.toc_item_requests - toc_items_before
        )
        for slot in (self._state, self._battery, self._supervisor, self._link):
            slot.reopen()

        try:
            await self._start_logging()
        except BaseException:
            await self._close_link_quietly()
            raise

        self._sender = SetpointSender(
            self._send_streamed, self.clock, self.settings.setpoint_rate_hz
        )
        self._sender.start()
        self._connected = True
        self.link_lost.clear()
        self.link_restored.set()
        self._link.put(self._make_link_state())
        self._monitor = asyncio.create_task(self._monitor_link(), name=f"radio-link {self.uri}")
        self._event(EventLevel.INFO, f"connected to {self.uri}")

    async def _handshake(self, connected: asyncio.Future[None], deadline_wall_s: float) -> bool:
        """Wait for cflib's ``connected``: True once there, False when the set-up stalled (no
        answer for ``HANDSHAKE_STALL_WALL_S``; cflib re-sends TOC requests every 0.2 s, so a
        healthy download never goes that quiet). TimeoutError past the deadline."""
        loop = asyncio.get_running_loop()
        while True:
            remaining = deadline_wall_s - loop.time()
            if remaining <= 0:
                raise TimeoutError
            try:
                async with asyncio.timeout(min(remaining, 0.1)):
                    await asyncio.shield(connected)
                return True
            except TimeoutError:
                if connected.done():
                    connected.result()
                if time.monotonic() - self._last_progress_wall_s > HANDSHAKE_STALL_WALL_S:
                    return False

    async def _start_logging(self) -> None:
        from cflib.crazyflie.log import LogConfig

        cf = self._cf
        blocks = (
            ("pose", telemetry.POSE_VARIABLES, self.settings.telemetry_rate_hz, self._on_pose_log),
            (
                "velocity",
                telemetry.VELOCITY_VARIABLES,
                self.settings.telemetry_rate_hz,
                self._on_velocity_log,
            ),
            (
                "status",
                telemetry.STATUS_VARIABLES,
                self.settings.status_rate_hz,
                self._on_status_log,
            ),
        )
        loop = asyncio.get_running_loop()
        state_version, supervisor_version = self._state.version, self._supervisor.version
        started: list[asyncio.Future[None]] = []
        self._log_configs = []
        for name, variables, rate_hz, callback in blocks:
            config = LogConfig(name=name, period_in_ms=telemetry.period_ms(rate_hz))
            for var in variables:
                config.add_variable(var.name, var.fetch_as)
            try:
                cf.log.add_config(config)
            except (KeyError, AttributeError) as exc:
                raise LogConfigError(self.uri, f"block {name!r}: {exc}") from exc
            fut: asyncio.Future[None] = loop.create_future()
            started.append(fut)
            config.data_received_cb.add_callback(callback)
            # cflib calls started_cb(config, True) on success but (Log, False) on a start error,
            # and error_cb(config, message) when the drone refuses the block.
            config.started_cb.add_callback(
                lambda _who, ok, fut=fut, name=name: self._threadsafe(
                    _settle_block, fut, name, None if ok else "start refused"
                )
            )
            config.error_cb.add_callback(
                lambda _conf, msg, fut=fut, name=name: self._threadsafe(
                    _settle_block, fut, name, str(msg)
                )
            )
            self._log_configs.append(config)
            config.start()
        try:
            async with asyncio.timeout(self._wall(self.settings.command_timeout_s) + 1.0):
                for fut in started:
                    await fut
                # Fresh samples (not a previous connection's), so radio.state/battery_state
                # describe this link once connected.
                await self._state.next(state_version)
                await self._supervisor.next(supervisor_version)
        except TimeoutError:
            raise LogConfigError(
                self.uri,
                "log blocks did not start or send data within "
                f"{self.settings.command_timeout_s:.1f} s",
            ) from None
        except RuntimeError as exc:
            raise LogConfigError(self.uri, str(exc)) from exc

    async def close(self, perched: bool | None = None) -> None:
        """Safe close: land (or stop motors if ``perched``) when flying, then close the link."""
        if not self._connected:
            self._close_streams()  # e.g. after a failed reconnect: readers must not hang
            return
        action: ExitAction = (
            self.on_exit if perched is None else ("stop_motors" if perched else "land")
        )
        error: BaseException | None = None
        try:
            if self._link_alive():
                if self.is_flying():
                    if action == "stop_motors":
                        await self.stop_motors()
                    else:
                        # If landing fails (timeout) the high-level land goes on on board
                        # without the link; cutting the motors here could drop the drone.
                        await self.land()
                elif self._streamed:
                    await self.notify_setpoint_stop()
            elif self.is_flying():
                self._event(
                    EventLevel.WARNING,
                    "closing a lost link while flying: the firmware watchdog levels out after "
                    "0.5 s and cuts the motors after 2 s",
                )
        except RadioError as exc:
            error = exc
        finally:
            await self._teardown()
        if error is not None:
            raise error

    async def reconnect(self, timeout_s: float | None = None, retry_every_s: float = 0.25) -> None:
        """Drop the current link (without landing: this is for after a loss) and connect again.

        With ``timeout_s`` (clock seconds) failed attempts are retried until it runs out. The
        setpoint that was being streamed is streamed again at once, so a drone that rode out the
        outage on the firmware's level-out does not reach the 2 s motor cut-off.
        """
        resume = self._sender.setpoint if self._sender is not None else None
        if self._connected:
            await self._teardown(close_streams=False)
        deadline_s = None if timeout_s is None else self.clock.now() + timeout_s
        while True:
            try:
                await self.connect()
                break
            except ConnectionFailed:
                if deadline_s is None or self.clock.now() + retry_every_s > deadline_s:
                    raise
                await self.clock.sleep(retry_every_s)
        if resume is not None:
            self.set_setpoint(resume)

    async def _teardown(self, close_streams: bool = True) -> None:
        self._connected = False
        try:
            if self._monitor is not None:
                self._monitor.cancel()
                await asyncio.wait([self._monitor])  # never re-raises the monitor's cancellation
                self._monitor = None
            if self._sender is not None:
                await asyncio.to_thread(self._sender.stop)
        finally:
            await self._close_link_quietly()
            if close_streams:
                self._close_streams()
            self._event(EventLevel.INFO, f"disconnected from {self.uri}")

    def _close_streams(self) -> None:
        for slot in (self._state, self._battery, self._supervisor, self._link):
            slot.close()

    async def _close_link_quietly(self) -> None:
        """Close without cflib's parting zero-thrust setpoint.

        ``Crazyflie.close_link`` sends ``send_setpoint(0, 0, 0, 0)`` while its link is set. The
        safe close has already landed or stopped the drone; on a reconnect after a silent spell
        the link may have come back while the drone still flies, and that packet would cut its
        motors. So the driver is detached (under cflib's send lock, so no send races it) and
        closed first; ``close_link`` then only tears down cflib's threads and state.
        """
        cf = self._cf
        if cf is None:
            return
        for config in self._log_configs:
            config.data_received_cb.callbacks.clear()

        def close() -> None:
            lock = getattr(cf, "_send_lock", None)
            if lock is not None:
                with lock:
                    link, cf.link = cf.link, None
            else:
                link, cf.link = cf.link, None
            try:
                if link is not None:
                    link.close()
            finally:
                cf.close_link()

        try:
            await asyncio.to_thread(close)
        except Exception as exc:  # noqa: BLE001 - the link may already be gone; nothing more to do
            logger.debug("%s: close_link: %s", self.uri, exc)

    # ---- telemetry ------------------------------------------------------------------------

    @property
    def state(self) -> DroneState | None:
        return self._state.value

    @property
    def battery_state(self) -> BatteryState | None:
        return self._battery.value

    @property
    def supervisor_state(self) -> SupervisorState | None:
        return self._supervisor.value

    @property
    def link_state(self) -> LinkState:
        """The link as of now (computed on access; the stream publishes it about 10 Hz)."""
        return self._make_link_state()

    async def _stream(self, slot: _Latest[T]) -> AsyncIterator[T]:
        seen = 0
        while True:
            item = await slot.next(seen)
            if item is None:
                return
            value, seen = item
            yield value

    def state_estimates(self) -> AsyncIterator[DroneState]:
        """Every new state estimate (a slow reader skips to the newest); ends at close."""
        return self._stream(self._state)

    def battery(self) -> AsyncIterator[BatteryState]:
        return self._stream(self._battery)

    def supervisor(self) -> AsyncIterator[SupervisorState]:
        return self._stream(self._supervisor)

    def link(self) -> AsyncIterator[LinkState]:
        """Link state about 10 times a clock second, and at once on loss and recovery."""
        return self._stream(self._link)

    def is_flying(self) -> bool:
        """In the air, or perched: motors commanded, or the supervisor says so above the floor.

        The supervisor's flying bit lingers for 2 s after the motors stop, so right after a
        completed landing (or a stop on the floor) it alone does not count; after
        :meth:`stop_motors` or :meth:`emergency_stop` (until the next setpoint or takeoff) the
        drone is not flying, so a safe close never "lands" a perched drone off the ceiling.
        """
        if self._motors_stopped:
            return False  # stopped on purpose (perched, or down): nothing to land
        sup = self._supervisor.value
        state = self._state.value
        above_floor = state is None or state.z_m > self.settings.landed_height_m
        if sup is not None and sup.flying and (self._airborne or above_floor):
            return True
        return self._airborne and state is not None and above_floor

    @property
    def setpoint_intervals_s(self) -> Any:
        """Clock intervals between streamed setpoints so far (numpy array)."""
        import numpy as np

        return self._sender.intervals_s() if self._sender is not None else np.zeros(0)

    @property
    def sender(self) -> SetpointSender | None:
        return self._sender

    # ---- commands -------------------------------------------------------------------------

    def set_setpoint(self, cmd: PositionSetpoint | AttitudeSetpoint | None) -> None:
        """Stream ``cmd`` (newest wins) at ``setpoint_rate_hz``; None stops streaming.

        None alone leaves the firmware without setpoints: its watchdog levels out after 0.5 s
        and cuts the motors after 2 s (and then locks). To stop on purpose use
        :meth:`stop_motors`, :meth:`land` or :meth:`notify_setpoint_stop`.
        """
        self._require_connected("set a setpoint")
        if cmd is not None and not isinstance(cmd, (PositionSetpoint, AttitudeSetpoint)):
            raise TypeError(
                f"set_setpoint takes a PositionSetpoint, AttitudeSetpoint or None, "
                f"not {type(cmd).__name__}"
            )
        assert self._sender is not None
        if cmd is not None:
            self._streamed = True
            self._motors_stopped = False
            if isinstance(cmd, PositionSetpoint):
                self._airborne = self._airborne or cmd.z_m > self.settings.landed_height_m
            else:
                if cmd.thrust > 0:
                    self._airborne = True
                if not isinstance(self._sender.setpoint, AttitudeSetpoint):
                    self._rpyt_unlock_pending = True
        self._sender.set(cmd)

    async def arm(self) -> None:
        """Arm the supervisor (a Crazyflie 2.1 usually auto-arms) and release the thrust lock."""
        self._require_link("arm")
        sup = await self._fresh_supervisor()
        if sup.locked:
            raise FirmwareLocked(self.uri, "arm")
        if sup.crashed:
            raise ArmRejected(self.uri, "the supervisor reports a crash; recover or restart it")
        if sup.tumbled:
            raise ArmRejected(self.uri, "the drone is tumbled (upside down)")
        if not sup.armed:
            if not sup.can_arm:
                raise ArmRejected(
                    self.uri,
                    "the supervisor cannot arm (pre-flight checks not passed: level "
                    "surface, sensors calibrated, battery)",
                )
            await self._run_job("arm", lambda cf: cf.supervisor.send_arming_request(True))
            try:
                await self._wait_for(
                    "arm",
                    lambda: bool(self._supervisor.value and self._supervisor.value.armed),
                    self.settings.command_timeout_s,
                )
            except CommandTimeout as exc:
                raise ArmRejected(
                    self.uri, f"not armed {exc.timeout_s:.1f} s after the request"
                ) from exc
        if not self.is_flying():
            # The legacy RPYT commander starts thrust-locked until it sees a zero thrust;
            # notify-stop right after so the zero setpoint does not hold priority.
            def unlock(cf: Any) -> None:
                cf.commander.send_setpoint(0.0, 0.0, 0.0, 0)
                cf.commander.send_notify_setpoint_stop(self.settings.notify_remain_valid_ms)

            await self._run_job("unlock thrust", unlock)

    async def stop_motors(self) -> None:
        """Stop setpoint, then notify-setpoint-stop: motors off, firmware not locked."""
        self._require_connected("stop the motors")

        def stop(cf: Any) -> None:
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop(self.settings.notify_remain_valid_ms)

        await self._run_job("stop motors", stop, clear_setpoint=True)
        self._streamed = False
        self._airborne = False
        self._motors_stopped = True

    async def notify_setpoint_stop(self, remain_valid_ms: int | None = None) -> None:
        """Stop streaming and hand priority back (to the high-level commander).

        The last streamed setpoint stays valid ``remain_valid_ms`` (default
        ``notify_remain_valid_ms``) so the high-level commander has time to take over before
        the firmware's watchdog counts the silence.
        """
        self._require_connected("notify setpoint stop")
        if remain_valid_ms is None:
            remain_valid_ms = self.settings.notify_remain_valid_ms
        await self._run_job(
            "notify setpoint stop",
            lambda cf: cf.commander.send_notify_setpoint_stop(remain_valid_ms),
            clear_setpoint=True,
        )
        self._streamed = False

    async def takeoff(self, height_m: float, duration_s: float, *, wait: bool = True) -> None:
        """High-level takeoff to ``height_m`` (absolute) in ``duration_s``; waits until there."""
        self._require_link("take off")
        self._check_not_locked("take off")
        await self._ensure_high_level()
        notify = self._streamed

        def takeoff(cf: Any) -> None:
            if notify:
                cf.commander.send_notify_setpoint_stop(self.settings.notify_remain_valid_ms)
            cf.high_level_commander.takeoff(height_m, duration_s)

        await self._run_job("takeoff", takeoff, clear_setpoint=True)
        self._streamed = False
        self._airborne = True
        self._motors_stopped = False
        if wait:
            tol = self.settings.takeoff_tolerance_m
            await self._wait_for(
                f"takeoff to {height_m:.2f} m",
                lambda: self._state.value is not None and self._state.value.z_m >= height_m - tol,
                duration_s + self.settings.command_timeout_s,
                detail=self._height_detail,
            )

    async def land(
        self, height_m: float = 0.0, duration_s: float = 3.0, *, wait: bool = True
    ) -> None:
        """High-level land to ``height_m`` in ``duration_s``; waits until landed, then idles it."""
        self._require_link("land")
        await self._ensure_high_level()
        notify = self._streamed

        def land(cf: Any) -> None:
            if notify:
                cf.commander.send_notify_setpoint_stop(self.settings.notify_remain_valid_ms)
            cf.high_level_commander.land(height_m, duration_s)

        await self._run_job("land", land, clear_setpoint=True)
        self._streamed = False
        self._motors_stopped = False
        if not wait:
            return
        limit_m = height_m + self.settings.landed_height_m

        def landed() -> bool:
            state = self._state.value
            return state is not None and state.z_m <= limit_m and abs(state.vz_mps) < 0.2

        await self._wait_for(
            f"land to {height_m:.2f} m",
            landed,
            duration_s + self.settings.command_timeout_s,
            detail=self._height_detail,
        )
        await self._run_job("high-level stop", lambda cf: cf.high_level_commander.stop())
        self._airborne = False

    async def emergency_stop(self) -> None:
        """Cut the motors now (supervisor emergency stop; the firmware then needs a restart)."""
        self._require_connected("emergency stop")
        await self._run_job(
            "emergency stop",
            lambda cf: cf.supervisor.send_emergency_stop(),
            clear_setpoint=True,
            urgent=True,
        )
        self._streamed = False
        self._airborne = False
        self._motors_stopped = True
        self._event(EventLevel.WARNING, "emergency stop sent")

    async def set_param(self, name: str, value: float) -> None:
        """Write a firmware parameter and wait for the drone to confirm it."""
        self._require_link(f"set {name}")
        cf = self._cf
        assert self._fully_connected is not None and self._loop is not None
        timeout_wall_s = self._wall(self.settings.command_timeout_s)
        try:
            async with asyncio.timeout(self.settings.connect_timeout_s):
                await asyncio.shield(self._fully_connected)
        except TimeoutError:
            raise ParamError(self.uri, name, "parameter values were never all received") from None
        if cf.param.toc.get_element_by_complete_name(name) is None:
            raise ParamError(self.uri, name, "not in the parameter TOC")
        group, short = name.split(".", 1)
        confirmed: asyncio.Future[str] = self._loop.create_future()

        def on_update(complete_name: str, value_s: str) -> None:
            self._threadsafe(lambda: confirmed.done() or confirmed.set_result(value_s))

        cf.param.add_update_callback(group=group, name=short, cb=on_update)
        try:
            try:
                await asyncio.to_thread(cf.param.set_value, name, value)
            except (KeyError, AttributeError) as exc:
                raise ParamError(self.uri, name, str(exc)) from exc
            try:
                async with asyncio.timeout(timeout_wall_s):
                    await confirmed
            except TimeoutError:
                raise ParamError(
                    self.uri,
                    name,
                    f"write of {value!r} not confirmed within "
                    f"{self.settings.command_timeout_s:.1f} s",
                ) from None
        finally:
            cf.param.remove_update_callback(group=group, name=short, cb=on_update)

    async def _ensure_high_level(self) -> None:
        """Firmware older than 2023 ships the high-level commander off (commander.enHighLevel).

        Checked once per connection, before the first high-level command; newer firmware has no
        such parameter and nothing is sent.
        """
        if self._high_level_checked:
            return
        self._high_level_checked = True
        name = "commander.enHighLevel"
        if self._cf.param.toc.get_element_by_complete_name(name) is None:
            return
        try:
            async with asyncio.timeout(self._wall(self.settings.command_timeout_s)):
                await asyncio.shield(self._fully_connected)
            current = self._cf.param.values.get("commander", {}).get("enHighLevel")
            if current is not None and int(float(current)) == 1:
                return
            await self.set_param(name, 1)
        except (TimeoutError, ParamError) as exc:
            self._event(EventLevel.WARNING, f"could not enable the high-level commander: {exc}")

    # ---- command plumbing -----------------------------------------------------------------

    def _require_connected(self, action: str) -> None:
        if not self._connected or self._sender is None:
            raise NotConnected(self.uri, action)

    def _require_link(self, action: str) -> None:
        self._require_connected(action)
        if self._lost:
            raise LinkLost(self.uri, self._silence_s(), self._lost_reason)

    def _check_not_locked(self, action: str) -> None:
        sup = self._supervisor.value
        if sup is not None and sup.locked:
            raise FirmwareLocked(self.uri, action)

    def _link_alive(self) -> bool:
        return self._connected and not self._lost and not self._cflib_lost

    def _height_detail(self) -> str:
        state = self._state.value
        return f"z={state.z_m:.2f} m" if state is not None else "no state estimate"

    async def _run_job(
        self,
        name: str,
        job: Callable[[Any], Any],
        *,
        clear_setpoint: bool = False,
        urgent: bool = False,
    ) -> Any:
        """Run ``job(crazyflie)`` on the sender thread; CommandTimeout if it does not get sent."""
        assert self._sender is not None
        cf = self._cf
        future = self._sender.submit(lambda: job(cf), clear_setpoint=clear_setpoint, urgent=urgent)
        try:
            async with asyncio.timeout(self._wall(self.settings.command_timeout_s)):
                return await asyncio.wrap_future(future)
        except TimeoutError:
            raise CommandTimeout(
                self.uri, name, self.settings.command_timeout_s, "the radio did not take the packet"
            ) from None
        except RuntimeError as exc:
            raise NotConnected(self.uri, name) from exc

    async def _wait_for(
        self,
        name: str,
        predicate: Callable[[], bool],
        timeout_s: float,
        detail: Callable[[], str] | None = None,
    ) -> None:
        """Wait (clock time) until ``predicate()``; LinkLost if the link goes meanwhile."""
        deadline_s = self.clock.now() + timeout_s
        step_s = min(0.02, self.settings.link_timeout_s / 5)
        while True:
            if self._lost or self._cflib_lost:
                raise LinkLost(self.uri, self._silence_s(), self._lost_reason)
            if not self._connected:
                raise NotConnected(self.uri, name)
            if predicate():
                return
            if self.clock.now() >= deadline_s:
                raise CommandTimeout(self.uri, name, timeout_s, detail() if detail else "")
            await self.clock.sleep(step_s)

    async def _fresh_supervisor(self) -> SupervisorState:
        """A supervisor sample received after this call (so arm decides on current bits)."""
        seen = self._supervisor.version
        try:
            async with asyncio.timeout(self._wall(self.settings.command_timeout_s)):
                item = await self._supervisor.next(seen)
        except TimeoutError:
            raise CommandTimeout(
                self.uri,
                "read supervisor",
                self.settings.command_timeout_s,
                "no supervisor.info log data",
            ) from None
        if item is None:
            raise NotConnected(self.uri, "read the supervisor")
        return item[0]

    def _send_streamed(self, setpoint: Setpoint) -> None:
        """Sender-thread side: one streamed setpoint through cflib's commander."""
        commander = self._cf.commander
        if isinstance(setpoint, PositionSetpoint):
            commander.send_position_setpoint(
                setpoint.x_m, setpoint.y_m, setpoint.z_m, setpoint.yaw_deg
            )
        else:
            if self._rpyt_unlock_pending:
                # The legacy RPYT commander ignores thrust until it has seen a zero-thrust packet
                # (and re-locks whenever the commander was idle), so every switch into attitude
                # streaming starts with one, back to back with the real setpoint: the firmware
                # holds the zero for at most a stabilizer tick, far below the motors' lag.
                self._rpyt_unlock_pending = False
                commander.send_setpoint(0.0, 0.0, 0.0, 0)
            # cflib's send_setpoint takes the right-handed pitch and negates it on the wire
            # for the firmware's legacy stabilizer; records.AttitudeSetpoint is right-handed.
            commander.send_setpoint(
                setpoint.roll_deg,
                setpoint.pitch_deg,
                setpoint.yaw_rate_dps,
                int(max(0, min(0xFFFF, setpoint.thrust))),
            )

    def _wall(self, clock_s: float) -> float:
        return clock_s / self.clock.scale

    # ---- cflib callbacks (cflib threads) --------------------------------------------------

    def _threadsafe(self, fn: Callable[..., Any], *args: Any) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed between the check and the call
            pass

    def _on_packet_received(self, pk: Any) -> None:
        self._last_rx_s = self.clock.now()
        self.stats.packets_received += 1
        if not (pk.port == _PORT_LINK and pk.channel == _CHAN_NULL):  # idle acks are no answer
            self._last_progress_wall_s = time.monotonic()

    def _on_packet_sent(self, pk: Any) -> None:
        self.stats.packets_sent += 1
        if pk.port in (_PORT_LOGGING, _PORT_PARAM) and pk.channel == _CHAN_TOC and pk.data:
            cmd = pk.data[0]
            if cmd in _TOC_ITEM_COMMANDS:
                self.stats.toc_item_requests += 1
            elif cmd in _TOC_INFO_COMMANDS:
                self.stats.toc_info_requests += 1

    def _on_velocity_log(self, timestamp: int, data: dict[str, float], config: Any) -> None:
        try:
            self._velocity_mps = telemetry.decode_velocity(data)
        except (KeyError, TypeError, ValueError) as exc:
            logger.warning("%s: bad velocity log data %r: %s", self.uri, data, exc)

    def _on_pose_log(self, timestamp: int, data: dict[str, float], config: Any) -> None:
        now_s = self.clock.now()
        try:
            state = telemetry.decode_pose(data, now_s, self._velocity_mps)
        except (KeyError, TypeError, ValueError) as exc:
            logger.warning("%s: bad pose log data %r: %s", self.uri, data, exc)
            return
        self._threadsafe(self._publish_pose, state)

    def _on_status_log(self, timestamp: int, data: dict[str, float], config: Any) -> None:
        now_s = self.clock.now()
        try:
            battery, supervisor = telemetry.decode_status(data, now_s, self.settings.low_battery_v)
        except (KeyError, TypeError, ValueError) as exc:
            logger.warning("%s: bad status log data %r: %s", self.uri, data, exc)
            return
        self._threadsafe(self._publish_status, battery, supervisor)

    def _on_link_quality(self, value: float) -> None:
        self._link_quality_pct = float(value)

    def _on_uplink_rssi(self, value: float) -> None:
        # The Crazyradio reports RSSI as a positive number of -dBm.
        self._uplink_rssi_dbm = -abs(float(value))

    def _on_latency(self, value_ms: float) -> None:
        # cflib measures the ping round trip in wall milliseconds; report clock milliseconds.
        self._latency_ms = float(value_ms) * self.clock.scale

    # ---- event-loop side ------------------------------------------------------------------

    def _publish_pose(self, state: DroneState) -> None:
        self.stats.pose_records += 1
        self._pose_times_s.append(state.time_s)
        self._state.put(state)
        if self.bus is not None:
            self.bus.publish(state)

    def _publish_status(self, battery: BatteryState, supervisor: SupervisorState) -> None:
        self.stats.status_records += 1
        previous = self._supervisor.value
        self._battery.put(battery)
        self._supervisor.put(supervisor)
        if self.bus is not None:
            self.bus.publish(battery)
            self.bus.publish(supervisor)
        if supervisor.locked and (previous is None or not previous.locked):
            self._event(EventLevel.ERROR, "the Crazyflie reports the locked state: restart it")
        if battery.low and (self._battery_low_reported is False):
            self._battery_low_reported = True
            self._event(
                EventLevel.WARNING,
                f"battery low: {battery.voltage_v:.2f} V ({battery.power_state})",
            )

    _battery_low_reported = False

    def _on_cflib_lost(self, message: str) -> None:
        self._cflib_lost = True
        self._mark_lost(f"cflib: {message}")

    def _silence_s(self) -> float | None:
        return None if self._last_rx_s is None else self.clock.now() - self._last_rx_s

    def _mark_lost(self, reason: str) -> None:
        if self._lost:
            return
        self._lost = True
        self._lost_reason = reason
        self.stats.link_losses += 1
        self.link_restored.clear()
        self.link_lost.set()
        self._link.put(self._make_link_state())
        if self.bus is not None:
            self.bus.publish(self._link.value)
        self._event(EventLevel.ERROR, f"link lost: {reason}")

    def _mark_restored(self) -> None:
        self._lost = False
        self._lost_reason = ""
        self.link_lost.clear()
        self.link_restored.set()
        self._link.put(self._make_link_state())
        self._event(EventLevel.INFO, "link restored")

    def _make_link_state(self) -> LinkState:
        now_s = self.clock.now()
        age_s = float("inf") if self._last_rx_s is None else max(0.0, now_s - self._last_rx_s)
        quality = self._link_quality_pct
        if quality is None:
            # No radio statistics (USB, sim): the share of expected pose packets received.
            recent = sum(1 for t in self._pose_times_s if now_s - 1.0 < t <= now_s)
            quality = min(100.0, 100.0 * recent / self.settings.telemetry_rate_hz)
        return LinkState(
            time_s=now_s,
            connected=self._connected and not self._lost,
            link_quality_pct=quality,
            uplink_rssi_dbm=self._uplink_rssi_dbm,
            latency_ms=self._latency_ms,
            setpoint_rate_hz=self._sender.achieved_rate_hz(now_s) if self._sender else 0.0,
            last_packet_age_s=age_s,
        )

    async def _monitor_link(self) -> None:
        """Clock-time watchdog on received packets; publishes LinkState about 10 Hz."""
        check_s = min(0.05, self.settings.link_timeout_s / 5)
        publish_every = max(1, round(0.1 / check_s))
        tick = 0
        started_s = self.clock.now()
        last_check_s = started_s
        resumed_s = started_s  # since when this task has been running on schedule
        while True:
            await self.clock.sleep(check_s)
            now_s = self.clock.now()
            if now_s - last_check_s > STALL_CHECK_PERIODS * check_s:
                # This task woke far too late: the ground station itself did not run (GIL held
                # by a JIT compile, a GC pass, an overloaded CPU; a ScaledClock multiplies the
                # wall stall). cflib's receive thread stalled too and has not yet handed over
                # what the radio holds, so the silence seen now is ours, not the link's.
                resumed_s = now_s
            last_check_s = now_s
            last = self._last_rx_s if self._last_rx_s is not None else started_s
            silent_s = now_s - last
            catching_up = now_s - resumed_s < RESUME_GRACE_CHECKS * check_s
            silent = silent_s > self.settings.link_timeout_s and not catching_up
            if not self._lost and (silent or self._cflib_lost):
                self._mark_lost(self._lost_reason or f"no packet for {silent_s:.2f} s")
            elif self._lost and not self._cflib_lost and silent_s < self.settings.link_timeout_s:
                self._mark_restored()
            tick += 1
            if tick % publish_every == 0:
                link_state = self._make_link_state()
                self._link.put(link_state)
                if self.bus is not None:
                    self.bus.publish(link_state)

    def _event(self, level: EventLevel, text: str) -> None:
        event = Event(
            time_s=self.clock.now(), level=level, text=f"radio: {text}", data={"uri": self.uri}
        )
        self.events.append(event)
        logger.log(LOG_LEVEL[level], "%s", event.text)
        if self.bus is not None:
            self.bus.publish(event)


def _settle_block(fut: asyncio.Future, name: str, error: str | None) -> None:
    if fut.done():
        return
    if error is None:
        fut.set_result(None)
    else:
        fut.set_exception(RuntimeError(f"log block {name!r} refused by the drone: {error}"))
