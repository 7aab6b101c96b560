"""The simulated side of a dry run: the world, its camera, and cflib's way to reach it.

The simulator is built from the profile's ``[sim]`` section and the geometry the rest of the
profile describes (gear, camera mount, target, calibration); the real radio only ever sees a
``sim://`` URI, reached through the simulator's CRTP driver that is installed here.
"""

from __future__ import annotations

import numpy as np

from groundstation.clock import Clock
from groundstation.profile import Profile
from groundstation.sim.camera import SimCamera
from groundstation.sim.driver import install_sim_driver
from groundstation.sim.registry import SCHEME, register_world, split_uri, unregister_world
from groundstation.sim.uri import world_for_uri
from groundstation.sim.world import SimGeometry, SimWorld
from groundstation.vision.calibration import CameraCalibration
from groundstation.vision.target import NestedTarget


def is_sim_uri(uri: str | None) -> bool:
    return bool(uri) and str(uri).startswith(SCHEME)


def sim_geometry(profile: Profile) -> SimGeometry:
    """Where the profile puts the perch gear and the camera on the drone."""
    return SimGeometry(
        np.asarray(profile.gear.position_m, float), profile.camera.mount.camera_mount()
    )


def build_world(profile: Profile, clock: Clock, seed: int) -> SimWorld:
    return SimWorld(profile.sim, sim_geometry(profile), clock=clock, seed=seed)


def build_sim_camera(
    world: SimWorld, profile: Profile, calibration: CameraCalibration
) -> SimCamera:
    """The drone's camera in ``world``, rendering the profile's target through its lens."""
    return SimCamera(
        world,
        calibration,
        NestedTarget.from_settings(profile.target),
        world.geometry.mount,
        frame_rate_hz=profile.camera.frame_rate_hz,
    )


def reach_world(uri: str, profile: Profile, clock: Clock, seed: int) -> tuple[SimWorld, str, bool]:
    """The world a ``sim://`` URI means and the URI the radio connects to.

    Bare ``sim://`` builds a new world from the profile (the third value says it is ours to
    forget at the end); any other ``sim://`` URI follows the simulator's rule
    (``sim.uri.world_for_uri``: a registered name, ``sim://default``, or a world configured in
    the query; an unknown name is refused). Either way cflib can reach it: the simulator's
    driver is installed.
    """
    install_sim_driver()
    name, query = split_uri(uri)
    if not name and query is None:
        world = build_world(profile, clock, seed)
        return world, register_world(world), True
    return world_for_uri(uri, clock), uri, False


def forget_world(world: SimWorld) -> None:
    """Unregister a world the assembly registered (its ``sim://`` name is free again)."""
    unregister_world(world)
