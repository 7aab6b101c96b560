"""The high-level commander's planned pieces (sim/trajectory.py): the spiral.

The firmware plans a spiral as one degree-7 piece between the spiral's exact states at its two
ends; these tests check those ends against the geometry of the arc, and that a simulated drone
given the spiral command (the byte layout cflib sends) flies it.
"""

from __future__ import annotations

import math
import struct

import pytest

from groundstation.sim import protocol as P
from groundstation.sim import trajectory as tr
from groundstation.sim.settings import SimSettings
from groundstation.sim.world import SimWorld


def spiral(
    *,
    sideways: bool = False,
    clockwise: bool = False,
    angle_rad: float = math.pi / 2,
    radius_f_m: float = 0.5,
    ascent_m: float = 0.0,
) -> tr.Piecewise:
    """A 4 s spiral from (1, 2, 1), yaw 0, starting at radius 0.5 m."""
    return tr.plan_spiral(
        10.0,
        tr.at_rest((1.0, 2.0, 1.0), 0.0),
        sideways=sideways,
        clockwise=clockwise,
        angle_rad=angle_rad,
        radius0_m=0.5,
        radius_f_m=radius_f_m,
        ascent_m=ascent_m,
        duration_s=4.0,
    )


def booted_world() -> SimWorld:
    """A simulated drone whose supervisor has armed it and allows flight.

    The firmware blocks the high-level commander (every motion command answers EBUSY, before
    its arguments are read) until the supervisor reaches ready-to-fly: boot, pre-flight checks,
    auto-arm, arming take four 25 Hz supervisor updates, so 0.1 s after boot is too early.
    """
    world = SimWorld(SimSettings())
    for _ in range(50):
        world.advance(0.02)
        if not world.firmware.hl.blocked:  # the stabilizer has unblocked it
            return world
    raise AssertionError("the supervisor never allowed flight within 1 s of boot")


def test_quarter_turn_left_nose_first_ends_on_the_arc_facing_along_it() -> None:
    traj = spiral()
    start, end = traj.eval(10.0), traj.eval(14.0)
    # Turning left (counter-clockwise) about a centre 0.5 m to the left of the nose.
    assert start.pos == pytest.approx((1.0, 2.0, 1.0))
    assert end.pos == pytest.approx((1.5, 2.5, 1.0), abs=1e-9)
    assert end.yaw_rad == pytest.approx(math.pi / 2)
    speed = 0.5 * (math.pi / 2) / 4.0
    assert start.vel == pytest.approx((speed, 0.0, 0.0), abs=1e-9)  # along the nose
    assert end.vel == pytest.approx((0.0, speed, 0.0), abs=1e-9)
    assert end.yaw_rate_rps == pytest.approx(math.pi / 8, rel=1e-3)
    # Centripetal acceleration towards the centre (1.0, 2.5) at both ends.
    assert start.acc == pytest.approx((0.0, speed**2 / 0.5, 0.0), abs=1e-9)
    assert end.acc == pytest.approx((-(speed**2) / 0.5, 0.0, 0.0), abs=1e-9)
    assert traj.finished(14.0) and not traj.finished(13.9)


def test_clockwise_sideways_growing_and_climbing() -> None:
    traj = spiral(clockwise=True, sideways=True, radius_f_m=1.0, ascent_m=0.4)
    end = traj.eval(14.0)
    # Clockwise and sideways: the nose points at the centre, 0.5 m ahead at (1.5, 2.0); a
    # quarter turn to the right later the drone is 1.0 m from it, facing it, 0.4 m higher.
    assert end.pos == pytest.approx((1.5, 3.0, 1.4), abs=1e-9)
    assert end.yaw_rad == pytest.approx(-math.pi / 2)
    assert end.vel[2] == pytest.approx(0.1)


def test_angle_is_saturated_at_one_turn_and_a_turn_closes() -> None:
    traj = spiral(angle_rad=3 * math.pi)
    assert traj.eval(14.0).pos == pytest.approx((1.0, 2.0, 1.0), abs=1e-9)
    assert traj.eval(14.0).yaw_rad == pytest.approx(2 * math.pi)
    assert traj.eval(12.0).pos[1] > 2.5  # halfway round, on the far side of the centre


def test_the_simulated_drone_flies_a_spiral_command() -> None:
    world = booted_world()
    takeoff = struct.pack("<BBff?f", P.HL_TAKEOFF_2, 0, 0.8, 0.0, False, 2.0)
    world.send_crtp(P.Port.SETPOINT_HL, 0, takeoff)
    world.advance(3.0)
    x0, y0, z0 = world.drone.body.x, world.drone.body.y, world.drone.body.z
    # cflib's layout: group mask, sideways, clockwise, angle, r0, rF, ascent, duration.
    half_turn = struct.pack("<BBBBfffff", P.HL_SPIRAL, 0, 0, 0, math.pi, 0.3, 0.3, 0.2, 4.0)
    replies: list[bytes] = []
    downlink = world.firmware._send

    def record(header: int, data: bytes) -> bool:
        replies.append(data)
        return downlink(header, data)

    world.firmware._send = record
    world.send_crtp(P.Port.SETPOINT_HL, 0, half_turn)
    world.advance(5.5)
    assert bytes([P.HL_SPIRAL, 0, 0, 0]) in replies  # the command's first bytes, result 0
    b = world.drone.body
    assert math.hypot(b.x - x0, b.y - (y0 + 0.6)) < 0.05  # across the 0.3 m circle
    # The 0.2 m ascent, from where the drone was: a 42 g drone on the firmware's PID cascade
    # (thrustBase 36000 against a ~56 000 hover command) winds up its z-velocity integrator on
    # the floor, overshoots the 0.8 m take-off by ~6-10 cm and settles over seconds, as a real
    # heavy Crazyflie does; that offset is the take-off's, not the spiral's.
    assert z0 > 0.75
    assert b.z - z0 == pytest.approx(0.2, abs=0.03)
    assert abs(abs(b.yaw_deg) - 180.0) < 5.0


def test_a_spiral_of_no_duration_is_refused() -> None:
    world = booted_world()
    bad = struct.pack("<BBBBfffff", P.HL_SPIRAL, 0, 0, 0, math.pi, 0.3, 0.3, 0.0, 0.0)
    assert world.firmware.hl.handle(bad, world.time_s) == P.EINVAL
