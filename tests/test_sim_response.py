"""Closed-loop step responses of the simulated firmware, with tolerant bounds.

The bounds bracket what the firmware's own compiled controller does on the same airframe
(docs/simulator.md, "Fidelity"): x overshoot ~6 %, z ~20 % with a slow integral tail, yaw
~4 %, a 1.5 m climb saturating at full thrust, a yaw step on a low battery capping the motors.
Synchronous worlds (``SimWorld.advance``): nothing here depends on wall-clock speed.
"""

from __future__ import annotations

import pytest

from groundstation.sim import protocol as P
from groundstation.sim.settings import SimSettings
from groundstation.sim.world import SimWorld

STEP_S = 0.02
QUIET = {  # the true state: a flow estimator without drift or noise
    "estimator": "flow",
    "estimate_drift_m_per_sqrt_s": 0.0,
    "estimate_yaw_drift_deg_per_sqrt_s": 0.0,
    "estimate_position_noise_m": 0.0,
    "estimate_velocity_noise_mps": 0.0,
    "estimate_attitude_noise_deg": 0.0,
    "target_position_m": (5.0, 5.0),  # no magnet where it flies
}


def hovering(z: float = 1.0, **settings) -> SimWorld:
    w = SimWorld(
        SimSettings(start_position_m=(0.0, 0.0, z), start_flying=True, **QUIET, **settings)
    )
    fly(w, 1.0, (0.0, 0.0, z, 0.0))
    return w


def fly(w: SimWorld, seconds: float, sp: tuple[float, float, float, float]) -> list[tuple]:
    out = []
    for _ in range(round(seconds / STEP_S)):
        w.send_crtp(P.Port.COMMANDER_GENERIC, P.GENERIC_CH_SETPOINT, P.encode_position(*sp))
        w.advance(STEP_S)
        b = w.drone.body
        out.append(
            (
                b.x,
                b.z,
                b.yaw_deg,
                w.firmware.stabilizer.control.thrust,
                w.firmware.stabilizer.power.capped,
                b.on_ceiling,
            )
        )
    return out


def metrics(values: list[float], start: float, target: float) -> tuple[float, float]:
    """(rise 10-90 % in s, overshoot in %)."""
    rel = [(v - start) / (target - start) for v in values]
    t10 = next(i for i, r in enumerate(rel) if r >= 0.1)
    t90 = next(i for i, r in enumerate(rel) if r >= 0.9)
    return (t90 - t10) * STEP_S, 100.0 * max(0.0, max(rel) - 1.0)


def test_x_step_overshoots_about_6_percent():
    w = hovering()
    log = fly(w, 4.0, (0.3, 0.0, 1.0, 0.0))
    rise, overshoot = metrics([s[0] for s in log], 0.0, 0.3)
    assert 0.4 < rise < 0.7
    assert 3.0 < overshoot < 9.0
    assert log[-1][0] == pytest.approx(0.3, abs=0.005)


def test_z_step_overshoots_about_20_percent_with_a_slow_tail():
    w = hovering()
    log = fly(w, 8.0, (0.0, 0.0, 1.3, 0.0))
    z = [s[1] for s in log]
    rise, overshoot = metrics(z, 1.0, 1.3)
    assert 0.4 < rise < 0.75
    assert 14.0 < overshoot < 26.0
    late = z[round(4.0 / STEP_S)]
    assert abs(late - 1.3) > 0.006  # still outside a 2 % band after 4 s: the integral tail


def test_yaw_step_overshoots_a_few_percent():
    w = hovering()
    log = fly(w, 3.0, (0.0, 0.0, 1.0, 90.0))
    rise, overshoot = metrics([s[2] for s in log], 0.0, 90.0)
    assert 0.2 < rise < 0.45
    assert 2.0 < overshoot < 7.0


def test_a_climb_step_saturates_the_thrust_and_pins_the_drone_to_the_ceiling():
    w = hovering(0.3, ceiling_height_m=2.0)
    log = fly(w, 5.0, (0.0, 0.0, 1.8, 0.0))
    assert sum(1 for s in log if s[3] >= 65535) * STEP_S > 1.0  # at the clamp for > 1 s
    assert any(s[5] for s in log)  # wound-up integrals push the gear onto the ceiling


def test_a_yaw_step_on_a_low_battery_caps_the_motors_and_costs_height():
    def yaw_step(charge: float) -> tuple[float, float]:
        w = hovering(battery_start_fraction=charge)
        z0 = w.drone.body.z
        log = fly(w, 2.0, (0.0, 0.0, 1.0, 90.0))
        return sum(1 for s in log if s[4]) * STEP_S, z0 - min(s[1] for s in log)

    capped_full, loss_full = yaw_step(1.0)
    capped_low, loss_low = yaw_step(0.15)
    assert capped_full == 0.0 and loss_full < 0.02  # compensation keeps thrust on a full battery
    assert capped_low > 0.1 and loss_low > 0.03
