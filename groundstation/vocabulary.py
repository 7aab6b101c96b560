"""The project's shared vocabulary: every concept more than one subsystem names, defined once.

Pipeline states, operator actions (with the pure table of when each is available), planner
phases, run outcomes and event levels are ``StrEnum``s, so they compare equal to their value
strings (logs, JSON and old tests keep working) while code spells them as members. Nothing here
imports anything of the project: every layer may import this module.
"""

from __future__ import annotations

import enum
import logging


class PipelineState(enum.StrEnum):
    """Where a pipeline run is, from the operator's point of view."""

    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    ARMED = "armed"
    PERCHING = "perching"
    FINISHED = "finished"


class OperatorAction(enum.StrEnum):
    """What an operator (dashboard key, script, signal) may ask the pipeline for."""

    CONNECT = "connect"
    ARM = "arm"
    START = "start"
    HOLD = "hold"
    RESUME = "resume"
    LAND = "land"
    ESTOP = "estop"
    QUIT = "quit"


def available_actions(state: PipelineState, *, holding: bool = False) -> frozenset[OperatorAction]:
    """The operator actions that make sense in ``state`` (``holding``: the planner is in HOLD).

    Emergency stop and quit are always available: an e-stop with nothing powered is a no-op,
    and quitting while flying lands first.
    """
    a = OperatorAction
    always = {a.ESTOP, a.QUIT}
    if state is PipelineState.DISCONNECTED:
        return frozenset(always | {a.CONNECT})
    if state is PipelineState.CONNECTED:
        return frozenset(always | {a.ARM})
    if state is PipelineState.ARMED:
        return frozenset(always | {a.START})
    if state is PipelineState.PERCHING:
        return frozenset(always | {a.RESUME if holding else a.HOLD, a.LAND})
    return frozenset(always)


class Phase(enum.StrEnum):
    """The planner's phases: the paper's seven, plus the safety and terminal ones."""

    # The paper's seven phases, in order.
    APPROACH = "approach"
    SEARCH = "search"
    POSE_ESTIMATION = "pose_estimation"
    ALIGNMENT = "alignment"
    ASCEND = "ascend"
    PERCH_EXECUTION = "perch_execution"
    COMPLETION = "completion"
    # Safety phases (still flying).
    HOLD = "hold"  # operator pause: hover in place
    LANDING = "landing"  # high-level land where it is
    # Terminal phases: motors stopped.
    PERCHED = "perched"
    LANDED = "landed"
    ABORTED = "aborted"  # emergency stop
    CRASHED = "crashed"  # supervisor reported a crash or tumble


#: The paper's seven phases, in flight order.
PAPER_PHASES: tuple[Phase, ...] = (
    Phase.APPROACH,
    Phase.SEARCH,
    Phase.POSE_ESTIMATION,
    Phase.ALIGNMENT,
    Phase.ASCEND,
    Phase.PERCH_EXECUTION,
    Phase.COMPLETION,
)

#: Safety and terminal phases (everything that is not one of the paper's seven).
OTHER_PHASES: tuple[Phase, ...] = tuple(p for p in Phase if p not in PAPER_PHASES)

#: Paper phase number (1..7) for progress lines; safety phases have none.
PHASE_NUMBER: dict[Phase, int] = {p: i + 1 for i, p in enumerate(PAPER_PHASES)}

#: Phases whose entry ends the perch: the first such step's reason is why the flight ended.
EXIT_PHASES = frozenset({Phase.LANDING, Phase.PERCHED, Phase.LANDED, Phase.ABORTED, Phase.CRASHED})


class Outcome(enum.StrEnum):
    """How a run ended (the summary's ``outcome``); the exit status is 0 only for PERCHED."""

    PERCHED = "perched"
    LANDED = "landed"
    ABORTED = "aborted"
    CRASHED = "crashed"
    ERROR = "error"
    #: The run ended before take-off (quit, an error in set-up): the motors never ran.
    NEVER_FLEW = "never_flew"


#: Terminal phase -> run outcome.
OUTCOME_OF: dict[Phase, Outcome] = {
    Phase.PERCHED: Outcome.PERCHED,
    Phase.LANDED: Outcome.LANDED,
    Phase.ABORTED: Outcome.ABORTED,
    Phase.CRASHED: Outcome.CRASHED,
}

#: Process exit status per outcome.
EXIT_STATUS: dict[Outcome, int] = {
    Outcome.PERCHED: 0,
    Outcome.LANDED: 1,
    Outcome.ABORTED: 2,
    Outcome.CRASHED: 3,
    Outcome.ERROR: 4,
    Outcome.NEVER_FLEW: 5,
}


class EventLevel(enum.StrEnum):
    """Severity of an :class:`~groundstation.records.Event`."""

    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


class TruthSource(enum.StrEnum):
    """Where a ground-truth record comes from."""

    SIMULATOR = "simulator"  # a dry run's world
    MOCAP = "mocap"  # a motion-capture system (real, or simulated in a dry run)


#: The ``logging`` level an event of each level is logged at.
LOG_LEVEL: dict[EventLevel, int] = {
    EventLevel.INFO: logging.INFO,
    EventLevel.WARNING: logging.WARNING,
    EventLevel.ERROR: logging.ERROR,
}


class CheckStatus(enum.StrEnum):
    """The verdict of one preflight row (``groundstation check``)."""

    PASS = "pass"
    WARN = "warn"
    FAIL = "fail"
    SKIP = "skip"  # not measured: a row it needs failed first
