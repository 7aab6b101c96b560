"""What a rule decides: a ``Transition`` to another phase, or a ``Note`` for the event log.

Phase steps and the safety rules return these instead of switching phases themselves, so
there is one place that enters a phase (``Planner``), every rule can be tested by what it
returns, and a tick makes at most one transition.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from groundstation.vocabulary import EventLevel, Phase


class Cause(enum.StrEnum):
    """Why a transition happened, where code downstream acts on it (``reason`` is the text
    for people; the safe exit reads this instead of parsing it)."""

    #: The radio link was lost: the landing starts from wherever the drone was.
    LINK_LOST = "link lost"
    #: The Land's time ran out with no fresh state: "landed" by the clock alone.
    NO_STATE_AT_THE_DEADLINE = "no state at the deadline"


@dataclass(frozen=True, slots=True)
class Transition:
    """Go to ``to`` because of ``reason`` (the PhaseChange's reason).

    ``hover_goal_m``: pose estimation and hold hover there instead of where the setpoint is
    (the retry point after a failed attempt). ``held_from``: the phase a hold interrupts
    (resume goes back according to it). ``cause``: see :class:`Cause` (None: nothing
    downstream needs to know).
    """

    to: Phase
    reason: str
    hover_goal_m: tuple[float, float, float] | None = None
    held_from: Phase | None = None
    cause: Cause | None = None


@dataclass(frozen=True, slots=True)
class Note:
    """An event the planner logs (``records.Event`` without its time)."""

    level: EventLevel
    text: str
    data: dict[str, object] = field(default_factory=dict)
