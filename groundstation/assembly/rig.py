"""Building a rig, real or simulated, from a profile, and the pipeline that flies it."""

from __future__ import annotations

import functools
from collections.abc import Callable

from groundstation.assembly.mocap import build_mocap, sim_profile_for_mocap
from groundstation.assembly.parts import (
    build_estimator,
    build_perception,
    build_planner,
    build_radio,
    build_writer,
)
from groundstation.assembly.simulation import (
    build_sim_camera,
    forget_world,
    is_sim_uri,
    reach_world,
)
from groundstation.bus import TelemetryBus
from groundstation.clock import Clock, MonotonicClock, ScaledClock
from groundstation.pipeline import Pipeline, Rig
from groundstation.profile import Profile, ProfileError
from groundstation.sim.world import SimWorld
from groundstation.video.capture import open_source
from groundstation.video.source import FrameSource
from groundstation.vision.calibration import load_calibration


def _clock(profile: Profile, simulate: bool) -> Clock:
    scale = profile.sim.time_scale if simulate else 1.0
    return MonotonicClock() if scale == 1.0 else ScaledClock(scale)


def build_rig(
    profile: Profile,
    *,
    uri: str | None = None,
    simulate: bool = False,
    seed: int | None = None,
    clock: Clock | None = None,
    log_runs: bool | None = None,
) -> Rig:
    """Every part of one flight, built from the profile's sections.

    ``simulate`` (or a ``sim://`` URI) flies the built-in simulator: bare ``sim://`` builds a
    new world from ``profile.sim`` (seeded by ``seed``, default ``sim.seed``) on a clock that
    runs ``sim.time_scale`` times the wall; ``sim://<name>`` flies a world the caller
    registered, on its clock. Otherwise ``uri`` (default ``radio.uri``) is a real Crazyflie and
    ``camera.source`` a real camera. ``log_runs`` defaults to ``logbook.enabled``.
    Raises ProfileError or CalibrationError for a profile that cannot build this rig.
    """
    simulate = simulate or is_sim_uri(uri)
    calibration = load_calibration(profile.calibration_path)
    perception = build_perception(profile, calibration)
    on_close: list[Callable[[], None]] = []
    world: SimWorld | None = None
    source: FrameSource
    if simulate:
        profile = sim_profile_for_mocap(profile)
        seed = profile.sim.seed if seed is None else seed
        clock = clock or _clock(profile, simulate=True)
        world, uri, owned = reach_world(uri or "sim://", profile, clock, seed)
        if not owned:
            clock = world.clock
            seed = world.seed
        else:
            on_close.append(functools.partial(forget_world, world))
        source = build_sim_camera(world, profile, calibration)
    else:
        if profile.camera.source.strip() == "sim":
            problem = (
                "camera.source = 'sim': the simulated camera flies only with the simulator; "
                "set camera.source to your camera (a device index such as 0, a /dev/video "
                "path, a video file or an image folder), e.g. --set camera.source=0"
            )
            raise ProfileError(None, [problem])
        seed = None
        clock = clock or MonotonicClock()
        uri = uri or profile.radio.uri
        source = open_source(profile.camera.source, clock)
    enabled = profile.logbook.enabled if log_runs is None else log_runs
    writer = None
    if enabled:
        meta = {"uri": uri, "simulated": simulate, "seed": seed, "time_scale": clock.scale}
        writer = build_writer(profile, meta)
    radio = build_radio(profile, uri, clock)
    return Rig(
        uri=uri,
        clock=clock,
        source=source,
        perception=perception,
        estimator=build_estimator(profile),
        planner=build_planner(profile),
        radio=radio,
        control_rate_hz=profile.planner.rate_hz,
        writer=writer,
        world=world,
        mocap=build_mocap(profile, radio.extpos, clock, world, seed),
        seed=seed,
        profile=profile,
        on_close=on_close,
    )


def build_pipeline(
    profile: Profile,
    *,
    uri: str | None = None,
    simulate: bool = False,
    seed: int | None = None,
    clock: Clock | None = None,
    log_runs: bool | None = None,
    bus: TelemetryBus | None = None,
) -> Pipeline:
    """A pipeline over :func:`build_rig`'s rig (same arguments), ready to ``run``."""
    rig = build_rig(profile, uri=uri, simulate=simulate, seed=seed, clock=clock, log_runs=log_runs)
    return Pipeline(rig, bus=bus)
