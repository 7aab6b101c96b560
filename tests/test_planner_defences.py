"""The planner defends itself: bad settings refused, non-finite inputs and setpoints never
reach the command, LANDED needs evidence of the floor (issue 12, item 1, planner side).

Each test here failed on the planner before these defences: NaN estimates became NaN
setpoints, an infinite z climbed the setpoint, a wrong floor height cut the motors in the
air, a NaN voltage never counted as low, and settings built without validation flew.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from planner_kit import World, in_phase, run_until, step

from groundstation import records
from groundstation.planner import Phase, Planner, PlannerError, PlannerInputs, PlannerSettings
from groundstation.planner.floor import FloorEvidence
from groundstation.planner.guard import Room, SetpointGuard
from groundstation.planner.ramp import Vec3
from groundstation.planner.requests import Requests
from groundstation.planner.safety import Facts, judge
from groundstation.planner.settings import consistency_problems
from groundstation.planner.transition import Note
from groundstation.vocabulary import EventLevel

DT_S = 1.0 / 50.0
NAN, INF = math.nan, math.inf


def drive_to(phase: Phase, world: World | None = None, **settings: Any) -> tuple[World, Planner]:
    world = world or World()
    planner = Planner(PlannerSettings(**settings))
    run_until(world, planner, in_phase(phase))
    return world, planner


def events(planner: Planner) -> list[records.Event]:
    return [e for e in planner.drain_events() if isinstance(e, records.Event)]


def setpoints(world: World) -> list[records.PositionSetpoint]:
    return [c for c in world.commands if isinstance(c, records.PositionSetpoint)]


def finite_setpoint(c: records.PositionSetpoint) -> bool:
    return all(math.isfinite(v) for v in (c.x_m, c.y_m, c.z_m, c.yaw_deg))


# ---- settings: cross-field checks NaN cannot pass, and a planner that re-checks them -------


@pytest.mark.parametrize(
    "changes, keys",
    [
        ({"floor_height_m": 1.5}, ("floor_height_m", "approach_position_m")),
        (
            {"floor_height_m": 1.8, "approach_position_m": None},
            ("floor_height_m", "min_ceiling_clearance_m"),
        ),
        ({"search_climb_step_m": 1.8}, ("search_climb_step_m",)),
        ({"perch_start_distance_cm": 30.0}, ("perch_start_distance_cm", "ascend_near_distance_cm")),
    ],
    ids=["floor-above-approach", "no-room", "climb-step", "push-outside-near-zone"],
)
def test_inconsistent_settings_are_refused_with_the_keys_named(
    changes: dict[str, Any], keys: tuple[str, ...]
) -> None:
    with pytest.raises(ValueError) as info:
        PlannerSettings(**changes)
    assert all(k in str(info.value) for k in keys), str(info.value)


@pytest.mark.parametrize(
    "key",
    ["floor_height_m", "ceiling_height_m", "min_ceiling_clearance_m", "perch_start_distance_cm"],
)
def test_cross_field_checks_cannot_be_passed_by_nan(key: str) -> None:
    """Settings built without field validation (model_construct): the cross-field rules still
    refuse NaN, because every rule is written so that a NaN comparison fails it."""
    changes: dict[str, Any] = {key: NAN}
    s = PlannerSettings.model_construct(None, **changes)
    problems = consistency_problems(s)
    assert problems and any(key in p for p in problems), problems


TIMEOUTS = [
    "approach_timeout_s",
    "search_time_s",
    "max_estimate_age_s",
    "lost_target_hold_s",
    "target_filter_reset_s",
    "pose_estimation_timeout_s",
    "perch_push_s",
    "ramp_down_s",
    "completion_max_state_age_s",
    "perch_time_limit_s",
    "max_state_age_s",
    "hold_timeout_s",
    "land_min_duration_s",
]


@pytest.mark.parametrize("key", TIMEOUTS)
@pytest.mark.parametrize("value", [0.0, -1.0, NAN, INF], ids=["0", "-1", "nan", "inf"])
def test_every_timeout_must_be_a_positive_finite_time(key: str, value: float) -> None:
    changes: dict[str, Any] = {key: value}
    with pytest.raises(ValueError, match=key):
        PlannerSettings(**changes)
    with pytest.raises(PlannerError, match=key):
        Planner(PlannerSettings.model_construct(None, **changes))


@pytest.mark.parametrize(
    "changes",
    [
        {"approach_position_m": (0.0, 0.0, NAN)},  # climbed to z = 5.84 m in a 2 m room
        {"approach_position_m": (0.0, 0.0, 5.84)},
        {"floor_height_m": -INF},  # landed forever
        {"floor_height_m": 1.5},  # cut the motors at 1.5 m
        {"perch_thrust": 70000},  # not a firmware thrust command
    ],
    ids=["approach-nan", "approach-out-of-room", "floor-minus-inf", "floor-1.5", "thrust"],
)
def test_a_planner_refuses_settings_that_skipped_validation(changes: dict[str, Any]) -> None:
    s = PlannerSettings.model_construct(None, **changes)
    key = next(iter(changes))
    with pytest.raises(PlannerError, match=key):
        Planner(s)


def test_a_planner_refuses_a_non_finite_time() -> None:
    world, planner = drive_to(Phase.SEARCH)
    with pytest.raises(PlannerError, match="finite inputs.now_s"):
        planner.step(dataclasses.replace(world.inputs(), now_s=NAN))
    with pytest.raises(PlannerError, match="finite state estimate"):
        Planner().start(PlannerInputs(0.0, records.DroneState(0.0, 0, 0, NAN, 0, 0, 0, 0, 0, 0)))


# ---- non-finite inputs never reach the command --------------------------------------------


class CorruptWorld(World):
    """The estimate's error and/or the state estimate's fields are replaced on request."""

    error_override: dict[str, float] | None = None
    state_override: dict[str, float] | None = None

    def inputs(self) -> PlannerInputs:
        inp = super().inputs()
        est, drone = inp.estimate, inp.drone
        if self.error_override and est is not None and est.merged is not None:
            est = dataclasses.replace(
                est, merged=dataclasses.replace(est.merged, **self.error_override)
            )
        if self.state_override and drone is not None:
            drone = dataclasses.replace(drone, **self.state_override)
        return dataclasses.replace(inp, estimate=est, drone=drone)


@pytest.mark.parametrize("phase", [Phase.POSE_ESTIMATION, Phase.ALIGNMENT, Phase.ASCEND])
@pytest.mark.parametrize(
    "override", [{"x_cm": NAN}, {"z_cm": INF}, {"psi_deg": NAN}], ids=["x-nan", "z-inf", "psi"]
)
def test_a_non_finite_estimate_is_a_lost_target_not_a_setpoint(
    phase: Phase, override: dict[str, float]
) -> None:
    world = CorruptWorld()
    _, planner = drive_to(phase, world, lost_target_hold_s=0.5)
    planner.drain_events()
    world.error_override = override
    n = len(world.commands)
    run_until(world, planner, in_phase(Phase.SEARCH), max_s=2.0)
    assert "target lost 0.5 s" in planner.reason
    assert all(finite_setpoint(c) for c in setpoints(world)[n:])
    texts = [e.text for e in events(planner)]
    assert sum("estimate not finite" in t for t in texts) == 1  # said once, not every tick
    world.error_override = None
    run_until(world, planner, in_phase(Phase.POSE_ESTIMATION), max_s=10.0)
    assert "estimates finite again" in [e.text for e in events(planner)]


@pytest.mark.parametrize(
    "override", [{"z_m": INF}, {"x_m": NAN}, {"time_s": NAN}, {"vz_mps": -INF}], ids=str
)
def test_a_non_finite_state_holds_the_setpoint_then_lands(override: dict[str, float]) -> None:
    s = PlannerSettings()
    world = CorruptWorld()
    _, planner = drive_to(Phase.ASCEND, world)
    step(world, planner, 10)
    planner.drain_events()
    held = setpoints(world)[-1]
    world.state_override = override
    t0 = world.now_s
    ticks = run_until(world, planner, in_phase(Phase.LANDING), max_s=3.0)
    assert world.now_s - t0 == pytest.approx(s.max_state_age_s, abs=2 * DT_S)
    assert planner.reason.startswith("state estimate 1.0")
    during = [t.command for t in ticks[:-1]]
    assert all(c == held for c in during)  # held where it was, not climbing
    assert any("state estimate not finite" in e.text for e in events(planner))
    land = ticks[-1].command
    assert isinstance(land, records.Land) and math.isfinite(land.duration_s)


def test_a_nan_voltage_counts_as_low() -> None:
    world, planner = drive_to(Phase.ALIGNMENT, low_battery_debounce_s=0.5)
    world.battery_v = NAN
    t0 = world.now_s
    run_until(world, planner, in_phase(Phase.LANDING), max_s=2.0)
    assert world.now_s - t0 == pytest.approx(0.5, abs=2 * DT_S)
    assert planner.reason.startswith("low battery: nan V")


# ---- the setpoint guard ------------------------------------------------------------------

ROOM = Room(floor_m=0.0, bottom_m=-0.05, top_m=1.98, ceiling_m=2.0)


def _v(*xyz: float) -> Vec3:
    return np.array(xyz, dtype=float)


@pytest.mark.parametrize(
    "goal, candidate, problem",
    [
        (_v(0, 0, NAN), _v(0, 0, 1.205), "goal not finite"),
        (_v(0, 0, 5.84), _v(0, 0, 1.205), "goal z 5.84 m above the ceiling"),
        (_v(0, 0, -1.0), _v(0, 0, 1.195), "goal z -1.00 m below the floor"),
        (_v(0, 0, 1.5), _v(INF, 0, 1.205), "setpoint not finite"),
    ],
    ids=["nan", "above", "below", "setpoint-inf"],
)
def test_the_guard_holds_a_bad_goal_or_setpoint_and_times_it(
    goal: Vec3, candidate: Vec3, problem: str
) -> None:
    guard, notes = SetpointGuard(), list[Note]()
    current = (_v(0, 0, 1.2), 10.0)
    for i in range(3):
        sp, yaw = guard.check(1.0 + i * DT_S, (goal, 0.0), current, (candidate, 10.0), ROOM, notes)
        np.testing.assert_array_equal(sp, current[0])
        assert yaw == 10.0
    assert len(notes) == 1 and notes[0].text.startswith(problem)
    held = guard.bad_for_s(1.0 + 2 * DT_S)
    assert held is not None
    what, for_s = held
    assert what.startswith(problem) and for_s == pytest.approx(2 * DT_S)
    good = _v(0, 0, 1.21)
    sp, _ = guard.check(1.1, (good, 0.0), current, (good, 10.0), ROOM, notes)
    np.testing.assert_array_equal(sp, good)
    assert guard.bad_for_s(1.1) is None and notes[-1].level == EventLevel.INFO


def test_the_guard_clamps_below_the_ceiling_margin_with_one_event() -> None:
    guard, notes = SetpointGuard(), list[Note]()
    goal = (_v(0, 0, 1.995), 0.0)
    for z in (1.97, 1.985, 1.99):
        sp, _ = guard.check(1.0, goal, (_v(0, 0, z - 0.01), 0.0), (_v(0, 0, z), 0.0), ROOM, notes)
        assert sp[2] == pytest.approx(min(z, 1.98))
    assert len(notes) == 1 and "clamped to 1.980 m" in notes[0].text


def test_a_goal_above_the_configured_ceiling_is_held_then_lands() -> None:
    """The configured ceiling is 8 cm below the real surface: the ascent's goal (from the
    camera) comes out above it. Before, the setpoint followed it above ceiling_height_m; now
    the setpoint is held where it was, and the safety rules land after max_state_age_s."""
    s = PlannerSettings(ceiling_height_m=1.92)
    world = World(ceiling_m=2.0)
    planner = Planner(s)
    run_until(world, planner, lambda p, w: p.done, max_s=60.0)
    assert max(c.z_m for c in setpoints(world)) <= s.ceiling_height_m - 0.05
    log = planner.drain_events()
    texts = [e.text for e in log if isinstance(e, records.Event)]
    assert sum("above the ceiling (1.92 m): setpoint held" in t for t in texts) == 1
    landing = next(e for e in log if isinstance(e, records.PhaseChange) and e.phase == "landing")
    assert landing.reason.startswith("goal z 1.9") and landing.reason.endswith("for 1.0 s: land")
    assert planner.outcome == "landed" and world.pos_m[2] == pytest.approx(0.0, abs=0.05)
    assert not world.attached


def _facts(**changes: Any) -> Facts:
    base = Facts(
        now_s=10.0,
        supervisor=None,
        link_ok=True,
        state_age_s=0.0,
        state_missing=False,
        battery_low=None,
        bad_setpoint=None,
        perch_clock_s=None,
        held_from=None,
    )
    return dataclasses.replace(base, **changes)


def test_a_bad_setpoint_that_persists_lands() -> None:
    """The safety rule: setpoints held for bad values for max_state_age_s -> land."""
    s = PlannerSettings()
    what = "goal not finite (0.0, 0.0, nan m, 0.0 deg)"
    facts = _facts(bad_setpoint=(what, s.max_state_age_s))
    verdict = judge(Phase.ALIGNMENT, facts, Requests(), s)
    assert verdict.transition is not None and verdict.transition.to is Phase.LANDING
    assert verdict.transition.reason == "goal not finite (0.0, 0.0, nan m, 0.0 deg) for 1.0 s: land"
    younger = _facts(bad_setpoint=(what, 0.5))
    assert judge(Phase.ALIGNMENT, younger, Requests(), s).transition is None


# ---- the safety rules are a pure function ----------------------------------------------------


def test_judge_puts_a_crash_before_everything_and_changes_nothing_itself() -> None:
    s = PlannerSettings()
    crashed = records.SupervisorState(10.0, True, True, False, True, True, False, False, True)
    requests = Requests(land="operator land", hold="operator hold")
    facts = _facts(supervisor=crashed, link_ok=False, state_age_s=INF, battery_low="low")
    verdict = judge(Phase.ASCEND, facts, requests, s)
    assert verdict.transition is not None and verdict.transition.to is Phase.CRASHED
    assert verdict.requests == requests


def test_judge_defers_a_land_request_during_the_push_and_latches_it() -> None:
    s = PlannerSettings()
    verdict = judge(Phase.COMPLETION, _facts(), Requests(land="operator land"), s)
    assert verdict.transition is None
    assert verdict.requests == Requests(deferred_land="operator land")
    assert [n.text for n in verdict.notes] == ["operator land: land after this perch attempt ends"]
    again = judge(Phase.COMPLETION, _facts(battery_low="low battery"), verdict.requests, s)
    assert again.transition is None and again.notes == ()  # deferred once


def test_judge_ignores_requests_while_landing() -> None:
    s = PlannerSettings()
    verdict = judge(Phase.LANDING, _facts(), Requests(hold="h", land="l", resume=True), s)
    assert verdict.transition is None and verdict.requests == Requests()
    assert [n.text for n in verdict.notes] == [
        "h: ignored while landing",
        "l: ignored while landing",
        "resume ignored: landing",
    ]


# ---- LANDED needs evidence of the floor ----------------------------------------------------


def _land_and_finish(world: World, planner: Planner) -> float:
    """Land from search; returns the world's z when the motors were stopped."""
    planner.request_land("test land")
    while not planner.done:
        tick = step(world, planner)
        if isinstance(tick.command, records.StopMotors):
            return float(world.pos_m[2])
    raise AssertionError("not done")


def test_a_floor_height_above_where_the_drone_stood_is_not_trusted() -> None:
    """floor_height_m = 1.5 (a valid profile with approach at 1.6 m) while the drone stood at
    z = 0: before, Land(1.5) and the motors cut at 1.5 m; now it lands on the standing height."""
    world, planner = drive_to(
        Phase.SEARCH, World(visible=False), floor_height_m=1.5, approach_position_m=(0, 0, 1.6)
    )
    texts = [e.text for e in events(planner)]
    assert any(t.startswith("planner.floor_height_m = 1.5 is above where the drone") for t in texts)
    z_at_stop_m = _land_and_finish(world, planner)
    land = [c for c in world.commands if isinstance(c, records.Land)]
    assert land[0].height_m == pytest.approx(0.0)
    assert z_at_stop_m == pytest.approx(0.0, abs=0.01)
    assert planner.outcome == "landed" and planner.reason.startswith("on the floor")


def test_landed_needs_the_drone_still_not_passing_the_floor_height() -> None:
    """A slow descent (0.12 m/s) takes longer through the last landed_height_m than the
    settle time: before, LANDED and motors off while still descending; now once still."""
    world, planner = drive_to(Phase.SEARCH, World(visible=False), land_speed_mps=0.12)
    z_at_stop_m = _land_and_finish(world, planner)
    assert z_at_stop_m == 0.0 and world.vel_mps[2] == 0.0
    assert planner.reason.startswith("on the floor")


def test_a_stale_state_is_no_evidence_of_the_floor() -> None:
    world, planner = drive_to(Phase.SEARCH, World(visible=False))
    planner.request_land()
    step(world, planner)
    world.state_delay_s = 1.5  # > max_state_age_s: the landing checks no longer trust it
    run_until(world, planner, lambda p, w: p.done, max_s=15.0)
    assert planner.reason.startswith("land time elapsed")


def test_floor_evidence_uses_only_standing_heights() -> None:
    ev, notes = FloorEvidence(), list[Note]()
    flying = records.SupervisorState(0.0, True, True, False, True, True, False, False, False)
    standing = dataclasses.replace(flying, flying=False)
    d = records.DroneState(0.0, 0, 0, 0.7, 0, 0, 0, 0, 0, 0)
    ev.observe(d, flying, 0.0, 0.05, notes)
    assert ev.standing_z_m is None and ev.floor_m(1.5, 0.05) == 1.5  # no evidence: trusted
    ev.observe(dataclasses.replace(d, z_m=0.02), standing, 1.5, 0.05, notes)
    assert ev.floor_m(1.5, 0.05) == pytest.approx(0.02) and len(notes) == 1
    assert ev.floor_m(0.0, 0.05) == 0.0  # a table top above the floor contradicts nothing
    assert ev.floor_m(-INF, 0.05) == pytest.approx(0.02)  # never a non-finite landing target
    ev2 = FloorEvidence()
    ev2.start_z_m = 0.3
    assert ev2.floor_m(NAN, 0.05) == 0.3


def test_push_thrust_is_bounded_to_the_firmware_command() -> None:
    from groundstation.planner.flight import Flight

    assert Flight.push_command(70000.4).thrust == 65535
    assert Flight.push_command(-5).thrust == 0
    assert Flight.push_command(NAN).thrust == 0


# ---- the land deadline never cuts the motors in the air -------------------------------------


class _SlowLander(World):
    """A drone that flies a Land at a fraction of the commanded speed (a firmware whose
    position controller trails the high-level Land, a heavier airframe, a headwind)."""

    def __init__(self, fraction: float) -> None:
        super().__init__(visible=False)
        self.fraction = fraction

    def apply(self, command: records.Command | None, dt_s: float) -> None:
        if isinstance(self.mode, records.Land) and command is None and self.motors_on:
            frac = (self.now_s + dt_s - self.land_start_s) / self.mode.duration_s
            drop_m = (self.land_start_z_m - self.mode.height_m) * frac * self.fraction
            z = max(self.land_start_z_m - drop_m, self.mode.height_m)
            self.now_s += dt_s
            self.vel_mps[2] = (max(z, 0.0) - self.pos_m[2]) / dt_s
            self.pos_m[2] = max(z, 0.0)
            return
        super().apply(command, dt_s)


def _land_from(world: World, planner: Planner, max_s: float = 60.0) -> float:
    planner.request_land()
    return _land_and_finish_within(world, planner, max_s)


def _land_and_finish_within(world: World, planner: Planner, max_s: float) -> float:
    end_s = world.now_s + max_s
    while not planner.done:
        assert world.now_s < end_s, f"still {planner.phase} after {max_s} s"
        tick = step(world, planner)
        if isinstance(tick.command, records.StopMotors):
            return float(world.pos_m[2])
    raise AssertionError("done without a motor stop")


def test_a_landing_still_in_the_air_at_its_deadline_lands_again_not_motors_off() -> None:
    """The drone flies the Land at 40 % speed: at the first deadline it is ~1 m up and still
    descending. Before, "land time elapsed (z 0.9 m): motors off" dropped it; now it gets a
    new Land from where it is, and the motors stop on the floor."""
    world, planner = drive_to(Phase.SEARCH, _SlowLander(0.4), land_timeout_margin_s=0.5)
    assert world.pos_m[2] > 1.0
    z_at_stop_m = _land_from(world, planner)
    texts = [e.text for e in events(planner)]
    assert any("landing again (Land 2)" in t for t in texts), texts
    assert z_at_stop_m == pytest.approx(0.0, abs=0.06)
    assert planner.outcome == "landed" and planner.reason.startswith("on the floor")
    assert len([c for c in world.commands if isinstance(c, records.Land)]) >= 2


class _AtTheCeiling(World):
    """Stuck at the ceiling through a landing, reporting ``land_thrust`` as the controller's
    thrust command meanwhile: low when the magnet holds the weight (the position controller,
    asked to go down, cuts to its minimum), high when thrust presses it up there."""

    land_thrust: float = 20000.0

    def inputs(self) -> PlannerInputs:
        inputs = super().inputs()
        if isinstance(self.mode, records.Land) and inputs.drone is not None:
            drone = dataclasses.replace(inputs.drone, thrust_cmd=self.land_thrust)
            inputs = dataclasses.replace(inputs, drone=drone)
        return inputs


def _stuck_at_the_ceiling(land_thrust: float) -> tuple[World, Planner]:
    world = _AtTheCeiling(visible=False, logs_thrust=True)
    world.land_thrust = land_thrust
    world, planner = drive_to(Phase.SEARCH, world)
    world.pos_m[2] = world.ceiling_m - 0.035
    world.attached = True  # the kinematic world holds it still either way
    step(world, planner)
    return world, planner


def test_a_drone_held_by_the_magnet_through_the_land_time_is_perched() -> None:
    """The magnet caught the drone though the attempt was judged failed and a landing began:
    a descending Land cannot pull it off, its controller asks for little thrust, and motors
    off there is a perch, not a fall."""
    world, planner = _stuck_at_the_ceiling(land_thrust=20000.0)
    z_at_stop_m = _land_from(world, planner)
    assert z_at_stop_m == pytest.approx(world.ceiling_m - 0.035)
    assert planner.outcome == "perched", planner.reason
    assert planner.reason.startswith("held at the ceiling")


def _land_ends_in_the_air(world: World, planner: Planner, run_s: float) -> list[float]:
    """Fly ``run_s`` and return the z of every Land whose trajectory ran out (the firmware
    stops the motors there) without having been replaced first: by a streamed setpoint, which
    ends it, since the firmware refuses a Land while one flies. The planner may stop the motors
    only on the floor."""
    ends: list[tuple[float, float]] = []  # (end time, z at the end) of Lands not replaced
    current_end_s: float | None = None
    end_s = world.now_s + run_s
    while world.now_s < end_s and not planner.done:
        tick = step(world, planner)
        if isinstance(tick.command, records.StopMotors):  # the planner's own cut: on the floor
            assert world.pos_m[2] <= planner.settings.landed_height_m, planner.reason
        if isinstance(tick.command, records.Land):
            # The firmware refuses a Land while another one flies: that one would run out.
            assert current_end_s is None, "a Land given while the last one still flies"
            current_end_s = world.now_s + tick.command.duration_s
        elif isinstance(tick.command, records.PositionSetpoint):
            current_end_s = None  # a streamed setpoint ends the high-level trajectory
        if current_end_s is not None and world.now_s >= current_end_s:
            ends.append((current_end_s, float(world.pos_m[2])))
            current_end_s = None
    return [z for _, z in ends]


def test_a_drone_pressed_on_the_ceiling_by_its_thrust_is_never_cut() -> None:
    """At the ceiling through a landing with hover-level thrust (a wound-up integrator): the
    magnet may not hold. The firmware stops the motors when a Land's trajectory ends, so each
    Land is replaced before it ends; before, the trajectory ran out and the drone fell 1.96 m
    (soak seed 20010). The planner itself never commands a stop either."""
    world, planner = _stuck_at_the_ceiling(land_thrust=44000.0)
    planner.request_land()
    assert _land_ends_in_the_air(world, planner, 40.0) == []
    assert planner.phase is Phase.LANDING
    texts = [e.text for e in events(planner)]
    assert any(
        "pressed against the ceiling as its Land ends" in t and "landing again" in t for t in texts
    ), texts


def test_a_land_slower_than_its_trajectory_is_replaced_before_it_runs_out() -> None:
    """The drone descends at 40 % of its Land's speed: each trajectory would end ~1 m up,
    where the firmware cuts the motors. Every one is replaced in time, and the last one ends
    on the floor."""
    world, planner = drive_to(Phase.SEARCH, _SlowLander(0.4))
    planner.request_land()
    ended_at_m = _land_ends_in_the_air(world, planner, 60.0)
    assert all(z <= planner.settings.land_renew_height_m for z in ended_at_m), ended_at_m
    assert planner.outcome == "landed", planner.reason


def test_a_drone_resting_above_the_floor_is_landed_after_a_second_land() -> None:
    """Still at 0.8 m through two Land commands: it rests on something (a table, a floor set
    too low), so the motors stop there; a hovering drone would have descended."""
    world, planner = drive_to(Phase.SEARCH, World(visible=False), approach_position_m=(0, 0, 0.8))
    world.frozen = True
    z_at_stop_m = _land_from(world, planner)
    assert z_at_stop_m == pytest.approx(0.8, abs=0.01)
    lands = [c for c in world.commands if isinstance(c, records.Land)]
    assert len(lands) == 2
    assert planner.outcome == "landed" and planner.reason.startswith("resting at z 0.80 m")


def test_a_drone_that_keeps_moving_in_the_air_is_never_cut() -> None:
    """A drone that bobs in the air never shows it rests: Land after Land, and no motor stop
    for a whole minute (the operator's emergency stop is the only cut in the air)."""

    class Bobbing(World):
        bobbing = False

        def apply(self, command: records.Command | None, dt_s: float) -> None:
            super().apply(command, dt_s)
            if not self.bobbing:
                return
            self.pos_m[2] = 1.0 + 0.1 * math.sin(2.0 * self.now_s)
            self.vel_mps[2] = 0.2 * math.cos(2.0 * self.now_s)

    world, planner = drive_to(Phase.SEARCH, Bobbing(visible=False))
    world.bobbing = True
    planner.request_land()
    end_s = world.now_s + 60.0
    while world.now_s < end_s:
        tick = step(world, planner)
        assert not isinstance(tick.command, records.StopMotors), planner.reason
    assert planner.phase is Phase.LANDING
    assert len([c for c in world.commands if isinstance(c, records.Land)]) >= 3


# ---- a short radio outage is ridden out in position phases (planner/ride_out.py) ------------


@pytest.mark.parametrize("phase", [Phase.APPROACH, Phase.ALIGNMENT, Phase.ASCEND], ids=str)
def test_a_ridden_out_outage_holds_the_phase_then_it_goes_on(phase: Phase) -> None:
    """Before, any tick without the link landed: a 0.3 s blip ended the perch."""
    world, planner = drive_to(phase)
    world.link_ok, world.link_riding_out = False, True
    world.state_delay_s = 1.4  # no telemetry through the outage: the state ages
    ticks = [step(world, planner) for _ in range(70)]  # 1.4 s at 50 Hz
    assert planner.phase is phase
    assert all(t.command is None for t in ticks)  # the radio resends the last setpoint
    world.link_ok, world.link_riding_out = True, False
    step(world, planner)  # back; the first fresh state is still on its way
    assert planner.phase is phase
    world.state_delay_s = 0.0
    run_until(world, planner, lambda p, w: p.done, max_s=60.0)
    assert planner.outcome == "perched", planner.reason
    texts = [e.text for e in events(planner)]
    assert any(t.startswith(f"link interrupted in {phase}") for t in texts), texts
    assert any(t.startswith("link back after 1.4") for t in texts), texts


def test_no_fresh_state_after_the_link_is_back_still_lands() -> None:
    world, planner = drive_to(Phase.ALIGNMENT)
    world.link_ok, world.link_riding_out = False, True
    world.state_delay_s = 2.0
    step(world, planner, 40)
    world.link_ok, world.link_riding_out = True, False  # back, but the state never refreshes
    run_until(world, planner, in_phase(Phase.LANDING), max_s=2.0)
    assert "state estimate" in planner.reason


def test_an_outage_that_is_not_ridden_out_lands_as_before() -> None:
    world, planner = drive_to(Phase.ALIGNMENT)
    world.link_ok, world.link_riding_out = False, True
    step(world, planner, 10)
    world.link_riding_out = False  # the radio gave up: lost for good
    tick = step(world, planner)
    assert planner.phase is Phase.LANDING and isinstance(tick.command, records.Land)
    assert any(e.text.startswith("link not back after") for e in events(planner))


def test_an_outage_during_the_push_is_not_held() -> None:
    world, planner = drive_to(Phase.PERCH_EXECUTION)
    world.link_ok, world.link_riding_out = False, True
    step(world, planner)
    assert planner.phase is not Phase.PERCH_EXECUTION
