"""What a phase object is: ``enter`` once on the transition in, ``step`` on every tick after.

``step`` returns the transition to make (or None) instead of making it, so the driver
(``Planner``) is the one place a phase changes. The base class is also the behaviour of the
terminal phases: nothing to enter, nothing to step (the driver sends ``StopMotors``).
"""

from __future__ import annotations

from groundstation import records
from groundstation.planner.flight import Flight
from groundstation.planner.inputs import EstimateView
from groundstation.planner.transition import Transition


class PhaseBehaviour:
    def enter(self, f: Flight, t: Transition) -> None:
        """Set up this phase's state and goal on the way in."""

    def step(
        self, f: Flight, d: records.DroneState | None, view: EstimateView, dt_s: float
    ) -> Transition | None:
        """One tick in this phase (after the safety rules): where to go next, if anywhere."""
        return None
