"""The planner's phases: the paper's seven, plus the safety and terminal ones.

Terminal phases map to the outcome strings of the run summary; every exit of the planner ends
in one of them, so "what state is the drone left in" always has an answer.
"""

from __future__ import annotations

import enum


class Phase(str, enum.Enum):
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

    def __str__(self) -> str:
        return self.value


class Outcome(str, enum.Enum):
    """The summary's ``outcome``; the exit status is 0 only for PERCHED."""

    PERCHED = "perched"
    LANDED = "landed"
    ABORTED = "aborted"
    CRASHED = "crashed"

    def __str__(self) -> str:
        return self.value


PAPER_PHASES: tuple[Phase, ...] = (
    Phase.APPROACH,
    Phase.SEARCH,
    Phase.POSE_ESTIMATION,
    Phase.ALIGNMENT,
    Phase.ASCEND,
    Phase.PERCH_EXECUTION,
    Phase.COMPLETION,
)

#: Terminal phase -> summary outcome.
OUTCOME_OF: dict[Phase, Outcome] = {
    Phase.PERCHED: Outcome.PERCHED,
    Phase.LANDED: Outcome.LANDED,
    Phase.ABORTED: Outcome.ABORTED,
    Phase.CRASHED: Outcome.CRASHED,
}

TERMINAL_PHASES = frozenset(OUTCOME_OF)

#: Phases flown under attitude control: a land/hold request waits for the attempt's outcome.
PUSH_PHASES = frozenset({Phase.PERCH_EXECUTION, Phase.COMPLETION})

#: Phases bounded by ``perch_time_limit_s`` once the target has been seen.
TIMED_PHASES = frozenset(
    {Phase.SEARCH, Phase.POSE_ESTIMATION, Phase.ALIGNMENT, Phase.ASCEND, Phase.HOLD}
)

#: Paper phase number (1..7) for progress lines; safety phases have none.
PHASE_NUMBER: dict[Phase, int] = {p: i + 1 for i, p in enumerate(PAPER_PHASES)}
