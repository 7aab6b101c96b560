"""One object per phase for one flight (terminal phases share the do-nothing behaviour)."""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.planner.phases.approach import Approach
from groundstation.planner.phases.base import PhaseBehaviour
from groundstation.planner.phases.hover import Hold, PoseEstimation
from groundstation.planner.phases.landing import Landing, Terminal
from groundstation.planner.phases.push import Completion, PerchExecution
from groundstation.planner.phases.search import Search
from groundstation.planner.phases.tracking import Alignment, Ascend
from groundstation.vocabulary import Phase


@dataclass(frozen=True, slots=True)
class PhaseObjects:
    """The phase objects of one flight; ``approach`` and ``hold`` are also reached by name
    (start() plans the approach, the resume rule asks the hold where it came from)."""

    approach: Approach
    hold: Hold
    by_phase: dict[Phase, PhaseBehaviour]


def behaviours() -> PhaseObjects:
    approach, hold, terminal = Approach(), Hold(), Terminal()
    by_phase: dict[Phase, PhaseBehaviour] = {
        Phase.APPROACH: approach,
        Phase.SEARCH: Search(),
        Phase.POSE_ESTIMATION: PoseEstimation(),
        Phase.ALIGNMENT: Alignment(),
        Phase.ASCEND: Ascend(),
        Phase.PERCH_EXECUTION: PerchExecution(),
        Phase.COMPLETION: Completion(),
        Phase.HOLD: hold,
        Phase.LANDING: Landing(),
        Phase.PERCHED: terminal,
        Phase.LANDED: terminal,
        Phase.ABORTED: terminal,
        Phase.CRASHED: terminal,
    }
    missing = set(Phase) - set(by_phase)
    if missing:  # a new Phase member needs a behaviour before any flight can start
        raise RuntimeError(f"no behaviour for phases {sorted(missing)}")
    return PhaseObjects(approach, hold, by_phase)
