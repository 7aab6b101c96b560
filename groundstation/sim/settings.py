"""Profile section owned by the simulator (dry runs only).

Every number the simulated Crazyflie, its world, its radio link and its camera use lives here
with its unit in the name, so a benchmark can randomise a run by building one ``SimSettings``.
Defaults describe a calm, healthy dry run: a 42 g Crazyflie 2.1 under motion capture, a clean
radio and a clean camera. Faults are opt-in (or set at runtime through ``SimWorld.link`` and
``SimCamera``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from groundstation.strict import StrictModel


class SimSettings(StrictModel):
    # ---- run ------------------------------------------------------------------------------
    seed: int = Field(
        0, ge=0, lt=2**63, description="Seed for every random process (wind, noise, faults)."
    )
    time_scale: float = Field(1.0, gt=0, le=50, description="Simulated seconds per wall second.")
    physics_step_s: float = Field(
        0.002, gt=0.0, le=0.01, description="Fixed physics/firmware substep (clock seconds)."
    )
    max_lag_s: float = Field(
        0.25,
        gt=0,
        description="If the physics thread falls this far behind the clock it skips ahead "
        "(counted in world.stats.lag_skips) instead of running ever later.",
    )

    # ---- room -----------------------------------------------------------------------------
    ceiling_height_m: float = Field(2.0, gt=0.5, description="Ceiling (and target) height in W.")
    target_position_m: tuple[float, float] = Field(
        (0.0, 0.0), description="Target centre x, y in W."
    )
    target_yaw_deg: float = Field(0.0, description="Heading of the target's x axis in W.")
    start_position_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Drone body origin at boot; z = 0 sits on the floor."
    )
    start_yaw_deg: float = 0.0
    start_flying: bool = Field(
        False,
        description="Boot already hovering at start_position_m (as if the high-level commander "
        "had taken off there); streaming setpoints take over as usual.",
    )

    # ---- airframe (what one weighs and looks up; thrust/weight is derived: sim/airframe.py) -
    mass_kg: float = Field(
        0.042,
        gt=0.01,
        lt=0.2,
        description="Take-off mass: the paper's Crazyflie 2.1 + FPV camera + perch gear. "
        "A bare Crazyflie 2.1+ is 0.029 (profile sim_bare).",
    )
    propellers: Literal["cf21-plus", "legacy", "thrust-upgrade"] = Field(
        "cf21-plus",
        description="Propeller/motor set, and the firmware's matching thrust curve "
        "(CONFIG_CRAZYFLIE_21_PLUS, _LEGACY_PROPELLERS, _THRUST_UPGRADE_KIT).",
    )
    thrust_battery_compensation: bool = Field(
        True,
        description="CONFIG_ENABLE_THRUST_BAT_COMPENSATED (firmware default): a thrust command "
        "means a force at any charge; off: it is a raw PWM ratio.",
    )
    arm_length_m: float = Field(0.046, gt=0, description="Centre to motor axis (ARM_LENGTH).")
    bare_mass_kg: float = Field(
        0.029, gt=0, description="Mass of the bare airframe whose inertia is bare_inertia_kg_m2."
    )
    bare_inertia_kg_m2: tuple[float, float, float] = Field(
        (16.57e-6, 16.66e-6, 29.26e-6),
        description="Principal inertia of the bare Crazyflie (Ixx, Iyy, Izz; Foerster 2015).",
    )
    payload_height_m: float = Field(
        0.02,
        ge=0,
        description="Height of the payload (mass above bare_mass_kg: camera, gear) above the "
        "centre of mass; it adds payload x height^2 to Ixx and Iyy.",
    )
    motor_time_constant_s: float = Field(
        0.03, gt=0, description="First-order lag of each rotor's thrust (brushed 7x16 motors)."
    )
    thrust_max: int = Field(
        60000, gt=10000, le=65535, description="RPYT commander MAX_THRUST clamp."
    )
    thrust_min_rpyt: int = Field(
        1000, ge=0, description="RPYT thrust below this is zero (MIN_THRUST)."
    )
    linear_drag_per_s: float = Field(
        0.35, ge=0, description="Air drag as deceleration per unit airspeed (1/s)."
    )
    gear_contact_radius_m: float = Field(
        0.005, ge=0, description="Radius of the gear's contact pad (unused for capture, drawing)."
    )
    rotor_plane_height_b_m: float = Field(
        0.012, description="Height of the rotor disc above the body origin (ceiling effect)."
    )
    rotor_radius_m: float = Field(0.0235, gt=0, description="Propeller radius (45 mm props).")

    # ---- ceiling, magnet, floor -------------------------------------------------------------
    ceiling_effect_coefficient: float = Field(
        6.0,
        ge=0,
        description="k in T/T_free = 1 / (1 - (R/d)^2 / k), d = rotor-to-ceiling distance; 0 = off.",
    )
    ceiling_effect_max_factor: float = Field(1.5, ge=1.0, description="Cap on T/T_free.")
    magnet_capture_radius_m: float = Field(
        0.025,
        ge=0,
        description="Gear-to-target-centre horizontal distance that still captures "
        "(the paper's 50 mm round magnet).",
    )
    magnet_force_n: float = Field(
        1.0, ge=0, description="Holding force of the magnet (the drone weighs ~0.41 N)."
    )
    capture_min_thrust_ratio: float = Field(
        0.3, ge=0, description="Upward thrust / weight needed at contact for the magnet to catch."
    )
    floor_crash_speed_mps: float = Field(
        4.0,
        gt=0,
        description="Vertical speed at floor contact above which the drone breaks (a fall of "
        "0.8 m or more); slower impacts are landings (sim/floor.py).",
    )
    floor_hard_landing_speed_mps: float = Field(
        1.0, gt=0, description="Vertical speed at floor contact above which it is a hard landing."
    )
    floor_tip_over_tilt_deg: float = Field(
        40.0, gt=0, le=180, description="A hard landing this tilted lays the drone on its side."
    )
    floor_tip_over_speed_mps: float = Field(
        1.5, gt=0, description="A hard landing sliding this fast lays the drone on its side."
    )
    ceiling_crash_speed_mps: float = Field(
        2.0, gt=0, description="Vertical speed at ceiling contact above which the drone crashes."
    )

    # ---- battery --------------------------------------------------------------------------
    battery_capacity_mah: float = Field(250.0, gt=0)
    battery_start_fraction: float = Field(1.0, ge=0, le=1, description="State of charge at boot.")
    battery_internal_resistance_ohm: float = Field(
        0.12, ge=0, description="Voltage sag per ampere."
    )
    motor_current_at_max_thrust_a: float = Field(
        1.0,
        ge=0,
        description="Current of one motor at the propeller's THRUST_MAX; it scales with "
        "thrust^1.5 (rotor power), about 3.2 A in total for a 42 g hover.",
    )
    idle_current_a: float = Field(0.12, ge=0, description="Electronics + idle current.")
    low_voltage_v: float = Field(
        3.2, gt=0, description="pm.lowVoltage: below this (for 5 s) -> low power."
    )
    critical_voltage_v: float = Field(
        3.0, gt=0, description="pm.criticalLowVoltage -> shutdown state."
    )

    # ---- wind -----------------------------------------------------------------------------
    wind_mean_mps: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="Steady wind in W."
    )
    wind_gust_std_mps: float = Field(
        0.0, ge=0, description="Gust strength (Ornstein-Uhlenbeck std)."
    )
    wind_gust_time_constant_s: float = Field(1.5, gt=0, description="Gust correlation time.")

    # ---- onboard state estimate -------------------------------------------------------------
    estimator: Literal["mocap", "flow"] = Field(
        "mocap",
        description="'mocap': W is the room, small white noise; 'flow': W starts at the boot pose "
        "(flow deck Kalman), more noise and a random-walk drift.",
    )
    estimate_position_noise_m: float | None = Field(
        None, ge=0, description="White noise on stateEstimate.x/y/z (None: estimator preset)."
    )
    estimate_velocity_noise_mps: float | None = Field(None, ge=0)
    estimate_attitude_noise_deg: float | None = Field(None, ge=0)
    estimate_drift_m_per_sqrt_s: float | None = Field(
        None, ge=0, description="Random-walk drift of the horizontal estimate (None: preset)."
    )
    estimate_yaw_drift_deg_per_sqrt_s: float | None = Field(None, ge=0)

    # ---- external position (mocap estimator) ------------------------------------------------
    extpos_source: Literal["world", "radio"] = Field(
        "world",
        description="'world': the room's motion-capture system feeds the estimator (as a mocap "
        "bridge sending extpos would); 'radio': only external positions the ground sends "
        "(cflib cf.extpos) do: without them the estimate drifts.",
    )
    mocap_rate_hz: float = Field(100.0, gt=0, le=1000, description="Room mocap feed rate.")
    mocap_latency_ms: float = Field(
        10.0, ge=0, description="Capture-to-drone delay of the room mocap feed."
    )
    mocap_noise_m: float = Field(
        0.0005, ge=0, description="White noise on each room mocap position."
    )
    mocap_outages_s: list[tuple[float, float]] = Field(
        default_factory=list,
        description="Room mocap feed outages as (start_s, duration_s) after the world starts.",
    )
    imu_accel_bias_mps2: float = Field(
        0.02,
        ge=0,
        description="Std of the accelerometer bias drawn at boot (horizontal; a third on z): "
        "what the estimate drifts on without external positions.",
    )
    imu_accel_noise_mps2: float = Field(
        0.05, ge=0, description="Noise on each 10 ms accelerometer average the filter predicts on."
    )

    # ---- radio link -----------------------------------------------------------------------
    radio_loss_rate: float = Field(
        0.0, ge=0, le=1, description="Probability a packet is lost, each way."
    )
    radio_loss_mode: Literal["retry", "drop"] = Field(
        "retry",
        description="'retry': the radio re-sends until acked, like a Crazyradio PA with "
        "safelink, so loss shows as delay, blocking sends and lower link quality; 'drop': a "
        "lost packet is gone (cflib re-sends only requests it expects answers to; a lost "
        "handshake packet can stall a connect, as on a real link without safelink).",
    )
    radio_retry_interval_ms: float = Field(
        1.0, ge=0, description="Delay one failed attempt costs in 'retry' mode."
    )
    radio_latency_ms: float = Field(2.0, ge=0, description="Added one-way latency, each way.")
    radio_latency_jitter_ms: float = Field(0.5, ge=0, description="Uniform extra one-way delay.")
    radio_outages_s: list[tuple[float, float]] = Field(
        default_factory=list,
        description="Scheduled outages as (start_s, duration_s) after the world starts.",
    )
    radio_permanent_loss_at_s: float | None = Field(
        None, ge=0, description="Lose the link for good this long after the world starts."
    )
    radio_rssi_dbm: float = Field(
        -45.0, le=0, description="Uplink RSSI (the firmware reports |dBm|)."
    )
    radio_link_error_after_s: float = Field(
        0.2,
        gt=0,
        description="Continuous silence after which the driver reports 'Too many packets lost' "
        "to cflib (the Crazyradio driver's 100 failed retries).",
    )
    radio_null_packet_hz: float = Field(
        50.0, ge=0, description="Empty/RSSI ack packets sent when nothing else goes down."
    )

    # ---- camera ---------------------------------------------------------------------------
    camera_latency_ms: float = Field(40.0, ge=0, description="Capture-to-delivery latency.")
    camera_noise_sigma: float = Field(2.0, ge=0, description="Gaussian pixel noise (grey levels).")
    camera_blur_sigma_px: float = Field(0.6, ge=0, description="Optical defocus blur.")
    camera_exposure_s: float = Field(
        0.008, ge=0, description="Exposure time; image motion over it becomes motion blur."
    )
    camera_exposure_gain: float = Field(1.0, gt=0)
    camera_drop_rate: float = Field(
        0.0, ge=0, le=1, description="Independent frame drop probability."
    )
    camera_drop_burst_rate: float = Field(
        0.0, ge=0, le=1, description="Per-frame probability that a burst of drops starts."
    )
    camera_drop_burst_frames: int = Field(5, ge=1, description="Mean length of a drop burst.")
    camera_freeze_rate: float = Field(
        0.0, ge=0, le=1, description="Per-frame probability that the image freezes (repeats)."
    )
    camera_freeze_frames: int = Field(5, ge=1, description="Mean length of a freeze.")

    @model_validator(mode="after")
    def _voltages_ordered(self) -> SimSettings:
        if self.critical_voltage_v >= self.low_voltage_v:
            raise ValueError(
                f"critical_voltage_v ({self.critical_voltage_v}) must be below "
                f"low_voltage_v ({self.low_voltage_v})"
            )
        return self

    # ---- estimator presets --------------------------------------------------------------
    def estimate_noise(self) -> dict[str, float]:
        """The effective estimate noise/drift after applying the estimator preset."""
        preset = {
            "mocap": {"pos": 0.0008, "vel": 0.004, "att": 0.1, "drift": 0.0, "yaw_drift": 0.0},
            "flow": {"pos": 0.004, "vel": 0.02, "att": 0.3, "drift": 0.01, "yaw_drift": 0.2},
        }[self.estimator]

        def pick(value: float | None, key: str) -> float:
            return preset[key] if value is None else value

        return {
            "position_noise_m": pick(self.estimate_position_noise_m, "pos"),
            "velocity_noise_mps": pick(self.estimate_velocity_noise_mps, "vel"),
            "attitude_noise_deg": pick(self.estimate_attitude_noise_deg, "att"),
            "drift_m_per_sqrt_s": pick(self.estimate_drift_m_per_sqrt_s, "drift"),
            "yaw_drift_deg_per_sqrt_s": pick(self.estimate_yaw_drift_deg_per_sqrt_s, "yaw_drift"),
        }
