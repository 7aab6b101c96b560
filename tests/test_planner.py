"""Planner transitions, timeouts and retries, driven by a hand-advanced clock (no asyncio).

The kinematic world of ``planner_kit`` (instant setpoint following unless a test says
otherwise, ideal estimates from geometry) moves the drone; tests switch visibility, battery,
link and supervisor flags and check the phase, the reason and the command of each tick.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from planner_kit import World, in_phase, run_until, step

from groundstation import records
from groundstation.planner import Phase, Planner, PlannerError, PlannerInputs, PlannerSettings
from groundstation.planner.phases import TERMINAL_PHASES
from groundstation.planner.transition import Cause
from groundstation.vocabulary import PAPER_PHASES

DT_S = 1.0 / 50.0


def phase_changes(planner: Planner) -> list[records.PhaseChange]:
    return [e for e in planner.drain_events() if isinstance(e, records.PhaseChange)]


def new(world: World | None = None, **settings) -> tuple[World, Planner]:
    return (world or World()), Planner(PlannerSettings(**settings))


def drive_to(phase: Phase, world: World | None = None, **settings) -> tuple[World, Planner]:
    """A fresh flight stopped on the first tick in ``phase``."""
    world, planner = new(world, **settings)
    if phase is Phase.HOLD:
        run_until(world, planner, in_phase(Phase.ALIGNMENT))
        planner.request_hold("test hold")
        step(world, planner)
    elif phase is Phase.LANDING:
        run_until(world, planner, in_phase(Phase.SEARCH))
        planner.request_land("test land")
        step(world, planner)
    else:
        run_until(world, planner, in_phase(phase))
    assert planner.phase is phase
    return world, planner


# ---- start and API misuse ----------------------------------------------------------------


def test_start_needs_a_state_estimate_and_step_needs_start():
    planner = Planner(PlannerSettings())
    with pytest.raises(PlannerError, match="state estimate"):
        planner.start(PlannerInputs(now_s=0.0))
    with pytest.raises(PlannerError, match="before start"):
        planner.step(PlannerInputs(now_s=0.0))


def test_start_twice_is_an_error_and_start_begins_at_approach_where_the_drone_is():
    world = World(pos_m=np.array([0.3, -0.2, 0.0]), yaw_deg=40.0)
    planner = Planner(PlannerSettings())
    tick = planner.start(world.inputs())
    assert planner.phase is Phase.APPROACH and tick.phase == "approach"
    assert tick.command == records.PositionSetpoint(0.3, -0.2, 0.0, 40.0)
    assert planner.outcome is None and not planner.done and planner.attempt == 1
    with pytest.raises(PlannerError, match="twice"):
        planner.start(world.inputs())


# ---- phase 1: approach -------------------------------------------------------------------


def test_approach_ramps_at_bounded_speeds_then_hovers_and_searches():
    s = PlannerSettings(approach_position_m=(0.6, -0.4, 1.2))
    world, planner = World(pos_m=np.array([0.0, 0.0, 0.0])), Planner(s)
    ticks = run_until(world, planner, in_phase(Phase.SEARCH))
    sps = [t.command for t in ticks if isinstance(t.command, records.PositionSetpoint)]
    xyz = np.array([[c.x_m, c.y_m, c.z_m] for c in sps])
    steps = np.diff(xyz, axis=0)
    assert np.max(np.hypot(steps[:, 0], steps[:, 1])) <= s.approach_speed_mps * DT_S + 1e-9
    assert np.max(np.abs(steps[:, 2])) <= s.approach_climb_speed_mps * DT_S + 1e-9
    # It gets there (the vertical leg is the longest) and hovers approach_settle_s first.
    np.testing.assert_allclose(xyz[-1], (0.6, -0.4, 1.2), atol=1e-9)
    min_time_s = 1.2 / s.approach_climb_speed_mps + s.approach_settle_s
    assert world.now_s >= min_time_s - 2 * DT_S
    change = phase_changes(planner)[-1]
    assert change.phase == "search" and change.previous == "approach"
    assert "perching area reached" in change.reason


def test_approach_position_none_hovers_where_it_started():
    world = World(pos_m=np.array([0.2, 0.1, 1.0]), visible=False)
    planner = Planner(PlannerSettings(approach_position_m=None))
    run_until(world, planner, in_phase(Phase.SEARCH), max_s=2.0)
    np.testing.assert_allclose(world.pos_m, (0.2, 0.1, 1.0), atol=1e-9)


def test_approach_timeout_lands():
    world, planner = new(World(frozen=True), approach_timeout_s=4.0)
    run_until(world, planner, in_phase(Phase.LANDING), max_s=5.0)
    assert world.now_s == pytest.approx(4.0, abs=2 * DT_S)
    assert "not reached in 4 s" in planner.reason


# ---- phase 2: search ---------------------------------------------------------------------


def test_search_climbs_a_step_per_window_then_lands_after_max_attempts():
    s = {"search_time_s": 2.0, "search_climb_step_m": 0.15, "search_max_attempts": 3}
    world, planner = drive_to(Phase.SEARCH, World(visible=False), **s)
    t0 = world.now_s
    heights, events = [], []
    ticks = run_until(world, planner, in_phase(Phase.LANDING), max_s=30.0)
    for tick in ticks:
        if isinstance(tick.command, records.PositionSetpoint):
            heights.append(tick.command.z_m)
    events = [e for e in planner.drain_events() if isinstance(e, records.Event)]
    assert [round(e.data["z_m"], 3) for e in events] == [1.35, 1.5]
    assert max(heights) == pytest.approx(1.5)
    climb_s = 2 * 0.15 / PlannerSettings().search_climb_speed_mps
    assert world.now_s - t0 == pytest.approx(3 * 2.0 + climb_s, abs=3 * DT_S)
    assert "not found in 3 searches" in planner.reason
    assert isinstance(ticks[-1].command, records.Land)


def test_search_climb_is_bounded_by_the_ceiling_clearance():
    s = {
        "approach_position_m": (0.0, 0.0, 1.6),
        "ceiling_height_m": 2.0,
        "min_ceiling_clearance_m": 0.25,
        "search_time_s": 1.0,
        "search_max_attempts": 4,
    }
    world, planner = drive_to(Phase.SEARCH, World(visible=False), **s)
    planner.drain_events()
    ticks = run_until(world, planner, in_phase(Phase.LANDING), max_s=30.0)
    top = max(t.command.z_m for t in ticks if isinstance(t.command, records.PositionSetpoint))
    assert top == pytest.approx(1.75)
    assert world.pos_m[2] <= 1.75 + 1e-9
    texts = [e.text for e in planner.drain_events() if isinstance(e, records.Event)]
    assert "climbing to 1.75 m" in texts[0]
    assert all("ceiling clearance bound 1.75 m" in t for t in texts[1:]) and len(texts) == 3


def test_search_finds_the_target_on_a_later_attempt():
    world, planner = drive_to(Phase.SEARCH, World(visible=False), search_time_s=1.0)
    run_until(world, planner, lambda p, w: p.search_attempt == 2, max_s=5.0)
    world.visible = True
    run_until(world, planner, in_phase(Phase.POSE_ESTIMATION), max_s=1.0)
    assert "target found (stage 1)" in planner.reason


def test_stale_estimates_are_not_acted_on():
    world = World(estimate_age_s=0.5)  # older than max_estimate_age_s = 0.3
    world, planner = drive_to(Phase.SEARCH, world, search_time_s=1.0, search_max_attempts=2)
    ticks = run_until(world, planner, in_phase(Phase.LANDING), max_s=10.0)
    assert ticks[-1].estimate_age_s == pytest.approx(0.5, abs=1 / 30 + 1e-6)
    assert any(
        isinstance(e, records.Event) and "not used" in e.text for e in planner.drain_events()
    )


# ---- phase 3: pose estimation ------------------------------------------------------------


class NoisyWorld(World):
    """Adds a deterministic alternating offset to the estimate (spread = 2 * amplitude)."""

    amplitude_cm: float = 0.0

    def inputs(self) -> PlannerInputs:
        inp = super().inputs()
        est = inp.estimate
        if est is None or self.amplitude_cm == 0:
            return inp
        sign = 1 if est.frame_index % 2 else -1
        e = est.merged
        merged = type(e)(e.x_cm + sign * self.amplitude_cm, e.y_cm, e.z_cm, e.psi_deg)
        est = records.EstimateRecord(
            est.frame_index, est.capture_time_s, est.stage, est.tracks, merged, est.predicted_to_s
        )
        return PlannerInputs(inp.now_s, inp.drone, est, inp.battery, inp.supervisor, inp.link_ok)


def test_pose_estimation_needs_n_consecutive_measured_frames():
    world, planner = drive_to(Phase.POSE_ESTIMATION, stable_estimate_count=8)
    t0 = world.now_s
    run_until(world, planner, in_phase(Phase.ALIGNMENT), max_s=2.0)
    # 8 frames at 30 fps: the first is seen on entry, 7 more take ~7/30 s.
    assert world.now_s - t0 >= 7 / 30 - DT_S
    assert "stable estimate: 8 frames" in planner.reason


def test_unstable_estimate_times_out_back_to_search():
    world = NoisyWorld()
    world.amplitude_cm = 1.5  # spread 3 cm > stable_spread_cm = 2
    world, planner = drive_to(Phase.POSE_ESTIMATION, world, pose_estimation_timeout_s=2.0)
    t0 = world.now_s
    run_until(world, planner, in_phase(Phase.SEARCH), max_s=3.0)
    assert world.now_s - t0 == pytest.approx(2.0, abs=2 * DT_S)
    assert "no stable estimate in 2.0 s" in planner.reason


def test_small_spread_is_stable():
    world = NoisyWorld()
    world.amplitude_cm = 0.8  # spread 1.6 cm <= 2
    world, planner = drive_to(Phase.POSE_ESTIMATION, world)
    run_until(world, planner, in_phase(Phase.ALIGNMENT), max_s=1.0)


def test_target_lost_in_pose_estimation_searches_again():
    world, planner = drive_to(Phase.POSE_ESTIMATION, lost_target_hold_s=0.8)
    world.visible = False
    t0 = world.now_s
    run_until(world, planner, in_phase(Phase.SEARCH), max_s=2.0)
    assert world.now_s - t0 == pytest.approx(0.8, abs=1 / 30 + 2 * DT_S)
    assert planner.reason.startswith("target lost 0.8 s")


# ---- phase 4: alignment ------------------------------------------------------------------


def test_alignment_moves_toward_the_target_in_world_with_speed_and_yaw_rate_limits():
    # Drone heading 90 deg (x_B = +y_W); target 0.3 m along +x_W and rotated 40 deg.
    world = World(pos_m=np.zeros(3), yaw_deg=90.0, target_xy_m=(0.3, 0.0), target_yaw_deg=130.0)
    s = PlannerSettings()
    world, planner = drive_to(Phase.ALIGNMENT, world)
    assert world.truth().y_cm == pytest.approx(-30.0, abs=0.5)  # target to the drone's right
    ticks = run_until(world, planner, in_phase(Phase.ASCEND), max_s=10.0)
    sps = [t.command for t in ticks if isinstance(t.command, records.PositionSetpoint)]
    xy = np.array([[c.x_m, c.y_m] for c in sps])
    assert np.max(np.hypot(*np.diff(xy, axis=0).T)) <= s.align_speed_mps * DT_S + 1e-9
    yaws = np.array([c.yaw_deg for c in sps])
    assert np.max(np.abs(np.diff(yaws))) <= s.align_yaw_rate_dps * DT_S + 1e-9
    assert sps[0].x_m > 0 and abs(sps[0].y_m) < 1e-6  # first step goes along +x_W
    assert world.pos_m[0] == pytest.approx(0.3, abs=s.align_gate_cm / 100)
    assert world.yaw_deg == pytest.approx(130.0, abs=s.align_gate_deg)
    # Rotation of 40 deg at 30 deg/s bounds the alignment time from below.
    assert len(sps) * DT_S >= 40.0 / s.align_yaw_rate_dps


def test_alignment_waits_for_both_gates_for_align_hold_s():
    world = World(target_yaw_deg=20.0)
    world, planner = drive_to(Phase.ALIGNMENT, world, align_hold_s=0.5)
    entered = None
    while planner.phase is Phase.ALIGNMENT:
        step(world, planner)
        e = world.truth()
        inside = e.horizontal_cm <= 2.0 and abs(e.psi_deg) <= 5.0
        if inside and entered is None:
            entered = world.now_s
    assert planner.phase is Phase.ASCEND
    assert world.now_s - entered >= 0.5 - 2 * DT_S
    assert planner.reason.startswith("aligned:")


def test_frozen_drone_never_aligns_and_the_perch_time_limit_lands():
    world = World(target_xy_m=(0.2, 0.0))
    world, planner = drive_to(Phase.ALIGNMENT, world, perch_time_limit_s=6.0)
    first_sighting_s = next(
        c.time_s for c in phase_changes(planner) if c.phase == "pose_estimation"
    )
    world.frozen = True
    run_until(world, planner, in_phase(Phase.LANDING), max_s=10.0)
    assert world.now_s - first_sighting_s == pytest.approx(6.0, abs=2 * DT_S)
    assert "perch time limit 6 s" in planner.reason


# ---- phase 5: ascend ---------------------------------------------------------------------


def test_ascend_climbs_at_the_ascend_speeds_and_slows_near_the_surface():
    s = PlannerSettings()
    world, planner = drive_to(Phase.ASCEND)
    z_far, z_near = [], []
    while planner.phase is Phase.ASCEND:
        tick = step(world, planner)
        if isinstance(tick.command, records.PositionSetpoint):
            (z_near if world.truth().z_cm < s.ascend_near_distance_cm else z_far).append(
                tick.command.z_m
            )
    assert np.max(np.diff(z_far)) == pytest.approx(s.ascend_speed_mps * DT_S, rel=1e-6)
    assert np.max(np.diff(z_near)) <= s.ascend_near_speed_mps * DT_S + 1e-9
    assert planner.phase is Phase.PERCH_EXECUTION


def test_leaving_the_ascend_gate_stops_the_climb_and_realigns():
    world, planner = drive_to(Phase.ASCEND)
    step(world, planner, 20)
    world.pos_m[0] += 0.05  # gust: 5 cm off > ascend_gate_cm = 4
    tick = step(world, planner)
    assert planner.phase is Phase.ALIGNMENT
    assert "left the ascend gate: 5.0 cm > 4.0 cm" in planner.reason
    z_hold = tick.command.z_m
    ticks = run_until(world, planner, in_phase(Phase.ASCEND), max_s=5.0)
    assert all(t.command.z_m == pytest.approx(z_hold) for t in ticks[:-1])


def test_the_gate_is_tighter_near_the_surface():
    s = PlannerSettings()
    world, planner = drive_to(Phase.ASCEND)
    run_until(world, planner, lambda p, w: w.truth().z_cm < s.ascend_near_distance_cm - 2)
    world.pos_m[1] += 0.03  # 3 cm: inside the far gate (4), outside the near one (2.5)
    step(world, planner)
    assert planner.phase is Phase.ALIGNMENT and "> 2.5 cm" in planner.reason


def test_heading_leaving_the_gate_realigns():
    world, planner = drive_to(Phase.ASCEND)
    world.yaw_deg += 15.0
    step(world, planner)
    assert planner.phase is Phase.ALIGNMENT and "heading left the ascend gate" in planner.reason


def test_target_lost_during_ascend_holds_then_searches():
    world, planner = drive_to(Phase.ASCEND, lost_target_hold_s=1.2)
    step(world, planner, 10)
    world.visible = False
    t_lost = world._last_frame_s  # last frame that still saw the target
    held = []
    ticks = run_until(world, planner, in_phase(Phase.SEARCH), max_s=3.0)
    for tick in ticks[1:-1]:
        held.append((tick.command.x_m, tick.command.y_m, tick.command.z_m))
    assert len(set(held)) == 1  # position held while lost
    assert world.now_s - t_lost == pytest.approx(1.2, abs=1 / 30 + 2 * DT_S)
    assert planner.reason == "target lost 1.2 s during ascend: search"


def _lose_the_target_just_below_the_surface(**settings):
    """Ascend until the gear is 7.5 cm below (closer than lost_push_distance_cm = 8, farther
    than the push start), then the camera sees nothing and the drone stays where it is."""
    world, planner = drive_to(Phase.ASCEND, lost_push_distance_cm=8.0, **settings)
    run_until(world, planner, lambda p, w: w.truth().z_cm < 7.5)
    assert planner.phase is Phase.ASCEND
    world.visible = False
    world.frozen = True
    return world, planner


def test_target_lost_at_the_surface_pushes_after_the_hold():
    world, planner = _lose_the_target_just_below_the_surface(lost_target_hold_s=0.8)
    t_lost = world._last_frame_s
    ticks = run_until(world, planner, in_phase(Phase.PERCH_EXECUTION), max_s=2.0)
    assert planner.phase is Phase.PERCH_EXECUTION
    assert world.now_s - t_lost == pytest.approx(0.8, abs=1 / 30 + 2 * DT_S)
    assert "target lost" in planner.reason and "push" in planner.reason
    held = {(t.command.x_m, t.command.y_m, t.command.z_m) for t in ticks[1:-1]}
    assert len(held) == 1  # position held while waiting
    assert isinstance(ticks[-1].command, records.AttitudeSetpoint)


def test_target_lost_at_the_surface_after_coming_down_searches():
    world, planner = _lose_the_target_just_below_the_surface()
    world.pos_m[2] -= 0.05  # it came down since the last sighting: not at the surface
    run_until(world, planner, in_phase(Phase.SEARCH), max_s=2.0)
    assert planner.phase is Phase.SEARCH and "during ascend" in planner.reason


def test_target_lost_at_the_surface_searches_when_disabled():
    world, planner = drive_to(Phase.ASCEND, lost_push_distance_cm=0.0)
    run_until(world, planner, lambda p, w: w.truth().z_cm < 7.5)
    world.visible = False
    world.frozen = True
    run_until(world, planner, in_phase(Phase.SEARCH), max_s=2.0)
    assert planner.phase is Phase.SEARCH


def test_gates_act_on_the_low_passed_target_not_on_one_noisy_frame():
    """Frames alternating 3 cm either side of the target (mean: on target) exceed the 2 cm
    alignment gate on every frame; the low-passed target position passes it."""

    def align(tau_s: float) -> Planner:
        world, planner = drive_to(Phase.ALIGNMENT, target_filter_tau_s=tau_s)
        world.frozen = True
        assert world.horizontal_miss_m() < 0.005  # it starts on target and stays there
        for _ in range(int(3.0 * 50)):
            est = world.inputs()
            if est.estimate is not None and est.estimate.merged is not None:
                m = est.estimate.merged
                sign = 1.0 if est.estimate.frame_index % 2 else -1.0
                noisy = dataclasses.replace(
                    est.estimate, merged=dataclasses.replace(m, x_cm=m.x_cm + 3.0 * sign)
                )
                est = dataclasses.replace(est, estimate=noisy)
            tick = planner.step(est)
            world.apply(tick.command, DT_S)
            if planner.phase is not Phase.ALIGNMENT:
                break
        return planner

    assert align(0.3).phase is Phase.ASCEND
    assert align(0.0).phase is Phase.ALIGNMENT


def test_off_the_perch_gate_at_the_push_distance_it_backs_off_centres_and_climbs_again():
    """Where the push would start, off-centre: the gear backs off to ``ascend_backoff_gap_cm``
    (closer in, the ceiling effect pulls a holding drone onto the bare ceiling), centres
    there, then climbs again and pushes centred."""
    s = PlannerSettings()
    world, planner = drive_to(Phase.ASCEND)
    run_until(world, planner, lambda p, w: w.truth().z_cm < s.perch_start_distance_cm + 1)
    world.frozen = True
    world.pos_m[0] += 0.02  # 2 cm: inside the near gate, outside the perch gate (1.0)
    world.pos_m[2] = world.ceiling_m - 0.035 - 0.045  # 4.5 cm below
    planner.drain_events()
    ticks = [step(world, planner) for _ in range(40)]
    assert planner.phase is Phase.ASCEND
    zs = [t.command.z_m for t in ticks[1:]]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(zs))  # never up while off-centre
    gap_z = world.ceiling_m - 0.035 - s.ascend_backoff_gap_cm / 100
    assert zs[-1] == pytest.approx(gap_z, abs=2e-3)  # ... down to the gap, and held there
    texts = [e.text for e in planner.drain_events() if isinstance(e, records.Event)]
    assert any("back off to 8 cm" in t for t in texts), texts
    world.frozen = False
    run_until(world, planner, in_phase(Phase.PERCH_EXECUTION), max_s=3.0)
    assert world.horizontal_miss_m() <= s.perch_gate_cm / 100
    assert world.truth().z_cm <= s.perch_start_distance_cm


def test_without_a_back_off_gap_an_off_centre_drone_holds_its_setpoint():
    s = PlannerSettings(ascend_backoff_gap_cm=0.0)
    world, planner = drive_to(Phase.ASCEND, ascend_backoff_gap_cm=0.0)
    run_until(world, planner, lambda p, w: w.truth().z_cm < s.perch_start_distance_cm + 1)
    world.frozen = True
    world.pos_m[0] += 0.02
    world.pos_m[2] = world.ceiling_m - 0.035 - 0.045
    ticks = [step(world, planner) for _ in range(20)]
    assert planner.phase is Phase.ASCEND
    assert {t.command.z_m for t in ticks[1:]} == {ticks[1].command.z_m}  # no more climbing


def test_a_re_alignment_close_under_the_surface_moves_down_to_the_back_off_gap():
    s = PlannerSettings()
    world, planner = drive_to(Phase.ASCEND)
    run_until(world, planner, lambda p, w: w.truth().z_cm < s.perch_start_distance_cm + 1)
    world.frozen = True  # held off-centre: alignment cannot finish
    world.pos_m[0] += 0.04  # 4 cm: outside the near gate (2.5): re-align
    ticks = [step(world, planner) for _ in range(40)]
    assert planner.phase is Phase.ALIGNMENT
    gap_z = world.ceiling_m - 0.035 - s.ascend_backoff_gap_cm / 100
    assert ticks[-1].command.z_m == pytest.approx(gap_z, abs=2e-3)


# ---- phases 6 and 7: push, completion, retries -------------------------------------------


def test_push_is_level_at_perch_thrust_for_perch_push_s():
    s = PlannerSettings()
    world, planner = drive_to(Phase.PERCH_EXECUTION)
    assert "cm below the surface" in planner.reason
    ticks = run_until(world, planner, in_phase(Phase.COMPLETION), max_s=2.0)
    pushes = [t.command for t in ticks[:-1]]
    assert all(c == records.AttitudeSetpoint(0.0, 0.0, 0.0, s.perch_thrust) for c in pushes)
    assert len(pushes) * DT_S == pytest.approx(s.perch_push_s, abs=DT_S)
    assert world.attached


def test_completion_ramps_thrust_down_then_stops_motors_when_attached():
    s = PlannerSettings()
    world, planner = drive_to(Phase.COMPLETION)
    ticks = run_until(world, planner, lambda p, w: p.done, max_s=3.0)
    thrusts = [t.command.thrust for t in ticks[:-1]]
    assert thrusts[0] <= s.perch_thrust and thrusts == sorted(thrusts, reverse=True)
    assert min(thrusts) == s.ramp_down_end_thrust
    assert len(thrusts) * DT_S == pytest.approx(s.ramp_down_s + s.attach_confirm_s, abs=2 * DT_S)
    assert isinstance(ticks[-1].command, records.StopMotors)
    assert planner.phase is Phase.PERCHED and planner.outcome == "perched"
    assert planner.reason.startswith("attached: no drop during ramp-down")
    assert step(world, planner).command is None  # StopMotors is sent once


def test_failed_attempt_descends_10_cm_and_returns_to_phase_3():
    s = PlannerSettings()
    world, planner = drive_to(Phase.COMPLETION, World(magnet_works=[False, True]))
    z_top = world.pos_m[2]
    run_until(world, planner, in_phase(Phase.POSE_ESTIMATION), max_s=3.0)
    assert planner.attempt == 2
    assert "attempt 1/3 failed, descend 10 cm" in planner.reason
    tick = step(world, planner)
    assert isinstance(tick.command, records.PositionSetpoint)
    run_until(world, planner, in_phase(Phase.ALIGNMENT), max_s=3.0)
    assert world.pos_m[2] == pytest.approx(z_top - s.retry_descend_m, abs=s.hover_tolerance_m)
    run_until(world, planner, lambda p, w: p.done, max_s=30.0)
    assert planner.outcome == "perched" and planner.attempt == 2


def test_attempts_exhausted_land():
    world, planner = drive_to(Phase.COMPLETION, World(magnet_works=False), max_perch_attempts=2)
    run_until(world, planner, in_phase(Phase.LANDING), max_s=30.0)
    assert planner.attempt == 2 and "attempt 2/2 failed, none left: land" in planner.reason
    run_until(world, planner, lambda p, w: p.done, max_s=15.0)
    assert planner.outcome == "landed" and world.pos_m[2] == pytest.approx(0.0, abs=0.05)


def test_failure_after_the_perch_time_limit_lands_instead_of_retrying():
    world, planner = drive_to(Phase.COMPLETION, World(magnet_works=False))
    planner.settings.perch_time_limit_s = 1.0  # long passed
    run_until(world, planner, in_phase(Phase.LANDING), max_s=3.0)
    assert planner.attempt == 1 and "perch time limit 1 s passed" in planner.reason


def test_drop_by_distance_is_detected():
    """A slow sag (below drop_speed_mps) is caught by drop_tolerance_m."""
    world, planner = drive_to(Phase.COMPLETION, World(magnet_works=False))
    world.frozen = True
    planner.drain_events()
    while planner.phase is Phase.COMPLETION:
        world.pos_m[2] -= 0.004  # 0.2 m/s < 0.25 m/s
        step(world, planner)
    assert "dropped 3." in planner.reason and planner.phase is Phase.POSE_ESTIMATION


def test_ramp_pauses_while_the_state_estimate_is_stale():
    s = PlannerSettings()
    world, planner = drive_to(Phase.COMPLETION)
    world.frozen = True
    world.state_delay_s = 0.5  # > completion_max_state_age_s, < max_state_age_s
    thrusts = [step(world, planner).command.thrust for _ in range(20)]
    assert len(set(thrusts)) == 1
    world.state_delay_s = 0.0
    run_until(world, planner, lambda p, w: p.done, max_s=3.0)
    assert world.now_s >= 20 * DT_S + s.ramp_down_s


# ---- safety: every phase ------------------------------------------------------------------

FLYING = (*PAPER_PHASES, Phase.HOLD)


@pytest.mark.parametrize("phase", FLYING, ids=str)
def test_low_battery_lands_from_every_phase(phase):
    world, planner = drive_to(phase, World(magnet_works=False))
    world.battery_low = True
    tick = step(world, planner)
    if phase in (Phase.PERCH_EXECUTION, Phase.COMPLETION):
        # Deferred until the attempt's outcome (here: not attached) then land, not retry.
        run_until(world, planner, in_phase(Phase.LANDING), max_s=3.0)
        assert "low battery" in planner.reason and planner.attempt == 1
    else:
        assert planner.phase is Phase.LANDING and isinstance(tick.command, records.Land)
        assert planner.reason.startswith("low battery")
    run_until(world, planner, lambda p, w: p.done, max_s=15.0)
    assert planner.outcome == "landed" and world.pos_m[2] == pytest.approx(0.0, abs=0.05)


@pytest.mark.parametrize("phase", (Phase.PERCH_EXECUTION, Phase.COMPLETION), ids=str)
def test_low_battery_during_the_push_can_land_at_once(phase):
    world, planner = drive_to(phase, defer_land_during_perch=False)
    world.battery_low = True
    tick = step(world, planner)
    assert planner.phase is Phase.LANDING and isinstance(tick.command, records.Land)


def test_low_battery_during_a_successful_push_ends_perched():
    world, planner = drive_to(Phase.PERCH_EXECUTION)
    world.battery_low = True
    run_until(world, planner, lambda p, w: p.done, max_s=3.0)
    assert planner.outcome == "perched"


def test_low_voltage_is_debounced():
    world, planner = drive_to(Phase.ALIGNMENT, low_battery_debounce_s=1.0)
    world.battery_v = 3.0
    step(world, planner, 25)
    world.battery_v = 3.5  # a sag under thrust, recovered
    step(world, planner)
    world.battery_v = 3.0
    t0 = world.now_s
    run_until(world, planner, in_phase(Phase.LANDING), max_s=2.0)
    assert world.now_s - t0 == pytest.approx(1.0, abs=2 * DT_S)
    assert "3.00 V < 3.1 V" in planner.reason


@pytest.mark.parametrize("phase", (*FLYING, Phase.LANDING), ids=str)
def test_emergency_stop_from_every_phase(phase):
    world, planner = drive_to(phase)
    assert planner.emergency_stop("operator e-stop") == records.StopMotors()
    assert planner.phase is Phase.ABORTED and planner.outcome == "aborted" and planner.done
    tick = step(world, planner)
    assert isinstance(tick.command, records.StopMotors) and tick.phase == "aborted"
    assert step(world, planner).command is None
    last = phase_changes(planner)[-1]
    assert (last.phase, last.previous, last.reason) == ("aborted", phase.value, "operator e-stop")


def test_emergency_stop_after_the_end_keeps_the_outcome():
    world, planner = drive_to(Phase.COMPLETION)
    run_until(world, planner, lambda p, w: p.done)
    planner.emergency_stop()
    assert planner.outcome == "perched"


@pytest.mark.parametrize("phase", (*FLYING, Phase.LANDING), ids=str)
def test_crash_from_every_phase_stops_motors(phase):
    world, planner = drive_to(phase)
    world.crashed = True
    tick = step(world, planner)
    assert planner.phase is Phase.CRASHED and planner.outcome == "crashed"
    assert isinstance(tick.command, records.StopMotors)


@pytest.mark.parametrize("phase", FLYING, ids=str)
@pytest.mark.parametrize("how", ["link_ok", "link_lost"])
def test_lost_link_lands_from_every_phase(phase, how):
    world, planner = drive_to(phase)
    if how == "link_ok":
        world.link_ok = False
    else:
        planner.link_lost("radio: no packet for 0.5 s")
    tick = step(world, planner)
    assert planner.phase is Phase.LANDING and isinstance(tick.command, records.Land)
    assert "land" in planner.reason and planner.cause is Cause.LINK_LOST
    # Nothing more is heard from the drone: the land deadline still ends it.
    world.drone_state_missing = True
    world.frozen = True
    run_until(world, planner, lambda p, w: p.done, max_s=20.0)
    assert planner.outcome == "landed" and "land time elapsed (no state)" in planner.reason
    assert planner.cause is Cause.NO_STATE_AT_THE_DEADLINE  # what the safe exit reads


def test_stale_state_estimate_lands():
    world, planner = drive_to(Phase.ASCEND, max_state_age_s=1.0)
    world.state_delay_s = 1.1
    step(world, planner)
    assert planner.phase is Phase.LANDING and "state estimate 1.10 s old" in planner.reason


# ---- operator requests ---------------------------------------------------------------------


def test_hold_freezes_the_setpoint_and_resume_re_estimates():
    world, planner = drive_to(Phase.ALIGNMENT, World(target_xy_m=(0.3, 0.0)))
    planner.request_hold("operator pause")
    ticks = [step(world, planner) for _ in range(100)]
    assert planner.phase is Phase.HOLD and planner.reason == "operator pause"
    assert len({(t.command.x_m, t.command.y_m, t.command.z_m) for t in ticks}) == 1
    planner.request_resume()
    step(world, planner)
    assert planner.phase is Phase.POSE_ESTIMATION and "resume" in planner.reason
    run_until(world, planner, lambda p, w: p.done, max_s=40.0)
    assert planner.outcome == "perched"


@pytest.mark.parametrize(
    "held, resumed", [(Phase.APPROACH, Phase.APPROACH), (Phase.SEARCH, Phase.SEARCH)], ids=str
)
def test_resume_returns_to_approach_or_search(held, resumed):
    world, planner = drive_to(held, World(visible=False))
    planner.request_hold()
    step(world, planner)
    planner.request_resume()
    step(world, planner)
    assert planner.phase is resumed


def test_hold_timeout_lands_and_resume_outside_hold_is_ignored():
    world, planner = drive_to(Phase.SEARCH, World(visible=False), hold_timeout_s=2.0)
    planner.request_resume()
    step(world, planner)
    assert planner.phase is Phase.SEARCH
    assert any("resume ignored" in getattr(e, "text", "") for e in planner.drain_events())
    planner.request_hold()
    step(world, planner)
    run_until(world, planner, in_phase(Phase.LANDING), max_s=3.0)
    assert "hold timed out after 2 s" in planner.reason


def test_hold_during_the_push_waits_for_the_outcome():
    world, planner = drive_to(Phase.PERCH_EXECUTION, World(magnet_works=[False, True]))
    planner.request_hold()
    run_until(world, planner, lambda p, w: p.phase not in (Phase.PERCH_EXECUTION, Phase.COMPLETION))
    assert planner.phase is Phase.HOLD and planner.attempt == 2
    planner.request_resume()
    run_until(world, planner, lambda p, w: p.done, max_s=30.0)
    assert planner.outcome == "perched"


def test_operator_land_from_search_lands_where_it_is():
    world, planner = drive_to(Phase.LANDING)
    land = [c for c in world.commands if isinstance(c, records.Land)]
    assert len(land) == 1 and land[0].height_m == 0.0
    assert land[0].duration_s == pytest.approx(1.2 / PlannerSettings().land_speed_mps)
    ticks = run_until(world, planner, lambda p, w: p.done, max_s=10.0)
    assert all(t.command is None for t in ticks[:-1])
    assert isinstance(ticks[-1].command, records.StopMotors)
    assert planner.outcome == "landed" and "on the floor" in planner.reason


# ---- ticks and events ----------------------------------------------------------------------


def test_ticks_report_phase_time_attempt_error_and_age():
    world, planner = drive_to(Phase.ALIGNMENT, World(estimate_age_s=0.08))
    step(world, planner, 5)
    inputs = world.inputs()
    tick = planner.step(inputs)
    assert tick.phase == "alignment" and tick.attempt == 1
    assert tick.time_s == inputs.now_s
    assert tick.time_in_phase_s == pytest.approx(6 * DT_S)
    assert tick.error == inputs.estimate.merged == world.truth()
    assert 0.08 - 1e-9 <= tick.estimate_age_s <= 0.08 + 1 / 30 + 1e-9


def test_every_phase_change_is_an_event_with_a_reason():
    world, planner = new()
    run_until(world, planner, lambda p, w: p.done)
    changes = phase_changes(planner)
    assert [c.phase for c in changes] == [p.value for p in PAPER_PHASES] + ["perched"]
    assert all(c.reason for c in changes)
    assert all(a.phase == b.previous for a, b in itertools.pairwise(changes))


# ---- settings -------------------------------------------------------------------------------


def test_settings_reject_an_approach_above_the_ceiling_clearance():
    with pytest.raises(ValueError, match="approach_position_m z = 1.9"):
        PlannerSettings(approach_position_m=(0, 0, 1.9), ceiling_height_m=2.0)


def test_settings_reject_inconsistent_gates():
    with pytest.raises(ValueError, match="perch_gate_cm <= ascend_gate_near_cm"):
        PlannerSettings(perch_gate_cm=3.0)
    with pytest.raises(ValueError, match="align_gate_cm"):
        PlannerSettings(align_gate_cm=3.0)
    with pytest.raises(ValueError, match="ascend_setpoint_margin_cm"):
        PlannerSettings(ascend_setpoint_margin_cm=6.0)


def test_profile_carries_the_planner_section():
    from groundstation.profile import load_profile

    p = load_profile()
    assert p.planner.retry_descend_m == pytest.approx(0.10)
    assert (
        p.planner.ceiling_height_m - p.planner.min_ceiling_clearance_m
        >= (p.planner.approach_position_m[2])
    )


# ---- every exit is a defined state ---------------------------------------------------------


@pytest.mark.parametrize("seed", range(12))
def test_random_faults_always_end_in_a_terminal_state(seed):
    """Random faults at random times: every run ends with the motors stopped."""
    rng = np.random.default_rng(seed)
    world = World(
        pos_m=np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0]),
        yaw_deg=float(rng.uniform(-180, 180)),
        target_yaw_deg=float(rng.uniform(-180, 180)),
        tau_s=float(rng.uniform(0.0, 0.3)),
        magnet_works=[bool(rng.random() < 0.5) for _ in range(3)],
    )
    planner = Planner(PlannerSettings(perch_time_limit_s=40.0))
    faults = ["hide", "show", "battery", "link", "hold", "resume", "land", "crash", "estop"]
    schedule = sorted(
        (float(rng.uniform(0, 30)), str(rng.choice(faults))) for _ in range(rng.integers(0, 5))
    )
    planner.start(world.inputs())
    while not planner.done and world.now_s < 200.0:
        while schedule and schedule[0][0] <= world.now_s:
            _, fault = schedule.pop(0)
            {
                "hide": lambda: setattr(world, "visible", False),
                "show": lambda: setattr(world, "visible", True),
                "battery": lambda: setattr(world, "battery_low", True),
                "link": lambda: setattr(world, "link_ok", False),
                "hold": lambda: planner.request_hold(),
                "resume": lambda: planner.request_resume(),
                "land": lambda: planner.request_land(),
                "crash": lambda: setattr(world, "crashed", True),
                "estop": lambda: planner.emergency_stop(),
            }[fault]()
        world.apply(planner.step(world.inputs()).command, DT_S)
    assert planner.done, f"seed {seed}: still {planner.phase} at {world.now_s:.1f} s"
    assert planner.phase in TERMINAL_PHASES
    assert planner.outcome in ("perched", "landed", "aborted", "crashed")
    assert isinstance(world.commands[-1], records.StopMotors)
    if planner.outcome == "perched":
        assert world.attached
    if planner.outcome == "landed":
        assert world.pos_m[2] <= 0.05 or not world.link_ok


def test_requests_while_landing_are_ignored_with_an_event():
    world, planner = drive_to(Phase.LANDING)
    planner.drain_events()
    planner.request_hold("late hold")
    planner.request_resume()
    planner.request_land("late land")
    step(world, planner)
    assert planner.phase is Phase.LANDING
    texts = [e.text for e in planner.drain_events() if isinstance(e, records.Event)]
    assert "late land: ignored while landing" in texts and "resume ignored: landing" in texts


def test_touching_the_surface_pushes_even_outside_the_gates():
    """Sucked up by the ceiling effect off-centre: the attachment check decides, not the gate."""
    world, planner = drive_to(Phase.ASCEND, World(half_fov_deg=85.0))
    world.frozen = True
    world.pos_m[0] += 0.03  # 3 cm off: outside every ascend gate near the surface
    world.pos_m[2] = world.ceiling_m - 0.035 - 0.005  # gear 0.5 cm below the surface
    step(world, planner)
    assert planner.phase is Phase.PERCH_EXECUTION
    assert planner.reason.startswith("gear touching (0.5 cm), 3.0 cm off")


def test_realigning_freezes_the_setpoint_of_a_lagging_climb():
    """The climbing setpoint leads a lagging drone by < ascend_max_lead_m; re-aligning stops
    the setpoint, so the drone rises at most that lead, never toward the surface margin."""
    s = PlannerSettings()
    world, planner = drive_to(Phase.ASCEND, World(tau_s=0.3))
    step(world, planner, 60)
    world.pos_m[0] += 0.05
    z0 = world.pos_m[2]
    tick = step(world, planner)
    assert planner.phase is Phase.ALIGNMENT
    z_sp = tick.command.z_m
    assert 0.02 < z_sp - z0 <= s.ascend_max_lead_m
    ticks = []
    while planner.phase is Phase.ALIGNMENT:
        ticks.append(step(world, planner))
        assert world.pos_m[2] <= z_sp + 1e-9
    assert {t.command.z_m for t in ticks[:-1]} == {z_sp}


def test_a_search_that_starts_above_the_clearance_bound_moves_down_to_it():
    """Lost just under the ceiling (after a failed attempt): the search looks from the bound."""
    world, planner = drive_to(Phase.ASCEND, search_time_s=1.0)
    run_until(world, planner, lambda p, w: w.pos_m[2] > 1.8)
    world.visible = False
    run_until(world, planner, lambda p, w: p.search_attempt == 2, max_s=5.0)
    texts = [e.text for e in planner.drain_events() if isinstance(e, records.Event)]
    assert "down to the ceiling clearance bound 1.75 m" in texts[-1]
    run_until(world, planner, in_phase(Phase.LANDING), max_s=10.0)
    last_sp = [c for c in world.commands if isinstance(c, records.PositionSetpoint)][-1]
    assert last_sp.z_m == pytest.approx(1.75)


@pytest.mark.parametrize("phase", FLYING, ids=str)
def test_an_operator_land_from_every_phase_ends_on_the_floor_or_perched(phase):
    """What Ctrl+C and SIGTERM/SIGHUP/SIGQUIT ask of the planner, in every flying phase: the
    drone lands where it is; during the push (magnet working) the catch may complete first,
    and then it is perched with the motors off, never left pressed to the ceiling."""
    world, planner = drive_to(phase)
    planner.request_land("SIGTERM received: landing")
    run_until(world, planner, lambda p, w: p.done, max_s=30.0)
    assert isinstance(world.commands[-1], records.StopMotors)
    if phase in (Phase.PERCH_EXECUTION, Phase.COMPLETION) and planner.outcome == "perched":
        assert world.attached
    else:
        assert planner.outcome == "landed", (planner.outcome, planner.reason)
        assert world.pos_m[2] == pytest.approx(0.0, abs=0.05) and not world.attached
        assert Phase.LANDING.value in [c.phase for c in phase_changes(planner)]
