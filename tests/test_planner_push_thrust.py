"""The push thrust from the measured hover thrust, and the push that lasts until contact.

Firmware-faithful simulator (docs/simulator.md): with battery compensation a thrust command is
a force, so the hover command is the weight and ``perch_thrust_ratio`` x it is the push's
thrust/weight; the RPYT cap (60000) bounds it. The kinematic world of ``planner_kit`` logs its
``hover_thrust`` as the thrust command when ``logs_thrust`` is set.
"""

from __future__ import annotations

import math

import pytest
from planner_kit import World, in_phase, run_until

from groundstation import records
from groundstation.planner import Phase, Planner, PlannerSettings
from groundstation.planner.hover_thrust import HoverThrust, push_thrust

DT_S = 1.0 / 50.0


def state(t_s: float, z_m: float = 1.0, vz_mps: float = 0.0, thrust: float | None = 56000.0):
    return records.DroneState(t_s, 0.0, 0.0, z_m, 0.0, 0.0, vz_mps, 0.0, 0.0, 0.0, thrust)


def test_hover_thrust_averages_steady_free_air_samples_only():
    s = PlannerSettings(hover_thrust_tau_s=0.5, hover_thrust_min_s=1.0)
    h = HoverThrust()
    for i in range(40):  # 0.8 s: not yet enough
        h.observe(state(i * DT_S, thrust=56000.0 + (500 if i % 2 else -500)), s)
    assert h.measured_cmd(s) is None
    for i in range(40, 200):
        h.observe(state(i * DT_S, thrust=56000.0 + (500 if i % 2 else -500)), s)
    assert h.measured_cmd(s) == pytest.approx(56000.0, abs=100)
    before = h.measured_cmd(s)
    t = 200 * DT_S
    h.observe(state(t, vz_mps=0.2, thrust=65000.0), s)  # climbing: not the weight
    h.observe(state(t + DT_S, z_m=s.ceiling_height_m - 0.1, thrust=40000.0), s)  # ceiling effect
    h.observe(state(t + 2 * DT_S, thrust=None), s)  # not logged
    h.observe(state(t + 3 * DT_S, thrust=math.nan), s)
    assert h.measured_cmd(s) == before


def test_the_same_sample_is_counted_once():
    s = PlannerSettings(hover_thrust_min_s=0.1)
    h = HoverThrust()
    for _ in range(100):
        h.observe(state(1.0), s)
    assert h.measured_cmd(s) is None and h.samples_s == 0.0


def test_push_thrust_is_the_ratio_of_the_hover_thrust_capped_at_the_rpyt_limit():
    s = PlannerSettings(perch_thrust_ratio=1.1, perch_thrust_max=60000)
    assert push_thrust(40000.0, s)[0] == pytest.approx(44000.0)
    thrust, text = push_thrust(56262.0, s)  # the 42 g airframe: 1.066 x weight at the cap
    assert thrust == 60000.0 and "capped" in text
    thrust, text = push_thrust(None, s)
    assert thrust == s.perch_thrust and "no hover thrust" in text


def test_the_planner_pushes_at_ratio_times_the_logged_hover_thrust():
    s = PlannerSettings()
    world = World(logs_thrust=True, hover_thrust=44000.0)
    planner = Planner(s)
    run_until(world, planner, in_phase(Phase.PERCH_EXECUTION))
    ticks = run_until(world, planner, in_phase(Phase.COMPLETION), max_s=2.0)
    want = round(s.perch_thrust_ratio * 44000.0)
    assert {t.command for t in ticks[:-1]} == {records.AttitudeSetpoint(0.0, 0.0, 0.0, want)}
    assert world.attached
    events = [e for e in planner.drain_events() if isinstance(e, records.Event)]
    assert any("measured hover thrust 44000" in e.text for e in events)
    ramp = run_until(world, planner, lambda p, w: p.done, max_s=3.0)
    assert ramp[0].command.thrust <= want and planner.phase is Phase.PERCHED


def test_a_weak_push_goes_on_until_the_surface_then_ramps_down():
    """At 1.02 x weight 5 cm take ~0.45 s from rest (plus the climb it had): longer than
    perch_push_s, so a fixed-time push would ramp down in mid-air and fall."""
    s = PlannerSettings(perch_thrust_ratio=1.02)
    world = World(logs_thrust=True, hover_thrust=44000.0)
    planner = Planner(s)
    run_until(world, planner, in_phase(Phase.PERCH_EXECUTION))
    world.vel_mps[2] = 0.0  # from rest: the worst case
    ticks = run_until(world, planner, in_phase(Phase.COMPLETION), max_s=3.0)
    assert len(ticks[:-1]) * DT_S > s.perch_push_s
    assert world.attached and "at the surface" in planner.reason
    run_until(world, planner, lambda p, w: p.done, max_s=3.0)
    assert planner.phase is Phase.PERCHED


def test_a_push_that_never_reaches_the_surface_stops_at_perch_push_max_s():
    s = PlannerSettings(perch_push_max_s=0.8)
    world = World(logs_thrust=True, hover_thrust=44000.0)
    planner = Planner(s)
    run_until(world, planner, in_phase(Phase.PERCH_EXECUTION))
    world.frozen = True  # held below the surface: the climb never arrives
    ticks = run_until(world, planner, in_phase(Phase.COMPLETION), max_s=3.0)
    assert len(ticks[:-1]) * DT_S == pytest.approx(s.perch_push_max_s, abs=DT_S)
    assert "surface not reached" in planner.reason


def test_push_times_are_checked():
    with pytest.raises(ValueError, match="perch_push_max_s"):
        PlannerSettings(perch_push_s=1.0, perch_push_max_s=0.5)
