"""The telemetry facet: the three log blocks on the current link and the latest-value streams.

Log blocks are started on every new link (a connect, or a reconnect that rides out an
outage) and feed the same slots, so a reader's ``async for`` goes on across a ride-out and ends
only when the radio closes. Each cflib callback stamps the pipeline clock on arrival and hands
the decoded record to the loop (``RadioContext.threadsafe``); nothing else runs on cflib's
threads. What is logged and how it is decoded is in :mod:`groundstation.radio.telemetry`.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Any

from cflib.crazyflie.log import LogConfig

from groundstation.radio import telemetry
from groundstation.radio.context import RadioContext
from groundstation.radio.errors import CommandTimeout, LogConfigError, NotConnected
from groundstation.radio.streams import Latest, stream
from groundstation.records import BatteryState, DroneState, LinkState, SupervisorState
from groundstation.vocabulary import EventLevel

logger = logging.getLogger(__name__)

LogCallback = Callable[[int, dict[str, float], Any], None]


class Telemetry:
    """State estimate, battery, supervisor and link streams (cf.log behind asyncio)."""

    def __init__(self, ctx: RadioContext) -> None:
        self._ctx = ctx
        self.state_slot = Latest[DroneState]()
        self.battery_slot = Latest[BatteryState]()
        self.supervisor_slot = Latest[SupervisorState]()
        self.link_slot = Latest[LinkState]()
        self.pose_times_s: deque[float] = deque(maxlen=256)  # link quality without radio stats
        self._configs: list[Any] = []
        self._velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # cflib thread writes
        self._thrust_cmd: float | None = None  # controller.actuatorThrust, same thread
        self._battery_low_reported = False

    # ---- latest values and streams ---------------------------------------------------------

    @property
    def state(self) -> DroneState | None:
        return self.state_slot.value

    @property
    def battery_state(self) -> BatteryState | None:
        return self.battery_slot.value

    @property
    def supervisor_state(self) -> SupervisorState | None:
        return self.supervisor_slot.value

    def state_estimates(self) -> AsyncIterator[DroneState]:
        """Every new state estimate (a slow reader skips to the newest); ends at close."""
        return stream(self.state_slot)

    def battery(self) -> AsyncIterator[BatteryState]:
        return stream(self.battery_slot)

    def supervisor(self) -> AsyncIterator[SupervisorState]:
        return stream(self.supervisor_slot)

    def link(self) -> AsyncIterator[LinkState]:
        """Link state about 10 times a clock second, and at once on loss and recovery."""
        return stream(self.link_slot)

    def put_link(self, link_state: LinkState) -> None:
        self.link_slot.put(link_state)
        self._ctx.publish(link_state)

    def reopen_streams(self) -> None:
        for slot in self._slots():
            slot.reopen()

    def close_streams(self) -> None:
        """Every reader's ``async for`` ends (after a close, or a connect that failed)."""
        for slot in self._slots():
            slot.close()

    def _slots(self) -> tuple[Latest[Any], ...]:
        return (self.state_slot, self.battery_slot, self.supervisor_slot, self.link_slot)

    async def fresh_supervisor(self, action: str) -> SupervisorState:
        """A supervisor sample received after this call (so arm decides on current bits)."""
        settings = self._ctx.settings
        seen = self.supervisor_slot.version
        try:
            async with asyncio.timeout(self._ctx.wall(settings.command_timeout_s)):
                item = await self.supervisor_slot.next(seen)
        except TimeoutError:
            raise CommandTimeout(
                self._ctx.uri,
                "read supervisor",
                settings.command_timeout_s,
                "no supervisor.info log data",
            ) from None
        if item is None:
            raise NotConnected(self._ctx.uri, action)
        return item[0]

    # ---- log blocks ------------------------------------------------------------------------

    async def start(self, cf: Any) -> None:
        """Start the pose, velocity and status blocks on ``cf``; returns once fresh samples of
        this link arrived (so ``state`` and ``supervisor_state`` describe it)."""
        settings = self._ctx.settings
        self.detach()
        self.reopen_streams()
        blocks: tuple[tuple[str, tuple[telemetry.LogVariable, ...], float, LogCallback], ...] = (
            ("pose", telemetry.POSE_VARIABLES, settings.telemetry_rate_hz, self._on_pose),
            (
                "velocity",
                telemetry.VELOCITY_VARIABLES,
                settings.telemetry_rate_hz,
                self._on_velocity,
            ),
            ("status", telemetry.STATUS_VARIABLES, settings.status_rate_hz, self._on_status),
        )
        loop = asyncio.get_running_loop()
        state_version, supervisor_version = self.state_slot.version, self.supervisor_slot.version
        started: list[asyncio.Future[None]] = []
        for name, variables, rate_hz, callback in blocks:
            config = LogConfig(name=name, period_in_ms=telemetry.period_ms(rate_hz))
            for var in variables:
                config.add_variable(var.name, var.fetch_as)
            try:
                cf.log.add_config(config)
            except (KeyError, AttributeError) as exc:
                raise LogConfigError(self._ctx.uri, f"block {name!r}: {exc}") from exc
            fut: asyncio.Future[None] = loop.create_future()
            started.append(fut)
            config.data_received_cb.add_callback(callback)
            self._watch_start(config, fut, name)
            self._configs.append(config)
            config.start()
        try:
            async with asyncio.timeout(self._ctx.wall(settings.command_timeout_s) + 1.0):
                for fut in started:
                    await fut
                await self.state_slot.next(state_version)
                await self.supervisor_slot.next(supervisor_version)
        except TimeoutError:
            raise LogConfigError(
                self._ctx.uri,
                f"log blocks did not start or send data within {settings.command_timeout_s:.1f} s",
            ) from None
        except RuntimeError as exc:
            raise LogConfigError(self._ctx.uri, str(exc)) from exc
        finally:
            for fut in started:
                if fut.done() and not fut.cancelled():
                    fut.exception()  # a refusal after the first one is not "never retrieved"

    async def sample(
        self,
        cf: Any,
        variables: tuple[telemetry.LogVariable, ...],
        duration_s: float,
        rate_hz: float,
    ) -> list[dict[str, float]]:
        """Every sample of a one-off log block of ``variables`` over ``duration_s`` clock seconds
        (for what the three standing blocks do not log, e.g. a preflight's firmware variables).

        The block is deleted afterwards; LogConfigError if the drone lacks a variable or refuses
        the block.
        """
        ctx = self._ctx
        config = LogConfig(name="sample", period_in_ms=telemetry.period_ms(rate_hz))
        for var in variables:
            config.add_variable(var.name, var.fetch_as)
        try:
            cf.log.add_config(config)
        except (KeyError, AttributeError) as exc:
            raise LogConfigError(ctx.uri, f"sample block: {exc}") from exc
        samples: list[dict[str, float]] = []
        started: asyncio.Future[None] = asyncio.get_running_loop().create_future()

        def on_data(_timestamp: int, data: dict[str, float], _config: Any) -> None:
            ctx.threadsafe(samples.append, dict(data))

        config.data_received_cb.add_callback(on_data)
        self._watch_start(config, started, "sample")
        try:
            config.start()
            try:
                async with asyncio.timeout(ctx.wall(ctx.settings.command_timeout_s)):
                    await started
            except TimeoutError:
                raise LogConfigError(ctx.uri, "sample block did not start") from None
            except RuntimeError as exc:
                raise LogConfigError(ctx.uri, str(exc)) from exc
            await ctx.clock.sleep(duration_s)
        finally:
            config.data_received_cb.callbacks.clear()
            try:
                await asyncio.to_thread(config.delete)
            except Exception as exc:  # noqa: BLE001 - a link gone meanwhile: nothing to delete
                logger.debug("%s: deleting the sample block: %s", ctx.uri, exc)
        return list(samples)

    def _watch_start(self, config: Any, fut: asyncio.Future[None], name: str) -> None:
        # cflib calls started_cb(config, True) on success but (Log, False) on a start error,
        # and error_cb(config, message) when the drone refuses the block.
        ctx = self._ctx
        config.started_cb.add_callback(
            lambda _who, ok: ctx.threadsafe(
                _settle_block, fut, name, None if ok else "start refused"
            )
        )
        config.error_cb.add_callback(
            lambda _conf, msg: ctx.threadsafe(_settle_block, fut, name, str(msg))
        )

    def detach(self) -> None:
        """Forget the blocks of the previous link (its late samples must not be published)."""
        for config in self._configs:
            config.data_received_cb.callbacks.clear()
        self._configs = []

    # ---- cflib threads -----------------------------------------------------------------------

    def _on_velocity(self, timestamp: int, data: dict[str, float], config: Any) -> None:
        try:
            self._velocity_mps = telemetry.decode_velocity(data)
            self._thrust_cmd = telemetry.decode_thrust(data)
        except (KeyError, TypeError, ValueError) as exc:
            logger.warning("%s: bad velocity log data %r: %s", self._ctx.uri, data, exc)

    def _on_pose(self, timestamp: int, data: dict[str, float], config: Any) -> None:
        now_s = self._ctx.clock.now()
        try:
            state = telemetry.decode_pose(data, now_s, self._velocity_mps, self._thrust_cmd)
        except (KeyError, TypeError, ValueError) as exc:
            logger.warning("%s: bad pose log data %r: %s", self._ctx.uri, data, exc)
            return
        self._ctx.threadsafe(self._publish_pose, state)

    def _on_status(self, timestamp: int, data: dict[str, float], config: Any) -> None:
        now_s = self._ctx.clock.now()
        try:
            battery, supervisor = telemetry.decode_status(
                data, now_s, self._ctx.settings.low_battery_v
            )
        except (KeyError, TypeError, ValueError) as exc:
            logger.warning("%s: bad status log data %r: %s", self._ctx.uri, data, exc)
            return
        self._ctx.threadsafe(self._publish_status, battery, supervisor)

    # ---- event loop ---------------------------------------------------------------------------

    def _publish_pose(self, state: DroneState) -> None:
        self._ctx.stats.pose_records += 1
        self.pose_times_s.append(state.time_s)
        self.state_slot.put(state)
        self._ctx.publish(state)

    def _publish_status(self, battery: BatteryState, supervisor: SupervisorState) -> None:
        self._ctx.stats.status_records += 1
        previous = self.supervisor_slot.value
        self.battery_slot.put(battery)
        self.supervisor_slot.put(supervisor)
        self._ctx.publish(battery)
        self._ctx.publish(supervisor)
        if supervisor.locked and (previous is None or not previous.locked):
            self._ctx.event(EventLevel.ERROR, "the Crazyflie reports the locked state: restart it")
        if battery.low and not self._battery_low_reported:
            self._battery_low_reported = True
            self._ctx.event(
                EventLevel.WARNING,
                f"battery low: {battery.voltage_v:.2f} V ({battery.power_state})",
            )


def _settle_block(fut: asyncio.Future[None], name: str, error: str | None) -> None:
    if fut.done():
        return
    if error is None:
        fut.set_result(None)
    else:
        fut.set_exception(RuntimeError(f"log block {name!r} refused by the drone: {error}"))
