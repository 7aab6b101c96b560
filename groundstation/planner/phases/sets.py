"""Phase sets the planner's rules are written in (the phases themselves are in vocabulary).

Terminal phases map to run outcomes; every exit of the planner ends in one of them, so "what
state is the drone left in" always has an answer.
"""

from __future__ import annotations

from groundstation.vocabulary import OUTCOME_OF, Phase

TERMINAL_PHASES = frozenset(OUTCOME_OF)

#: Phases flown with position setpoints (the streamed setpoint follows a goal).
POSITION_PHASES = frozenset(
    {
        Phase.APPROACH,
        Phase.SEARCH,
        Phase.POSE_ESTIMATION,
        Phase.ALIGNMENT,
        Phase.ASCEND,
        Phase.HOLD,
    }
)

#: Phases flown under attitude control: a land/hold request waits for the attempt's outcome.
PUSH_PHASES = frozenset({Phase.PERCH_EXECUTION, Phase.COMPLETION})

#: Phases bounded by ``perch_time_limit_s`` once the target has been seen.
TIMED_PHASES = frozenset(
    {Phase.SEARCH, Phase.POSE_ESTIMATION, Phase.ALIGNMENT, Phase.ASCEND, Phase.HOLD}
)
