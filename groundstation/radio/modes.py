"""Who drives the motors: the commander's modes and the one rule table that moves between them.

The ground station reaches the Crazyflie's motors through three firmware paths: streamed
low-level setpoints (position, or legacy roll/pitch/yaw-rate/thrust), the onboard high-level
commander (takeoff, land), and the stops (stop setpoint + notify-setpoint-stop, the supervisor's
emergency stop). Which of them holds the motors decides what a safe close must send, whether a
high-level command needs a notify-setpoint-stop first (a streamed setpoint outranks it), and
whether an attitude stream must first release the legacy commander's thrust lock.

That knowledge is one pure table, :data:`RULES`: ``(event, from modes) -> (mode, actions)``.
The real :class:`~groundstation.radio.commander.Commander` and the test fake both step it with
:func:`next_mode`, and tests read it, so "are the motors driven" has exactly one answer
(:func:`motors_driven`). The firmware facts behind the rules are in docs/radio.md.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass

from groundstation.records import DroneState, SupervisorState


class CommanderMode(enum.StrEnum):
    """What the ground station last told the firmware to do with the motors."""

    #: Nothing commanded: on the ground, or handed back to a high-level commander that is idle
    #: (a streamed setpoint stops the HL planner, so a notify after streaming idles the motors).
    IDLE = "idle"
    #: Position setpoints streamed by the sender thread (low-level commander priority).
    STREAMING_POSITION = "streaming position"
    #: Attitude (legacy RPYT) setpoints streamed by the sender thread.
    STREAMING_ATTITUDE = "streaming attitude"
    #: The stream was stopped without notify-setpoint-stop: the firmware's watchdog counts
    #: (level-out after 0.5 s, motors off and locked after 2 s).
    STREAM_PAUSED = "stream paused"
    #: The onboard high-level commander flies: takeoff, hover at its goal, landing.
    HIGH_LEVEL = "high level"
    #: Stop setpoint + notify-setpoint-stop sent: motors off on purpose (perched, or down).
    MOTORS_STOPPED = "motors stopped"
    #: Supervisor emergency stop sent: motors off, the firmware locked until restarted.
    EMERGENCY_STOPPED = "emergency stopped"
    #: The link was lost for good: nothing is streamed any more, the firmware's watchdog levels
    #: the drone out and stops its motors 2 s after the last setpoint it received.
    LINK_LOST = "link lost"


class CommanderEvent(enum.StrEnum):
    """What happens to the commander: a call of the radio's API, or the link."""

    CONNECTED = "connected"  # a fresh connect() (not a ride-out reconnect)
    STREAM_POSITION = "stream position"  # set_setpoint(PositionSetpoint)
    STREAM_ATTITUDE = "stream attitude"  # set_setpoint(AttitudeSetpoint)
    PAUSE_STREAM = "pause stream"  # set_setpoint(None)
    NOTIFY_STOP = "notify stop"  # notify_setpoint_stop()
    TAKEOFF = "takeoff"
    LAND = "land"  # the high-level land was sent
    LANDED = "landed"  # land(wait=True) saw the drone down and idled the HL commander
    STOP_MOTORS = "stop motors"
    EMERGENCY_STOP = "emergency stop"
    STREAM_RESUMED = "stream resumed"  # a ride-out reconnect answered: streaming starts again
    LINK_LOST = "link lost"  # the ride-out window passed (lost for good)


class CommanderAction(enum.Flag):
    """Packets a transition needs besides the command itself."""

    NONE = 0
    #: Stop streaming (atomically with queueing the command: no setpoint can follow it).
    STOP_STREAM = enum.auto()
    #: Send notify-setpoint-stop before the command: a streamed setpoint outranks the
    #: high-level commander until the firmware is told the stream ended.
    NOTIFY_FIRST = enum.auto()
    #: Send one zero-thrust RPYT setpoint back to back before the next attitude setpoint: the
    #: legacy commander ignores thrust until it has seen a zero (and locks again whenever the
    #: commander went idle, e.g. after a level-out).
    UNLOCK_THRUST = enum.auto()


M = CommanderMode
E = CommanderEvent
A = CommanderAction

ANY: frozenset[CommanderMode] = frozenset(CommanderMode)
#: Modes in which low-level setpoints were streamed and no notify-setpoint-stop followed.
STREAMED: frozenset[CommanderMode] = frozenset(
    {M.STREAMING_POSITION, M.STREAMING_ATTITUDE, M.STREAM_PAUSED}
)
#: Modes in which the motors are driven by what the ground station commanded.
MOTORS_DRIVEN: frozenset[CommanderMode] = STREAMED | {M.HIGH_LEVEL}
#: Modes in which the motors were stopped on purpose (a safe close sends nothing more).
STOPPED: frozenset[CommanderMode] = frozenset({M.MOTORS_STOPPED, M.EMERGENCY_STOPPED})


@dataclass(frozen=True, slots=True)
class Rule:
    """``event`` in one of ``from_modes`` goes to ``to`` (None: stays) and needs ``actions``."""

    event: CommanderEvent
    from_modes: frozenset[CommanderMode]
    to: CommanderMode | None
    actions: CommanderAction = A.NONE


@dataclass(frozen=True, slots=True)
class Transition:
    mode: CommanderMode
    actions: CommanderAction


def _rule(
    event: CommanderEvent,
    from_modes: Iterable[CommanderMode],
    to: CommanderMode | None,
    actions: CommanderAction = A.NONE,
) -> Rule:
    return Rule(event, frozenset(from_modes), to, actions)


#: The table, first match wins. ``to=None`` keeps the mode.
RULES: tuple[Rule, ...] = (
    _rule(E.CONNECTED, ANY, M.IDLE),
    _rule(E.STREAM_POSITION, ANY, M.STREAMING_POSITION),
    _rule(E.STREAM_ATTITUDE, {M.STREAMING_ATTITUDE}, M.STREAMING_ATTITUDE),
    _rule(E.STREAM_ATTITUDE, ANY, M.STREAMING_ATTITUDE, A.UNLOCK_THRUST),
    _rule(E.PAUSE_STREAM, {M.STREAMING_POSITION, M.STREAMING_ATTITUDE}, M.STREAM_PAUSED),
    _rule(E.PAUSE_STREAM, ANY, None),
    # After streaming the HL planner is stopped (a streamed setpoint preempts it), so handing
    # priority back idles the motors; in any other mode a notify changes nothing.
    _rule(E.NOTIFY_STOP, STREAMED, M.IDLE, A.STOP_STREAM),
    _rule(E.NOTIFY_STOP, ANY, None, A.STOP_STREAM),
    _rule(E.TAKEOFF, STREAMED, M.HIGH_LEVEL, A.STOP_STREAM | A.NOTIFY_FIRST),
    _rule(E.TAKEOFF, ANY, M.HIGH_LEVEL, A.STOP_STREAM),
    _rule(E.LAND, STREAMED, M.HIGH_LEVEL, A.STOP_STREAM | A.NOTIFY_FIRST),
    _rule(E.LAND, ANY, M.HIGH_LEVEL, A.STOP_STREAM),
    _rule(E.LANDED, ANY, M.IDLE),
    _rule(E.STOP_MOTORS, ANY, M.MOTORS_STOPPED, A.STOP_STREAM),
    _rule(E.EMERGENCY_STOP, ANY, M.EMERGENCY_STOPPED, A.STOP_STREAM),
    # After a ride-out the firmware may have levelled out (commander idle: thrust locked again).
    _rule(E.STREAM_RESUMED, {M.STREAMING_ATTITUDE}, None, A.UNLOCK_THRUST),
    _rule(E.STREAM_RESUMED, ANY, None),
    # Losing the link changes nothing when the motors were not driven.
    _rule(E.LINK_LOST, STOPPED | {M.IDLE}, None, A.STOP_STREAM),
    _rule(E.LINK_LOST, ANY, M.LINK_LOST, A.STOP_STREAM),
)


def next_mode(mode: CommanderMode, event: CommanderEvent) -> Transition:
    """The transition the table gives for ``event`` in ``mode`` (pure; every pair has one)."""
    for rule in RULES:
        if rule.event == event and mode in rule.from_modes:
            return Transition(mode if rule.to is None else rule.to, rule.actions)
    raise LookupError(f"no commander rule for {event!r} in mode {mode!r}")  # pragma: no cover


def motors_driven(mode: CommanderMode) -> bool:
    """True while what the ground station commanded keeps the motors running."""
    return mode in MOTORS_DRIVEN


def is_flying(
    mode: CommanderMode,
    supervisor: SupervisorState | None,
    state: DroneState | None,
    landed_height_m: float,
) -> bool:
    """In the air, or perched: motors driven, or the supervisor says so above the floor.

    The supervisor's flying bit lingers for 2 s after the motors stop, so right after a
    completed landing (or a stop on the floor) it alone does not count; after a stop or an
    emergency stop (until the next setpoint or takeoff) the drone is not flying, so a safe
    close never "lands" a perched drone off the ceiling.
    """
    if mode in STOPPED:
        return False
    driven = motors_driven(mode)
    above_floor = state is None or state.z_m > landed_height_m
    if supervisor is not None and supervisor.flying and (driven or above_floor):
        return True
    return driven and state is not None and above_floor
