"""Profile section owned by the planner: every threshold, speed, timeout and attempt count.

The defaults follow the paper's behaviour (seven phases, search by climbing, descend 10 cm and
retry, land when the perch time runs out) with numbers sized for a Crazyflie 2.1 (42 g with
camera and gear) under the default 150/25 mm nested target: the large marker is usable from
beyond 1.5 m, the small one below ~30 cm, frames arrive at 30 fps. ``docs/planner.md`` explains
where each value acts.
"""

from __future__ import annotations

import itertools

from pydantic import Field, model_validator

from groundstation.strict import StrictModel

THRUST_MAX = 65535


class PlannerSettings(StrictModel):
    rate_hz: float = Field(50.0, gt=0, le=200, description="Planner and setpoint clock.")

    # ---- Phase 1: approach ----------------------------------------------------------------
    approach_position_m: tuple[float, float, float] | None = Field(
        (0.0, 0.0, 1.2),
        description="Where to hover and search (x, y, z in W). None: hover where start() "
        "found the drone (for flights that start in the air below the target).",
    )
    approach_speed_mps: float = Field(
        0.30, gt=0, le=2.0, description="Horizontal speed of the approach setpoint ramp."
    )
    approach_climb_speed_mps: float = Field(
        0.25, gt=0, le=1.0, description="Vertical speed of the approach setpoint ramp (takeoff)."
    )
    approach_tolerance_m: float = Field(
        0.10, gt=0, description="The drone counts as arrived within this distance of the goal."
    )
    approach_settle_s: float = Field(
        0.5, ge=0, description="Time within the tolerance before searching starts (hover)."
    )
    approach_timeout_s: float = Field(
        30.0, gt=0, description="Land when the perching area is not reached in this time."
    )

    # ---- Phase 2: search ------------------------------------------------------------------
    ceiling_height_m: float = Field(
        2.0, gt=0.3, description="Height of the perching surface in W (bounds the search climb)."
    )
    min_ceiling_clearance_m: float = Field(
        0.25, gt=0, description="The search never climbs closer than this below the ceiling."
    )
    search_time_s: float = Field(3.0, gt=0, description="Look this long at each search height.")
    search_climb_step_m: float = Field(
        0.15, gt=0, description="Climb by this much after a search window without the target."
    )
    search_climb_speed_mps: float = Field(0.20, gt=0, le=1.0)
    search_max_attempts: int = Field(
        3, ge=1, description="Search windows (heights) tried before landing where it is."
    )

    # ---- Estimates (all phases) -----------------------------------------------------------
    max_estimate_age_s: float = Field(
        0.30, gt=0, description="Estimates whose frame is older than this are not acted on."
    )
    lost_target_hold_s: float = Field(
        1.0, gt=0, description="Hold position this long without a usable estimate, then search."
    )

    target_filter_tau_s: float = Field(
        0.3,
        ge=0,
        le=5.0,
        description="Time constant of the low-pass on the target position in "
        "W (drone + R_WL e per measured frame) that the phase 4/5 goals and horizontal gates act "
        "on. The target is fixed, so this averages camera noise without lagging the loop; "
        "0: act on each tick's error directly.",
    )
    target_filter_reset_s: float = Field(
        1.0,
        gt=0,
        description="A gap this long between measured frames restarts the low-pass "
        "at the next frame.",
    )

    # ---- Phase 3: pose estimation ---------------------------------------------------------
    stable_estimate_count: int = Field(
        5, ge=1, le=100, description="Consecutive measured frames needed for a stable estimate."
    )
    stable_spread_cm: float = Field(
        2.0, gt=0, description="Max spread (max - min) of x, y and z over those frames."
    )
    stable_spread_deg: float = Field(3.0, gt=0, description="Max spread of psi over those frames.")
    hover_tolerance_m: float = Field(
        0.05, gt=0, description="Phase 3 waits until the drone is this close to its hover point."
    )
    reposition_speed_mps: float = Field(
        0.20, gt=0, le=1.0, description="Ramp speed to a hover point (the 10 cm retry descent)."
    )
    pose_estimation_timeout_s: float = Field(
        5.0, gt=0, description="Without a stable estimate in this time, search again."
    )

    # ---- Phase 4: alignment ---------------------------------------------------------------
    align_gate_cm: float = Field(
        2.0, gt=0, description="Horizontal error at which alignment is done."
    )
    align_gate_deg: float = Field(
        5.0, gt=0, description="Heading error at which alignment is done."
    )
    align_hold_s: float = Field(
        0.3, ge=0, description="Both errors must stay inside the gates this long."
    )
    align_speed_mps: float = Field(
        0.15, gt=0, le=1.0, description="Speed limit of the horizontal setpoint (phases 4, 5)."
    )
    align_yaw_rate_dps: float = Field(
        30.0, gt=0, le=360, description="Rate limit of the yaw setpoint (phases 4, 5)."
    )

    align_integral_gain_per_s: float = Field(
        0.3,
        ge=0,
        le=2.0,
        description="Integral action on the horizontal error (phases 4, 5): "
        "removes the steady offset of the position controller in wind. Keep below "
        "1 / (4 * position time constant) to stay overdamped; 0 disables it.",
    )
    align_integral_zone_cm: float = Field(
        3.0, gt=0, description="The integral only accumulates within this horizontal error."
    )
    align_integral_limit_cm: float = Field(
        5.0, ge=0, description="Largest correction the integral may add to the goal."
    )

    # ---- Phase 5: ascend ------------------------------------------------------------------
    ascend_speed_mps: float = Field(0.15, gt=0, le=1.0, description="Climb rate toward the target.")
    ascend_near_speed_mps: float = Field(
        0.08, gt=0, le=1.0, description="Climb rate once closer than ascend_near_distance_cm."
    )
    ascend_near_distance_cm: float = Field(
        25.0, gt=0, description="Below this gear-to-surface distance the near values apply."
    )
    ascend_gate_cm: float = Field(
        4.0, gt=0, description="Horizontal error that stops the climb and re-aligns (far)."
    )
    ascend_gate_near_cm: float = Field(
        2.5, gt=0, description="The same gate once closer than ascend_near_distance_cm."
    )
    ascend_gate_deg: float = Field(10.0, gt=0, description="Heading error that re-aligns.")
    ascend_max_lead_m: float = Field(
        0.10, gt=0, description="The climbing setpoint is never more than this above the drone."
    )
    lost_push_distance_cm: float = Field(
        10.0,
        ge=0,
        description="Target lost in ascend for lost_target_hold_s with the last "
        "sighting this close to the surface (and within perch_gate_cm, the drone not come "
        "down since): push instead of searching. 0: always search.",
    )
    ascend_setpoint_margin_cm: float = Field(
        2.0,
        ge=0,
        description="Position control never aims the gear closer than this to the "
        "surface; the push does the last centimetres.",
    )
    ascend_backoff_gap_cm: float = Field(
        8.0,
        ge=0,
        description="At perch_start_distance_cm but off the perch gate: back the gear off to "
        "this far below the surface and centre there (closer in, the ceiling effect pulls the "
        "drone up onto the bare ceiling). 0: hold where it is.",
    )

    # ---- Phase 6: perch execution ---------------------------------------------------------
    perch_start_distance_cm: float = Field(
        5.0, gt=0, description="Gear-to-surface distance (e_z) at which the thrust push starts."
    )
    perch_gate_cm: float = Field(
        1.0, gt=0, description="Horizontal error required to start the push."
    )
    perch_max_horizontal_speed_mps: float = Field(
        0.05, gt=0, description="Horizontal speed required to start the push (it drifts on)."
    )
    perch_contact_distance_cm: float = Field(
        1.0,
        ge=0,
        description="Closer than this the gear is touching: push whatever the "
        "horizontal gates say (the attachment check decides).",
    )
    perch_thrust_ratio: float = Field(
        1.10,
        gt=1.0,
        le=2.0,
        description="The push's thrust as a multiple of the hover thrust measured from the "
        "drone's thrust log (controller.actuatorThrust; docs/planner.md): the push must "
        "accelerate up, and with the firmware's battery compensation a command is a force.",
    )
    perch_thrust_max: int = Field(
        60000,
        gt=0,
        le=THRUST_MAX,
        description="Largest push command: the firmware's legacy RPYT commander caps the "
        "thrust of an attitude setpoint at 60000.",
    )
    perch_thrust: int = Field(
        54000,
        gt=0,
        le=THRUST_MAX,
        description="Fallback push command (0..65535) when no hover thrust was measured "
        "(a firmware that does not log controller.actuatorThrust).",
    )
    hover_thrust_tau_s: float = Field(
        2.0, ge=0, le=30.0, description="Time constant of the hover-thrust average."
    )
    hover_thrust_min_s: float = Field(
        1.0, ge=0, description="Steady hover needed before the measured hover thrust is used."
    )
    hover_thrust_max_speed_mps: float = Field(
        0.05, gt=0, description="Only samples slower than this count as hover (not accelerating)."
    )
    hover_thrust_min_gap_m: float = Field(
        0.30,
        ge=0,
        description="Only samples this far below the ceiling count (the ceiling effect "
        "lowers the thrust a hover needs close to it).",
    )
    perch_push_s: float = Field(
        0.4, gt=0, description="Shortest push before completion (the ramp-down)."
    )
    perch_stopped_speed_mps: float = Field(
        0.05,
        gt=0,
        description="The push is at the surface when the drone got there (within "
        "perch_contact_distance_cm) and climbs slower than this: the surface stopped it.",
    )
    perch_push_max_s: float = Field(
        1.2,
        gt=0,
        description="Longest push: the push goes on until the state estimate is at the "
        "surface seen last in ascend (perch_stopped_speed_mps), at most this long.",
    )

    # ---- Phase 7: completion --------------------------------------------------------------
    ramp_down_s: float = Field(
        1.0, gt=0, description="Thrust is ramped from perch_thrust to ramp_down_end_thrust."
    )
    ramp_down_end_thrust: int = Field(0, ge=0, le=THRUST_MAX)
    attach_confirm_s: float = Field(
        0.3, ge=0, description="Extra time at the end thrust without a drop before motors stop."
    )
    drop_tolerance_m: float = Field(
        0.03, gt=0, description="A fall of more than this below the highest z = not attached."
    )
    drop_speed_mps: float = Field(
        0.25, gt=0, description="A downward speed above this = not attached."
    )
    completion_max_state_age_s: float = Field(
        0.30, gt=0, description="The ramp pauses while the state estimate is older than this."
    )
    retry_descend_m: float = Field(
        0.10, gt=0, description="After a failed attempt, descend this much and go to phase 3."
    )
    max_perch_attempts: int = Field(3, ge=1)
    perch_time_limit_s: float = Field(
        90.0, gt=0, description="Counted from the first sighting of the target; then land."
    )

    # ---- Safety -----------------------------------------------------------------------------
    low_battery_voltage_v: float = Field(
        3.1, ge=0, description="Land when the battery stays below this (0 disables the check)."
    )
    low_battery_debounce_s: float = Field(
        1.0, ge=0, description="Voltage must stay low this long (thrust sags the voltage)."
    )
    max_state_age_s: float = Field(
        1.0, gt=0, description="A state estimate older than this in flight = land."
    )
    hold_timeout_s: float = Field(30.0, gt=0, description="An operator hold lands after this.")
    defer_land_during_perch: bool = Field(
        True,
        description="A land/hold request during the push or ramp-down waits for its outcome "
        "(at most perch_push_max_s + ramp_down_s + attach_confirm_s): attached = motors off.",
    )

    # ---- Landing ----------------------------------------------------------------------------
    floor_height_m: float = Field(0.0, description="Floor height in W (the Land target).")
    land_speed_mps: float = Field(0.3, gt=0, le=1.0, description="Sets the Land duration.")
    land_min_duration_s: float = Field(1.5, gt=0)
    landed_height_m: float = Field(
        0.05, gt=0, description="Within this of the floor and still = landed."
    )
    landed_max_speed_mps: float = Field(
        0.10,
        gt=0,
        le=1.0,
        description="Landed also needs the vertical speed below this (still): a drone "
        "descending through the floor height is not on the floor yet.",
    )
    landed_settle_s: float = Field(0.3, ge=0)
    land_renew_lead_s: float = Field(
        0.5,
        gt=0,
        le=5.0,
        description="The firmware stops the motors when a Land's trajectory ends: this long "
        "before it ends, a drone still in the air and not held gets a new Land from where it is.",
    )
    land_renew_height_m: float = Field(
        0.3,
        gt=0,
        description="Touching down: within this of the floor as its Land ends, a drone is let "
        "finish it (above it, a new Land; phases/landing.py).",
    )
    land_timeout_margin_s: float = Field(
        3.0,
        ge=0,
        description="The landing's deadline, this long after the Land duration: with no fresh "
        "state the motors stop; a drone still in the air gets a new Land (phases/landing.py).",
    )

    @model_validator(mode="after")
    def _consistent(self) -> PlannerSettings:
        problems = consistency_problems(self)
        if problems:
            raise ValueError("; ".join(problems))
        return self


def _ordered(*values: float) -> bool:
    """``values`` strictly increasing; False for any NaN (every comparison with NaN is)."""
    return all(a < b for a, b in itertools.pairwise(values))


def _at_most(a: float, b: float) -> bool:
    return a <= b  # False for NaN


def consistency_problems(s: PlannerSettings) -> list[str]:
    """Cross-field rules, each a message naming its keys. Written so that NaN fails them."""
    problems = []
    top_m = s.ceiling_height_m - s.min_ceiling_clearance_m
    if not _ordered(s.floor_height_m, top_m):
        problems.append(
            f"planner.floor_height_m = {s.floor_height_m} must be below ceiling_height_m - "
            f"min_ceiling_clearance_m = {top_m:.3f} (no room to fly)"
        )
    if s.approach_position_m is not None:
        z_m = s.approach_position_m[2]
        if not _at_most(z_m, top_m + 1e-9):
            problems.append(
                f"planner.approach_position_m z = {z_m} is above "
                f"ceiling_height_m - min_ceiling_clearance_m = {top_m:.3f}"
            )
        if not _ordered(s.floor_height_m, z_m):
            problems.append(
                f"planner.approach_position_m z = {z_m} must be above floor_height_m = "
                f"{s.floor_height_m}"
            )
    if not _at_most(s.search_climb_step_m, top_m - s.floor_height_m):
        problems.append(
            f"planner.search_climb_step_m = {s.search_climb_step_m} is more than the flyable "
            f"height floor_height_m .. ceiling_height_m - min_ceiling_clearance_m "
            f"({top_m - s.floor_height_m:.3f} m)"
        )
    if not _ordered(s.ascend_setpoint_margin_cm, s.perch_start_distance_cm):
        problems.append(
            f"planner.ascend_setpoint_margin_cm = {s.ascend_setpoint_margin_cm} must be "
            f"below perch_start_distance_cm = {s.perch_start_distance_cm}"
        )
    if s.ascend_backoff_gap_cm > 0 and not _ordered(
        s.perch_start_distance_cm, s.ascend_backoff_gap_cm
    ):
        problems.append(
            f"planner.ascend_backoff_gap_cm = {s.ascend_backoff_gap_cm} must be above "
            f"perch_start_distance_cm = {s.perch_start_distance_cm} (or 0: no back-off)"
        )
    if not _ordered(s.perch_contact_distance_cm, s.perch_start_distance_cm):
        problems.append(
            f"planner.perch_contact_distance_cm = {s.perch_contact_distance_cm} must be "
            f"below perch_start_distance_cm = {s.perch_start_distance_cm}"
        )
    if not _at_most(s.perch_start_distance_cm, s.ascend_near_distance_cm):
        problems.append(
            f"planner.perch_start_distance_cm = {s.perch_start_distance_cm} must not exceed "
            f"ascend_near_distance_cm = {s.ascend_near_distance_cm} (the push starts in the "
            "near zone, under its tighter gate)"
        )
    if not (
        _at_most(s.perch_gate_cm, s.ascend_gate_near_cm)
        and _at_most(s.ascend_gate_near_cm, s.ascend_gate_cm)
    ):
        problems.append(
            "planner gates must satisfy perch_gate_cm <= ascend_gate_near_cm <= "
            f"ascend_gate_cm, got {s.perch_gate_cm}, {s.ascend_gate_near_cm}, "
            f"{s.ascend_gate_cm}"
        )
    if not _at_most(s.align_gate_cm, s.ascend_gate_near_cm):
        problems.append(
            f"planner.align_gate_cm = {s.align_gate_cm} must not exceed "
            f"ascend_gate_near_cm = {s.ascend_gate_near_cm} (it would re-align at once)"
        )
    if not _at_most(s.align_gate_deg, s.ascend_gate_deg):
        problems.append(
            f"planner.align_gate_deg = {s.align_gate_deg} must not exceed "
            f"ascend_gate_deg = {s.ascend_gate_deg}"
        )
    if not _at_most(s.perch_push_s, s.perch_push_max_s):
        problems.append(
            f"planner.perch_push_s = {s.perch_push_s} must not exceed "
            f"perch_push_max_s = {s.perch_push_max_s}"
        )
    if not _ordered(s.ramp_down_end_thrust, s.perch_thrust_max):
        problems.append(
            f"planner.ramp_down_end_thrust = {s.ramp_down_end_thrust} must be below "
            f"perch_thrust_max = {s.perch_thrust_max}"
        )
    if not _ordered(-1, s.ramp_down_end_thrust, s.perch_thrust, THRUST_MAX + 1):
        problems.append(
            f"planner thrusts must satisfy 0 <= ramp_down_end_thrust < perch_thrust <= "
            f"{THRUST_MAX} (the firmware's thrust command), got {s.ramp_down_end_thrust}, "
            f"{s.perch_thrust}"
        )
    timeouts = {
        "approach_timeout_s": s.approach_timeout_s,
        "search_time_s": s.search_time_s,
        "max_estimate_age_s": s.max_estimate_age_s,
        "lost_target_hold_s": s.lost_target_hold_s,
        "target_filter_reset_s": s.target_filter_reset_s,
        "pose_estimation_timeout_s": s.pose_estimation_timeout_s,
        "perch_push_s": s.perch_push_s,
        "perch_push_max_s": s.perch_push_max_s,
        "ramp_down_s": s.ramp_down_s,
        "completion_max_state_age_s": s.completion_max_state_age_s,
        "perch_time_limit_s": s.perch_time_limit_s,
        "max_state_age_s": s.max_state_age_s,
        "hold_timeout_s": s.hold_timeout_s,
        "land_min_duration_s": s.land_min_duration_s,
    }
    for name, value in timeouts.items():
        if not _ordered(0.0, value):
            problems.append(f"planner.{name} = {value} must be a time > 0 s")
    return problems
