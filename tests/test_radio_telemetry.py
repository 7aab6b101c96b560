"""Log-block decoding: the legacy pitch sign is undone, power states and supervisor bits map."""

from __future__ import annotations

import pytest

from groundstation.radio import telemetry


def _pose(**over):
    data = {v.name: 0.0 for v in telemetry.POSE_VARIABLES + telemetry.VELOCITY_VARIABLES}
    data.update({f"stateEstimate.{k}": v for k, v in over.items()})
    return data


def test_pose_pitch_sign_is_flipped_to_right_handed():
    # The firmware logs nose-up as positive pitch; in W/B (docs/frames.md) nose-down is positive.
    data = _pose(x=1.0, y=-2.0, z=0.5, pitch=5.0, roll=3.0, yaw=90.0, vx=0.3, vy=-0.1, vz=0.2)
    s = telemetry.decode_pose(data, 7.0, telemetry.decode_velocity(data))
    assert (s.x_m, s.y_m, s.z_m) == (1.0, -2.0, 0.5)
    assert (s.vx_mps, s.vy_mps, s.vz_mps) == (0.3, -0.1, 0.2)
    assert s.pitch_deg == -5.0
    assert (s.roll_deg, s.yaw_deg, s.time_s) == (3.0, 90.0, 7.0)


def test_pose_block_fits_one_log_packet():
    sizes = {"float": 4, "FP16": 2, "uint16_t": 2, "int8_t": 1}
    blocks = (telemetry.POSE_VARIABLES, telemetry.VELOCITY_VARIABLES, telemetry.STATUS_VARIABLES)
    for block in blocks:
        assert sum(sizes[v.fetch_as] for v in block) <= 26
    # Attitude travels with position in one sample (the camera geometry needs both at once).
    pose_names = {v.name for v in telemetry.POSE_VARIABLES}
    assert {"stateEstimate.z", "stateEstimate.roll", "stateEstimate.pitch"} <= pose_names


@pytest.mark.parametrize(
    "code, vbat, name, low",
    [
        (0, 3.9, "battery", False),
        (1, 4.1, "charging", False),
        (2, 4.2, "charged", False),
        (3, 3.4, "low_power", True),
        (4, 3.0, "shutdown", True),
        (0, 3.1, "battery", True),
        (9, 3.8, "unknown(9)", False),
    ],
)
def test_battery_states(code, vbat, name, low):
    b = telemetry.decode_battery({"pm.vbat": vbat, "pm.state": code}, 1.0, low_battery_v=3.3)
    assert (b.power_state, b.low, b.voltage_v) == (name, low, vbat)


def test_supervisor_bits():
    bits = (1 << telemetry.BIT_CAN_ARM) | (1 << telemetry.BIT_ARMED) | (1 << telemetry.BIT_FLYING)
    s = telemetry.decode_supervisor(bits, 2.0)
    assert (s.can_arm, s.armed, s.flying) == (True, True, True)
    assert not (s.auto_armed or s.can_fly or s.tumbled or s.locked or s.crashed)
    locked = telemetry.decode_supervisor(1 << telemetry.BIT_LOCKED | 1 << telemetry.BIT_CRASHED, 0)
    assert locked.locked and locked.crashed and not locked.flying


@pytest.mark.parametrize(
    "rate_hz, ms", [(50, 20), (100, 10), (10, 100), (30, 30), (1000, 10), (0.1, 2540)]
)
def test_log_periods_are_10ms_multiples(rate_hz, ms):
    assert telemetry.period_ms(rate_hz) == ms
