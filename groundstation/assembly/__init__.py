"""The composition layer: rigs, real or simulated, built from a profile.

Subsystems get their own sections of the profile, never the whole; this package is the one
place that knows which section goes where, that the simulator's CRTP driver must be installed
for a ``sim://`` URI, and how a recorded run is replayed. ``parts`` one builder per flight part;
``simulation`` the world, its camera and the driver; ``rig`` the rig and its pipeline; ``runs``
a recorded run's profile and replay.
"""

from groundstation.assembly.parts import (
    build_estimator,
    build_perception,
    build_planner,
    build_radio,
    build_writer,
    profile_copy,
)
from groundstation.assembly.rig import build_pipeline, build_rig
from groundstation.assembly.runs import replay, run_profile, run_profile_problem
from groundstation.assembly.simulation import build_sim_camera, build_world, sim_geometry

__all__ = [
    "build_estimator",
    "build_perception",
    "build_pipeline",
    "build_planner",
    "build_radio",
    "build_rig",
    "build_sim_camera",
    "build_world",
    "build_writer",
    "profile_copy",
    "replay",
    "run_profile",
    "run_profile_problem",
    "sim_geometry",
]
