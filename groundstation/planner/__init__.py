"""The perching planner: the paper's seven phases as a pure, clock-injected state machine.

``Planner`` (machine.py) is the thin driver; each phase is an object in ``phases/``, the
safety rules are one pure function (``safety.py``), and the guard (``guard.py``) is the last
check on every setpoint. ``docs/planner.md`` describes the whole.
"""

from groundstation.planner.inputs import PlannerInputs
from groundstation.planner.machine import Planner, PlannerError
from groundstation.planner.settings import PlannerSettings
from groundstation.vocabulary import Outcome, Phase

__all__ = ["Outcome", "Phase", "Planner", "PlannerError", "PlannerInputs", "PlannerSettings"]
