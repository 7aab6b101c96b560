"""The parts of one flight, built before it: what the pipeline runs, never how it is built.

``groundstation.assembly`` builds a :class:`Rig` from a profile (real or simulated); the
pipeline only wires the parts together. A rig is flown once: its world, camera and radio are
closed when the flight ends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from groundstation.clock import Clock
from groundstation.estimation.estimator import Estimator
from groundstation.logbook.writer import RunWriter
from groundstation.mocap.bridge import MocapBridge
from groundstation.planner import Planner
from groundstation.radio.radio import Radio
from groundstation.records import SimTruth
from groundstation.video.source import FrameSource
from groundstation.vision.perception import Perception


class SimulatedWorld(Protocol):
    """What the pipeline needs from a simulated world (``groundstation.sim.world.SimWorld``):
    the flight code never imports the simulator, it only reads its truth through this."""

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def truth(self) -> SimTruth: ...

    @property
    def crashed(self) -> bool: ...

    @property
    def attach_error_cm(self) -> float | None: ...


@dataclass
class Rig:
    """Camera, vision, estimation, planner and radio for one flight, and where it is logged."""

    #: The cflib URI the radio connects to (``sim://<world>`` for a dry run).
    uri: str
    clock: Clock
    source: FrameSource
    perception: Perception
    estimator: Estimator
    planner: Planner
    radio: Radio
    #: Planner and setpoint rate of the control loop.
    control_rate_hz: float
    #: The flight log, not yet opened (None: no log).
    writer: RunWriter | None = None
    #: The simulated world of a dry run (None on a real drone).
    world: SimulatedWorld | None = None
    #: Motion capture: the drone's pose to its estimator, and ground truth (None: no mocap).
    mocap: MocapBridge | None = None
    #: The seed of a dry run's world (None on a real drone).
    seed: int | None = None
    #: The profile the rig was built from, for the operator surfaces (dashboard, api) only; the
    #: pipeline itself reads nothing from it. Typed loosely on purpose: flight code may not
    #: import the profile, which composes every subsystem's settings, the simulator's included.
    profile: Any = None
    #: Called once when the flight has ended (e.g. forget a simulated world's URI).
    on_close: list[Callable[[], None]] = field(default_factory=list)

    @property
    def simulated(self) -> bool:
        return self.world is not None

    def release(self) -> None:
        """Run the ``on_close`` callbacks, once (the flight has ended, or never happened)."""
        callbacks, self.on_close = self.on_close, []
        for callback in callbacks:
            callback()
