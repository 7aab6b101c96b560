"""The ground station's radio: cflib's real ``Crazyflie`` with an asyncio face, as facets.

One code path for real flights and dry runs: a ``radio://`` URI goes to the Crazyradio, a
``sim://`` URI to whatever cflib driver the composition layer installed for it (the simulated
Crazyflie below cflib). The radio itself knows only cflib.

Like cflib's ``cf.commander`` / ``cf.param`` / ``cf.log`` and MAVSDK's ``drone.action`` /
``drone.telemetry``, the work is split into facets over one link, and :class:`Radio` is a thin
facade holding them:

- ``radio.connection``: connect, teardown, reconnect, the link watchdog, riding out outages,
  link statistics (:mod:`~groundstation.radio.connection`);
- ``radio.telemetry``: the log blocks and the latest-value streams
  (:mod:`~groundstation.radio.log_blocks`);
- ``radio.commander``: setpoints, high-level commands, stops, and the one mode that says
  whether the motors are driven (:mod:`~groundstation.radio.commander`,
  :mod:`~groundstation.radio.modes`);
- ``radio.params``: parameter writes (:mod:`~groundstation.radio.params`);
- ``radio.extpos``: external position and pose for the drone's estimator, e.g. from motion
  capture (:mod:`~groundstation.radio.extpos`).

The methods below are today's public surface, each a one-line delegation (docs/radio.md).
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import AsyncIterator
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from groundstation.clock import Clock, MonotonicClock
from groundstation.radio import drivers
from groundstation.radio.commander import Commander, ExitAction
from groundstation.radio.connection import Connection
from groundstation.radio.context import Publisher, RadioContext, RadioStats
from groundstation.radio.errors import RadioError
from groundstation.radio.extpos import ExternalPose
from groundstation.radio.link_health import LinkStatus, LossReport
from groundstation.radio.log_blocks import Telemetry
from groundstation.radio.modes import CommanderMode
from groundstation.radio.params import Params
from groundstation.radio.sender import SetpointSender
from groundstation.radio.settings import RadioSettings
from groundstation.radio.telemetry import LogVariable
from groundstation.records import (
    AttitudeSetpoint,
    BatteryState,
    DroneState,
    Event,
    LinkState,
    PositionSetpoint,
    SupervisorState,
)

__all__ = ["ExitAction", "Radio", "RadioStats"]

logger = logging.getLogger(__name__)


class Radio:
    """``async with Radio(uri, settings, clock) as radio:`` connects; leaving it closes safely."""

    def __init__(
        self,
        uri: str | None = None,
        settings: RadioSettings | None = None,
        clock: Clock | None = None,
        *,
        bus: Publisher | None = None,
        on_exit: ExitAction = "land",
    ):
        settings = settings or RadioSettings()
        self._ctx = RadioContext(uri or settings.uri, settings, clock or MonotonicClock(), bus)
        self.telemetry = Telemetry(self._ctx)
        self.connection = Connection(self._ctx, self.telemetry)
        self.params = Params(self._ctx, self.connection)
        self.commander = Commander(self._ctx, self.connection, self.telemetry, self.params)
        self.commander.on_exit = on_exit
        self.extpos = ExternalPose(self._ctx, self.connection)

    # ---- identity and shared plumbing ---------------------------------------------------

    @property
    def uri(self) -> str:
        return self._ctx.uri

    @property
    def settings(self) -> RadioSettings:
        return self._ctx.settings

    @property
    def clock(self) -> Clock:
        return self._ctx.clock

    @property
    def bus(self) -> Publisher | None:
        return self._ctx.bus

    @property
    def stats(self) -> RadioStats:
        return self._ctx.stats

    @property
    def events(self) -> deque[Event]:
        return self._ctx.events

    @property
    def on_exit(self) -> ExitAction:
        """What a safe close does if the drone is flying: "land", or "stop_motors" (perched)."""
        return self.commander.on_exit

    @on_exit.setter
    def on_exit(self, action: ExitAction) -> None:
        self.commander.on_exit = action

    @staticmethod
    async def scan(address: int | None = None, include_sim: bool = True) -> list[str]:
        """URIs of every reachable Crazyflie, over the drivers cflib has (``sim://`` worlds
        only when the composition layer installed the simulator's driver)."""
        return await asyncio.to_thread(drivers.scan, address, include_sim)

    # ---- lifecycle (connection) ---------------------------------------------------------------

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

    async def connect(self) -> None:
        """Open the link, load (or download) the TOCs, start the log blocks and the stream."""
        await self.connection.connect()

    async def close(self, perched: bool | None = None) -> None:
        """Safe close: land (or stop motors if ``perched``) when flying, then close the link."""
        if not self.connection.connected:
            self.telemetry.close_streams()  # e.g. after a failed reconnect: readers must not hang
            return
        action: ExitAction = (
            self.on_exit if perched is None else ("stop_motors" if perched else "land")
        )
        try:
            await self.commander.make_safe(action)
        finally:
            await self.connection.teardown()

    async def reconnect(self, timeout_s: float | None = None, retry_every_s: float = 0.25) -> None:
        await self.connection.reconnect(timeout_s, retry_every_s)

    @property
    def connected(self) -> bool:
        return self.connection.connected

    @property
    def crazyflie(self) -> Any:
        """The underlying ``cflib.crazyflie.Crazyflie`` (for what the facets do not cover)."""
        return self.connection.crazyflie

    @property
    def link_lost(self) -> asyncio.Event:
        return self.connection.health.link_lost

    @property
    def link_restored(self) -> asyncio.Event:
        return self.connection.health.link_restored

    @property
    def link_status(self) -> LinkStatus:
        return self.connection.health.status

    @property
    def riding_out(self) -> bool:
        """An outage is being ridden out (silent, or reconnecting within the window)."""
        return self.connection.health.riding_out

    @property
    def loss(self) -> LossReport | None:
        return self.connection.health.loss

    # ---- telemetry ------------------------------------------------------------------------------

    @property
    def state(self) -> DroneState | None:
        return self.telemetry.state

    @property
    def battery_state(self) -> BatteryState | None:
        return self.telemetry.battery_state

    @property
    def supervisor_state(self) -> SupervisorState | None:
        return self.telemetry.supervisor_state

    @property
    def link_state(self) -> LinkState:
        """The link as of now (computed on access; the stream publishes it about 10 Hz)."""
        return self.connection.link_state()

    async def sample_log(
        self, variables: tuple[tuple[str, str], ...], duration_s: float, rate_hz: float = 10.0
    ) -> list[dict[str, float]]:
        """Samples of firmware log variables ``(name, cflib type)`` over ``duration_s``."""
        await self.connection.health.ready("sample the log")
        session = self.connection.session
        if session is None:
            raise self.connection.health.lost_error()
        wanted = tuple(LogVariable(name, fetch_as) for name, fetch_as in variables)
        return await self.telemetry.sample(session.cf, wanted, duration_s, rate_hz)

    def state_estimates(self) -> AsyncIterator[DroneState]:
        return self.telemetry.state_estimates()

    def battery(self) -> AsyncIterator[BatteryState]:
        return self.telemetry.battery()

    def supervisor(self) -> AsyncIterator[SupervisorState]:
        return self.telemetry.supervisor()

    def link(self) -> AsyncIterator[LinkState]:
        return self.telemetry.link()

    # ---- commander ------------------------------------------------------------------------------

    @property
    def mode(self) -> CommanderMode:
        return self.commander.mode

    def is_flying(self) -> bool:
        return self.commander.is_flying()

    @property
    def setpoint_intervals_s(self) -> NDArray[np.float64]:
        return self.commander.setpoint_intervals_s

    @property
    def sender(self) -> SetpointSender | None:
        return self.commander.sender

    def set_setpoint(self, cmd: PositionSetpoint | AttitudeSetpoint | None) -> None:
        self.commander.set_setpoint(cmd)

    async def arm(self) -> None:
        await self.commander.arm()

    async def takeoff(self, height_m: float, duration_s: float, *, wait: bool = True) -> None:
        await self.commander.takeoff(height_m, duration_s, wait=wait)

    async def land(
        self, height_m: float = 0.0, duration_s: float = 3.0, *, wait: bool = True
    ) -> None:
        await self.commander.land(height_m, duration_s, wait=wait)

    async def stop_motors(self) -> None:
        await self.commander.stop_motors()

    async def notify_setpoint_stop(self, remain_valid_ms: int | None = None) -> None:
        await self.commander.notify_setpoint_stop(remain_valid_ms)

    async def emergency_stop(self) -> None:
        await self.commander.emergency_stop()

    # ---- params ----------------------------------------------------------------------------------

    async def set_param(self, name: str, value: float) -> None:
        await self.params.set(name, value)

    async def get_param(self, name: str) -> float | None:
        return await self.params.get(name)

    @property
    def protocol_version(self) -> int | None:
        """The firmware's CRTP protocol version from the connect handshake (None: unknown)."""
        session = self.connection.session
        if session is None or not self.connected:
            return None
        version = session.cf.platform.get_protocol_version()
        return int(version) if isinstance(version, int) and version >= 0 else None
