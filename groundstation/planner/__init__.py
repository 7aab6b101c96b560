"""The perching planner: the paper's seven phases as a pure, clock-injected state machine."""

from groundstation.planner.inputs import PlannerInputs
from groundstation.planner.machine import Planner, PlannerError
from groundstation.planner.settings import PlannerSettings
from groundstation.vocabulary import Outcome, Phase

__all__ = ["Outcome", "Phase", "Planner", "PlannerError", "PlannerInputs", "PlannerSettings"]
