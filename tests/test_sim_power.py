"""Mixer, battery compensation, motor cap, motors, battery and airframe figures.

Expected values come from the firmware's definitions (power_distribution_quadrotor.c,
motors.c motorsCompensateBatteryVoltage, stabilizer.c, platform_defaults_cf2.h 2026.08) and
from the published 2.1+ propeller fit, computed by hand here.
"""

from __future__ import annotations

import pytest

from groundstation.sim.airframe import Airframe
from groundstation.sim.battery import Battery
from groundstation.sim.power import (
    PROPELLERS,
    ControlCommand,
    Motors,
    PowerDistribution,
    mix_legacy,
)
from groundstation.sim.settings import SimSettings

PLUS = PROPELLERS["cf21-plus"]


def test_mixer_signs_match_the_x_configuration():
    # M1 front-right, M2 back-right, M3 back-left, M4 front-left.
    assert mix_legacy(ControlCommand(roll=1000, thrust=30000)) == (29500, 29500, 30500, 30500)
    # Legacy pitch (nose up +) raises the front motors M1 and M4.
    assert mix_legacy(ControlCommand(pitch=1000, thrust=30000)) == (30500, 29500, 29500, 30500)
    # The controller's yaw command (already negated) adds to M1 and M3.
    assert mix_legacy(ControlCommand(yaw=1000, thrust=30000)) == (31000, 29000, 31000, 29000)


def test_mixer_truncates_half_roll_and_pitch_toward_zero():
    assert mix_legacy(ControlCommand(roll=3, pitch=-3, thrust=100)) == (98, 100, 102, 100)


def test_the_propeller_fit_and_its_inverse():
    # thrust(V) = c0 + c1 V + c2 V^2 + c3 V^3 (N per motor); at 3.0 V the 2.1+ fit gives:
    v = 3.0
    expected = PLUS.c0 + PLUS.c1 * v + PLUS.c2 * v * v + PLUS.c3 * v**3
    assert PLUS.thrust_n(v) == pytest.approx(expected) == pytest.approx(0.1128, abs=1e-4)
    for f in (0.02, 0.06, 0.103, 0.12):
        assert PLUS.thrust_n(PLUS.voltage_for(f)) == pytest.approx(f, rel=1e-9)
    assert PLUS.thrust_n(0.0) == 0.0  # the fit's negative intercept is no thrust


def test_compensation_turns_a_command_into_a_force_at_any_battery_voltage():
    pd = PowerDistribution(PLUS)
    cmd = 40000.0
    force = cmd / 65535 * 0.12  # THRUST_MAX 0.12 N per motor means 65535
    for supply in (4.1, 3.7, 3.3):
        pd.supply_v = supply
        ratio = pd.compensate(cmd) / 65535
        assert PLUS.thrust_n(ratio * supply) == pytest.approx(force, rel=1e-9)
    pd.supply_v = 3.7
    assert pd.compensate(0.012 / 0.12 * 65535) == 0.0  # below THRUST_MIN: off
    pd.supply_v = 1.9
    assert pd.compensate(cmd) == 0.0  # a supply below 2 V is not trusted
    raw = PowerDistribution(PLUS, compensated=False)
    assert raw.compensate(cmd) == cmd


def test_the_supply_voltage_low_pass_runs_per_1khz_tick():
    pd = PowerDistribution(PLUS)
    assert pd.supply_v == 4.2  # the firmware's starting value
    pd.filter_supply(3.7, ticks=2)
    assert pd.supply_v == pytest.approx(4.2 - (1 - 0.99**2) * 0.5)


def test_the_cap_lowers_every_motor_by_the_excess():
    pd = PowerDistribution(PLUS, compensated=False)
    pwm = pd.run(ControlCommand(yaw=10000, thrust=60000))
    # Uncapped: 70000, 50000, 70000, 50000 -> all lowered by 4465.
    assert pwm == [65535, 45535, 65535, 45535] and pd.capped
    pwm = pd.run(ControlCommand(yaw=-30000, thrust=10000))
    assert pwm == [0, 40000, 0, 40000]  # never below the idle thrust (0)


def test_motor_power_set_overrides_the_controller():
    pd = PowerDistribution(PLUS)
    pd.override_mode, pd.override_pwm = 1, [1000, 2000, 3000, 4000]
    assert pd.run(ControlCommand(thrust=30000)) == [1000, 2000, 3000, 4000]
    pd.override_mode = 2
    assert pd.run(ControlCommand(thrust=30000)) == [1000] * 4


def test_motors_follow_the_curve_at_pwm_times_battery_voltage_with_a_lag():
    m = Motors(PLUS, time_constant_s=0.03)
    for _ in range(500):
        f = m.step([65535, 32768, 0, 65535], 3.8, 0.002)
    assert f[0] == pytest.approx(PLUS.thrust_n(3.8), rel=1e-6)
    assert f[1] == pytest.approx(PLUS.thrust_n(3.8 * 32768 / 65535), rel=1e-6)
    assert f[2] == 0.0
    m2 = Motors(PLUS, time_constant_s=0.03)
    f = m2.step([65535] * 4, 3.8, 0.03)  # one time constant: 63 %
    assert f[0] == pytest.approx(0.632 * PLUS.thrust_n(3.8), rel=1e-3)


def test_battery_sags_with_motor_current():
    s = SimSettings()
    bat = Battery(s)
    hover = 0.042 * 9.81 / 4
    bat.step([hover] * 4, 0.01, 0.0)
    current = s.idle_current_a + 4 * s.motor_current_at_max_thrust_a * (hover / 0.12) ** 1.5
    assert bat.current_a == pytest.approx(current)
    assert bat.voltage_v == pytest.approx(
        bat.open_circuit_v() - current * s.battery_internal_resistance_ohm
    )
    full = Battery(s)
    full.step([0.12] * 4, 0.01, 0.0)
    assert full.voltage_v < bat.voltage_v - 0.05


def test_airframe_figures_are_derived_not_assumed():
    a = Airframe.from_settings(SimSettings())
    weight = 0.042 * 9.81
    assert a.hover_command == pytest.approx(weight / 4 / 0.12 * 65535)  # ~56 250
    assert a.thrust_to_weight_at_clamp == pytest.approx(0.48 / weight)  # ~1.165
    assert a.command_for_thrust_to_weight(0.98) == pytest.approx(0.98 * a.hover_command)
    # The 15 g payload 2 cm above the centre adds 6e-6 kg m^2 to Ixx and Iyy.
    assert a.inertia_kg_m2[0] == pytest.approx(16.57e-6 + 0.013 * 0.02**2)
    assert a.inertia_kg_m2[2] == pytest.approx(29.26e-6)
    bare = Airframe.from_settings(SimSettings(mass_kg=0.029))
    assert bare.hover_command == pytest.approx(0.029 * 9.81 / 4 / 0.12 * 65535)
    assert bare.thrust_to_weight_at_clamp == pytest.approx(0.48 / (0.029 * 9.81))
    assert bare.inertia_kg_m2 == (16.57e-6, 16.66e-6, 29.26e-6)
    kit = Airframe.from_settings(SimSettings(propellers="thrust-upgrade"))
    assert kit.thrust_to_weight_at_clamp == pytest.approx(0.72 / weight)


def test_the_battery_limits_what_the_clamp_can_deliver():
    a = Airframe.from_settings(SimSettings())
    # THRUST_MAX (0.12 N) needs ~3.08 V at the motor: a loaded battery below that cannot give it.
    assert a.thrust_to_weight_at_voltage(3.0) < a.thrust_to_weight_at_clamp
    assert a.thrust_to_weight_at_voltage(4.0) > a.thrust_to_weight_at_clamp
