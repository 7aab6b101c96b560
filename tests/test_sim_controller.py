"""The firmware's PID regulator, low-pass filter and PID controller cascade, piece by piece.

Expected values are derived by hand from the firmware's definitions (pid.c, filter.c,
controller_pid.c, position_controller_pid.c, attitude_pid_controller.c and the 2026.08 defaults
in platform_defaults_cf2.h), not read back from the simulator.
"""

from __future__ import annotations

import math

import pytest

from groundstation.sim import protocol as P
from groundstation.sim.controller import DEFAULTS, PidController
from groundstation.sim.drone import ControlTarget, Estimate, Mode
from groundstation.sim.pid import Lpf2p, Pid
from groundstation.sim.world import SimWorld

# ---- PID ---------------------------------------------------------------------------------


def pid(**kw) -> Pid:
    args = {"kp": 2.0, "ki": 0.5, "kd": 0.1, "kff": 0.0, "dt": 0.01, "sample_hz": 100.0}
    args.update(kw)
    return Pid(**args)


def test_pid_terms_follow_the_firmware_definition():
    p = pid(kff=0.3)
    p.reset(1.0)
    p.desired = 2.0
    out = p.update(1.5)
    # P on the error, D on the measurement change (1.0 -> 1.5: -0.5 / 0.01), I = e dt, FF x desired
    assert p.out_p == pytest.approx(2.0 * 0.5)
    assert p.out_d == pytest.approx(0.1 * -50.0)
    assert p.out_i == pytest.approx(0.5 * 0.5 * 0.01)
    assert p.out_ff == pytest.approx(0.3 * 2.0)
    assert out == pytest.approx(1.0 - 5.0 + 0.0025 + 0.6)


def test_pid_derivative_acts_on_the_measurement_no_kick_on_a_setpoint_step():
    p = pid(ki=0.0)
    p.reset(0.0)
    p.desired = 0.0
    p.update(0.0)
    p.desired = 10.0  # a setpoint step with the measurement unchanged
    p.update(0.0)
    assert p.out_d == 0.0 and p.out_p == pytest.approx(20.0)


def test_pid_integral_and_output_limits():
    p = pid(kp=0.0, kd=0.0, ki=1.0, i_limit=0.05, output_limit=0.04)
    p.desired = 1.0
    for _ in range(100):
        out = p.update(0.0)
    assert p.integ == pytest.approx(0.05)  # clamped integral
    assert out == pytest.approx(0.04)  # clamped sum
    unlimited = pid(kp=0.0, kd=0.0, ki=1.0, i_limit=0.0)
    unlimited.desired = 1.0
    for _ in range(100):
        unlimited.update(0.0)
    assert unlimited.integ == pytest.approx(1.0)  # 0 means no limit


def test_pid_default_integration_limit_is_5000_so_integrals_wind_up():
    p = Pid(1.0, 1.0, 0.0, 0.0, 0.01, sample_hz=100.0)
    assert p.i_limit == 5000.0


def test_pid_yaw_wraps_error_and_derivative_across_180():
    p = pid(kd=1.0, ki=0.0)
    p.reset(179.0)
    p.desired = -179.0
    p.update(-179.5, is_yaw_angle=True)  # crossed from +179 to -179.5: moved +1.5 degrees
    assert p.error == pytest.approx(0.5)
    assert p.deriv == pytest.approx(-1.5 / 0.01)


def test_pid_reset_keeps_gains_and_primes_the_derivative():
    p = pid()
    p.desired = 1.0
    for _ in range(10):
        p.update(0.2)
    p.reset(0.7)
    assert p.integ == 0.0 and p.error == 0.0 and p.prev_measured == 0.7
    p.desired = 0.7
    assert p.update(0.7) == pytest.approx(0.0)  # no derivative jump after a reset


def test_pid_nan_derivative_is_dropped():
    p = pid(ki=0.0)
    p.desired = 0.0
    p.prev_measured = math.nan
    p.update(0.0)
    assert p.deriv == 0.0


# ---- lpf2p -------------------------------------------------------------------------------


def test_lpf2p_is_a_unity_gain_butterworth():
    f = Lpf2p(100.0, 20.0)
    assert f.b0 + f.b1 + f.b2 == pytest.approx(1.0 + f.a1 + f.a2)  # DC gain 1
    # |H| at the cut-off is 1/sqrt(2) for a 2nd-order Butterworth (bilinear, prewarped).
    w = 2 * math.pi * 20.0 / 100.0
    z1, z2 = complex(math.cos(-w), math.sin(-w)), complex(math.cos(-2 * w), math.sin(-2 * w))
    h = (f.b0 + f.b1 * z1 + f.b2 * z2) / (1.0 + f.a1 * z1 + f.a2 * z2)
    assert abs(h) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    out = [f.apply(1.0) for _ in range(200)]
    assert out[-1] == pytest.approx(1.0)


def test_lpf2p_reset_primes_a_steady_value_and_refuses_non_finite_state():
    f = Lpf2p(100.0, 20.0)
    assert f.reset(3.0) == pytest.approx(3.0)
    assert f.apply(3.0) == pytest.approx(3.0)
    g = Lpf2p(100.0, 20.0)
    g.d1 = math.inf
    g.apply(1.0)
    assert math.isfinite(g.d1)


# ---- the controller --------------------------------------------------------------------


def position_sp(x=0.0, y=0.0, z=1.0, yaw=0.0) -> ControlTarget:
    return ControlTarget(
        mode_x=Mode.ABS,
        mode_y=Mode.ABS,
        mode_z=Mode.ABS,
        mode_yaw=Mode.ABS,
        x=x,
        y=y,
        z=z,
        yaw_deg=yaw,
    )


def rpyt_sp(thrust: float, roll=0.0, pitch=0.0) -> ControlTarget:
    return ControlTarget(
        mode_roll=Mode.ABS,
        mode_pitch=Mode.ABS,
        mode_yaw=Mode.VELOCITY,
        roll_deg=roll,
        pitch_deg=pitch,
        thrust=thrust,
    )


def run(ctl: PidController, sp, est: Estimate, ticks: int, start: int = 1):
    out = None
    for tick in range(start, start + ticks):
        out = ctl.update(sp, est, (0.0, 0.0, 0.0), 1.0, tick)
    return out


def test_hovering_at_the_setpoint_gives_the_thrust_base():
    ctl = PidController()
    out = run(ctl, position_sp(z=1.0), Estimate(z=1.0), 10)
    assert out.thrust == DEFAULTS.thrust_base == 36000.0
    assert (out.roll, out.pitch, out.yaw) == (0, 0, 0)


def test_thrust_is_base_plus_1000_times_the_vz_pid_and_clamped():
    ctl = PidController()
    # 10 cm low: vz demand = zKp x 0.1 + zKi x 0.1 x 0.01 = 0.2005; thrust += 1000 x vzKp x it
    # plus the vz integral of one step.
    out = run(ctl, position_sp(z=1.0), Estimate(z=0.9), 10)
    vz = 2.0 * 0.1 + 0.5 * 0.1 * 0.01
    expected = 36000 + 1000 * (25.0 * vz + 15.0 * vz * 0.01)
    assert out.thrust == pytest.approx(expected, rel=1e-6)
    low = run(PidController(), position_sp(z=0.0), Estimate(z=1.0), 10)
    assert low.thrust == DEFAULTS.thrust_min == 20000.0
    high = run(PidController(), position_sp(z=5.0), Estimate(z=0.0, vz=-2.0), 10)
    assert high.thrust == 65535.0


def test_position_loop_runs_at_100_hz_and_attitude_at_500_hz():
    ctl = PidController()
    est = Estimate(z=0.9)
    ctl.update(position_sp(), est, (0.0, 0.0, 0.0), 1.0, 1)  # odd tick: nothing runs
    assert ctl.actuator_thrust == 0.0  # (thrust 0 -> zeroed outputs)
    ctl.update(position_sp(), est, (0.0, 0.0, 0.0), 1.0, 2)  # attitude only
    assert ctl.pid_vz.desired == 0.0
    ctl.update(position_sp(), est, (0.0, 0.0, 0.0), 1.0, 10)  # position too
    assert ctl.pid_vz.desired == pytest.approx(0.2005)


def test_velocity_demand_is_limited_to_vel_max_times_1_1():
    ctl = PidController()
    run(ctl, position_sp(x=3.0, z=1.0), Estimate(z=1.0), 10)
    assert ctl.pid_vx.desired == pytest.approx(1.0 * 1.1)
    ctl.z_vel_max_mps = 0.2  # never below 0.5 x 1.1 for z
    run(ctl, position_sp(z=3.0), Estimate(z=1.0), 10, start=11)
    assert ctl.pid_vz.desired == pytest.approx(0.55)


def test_tilt_demand_is_limited_and_signed_like_the_firmware():
    ctl = PidController()
    run(ctl, position_sp(x=3.0, y=0.0), Estimate(z=1.0), 10)
    # Forward demand: firmware pitch (legacy, nose up +) goes negative, clamped at pLimit.
    assert ctl.pitch_des == pytest.approx(-DEFAULTS.pitch_limit_deg)
    ctl = PidController()
    run(ctl, position_sp(x=0.0, y=3.0), Estimate(z=1.0), 10)
    assert ctl.roll_des == pytest.approx(-DEFAULTS.roll_limit_deg)  # left: roll negative


def test_position_pids_work_in_the_body_yaw_frame():
    ctl = PidController()
    run(ctl, position_sp(x=0.0, y=0.1, yaw=90.0), Estimate(z=1.0, yaw_deg=90.0), 10)
    # Facing +y, a target 10 cm along +y is 10 cm straight ahead in the body-yaw frame.
    assert ctl.pid_vx.desired == pytest.approx(0.2, abs=1e-9)
    assert ctl.pid_vy.desired == pytest.approx(0.0, abs=1e-9)


def test_a_mode_change_reinitialises_every_pid():
    ctl = PidController()
    est = Estimate(z=0.8)
    run(ctl, position_sp(z=1.0), est, 500)
    assert ctl.pid_vz.integ > 0.1 and ctl.pid_z.integ > 0.0
    n = ctl.reinitialisations
    run(ctl, position_sp(z=1.0), est, 10, start=501)  # new setpoints, same mode: no reset
    assert ctl.reinitialisations == n
    level_out = position_sp(z=1.0)
    level_out.mode_x = level_out.mode_y = Mode.DISABLE
    level_out.mode_roll = level_out.mode_pitch = Mode.ABS
    level_out.mode_yaw = Mode.VELOCITY
    run(ctl, level_out, est, 10, start=511)  # the supervisor's level-out: all PIDs restart
    assert ctl.reinitialisations == n + 1
    # One position update since the reset: the integrals hold a single step's worth.
    assert ctl.pid_vz.integ == pytest.approx(ctl.pid_vz.error * 0.01)
    assert ctl.pid_z.integ == pytest.approx(0.2 * 0.01)


def test_zero_thrust_zeroes_the_outputs_and_resets():
    ctl = PidController()
    est = Estimate(z=1.0, roll_deg=5.0)
    out = run(ctl, rpyt_sp(0.0, roll=10.0), est, 4)
    assert out.thrust == 0.0 and (out.roll, out.pitch, out.yaw) == (0, 0, 0)
    assert ctl.yaw_des == est.yaw_deg
    out = run(ctl, rpyt_sp(40000.0, roll=10.0), est, 2, start=5)
    assert out.thrust == 40000.0 and out.roll > 0  # roll right: positive command


def test_rpyt_yaw_rate_moves_the_yaw_setpoint():
    ctl = PidController()
    sp = rpyt_sp(40000.0)
    sp.yaw_rate_dps = 50.0
    run(ctl, sp, Estimate(z=1.0), 1000)  # 1 s of ticks: the setpoint integrates at 500 Hz
    assert ctl.yaw_des == pytest.approx(50.0, abs=0.2)


def test_rate_commands_saturate_at_int16():
    ctl = PidController()
    ctl.update(rpyt_sp(40000.0), Estimate(z=1.0), (-500.0, 0.0, 0.0), 1.0, 2)
    assert ctl.out.roll == 32767


# ---- parameter names -------------------------------------------------------------------


def names(entries) -> set[str]:
    return {e.full_name for e in entries}


def test_parameters_have_the_2026_08_names_and_write_the_live_pids():
    ctl = PidController()
    params = {p.full_name: p for p in ctl.toc_params()}
    for name in (
        "velCtlPid.vxKp",
        "velCtlPid.vzKi",
        "velCtlPid.vyKFF",
        "posCtlPid.xKp",
        "posCtlPid.zKff",
        "posCtlPid.xVelMax",
        "posCtlPid.yVelMax",
        "posCtlPid.zVelMax",
        "posCtlPid.rLimit",
        "posCtlPid.pLimit",
        "posCtlPid.thrustBase",
        "posCtlPid.thrustMin",
        "pid_attitude.roll_kp",
        "pid_attitude.yaw_kd",
        "pid_attitude.yawMaxDelta",
        "pid_attitude.attFiltEn",
        "pid_rate.pitch_ki",
        "pid_rate.omzFiltCut",
    ):
        assert name in params, name
    assert not {"posCtlPid.vxKp", "posCtlPid.xyVelMax"} & set(params)
    assert params["posCtlPid.thrustBase"].type_id == P.PARAM_UINT16
    assert params["pid_attitude.attFiltEn"].type_id == P.PARAM_INT8
    assert params["velCtlPid.vzKi"].value == 15.0 and params["velCtlPid.vzKi"].persistent
    params["velCtlPid.vzKi"].on_set(7.5)
    assert ctl.pid_vz.ki == 7.5
    params["posCtlPid.thrustBase"].on_set(40000)
    assert ctl.thrust_base == 40000.0


def test_the_firmware_toc_carries_them_with_the_builds_types():
    fw = SimWorld().firmware
    p = fw.param("posCtlPid.thrustBase")
    assert p.type_id == P.PARAM_UINT16 and p.persistent and p.value == 36000
    fw._set_param(fw.param("velCtlPid.vxKp"), 12.0)
    assert fw.controller.pid_vx.kp == 12.0
    names = {v.full_name for v in fw.log_toc}
    assert {"controller.actuatorThrust", "motor.m1req", "posCtl.VZi", "pid_rate.yaw_outI"} <= names


def test_log_variables_have_the_firmware_names():
    got = names(PidController().toc_log_vars())
    for name in (
        "controller.cmd_thrust",
        "controller.actuatorThrust",
        "controller.rollRate",
        "posCtl.targetVZ",
        "posCtl.VZi",
        "posCtl.bodyVX",
        "pid_attitude.yaw_outD",
        "pid_rate.roll_outI",
    ):
        assert name in got, name
