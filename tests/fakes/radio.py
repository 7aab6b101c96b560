"""A fast in-memory radio for tests that need no physics (and so no simulator, no cflib).

It satisfies :class:`groundstation.radio.RadioInterface` and steps the very commander rule
table the real radio steps (:mod:`groundstation.radio.modes`), so its modes, what counts as
flying and what a safe close sends are the real ones. Underneath is :class:`PointFirmware`, a
point drone with the firmware's rules that matter to a ground station: a streamed setpoint
outranks (and stops) the high-level planner until notify-setpoint-stop; without setpoints the
drone levels out (height held) after 0.5 s and its motors stop 2 s after the last one, locking
it if it was flying; an emergency stop locks it. Faults: :meth:`FakeRadio.start_outage`, ridden
out within ``reconnect_window_s`` like the real radio, else lost for good.

``sent`` lists every command as the firmware received it, in order, for assertions.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Literal, Self

import numpy as np
from numpy.typing import NDArray

from groundstation.clock import Clock, MonotonicClock
from groundstation.radio import (
    CommandTimeout,
    FirmwareLocked,
    LinkLost,
    LinkStatus,
    LossReport,
    NotConnected,
    RadioError,
    RadioSettings,
)
from groundstation.radio.modes import (
    STREAMED,
    CommanderAction,
    CommanderEvent,
    CommanderMode,
    is_flying,
    next_mode,
)
from groundstation.radio.settings import FIRMWARE_CUTOFF_S
from groundstation.radio.streams import Latest, stream
from groundstation.records import (
    AttitudeSetpoint,
    BatteryState,
    DroneState,
    Event,
    LinkState,
    PositionSetpoint,
    SupervisorState,
)
from groundstation.vocabulary import EventLevel

Setpoint = PositionSetpoint | AttitudeSetpoint
LEVEL_OUT_S = 0.5
SPEED_MPS = 1.0
FALL_MPS = 3.0
TICK_S = 0.02


class PointFirmware:
    """The drone's side: what it last received and where that drives the motors."""

    def __init__(self, start_z_m: float, flying: bool, ceiling_m: float | None) -> None:
        self.z_m = start_z_m
        self.xy_m = (0.0, 0.0)
        self.vz_mps = 0.0
        self.ceiling_m = ceiling_m
        self.attached = False
        self.locked = False
        self.low_level = False  # a streamed setpoint holds priority
        self.setpoint: Setpoint | None = None
        self.setpoint_s = -math.inf
        self.hl_goal_z_m: float | None = start_z_m if flying else None
        self.motors_on = flying

    def receive(self, setpoint: Setpoint, now_s: float) -> None:
        self.setpoint, self.setpoint_s, self.low_level = setpoint, now_s, True
        self.hl_goal_z_m = None  # preempted: the high-level planner forgets its goal

    def notify_stop(self) -> None:
        self.low_level = False

    def stop_setpoint(self) -> None:
        self.setpoint, self.low_level, self.hl_goal_z_m = None, False, None

    def settle(self) -> None:
        """The radio stopped watching: a drone whose motors are off ends on the floor."""
        if not self.motors_on and not self.attached:
            self.z_m, self.vz_mps = 0.0, 0.0

    def step(self, now_s: float, dt_s: float) -> None:
        goal_z_m = self._goal_z(now_s)
        self.motors_on = goal_z_m is not None
        if self.attached:
            self.vz_mps = 0.0
        elif goal_z_m is None:
            self.vz_mps = -FALL_MPS if self.z_m > 0.0 else 0.0
        else:
            self.vz_mps = max(-SPEED_MPS, min(SPEED_MPS, (goal_z_m - self.z_m) / max(dt_s, 1e-3)))
        self.z_m = max(0.0, self.z_m + self.vz_mps * dt_s)
        if self.ceiling_m is not None and self.z_m >= self.ceiling_m:
            self.z_m, self.attached = self.ceiling_m, True

    def _goal_z(self, now_s: float) -> float | None:
        if self.locked:
            return None
        if not self.low_level:
            return self.hl_goal_z_m
        age_s = now_s - self.setpoint_s
        if age_s > FIRMWARE_CUTOFF_S:  # the watchdog stops the motors (locked if flying)
            self.locked = self.z_m > 0.05 and not self.attached
            self.low_level, self.setpoint = False, None
            return None
        if age_s > LEVEL_OUT_S:
            return self.z_m  # level-out: attitude zero, height held
        sp = self.setpoint
        if isinstance(sp, PositionSetpoint):
            self.xy_m = (sp.x_m, sp.y_m)
            return sp.z_m
        if isinstance(sp, AttitudeSetpoint) and sp.thrust > 0:
            return math.inf  # pushing up (the perch)
        return None


class FakeRadio:
    """``async with FakeRadio(clock=clock, start_z_m=0.6, flying=True) as radio: ...``."""

    def __init__(
        self,
        uri: str = "fake://drone",
        settings: RadioSettings | None = None,
        clock: Clock | None = None,
        *,
        start_z_m: float = 0.0,
        flying: bool = False,
        ceiling_m: float | None = None,
        on_exit: Literal["land", "stop_motors"] = "land",
    ) -> None:
        self.uri = uri
        self.settings = settings or RadioSettings(uri=uri)
        self.clock: Clock = clock or MonotonicClock()
        self.on_exit = on_exit
        self.firmware = PointFirmware(start_z_m, flying, ceiling_m)
        self.mode = CommanderMode.IDLE
        self.sent: list[str] = []
        self.events: deque[Event] = deque(maxlen=200)
        self.params: dict[str, float] = {}
        self.link_lost = asyncio.Event()
        self.link_restored = asyncio.Event()
        self.loss: LossReport | None = None
        self._status = LinkStatus.DISCONNECTED
        self._setpoint: Setpoint | None = None  # what the sender streams
        self._outage_until_s = -math.inf
        self._last_rx_s: float | None = None
        self._sent_times_s: list[float] = []
        self._state = Latest[DroneState]()
        self._battery = Latest[BatteryState]()
        self._supervisor = Latest[SupervisorState]()
        self._link = Latest[LinkState]()
        self._task: asyncio.Task[None] | None = None

    # ---- lifecycle ----------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        await self.close()

    async def connect(self) -> None:
        if self._status != LinkStatus.DISCONNECTED:
            raise RadioError(f"{self.uri}: already connected")
        self._status, self.loss = LinkStatus.UP, None
        self.mode = next_mode(self.mode, CommanderEvent.CONNECTED).mode
        for slot in self._slots():
            slot.reopen()
        self._publish(self.clock.now())
        self.link_lost.clear()
        self.link_restored.set()
        self._task = asyncio.create_task(self._run())
        self._event(EventLevel.INFO, f"connected to {self.uri}")

    async def close(self, perched: bool | None = None) -> None:
        """The real radio's safe close: land (or stop when perched) if flying, then close."""
        if self._status == LinkStatus.DISCONNECTED:
            for slot in self._slots():
                slot.close()
            return
        action = self.on_exit if perched is None else ("stop_motors" if perched else "land")
        try:
            while self._status == LinkStatus.RECONNECTING:
                await self.clock.sleep(TICK_S)
            if self._status == LinkStatus.UP:
                if self.is_flying():
                    await (self.stop_motors() if action == "stop_motors" else self.land())
                elif self.mode in STREAMED:
                    await self.notify_setpoint_stop()
            elif self.is_flying():
                self._event(EventLevel.WARNING, "closing a lost link while flying")
        finally:
            self._status = LinkStatus.DISCONNECTED
            if self._task is not None:
                self._task.cancel()
                await asyncio.wait([self._task])
            self.firmware.settle()
            for slot in self._slots():
                slot.close()

    @property
    def connected(self) -> bool:
        return self._status not in (LinkStatus.DISCONNECTED, LinkStatus.CONNECTING)

    def start_outage(self, duration_s: float) -> None:
        """Nothing gets through either way for ``duration_s`` clock seconds."""
        self._outage_until_s = self.clock.now() + duration_s

    # ---- telemetry --------------------------------------------------------------------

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
        now_s = self.clock.now()
        rate_hz = float(sum(1 for t in self._sent_times_s[-100:] if now_s - 1.0 < t <= now_s))
        age_s = math.inf if self._last_rx_s is None else now_s - self._last_rx_s
        up = self._status == LinkStatus.UP
        return LinkState(now_s, up, 100.0 if up else 0.0, None, None, rate_hz, age_s)

    @property
    def link_status(self) -> LinkStatus:
        return self._status

    @property
    def riding_out(self) -> bool:
        return self._status in (LinkStatus.SILENT, LinkStatus.RECONNECTING)

    def state_estimates(self) -> AsyncIterator[DroneState]:
        return stream(self._state)

    def battery(self) -> AsyncIterator[BatteryState]:
        return stream(self._battery)

    def supervisor(self) -> AsyncIterator[SupervisorState]:
        return stream(self._supervisor)

    def link(self) -> AsyncIterator[LinkState]:
        return stream(self._link)

    @property
    def setpoint_intervals_s(self) -> NDArray[np.float64]:
        times = np.asarray(self._sent_times_s, dtype=float)
        return np.diff(times) if times.size > 1 else np.zeros(0)

    # ---- commands (the same table as the real commander) ---------------------------------

    def is_flying(self) -> bool:
        landed_m = self.settings.landed_height_m
        return is_flying(self.mode, self.supervisor_state, self.state, landed_m)

    def set_setpoint(self, cmd: Setpoint | None) -> None:
        self._require_connected("set a setpoint")
        if self._status == LinkStatus.LOST:
            raise self._lost_error()
        if isinstance(cmd, PositionSetpoint):
            event = CommanderEvent.STREAM_POSITION
        elif isinstance(cmd, AttitudeSetpoint):
            event = CommanderEvent.STREAM_ATTITUDE
        elif cmd is None:
            event = CommanderEvent.PAUSE_STREAM
        else:
            raise TypeError(f"not a setpoint: {type(cmd).__name__}")
        transition = next_mode(self.mode, event)
        if CommanderAction.UNLOCK_THRUST in transition.actions:
            self.sent.append("unlock thrust")
        self._setpoint = cmd
        self.mode = transition.mode

    async def arm(self) -> None:
        await self._ready("arm")
        if self.firmware.locked:
            raise FirmwareLocked(self.uri, "arm")

    async def takeoff(self, height_m: float, duration_s: float, *, wait: bool = True) -> None:
        await self._ready("take off")
        if self.firmware.locked:
            raise FirmwareLocked(self.uri, "take off")
        self._command(CommanderEvent.TAKEOFF, "takeoff")
        self.firmware.hl_goal_z_m = height_m
        if wait:
            await self._until("takeoff", lambda: self.firmware.z_m >= height_m - 0.1, duration_s)

    async def land(
        self, height_m: float = 0.0, duration_s: float = 3.0, *, wait: bool = True
    ) -> None:
        await self._ready("land")
        self._command(CommanderEvent.LAND, "land")
        self.firmware.hl_goal_z_m = height_m
        if wait:
            await self._until("land", lambda: self.firmware.z_m <= height_m + 0.05, duration_s)
            self.sent.append("high-level stop")
            self.firmware.hl_goal_z_m = None
            self.mode = next_mode(self.mode, CommanderEvent.LANDED).mode

    async def stop_motors(self) -> None:
        await self._ready("stop the motors")
        self._command(CommanderEvent.STOP_MOTORS, "stop setpoint")
        self.sent.append("notify setpoint stop")
        self.firmware.stop_setpoint()

    async def notify_setpoint_stop(self, remain_valid_ms: int | None = None) -> None:
        await self._ready("notify setpoint stop")
        self._command(CommanderEvent.NOTIFY_STOP, "notify setpoint stop")

    async def emergency_stop(self) -> None:
        await self._ready("emergency stop")
        self._command(CommanderEvent.EMERGENCY_STOP, "emergency stop")
        self.firmware.locked = True

    async def set_param(self, name: str, value: float) -> None:
        await self._ready(f"set {name}")
        self.params[name] = float(value)

    # ---- plumbing ---------------------------------------------------------------------

    def _command(self, event: CommanderEvent, text: str) -> None:
        transition = next_mode(self.mode, event)
        if CommanderAction.NOTIFY_FIRST in transition.actions:
            self.sent.append("notify setpoint stop")
            self.firmware.notify_stop()
        if CommanderAction.STOP_STREAM in transition.actions:
            self._setpoint = None
        if text == "notify setpoint stop":
            self.firmware.notify_stop()
        self.sent.append(text)
        self.mode = transition.mode

    def _require_connected(self, action: str) -> None:
        if not self.connected:
            raise NotConnected(self.uri, action)

    async def _ready(self, action: str) -> None:
        while True:
            self._require_connected(action)
            if self._status == LinkStatus.UP:
                return
            if self._status == LinkStatus.LOST or self.settings.reconnect_window_s == 0:
                raise self._lost_error()
            await self.clock.sleep(TICK_S)

    def _lost_error(self) -> LinkLost:
        loss = self.loss
        if loss is None:
            return LinkLost(self.uri, None, "link lost")
        return LinkLost(
            self.uri, None, loss.reason, final=True, motors_off_by_s=loss.motors_off_by_s
        )

    async def _until(self, name: str, predicate: Callable[[], bool], duration_s: float) -> None:
        timeout_s = duration_s + self.settings.command_timeout_s
        deadline_s = self.clock.now() + timeout_s
        while not predicate():
            if self._status == LinkStatus.LOST:
                raise self._lost_error()
            if self.clock.now() > deadline_s:
                raise CommandTimeout(self.uri, name, timeout_s)
            await self.clock.sleep(TICK_S)

    def _event(self, level: EventLevel, text: str) -> None:
        self.events.append(Event(self.clock.now(), level, f"radio: {text}", {"uri": self.uri}))

    def _slots(
        self,
    ) -> tuple[
        Latest[DroneState], Latest[BatteryState], Latest[SupervisorState], Latest[LinkState]
    ]:
        return (self._state, self._battery, self._supervisor, self._link)

    # ---- the clock: link, firmware, telemetry --------------------------------------------

    async def _run(self) -> None:
        last_s = self.clock.now()
        while True:
            await self.clock.sleep(TICK_S)
            now_s = self.clock.now()
            link_up = now_s >= self._outage_until_s
            self._link_step(now_s, link_up)
            carried = link_up and self._status == LinkStatus.UP
            if carried and self._setpoint is not None:
                self.firmware.receive(self._setpoint, now_s)
                self._sent_times_s.append(now_s)
            self.firmware.step(now_s, now_s - last_s)
            last_s = now_s
            if carried:
                self._last_rx_s = now_s
                self._publish(now_s)

    def _link_step(self, now_s: float, link_up: bool) -> None:
        window_s = self.settings.reconnect_window_s
        last_s = now_s if self._last_rx_s is None else self._last_rx_s
        if self._status == LinkStatus.UP and not link_up:
            self._status = LinkStatus.RECONNECTING if window_s > 0 else LinkStatus.LOST
            self.link_restored.clear()
            self.link_lost.set()
            self._event(EventLevel.WARNING, "link lost: reconnecting")
            if window_s == 0:
                self._report_loss(now_s, "link lost", last_s)
        elif self._status == LinkStatus.RECONNECTING and link_up:
            self._status = LinkStatus.UP
            self.link_lost.clear()
            self.link_restored.set()
            if self.mode == CommanderMode.STREAMING_ATTITUDE:
                self.sent.append("unlock thrust")
            self.mode = next_mode(self.mode, CommanderEvent.STREAM_RESUMED).mode
            self._event(EventLevel.INFO, f"link restored after {now_s - last_s:.2f} s")
        elif self._status == LinkStatus.RECONNECTING and now_s - last_s > window_s:
            self._setpoint = None
            self.mode = next_mode(self.mode, CommanderEvent.LINK_LOST).mode
            self._status = LinkStatus.LOST
            self._report_loss(now_s, f"no packet for {now_s - last_s:.2f} s", now_s)

    def _report_loss(self, now_s: float, reason: str, stopped_s: float) -> None:
        off_s = stopped_s + FIRMWARE_CUTOFF_S
        self.loss = LossReport(reason, self._last_rx_s, now_s, stopped_s, off_s)
        self._event(EventLevel.ERROR, f"link lost for good ({reason})")

    def _publish(self, now_s: float) -> None:
        fw = self.firmware
        x_m, y_m = fw.xy_m
        self._state.put(DroneState(now_s, x_m, y_m, fw.z_m, 0.0, 0.0, fw.vz_mps, 0.0, 0.0, 0.0))
        self._battery.put(BatteryState(now_s, 3.9, "battery", False))
        ok = not fw.locked
        self._supervisor.put(
            SupervisorState(now_s, ok, ok, True, ok, fw.motors_on, False, fw.locked, False)
        )
        self._link.put(self.link_state)
