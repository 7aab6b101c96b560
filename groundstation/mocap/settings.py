"""The ``mocap`` section of a profile."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from groundstation.strict import StrictModel

#: The motioncapture library's system types ("mock" is its own test system), and "sim": simulator
#: truth with noise and lag (dry runs only).
MocapSystem = Literal[
    "none",
    "sim",
    "mock",
    "vicon",
    "optitrack",
    "optitrack_closed_source",
    "qualisys",
    "nokov",
    "vrpn",
    "motionanalysis",
]


class MocapSettings(StrictModel):
    system: MocapSystem = Field(
        "none",
        description="'none': no motion capture; 'sim': simulator truth with the noise and lag "
        "below (dry runs); otherwise the motioncapture library's system type (mocap extra).",
    )
    hostname: str = Field("", description="Address of the motion-capture server.")
    options: dict[str, str] = Field(
        default_factory=dict,
        description="More connection options for the motioncapture library (e.g. "
        "rigid_bodies for its 'mock' system).",
    )
    drone_body: str = Field("cf", min_length=1, description="Rigid body of the drone (frame B).")
    target_body: str | None = Field(
        None,
        description="Rigid body of the target, its axes those of T (docs/frames.md). None: the "
        "target is where target_position_m and target_yaw_deg say.",
    )
    target_position_m: tuple[float, float, float] | None = Field(
        None, description="Target centre in W, measured once (used when target_body is None)."
    )
    target_yaw_deg: float = Field(
        0.0, ge=-360, le=360, description="Heading of x_T in W (with target_position_m)."
    )
    send_rate_hz: float = Field(
        100.0,
        gt=0,
        le=500,
        description="External poses sent to the drone per second, at most (the firmware's "
        "estimator expects a steady 50-100 Hz; more only loads the radio).",
    )
    send_orientation: bool = Field(
        True, description="Send the attitude too (extpose); False: the position only (extpos)."
    )
    latency_ms: float = Field(
        0.0,
        ge=0,
        le=1000,
        description="The system's capture-to-arrival delay, subtracted from each frame's time.",
    )
    stale_s: float = Field(
        0.25,
        gt=0,
        le=10,
        description="No pose of the drone for this long: a warning (the drone's estimator "
        "dead-reckons without it).",
    )
    history_s: float = Field(
        3.0, gt=0, le=60, description="Poses kept to look up the truth at a frame's time."
    )
    arm_wait_s: float = Field(
        5.0,
        gt=0,
        le=60,
        description="Before arming, wait at most this long for the first pose to reach the "
        "drone (its estimator must have one before take-off); none by then: no take-off.",
    )
    # ---- system = "sim" ------------------------------------------------------------------
    sim_rate_hz: float = Field(100.0, gt=0, le=1000, description="Simulated capture rate.")
    sim_latency_ms: float = Field(10.0, ge=0, le=500, description="Simulated capture delay.")
    sim_noise_m: float = Field(0.0005, ge=0, le=0.1, description="Position noise (1 sigma).")
    sim_noise_deg: float = Field(0.2, ge=0, le=10, description="Attitude noise (1 sigma).")
