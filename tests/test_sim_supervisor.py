"""The supervisor's 2026.08 rules (supervisor.c, supervisor_state_machine.c) and its place in the
stabilizer loop (25 Hz, setpoint override, motors only in the allowed states)."""

from __future__ import annotations

import itertools

import pytest

from groundstation.sim.drone import ControlTarget, Estimate, Mode
from groundstation.sim.supervisor import (
    CAN_FLY,
    MOTORS_ALLOWED,
    Conditions,
    State,
    Supervisor,
    next_state,
)
from groundstation.sim.world import SimWorld

LEVEL = (0.0, 0.0, 1.0)  # accelerometer at rest, upright (g)


def test_state_numbering_is_the_firmwares():
    assert [s.value for s in (State.ARMING, State.READY_TO_FLY, State.CRASHED)] == [3, 4, 11]


@pytest.mark.parametrize(
    ("state", "conditions", "expected"),
    [
        (State.PRE_FLIGHT_CHECKS_PASSED, Conditions(armed=True), State.ARMING),
        (State.ARMING, Conditions(armed=True), State.READY_TO_FLY),
        (
            State.ARMING,
            Conditions(armed=True, spinup_timeout=True),
            State.PRE_FLIGHT_CHECKS_NOT_PASSED,
        ),
        (State.READY_TO_FLY, Conditions(armed=True, is_flying=True), State.FLYING),
        (
            State.READY_TO_FLY,
            Conditions(armed=True, preflight_timeout=True),
            State.PRE_FLIGHT_CHECKS_NOT_PASSED,
        ),
        (State.READY_TO_FLY, Conditions(armed=True, emergency_stop=True), State.EXCEPT_FREE_FALL),
        (
            State.FLYING,
            Conditions(armed=True, is_flying=True, wdt_warning=True),
            State.WARNING_LEVEL_OUT,
        ),
        (
            State.FLYING,
            Conditions(armed=True, is_flying=True, wdt_warning=True, wdt_timeout=True),
            State.EXCEPT_FREE_FALL,
        ),
        (State.FLYING, Conditions(armed=True, is_flying=True, is_tumbled=True), State.CRASHED),
        (State.FLYING, Conditions(armed=False, is_flying=True), State.RESET),  # disarm: not locked
        (State.FLYING, Conditions(armed=True), State.LANDED),
        (State.LANDED, Conditions(armed=True, landing_timeout=True), State.RESET),
        (State.LANDED, Conditions(armed=False), State.RESET),
        (State.LANDED, Conditions(armed=True, is_flying=True), State.FLYING),
        (State.WARNING_LEVEL_OUT, Conditions(armed=True, is_flying=True), State.FLYING),
        (
            State.WARNING_LEVEL_OUT,
            Conditions(armed=True, wdt_warning=True, is_tumbled=True),
            State.EXCEPT_FREE_FALL,
        ),
        (
            State.WARNING_LEVEL_OUT,
            Conditions(armed=False, wdt_warning=True),
            State.WARNING_LEVEL_OUT,
        ),
        (State.EXCEPT_FREE_FALL, Conditions(), State.LOCKED),
        (State.LOCKED, Conditions(armed=True), State.LOCKED),
        (State.CRASHED, Conditions(is_crashed=True), State.CRASHED),
        (State.CRASHED, Conditions(), State.PRE_FLIGHT_CHECKS_NOT_PASSED),
        (State.CRASHED, Conditions(is_crashed=True, emergency_stop=True), State.LOCKED),
    ],
)
def test_transition_table(state, conditions, expected):
    assert next_state(state, conditions) == expected


def boot(sup: Supervisor, t: float = 0.0) -> float:
    for _ in range(5):
        t += 0.04
        sup.update(t, 1e9, False, LEVEL)
    return t


def test_boot_auto_arms_in_five_updates():
    sup = Supervisor()
    t = boot(sup)
    assert sup.state == State.READY_TO_FLY and sup.armed and sup.can_fly
    assert [new for _, _, new in sup.transitions] == [
        State.PRE_FLIGHT_CHECKS_NOT_PASSED,
        State.PRE_FLIGHT_CHECKS_PASSED,
        State.ARMING,
        State.READY_TO_FLY,
    ]
    # 30 s ready without flying: the pre-flight timeout disarms, auto-arm re-arms.
    for _ in range(int(31 / 0.04)):
        t += 0.04
        sup.update(t, 1e9, False, LEVEL)
    assert sup.state == State.READY_TO_FLY
    assert any(
        new == State.PRE_FLIGHT_CHECKS_NOT_PASSED for ts, _, new in sup.transitions if ts > 30
    )


def test_arming_state_lets_motors_run_but_not_fly():
    assert State.ARMING in MOTORS_ALLOWED and State.ARMING not in CAN_FLY


def test_tumble_needs_a_second_tilted_or_a_tenth_upside_down_and_free_fall_resets_it():
    sup = Supervisor()
    assert not sup._tumble_check(0.0, (0.9, 0.0, 0.3))
    assert not sup._tumble_check(0.96, (0.9, 0.0, 0.3))
    assert sup._tumble_check(1.04, (0.9, 0.0, 0.3))  # tilted past 60 deg for > 1 s
    sup = Supervisor()
    sup._tumble_check(0.0, (0.0, 0.0, -1.0))
    assert sup._tumble_check(0.12, (0.0, 0.0, -1.0))  # upside down for > 0.1 s
    sup = Supervisor()
    sup._tumble_check(0.0, (0.9, 0.0, 0.3))
    sup._tumble_check(0.5, (0.0, 0.0, 0.05))  # free fall: every axis below 0.1 g
    assert not sup._tumble_check(1.2, (0.9, 0.0, 0.3))  # the clock restarted at 0.5 s


def test_emergency_stop_watchdog_trips_one_second_after_the_last_notification():
    sup = Supervisor()
    t = boot(sup)
    sup.notify_emergency_stop_watchdog(t)
    sup.update(t + 0.96, 1e9, False, LEVEL)
    assert sup.state == State.READY_TO_FLY
    sup.update(t + 1.0, 1e9, False, LEVEL)
    assert sup.state == State.EXCEPT_FREE_FALL


def test_supervisor_parameters_have_the_firmware_names():
    names = {p.full_name for p in Supervisor().toc_params()}
    assert {
        "stabilizer.stop",
        "supervisor.infdmp",
        "supervisor.prefltTimeout",
        "supervisor.landedTimeout",
        "supervisor.tmblChckEn",
        "supervisor.spinupTimeout",
        "supervisor.crashDetectGs",
    } <= names


# ---- in the stabilizer loop ------------------------------------------------------------


def world() -> SimWorld:
    w = SimWorld()
    w.advance(0.3)
    return w


def test_the_supervisor_runs_at_25_hz():
    w = world()
    times = [t for t, _, _ in w.firmware.supervisor.transitions]
    steps = [round((b - a) / 0.04, 6) for a, b in itertools.pairwise(times)]
    assert all(s == int(s) for s in steps)  # every transition on a 40 ms update


def test_level_out_keeps_z_and_levels_roll_pitch_with_zero_yaw_rate():
    w = SimWorld()
    w.advance(0.3)
    stab = w.firmware.stabilizer
    w.firmware.supervisor.state = State.WARNING_LEVEL_OUT
    sp = ControlTarget(
        mode_x=Mode.ABS,
        mode_y=Mode.ABS,
        mode_z=Mode.ABS,
        mode_yaw=Mode.ABS,
        x=1.0,
        z=0.7,
        yaw_deg=30.0,
    )
    t = stab._override(sp)
    assert (t.mode_x, t.mode_y, t.mode_z) == (Mode.DISABLE, Mode.DISABLE, Mode.ABS)
    assert (t.mode_roll, t.mode_pitch, t.mode_yaw) == (Mode.ABS, Mode.ABS, Mode.VELOCITY)
    assert (t.roll_deg, t.pitch_deg, t.yaw_rate_dps, t.z) == (0.0, 0.0, 0.0, 0.7)
    assert stab._override(sp) is t  # one copy per commander setpoint
    w.firmware.supervisor.state = State.LOCKED
    assert stab._override(sp).mode_z == Mode.DISABLE and stab._override(sp).thrust == 0.0


def test_motors_stop_in_states_that_do_not_allow_them():
    w = SimWorld()
    w.advance(0.3)
    stab = w.firmware.stabilizer
    sp = ControlTarget(
        thrust=40000.0, mode_roll=Mode.ABS, mode_pitch=Mode.ABS, mode_yaw=Mode.VELOCITY
    )
    assert any(stab.step(w.time_s, 0.002, sp, Estimate(), 3.9))
    w.firmware.supervisor.state = State.LOCKED
    assert stab.step(w.time_s, 0.002, sp, Estimate(), 3.9) == [0, 0, 0, 0]


def test_setpoints_are_ignored_while_the_drone_cannot_fly():
    w = SimWorld()  # not booted yet: pre-flight checks
    stab = w.firmware.stabilizer
    sp = ControlTarget(
        thrust=40000.0, mode_roll=Mode.ABS, mode_pitch=Mode.ABS, mode_yaw=Mode.VELOCITY
    )
    stab.step(w.time_s, 0.002, sp, Estimate(), 3.9)
    assert stab.target.thrust == 0.0 and stab.control.thrust == 0.0
