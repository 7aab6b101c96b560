"""The commander facet: the one owner of "are the motors driven".

cflib's ``cf.commander`` (streamed setpoints), ``cf.high_level_commander`` and
``cf.supervisor`` (arming, emergency stop) behind one :class:`CommanderMode`, stepped only by
the rule table in :mod:`groundstation.radio.modes`. Every packet leaves from one
:class:`SetpointSender` thread (:mod:`groundstation.radio.jobs`), so the event loop never
blocks on the radio. Firmware facts (docs/radio.md): stopping is "stop setpoint, then
notify-setpoint-stop", which keeps the supervisor out of the locked state; high-level commands
after streaming need a notify first (a streamed setpoint outranks them); the legacy RPYT
commander ignores thrust until it saw a zero.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from groundstation.radio.connection import Connection
from groundstation.radio.context import RadioContext
from groundstation.radio.errors import (
    ArmRejected,
    CommandTimeout,
    FirmwareLocked,
    NotConnected,
    RadioError,
)
from groundstation.radio.jobs import CommandJobs, Job
from groundstation.radio.link_health import LinkStatus
from groundstation.radio.log_blocks import Telemetry
from groundstation.radio.modes import (
    STREAMED,
    CommanderAction,
    CommanderEvent,
    CommanderMode,
    Transition,
    is_flying,
    next_mode,
)
from groundstation.radio.params import Params
from groundstation.radio.sender import Setpoint, SetpointSender
from groundstation.records import AttitudeSetpoint, PositionSetpoint, SupervisorState
from groundstation.vocabulary import EventLevel

logger = logging.getLogger(__name__)

ExitAction = Literal["land", "stop_motors"]

#: After a land's high-level stop: how long (clock s) the logged thrust command may take to
#: show the motors off (the idle high-level commander sends null setpoints every 10 ms).
MOTORS_OFF_WAIT_S = 0.5


class Commander:
    """``radio.commander``: setpoints, takeoff/land, stops, and the mode they leave."""

    def __init__(
        self, ctx: RadioContext, connection: Connection, telemetry: Telemetry, params: Params
    ) -> None:
        self._ctx = ctx
        self._connection = connection
        self._health = connection.health
        self._telemetry = telemetry
        self._params = params
        self.mode = CommanderMode.IDLE
        self.sender: SetpointSender | None = None
        #: What a safe close does if the drone is flying: "land" (high-level land) or
        #: "stop_motors" (the drone is perched: landing would pull it off the ceiling).
        self.on_exit: ExitAction = "land"
        self._jobs = CommandJobs(ctx, connection, lambda: self.sender)
        connection.bind_stream(self)

    def _enter(self, transition: Transition, event: CommanderEvent) -> None:
        if transition.mode != self.mode:
            logger.debug("%s: %s: %s -> %s", self._ctx.uri, event, self.mode, transition.mode)
        self.mode = transition.mode

    # ---- the stream, as the connection drives it (StreamControl) ----------------------------

    def start_stream(self) -> None:
        settings = self._ctx.settings
        self.sender = SetpointSender(
            self._send_streamed, self._ctx.clock, settings.setpoint_rate_hz
        )
        self.sender.start()
        self._params.new_connection()
        self._enter(next_mode(self.mode, CommanderEvent.CONNECTED), CommanderEvent.CONNECTED)

    async def stop_stream(self) -> None:
        if self.sender is not None:
            await asyncio.to_thread(self.sender.stop)

    def hold_stream(self) -> None:
        if self.sender is not None:
            self.sender.hold()

    def resume_stream(self) -> None:
        """A new link answered after an outage: the newest setpoint goes out at once."""
        if self.sender is None:
            return
        transition = next_mode(self.mode, CommanderEvent.STREAM_RESUMED)
        setpoint = self.sender.setpoint
        if CommanderAction.UNLOCK_THRUST in transition.actions and setpoint is not None:
            self.sender.set(setpoint, lead_in=self._unlock_thrust)
        self._enter(transition, CommanderEvent.STREAM_RESUMED)
        self.sender.release()

    def abandon_stream(self) -> None:
        """Lost for good: stop streaming, so the firmware's watchdog ends the flight."""
        if self.sender is not None:
            self.sender.set(None)
        self._enter(next_mode(self.mode, CommanderEvent.LINK_LOST), CommanderEvent.LINK_LOST)

    def streamed_setpoint(self) -> Setpoint | None:
        return self.sender.setpoint if self.sender is not None else None

    def restore_setpoint(self, setpoint: Setpoint) -> None:
        self.set_setpoint(setpoint)

    def setpoint_rate_hz(self, now_s: float) -> float:
        return self.sender.achieved_rate_hz(now_s) if self.sender is not None else 0.0

    @property
    def setpoint_intervals_s(self) -> NDArray[np.float64]:
        """Clock intervals between streamed setpoints so far."""
        return self.sender.intervals_s() if self.sender is not None else np.zeros(0)

    # ---- what the motors do -------------------------------------------------------------------

    def is_flying(self) -> bool:
        """In the air or perched (:func:`groundstation.radio.modes.is_flying`)."""
        return is_flying(
            self.mode,
            self._telemetry.supervisor_state,
            self._telemetry.state,
            self._ctx.settings.landed_height_m,
        )

    # ---- commands -----------------------------------------------------------------------------

    def set_setpoint(self, cmd: PositionSetpoint | AttitudeSetpoint | None) -> None:
        """Stream ``cmd`` (newest wins) at ``setpoint_rate_hz``; None stops streaming.

        None alone leaves the firmware without setpoints: its watchdog levels out after 0.5 s
        and cuts the motors after 2 s (and then locks). To stop on purpose use
        :meth:`stop_motors`, :meth:`land` or :meth:`notify_setpoint_stop`. During an outage
        the newest setpoint waits and goes out as soon as the link is back; once the link is
        lost for good this raises LinkLost.
        """
        self._health.require_connected("set a setpoint")
        if self._health.status == LinkStatus.LOST:
            raise self._health.lost_error()  # given up: nothing reaches the drone any more
        sender = self.sender
        if sender is None:
            raise NotConnected(self._ctx.uri, "set a setpoint")
        if isinstance(cmd, PositionSetpoint):
            event = CommanderEvent.STREAM_POSITION
        elif isinstance(cmd, AttitudeSetpoint):
            event = CommanderEvent.STREAM_ATTITUDE
        elif cmd is None:
            event = CommanderEvent.PAUSE_STREAM
        else:
            raise TypeError(
                f"set_setpoint takes a PositionSetpoint, AttitudeSetpoint or None, "
                f"not {type(cmd).__name__}"
            )
        transition = next_mode(self.mode, event)
        unlock = CommanderAction.UNLOCK_THRUST in transition.actions
        sender.set(cmd, lead_in=self._unlock_thrust if unlock else None)
        self._enter(transition, event)

    async def arm(self) -> None:
        """Arm the supervisor (a Crazyflie 2.1 usually auto-arms) and release the thrust lock."""
        await self._health.ready("arm")
        sup = await self._telemetry.fresh_supervisor("read the supervisor")
        uri = self._ctx.uri
        if sup.locked:
            raise FirmwareLocked(uri, "arm")
        if sup.crashed:
            raise ArmRejected(uri, "the supervisor reports a crash; recover or restart it")
        if sup.tumbled:
            raise ArmRejected(uri, "the drone is tumbled (upside down)")
        if not sup.armed:
            if not sup.can_arm:
                raise ArmRejected(
                    uri,
                    "the supervisor cannot arm (pre-flight checks not passed: level "
                    "surface, sensors calibrated, battery)",
                )
            await self._jobs.run("arm", lambda cf: cf.supervisor.send_arming_request(True))
            try:
                await self._jobs.wait_for(
                    "arm", _armed(self._telemetry), self._ctx.settings.command_timeout_s
                )
            except CommandTimeout as exc:
                raise ArmRejected(
                    uri, f"not armed {exc.timeout_s:.1f} s after the request"
                ) from exc
        if not self.is_flying():
            # The legacy RPYT commander starts thrust-locked until it sees a zero thrust;
            # notify-stop right after so the zero setpoint does not hold priority.
            remain_ms = self._ctx.settings.notify_remain_valid_ms

            def unlock(cf: Any) -> None:
                cf.commander.send_setpoint(0.0, 0.0, 0.0, 0)
                cf.commander.send_notify_setpoint_stop(remain_ms)

            await self._jobs.run("unlock thrust", unlock)

    async def stop_motors(self) -> None:
        """Stop setpoint, then notify-setpoint-stop: motors off, firmware not locked."""
        self._health.require_connected("stop the motors")
        remain_ms = self._ctx.settings.notify_remain_valid_ms

        def stop(cf: Any) -> None:
            cf.commander.send_stop_setpoint()
            cf.commander.send_notify_setpoint_stop(remain_ms)

        await self._command(CommanderEvent.STOP_MOTORS, "stop motors", stop)

    async def notify_setpoint_stop(self, remain_valid_ms: int | None = None) -> None:
        """Stop streaming and hand priority back (to the high-level commander).

        The last streamed setpoint stays valid ``remain_valid_ms`` (default
        ``notify_remain_valid_ms``) so the high-level commander has time to take over before
        the firmware's watchdog counts the silence.
        """
        self._health.require_connected("notify setpoint stop")
        remain_ms = (
            self._ctx.settings.notify_remain_valid_ms
            if remain_valid_ms is None
            else remain_valid_ms
        )
        await self._command(
            CommanderEvent.NOTIFY_STOP,
            "notify setpoint stop",
            lambda cf: cf.commander.send_notify_setpoint_stop(remain_ms),
        )

    async def takeoff(self, height_m: float, duration_s: float, *, wait: bool = True) -> None:
        """High-level takeoff to ``height_m`` (absolute) in ``duration_s``; waits until there."""
        await self._health.ready("take off")
        self._check_not_locked("take off")
        await self._params.ensure_high_level()
        await self._command(
            CommanderEvent.TAKEOFF,
            "takeoff",
            lambda cf: cf.high_level_commander.takeoff(height_m, duration_s),
        )
        if wait:
            tol_m = self._ctx.settings.takeoff_tolerance_m
            telemetry = self._telemetry

            def there() -> bool:
                state = telemetry.state
                return state is not None and state.z_m >= height_m - tol_m

            await self._jobs.wait_for(
                f"takeoff to {height_m:.2f} m",
                there,
                duration_s + self._ctx.settings.command_timeout_s,
                detail=self._height_detail,
            )

    async def land(
        self, height_m: float = 0.0, duration_s: float = 3.0, *, wait: bool = True
    ) -> None:
        """High-level land to ``height_m`` in ``duration_s``; waits until landed, then idles it
        and returns once the motors are seen off (see :meth:`_confirm_motors_off`)."""
        await self._health.ready("land")
        await self._params.ensure_high_level()
        await self._command(
            CommanderEvent.LAND,
            "land",
            lambda cf: cf.high_level_commander.land(height_m, duration_s),
        )
        if not wait:
            return
        limit_m = height_m + self._ctx.settings.landed_height_m
        telemetry = self._telemetry

        def landed() -> bool:
            state = telemetry.state
            return state is not None and state.z_m <= limit_m and abs(state.vz_mps) < 0.2

        await self._jobs.wait_for(
            f"land to {height_m:.2f} m",
            landed,
            duration_s + self._ctx.settings.command_timeout_s,
            detail=self._height_detail,
        )
        await self._jobs.run("high-level stop", lambda cf: cf.high_level_commander.stop())
        if await self._confirm_motors_off():
            self._enter(next_mode(self.mode, CommanderEvent.LANDED), CommanderEvent.LANDED)

    def _motors_seen_off(self) -> bool:
        """The logged thrust command is 0 (or nothing is logged, so nothing can be seen)."""
        state = self._telemetry.state
        return state is None or state.thrust_cmd is None or state.thrust_cmd == 0

    async def _wait_motors_off(self, after: str) -> bool:
        """Wait up to MOTORS_OFF_WAIT_S for the motors to be seen off: True if they were."""
        try:
            what = f"the motors off after the {after}"
            await self._jobs.wait_for(what, self._motors_seen_off, MOTORS_OFF_WAIT_S)
            return True
        except CommandTimeout:
            return False

    async def _stop_and_confirm(self) -> None:
        """A stop setpoint, waited for like the rest; an error event if still not off."""
        await self.stop_motors()
        if not await self._wait_motors_off("stop"):
            self._ctx.event(EventLevel.ERROR, "the motors were not seen off after the stop")

    async def _confirm_motors_off(self) -> bool:
        """Down after a land: wait until the logged thrust command is 0, so that "landed"
        means the firmware has the motors off before anything closes the link (a close may
        drop its last packet). Not off in time: a stop setpoint, on the floor, does it, and is
        waited for the same way (False: the mode is then MOTORS_STOPPED). Without a thrust log
        nothing can be seen: True."""
        if await self._wait_motors_off("land"):
            return True
        self._ctx.event(
            EventLevel.WARNING, "the motors still ran after the land: stop setpoint sent"
        )
        await self._stop_and_confirm()
        return False

    async def _confirm_stopped(self) -> None:
        """Perched exit: wait until the logged thrust command is 0 before the link closes (a
        close may drop the stop's packets, and the firmware's watchdog would then lock it);
        not off in time: the stop is sent once more and waited for the same way."""
        if not await self._wait_motors_off("stop"):
            await self._stop_and_confirm()

    async def emergency_stop(self) -> None:
        """Cut the motors now (supervisor emergency stop; the firmware then needs a restart)."""
        self._health.require_connected("emergency stop")
        await self._command(
            CommanderEvent.EMERGENCY_STOP,
            "emergency stop",
            lambda cf: cf.supervisor.send_emergency_stop(),
            urgent=True,
        )
        self._ctx.event(EventLevel.WARNING, "emergency stop sent")

    async def make_safe(self, action: ExitAction) -> None:
        """Before the link closes: land (or stop the motors) if flying, hand priority back if
        streaming; after a ride-out that failed, say that the firmware's watchdog takes over."""
        health = self._health
        if health.riding_out:
            try:
                await health.ready("close safely")
            except RadioError:
                pass  # lost for good: handled below
        if health.can_send:
            if self.is_flying():
                if action == "stop_motors":
                    await self.stop_motors()
                    await self._confirm_stopped()
                else:
                    # If landing fails (timeout) the high-level land goes on on board
                    # without the link; cutting the motors here could drop the drone.
                    await self.land()
            elif self.mode in STREAMED:
                await self.notify_setpoint_stop()
        elif self.is_flying():
            self._ctx.event(
                EventLevel.WARNING,
                "closing a lost link while flying: the firmware watchdog levels out after "
                "0.5 s and cuts the motors after 2 s",
            )

    # ---- plumbing -----------------------------------------------------------------------------

    async def _command(
        self, event: CommanderEvent, name: str, job: Job, *, urgent: bool = False
    ) -> None:
        """Send ``job`` with what the table says it needs; the mode changes once it is sent."""
        transition = next_mode(self.mode, event)
        actions = transition.actions
        remain_ms = self._ctx.settings.notify_remain_valid_ms

        def run(cf: Any) -> None:
            if CommanderAction.NOTIFY_FIRST in actions:
                cf.commander.send_notify_setpoint_stop(remain_ms)
            job(cf)

        clear = CommanderAction.STOP_STREAM in actions
        try:
            await self._jobs.run(name, run, clear_setpoint=clear, urgent=urgent)
        except BaseException:
            if clear:  # the stream stopped although the command may not have been sent
                self._enter(next_mode(self.mode, CommanderEvent.PAUSE_STREAM), event)
            raise
        self._enter(transition, event)

    def _check_not_locked(self, action: str) -> None:
        sup = self._telemetry.supervisor_state
        if sup is not None and sup.locked:
            raise FirmwareLocked(self._ctx.uri, action)

    def _height_detail(self) -> str:
        state = self._telemetry.state
        return f"z={state.z_m:.2f} m" if state is not None else "no state estimate"

    def _unlock_thrust(self) -> None:
        """Sender thread: the zero-thrust RPYT packet that releases the legacy thrust lock."""
        self._connection.crazyflie.commander.send_setpoint(0.0, 0.0, 0.0, 0)

    def _send_streamed(self, setpoint: Setpoint) -> None:
        """Sender thread: one streamed setpoint through cflib's commander."""
        commander = self._connection.crazyflie.commander
        if isinstance(setpoint, PositionSetpoint):
            commander.send_position_setpoint(
                setpoint.x_m, setpoint.y_m, setpoint.z_m, setpoint.yaw_deg
            )
        else:
            # cflib's send_setpoint takes the right-handed pitch and negates it on the wire
            # for the firmware's legacy stabilizer; records.AttitudeSetpoint is right-handed.
            commander.send_setpoint(
                setpoint.roll_deg,
                setpoint.pitch_deg,
                setpoint.yaw_rate_dps,
                int(max(0, min(0xFFFF, setpoint.thrust))),
            )


def _armed(telemetry: Telemetry) -> Callable[[], bool]:
    def armed() -> bool:
        sup: SupervisorState | None = telemetry.supervisor_state
        return bool(sup is not None and sup.armed)

    return armed
