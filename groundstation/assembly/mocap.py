"""Motion capture for a rig: a real system through the motioncapture library, or, in a dry run,
the simulator's truth seen as a motion-capture system would see it (``mocap.system = "sim"``)."""

from __future__ import annotations

from groundstation.clock import Clock
from groundstation.frames import ceiling_target_pose
from groundstation.mocap.bridge import MocapBridge, PoseSink
from groundstation.mocap.library import LibrarySource
from groundstation.mocap.source import MocapSource
from groundstation.mocap.truth_fed import TruthFedSource
from groundstation.profile import Profile, ProfileError
from groundstation.sim.world import SimWorld

#: The rigid body a simulated system reports the target as, when the profile names none.
SIM_TARGET_BODY = "target"


def sim_profile_for_mocap(profile: Profile) -> Profile:
    """A dry run with simulated motion capture: the drone's estimator gets external poses only
    from the radio (the bridge), not from the simulator's own room feed."""
    if profile.mocap.system != "sim" or profile.sim.extpos_source == "radio":
        return profile
    sim = profile.sim.model_copy(update={"extpos_source": "radio"})
    return profile.model_copy(update={"sim": sim})


def build_mocap(
    profile: Profile, sink: PoseSink, clock: Clock, world: SimWorld | None, seed: int | None
) -> MocapBridge | None:
    """The rig's motion capture, or None when ``mocap.system = "none"``."""
    m = profile.mocap
    if m.system == "none":
        return None
    gear = profile.gear.position_m
    source: MocapSource
    if m.system == "sim":
        if world is None:
            problem = (
                "mocap.system = 'sim' is simulated motion capture, for dry runs only (fly "
                "--sim); set mocap.system to your system, e.g. --set mocap.system=vicon"
            )
            raise ProfileError(None, [problem])
        target_body = m.target_body or SIM_TARGET_BODY
        source = TruthFedSource(
            world.pose_at,
            clock,
            drone_body=m.drone_body,
            target=world.target_pose,
            target_body=target_body,
            rate_hz=m.sim_rate_hz,
            latency_s=m.sim_latency_ms / 1000.0,
            noise_m=m.sim_noise_m,
            noise_deg=m.sim_noise_deg,
            seed=(seed or 0) + 7919,  # its own stream, not the world's
        )
        return MocapBridge(source, m, gear, clock, sink, target_body=target_body)
    options = dict(m.options)
    if m.hostname:
        options.setdefault("hostname", m.hostname)
    source = LibrarySource(m.system, options, clock, latency_s=m.latency_ms / 1000.0)
    fixed = None
    if m.target_body is None and m.target_position_m is not None:
        x, y, z = m.target_position_m
        fixed = ceiling_target_pose(x, y, z, m.target_yaw_deg)
    return MocapBridge(source, m, gear, clock, sink, target_body=m.target_body, fixed_target=fixed)
