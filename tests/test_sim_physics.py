"""The simulated drone and its firmware, stepped synchronously (no threads, no cflib).

Packets go straight to the firmware with ``SimWorld.send_crtp`` in the exact byte layouts cflib
sends; time passes with ``SimWorld.advance``. Each test checks one behaviour the ground station
relies on: following setpoints, the watchdog, the supervisor's locked/crashed rules, the RPYT
thrust lock, the perch (ceiling effect, magnet capture and hold), the floor, battery and wind.

Since the simulator flies the firmware's own PID controller and thrust curve (sim/controller.py,
sim/power.py), these tests expect the firmware's behaviour, not an ideal one: z steps overshoot
~20 % with a slow integral tail, a thrust command means force (hover ~56 000 for 42 g, RPYT
capped at 60 000 = 1.07 x weight), a level-out sinks, the supervisor runs at 25 Hz.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from groundstation.clock import Clock, ManualClock
from groundstation.frames import true_error
from groundstation.sim import protocol as P
from groundstation.sim.drone import ceiling_effect_factor
from groundstation.sim.settings import SimSettings
from groundstation.sim.supervisor import State
from groundstation.sim.world import SimWorld

STEP_S = 0.02  # a 50 Hz setpoint stream


def make_world(clock: Clock | None = None, **settings) -> SimWorld:
    world = SimWorld(SimSettings(**settings), clock=clock)
    world.advance(0.3)  # boot: the 25 Hz supervisor auto-arms (5 updates)
    return world


def position(world: SimWorld, x: float, y: float, z: float, yaw_deg: float = 0.0) -> None:
    world.send_crtp(
        P.Port.COMMANDER_GENERIC, P.GENERIC_CH_SETPOINT, P.encode_position(x, y, z, yaw_deg)
    )


def rpyt(world: SimWorld, thrust: int, roll: float = 0.0, pitch_legacy: float = 0.0) -> None:
    world.send_crtp(P.Port.COMMANDER, 0, P.encode_rpyt(roll, pitch_legacy, 0.0, thrust))


def stop_setpoint(world: SimWorld) -> None:
    world.send_crtp(P.Port.COMMANDER_GENERIC, P.GENERIC_CH_SETPOINT, bytes([P.GENERIC_STOP]))


def notify_stop(world: SimWorld) -> None:
    world.send_crtp(P.Port.COMMANDER_GENERIC, P.GENERIC_CH_META, P.encode_notify_stop(0))


def stream(world: SimWorld, seconds: float, send) -> None:
    for _ in range(round(seconds / STEP_S)):
        send()
        world.advance(STEP_S)


def state(world: SimWorld) -> State:
    return world.firmware.supervisor.state


def test_boots_auto_armed_and_ready():
    world = make_world()
    assert state(world) == State.READY_TO_FLY
    info = world.firmware.supervisor_info()
    assert info & P.SUP_BIT_IS_ARMED and info & P.SUP_BIT_AUTO_ARMED and info & P.SUP_BIT_CAN_FLY
    assert not info & P.SUP_BIT_IS_FLYING


def hover_world(z: float = 1.0, **settings) -> SimWorld:
    """A world that boots hovering at ``z`` (PIDs trimmed, as after an HL takeoff)."""
    return make_world(start_position_m=(0.0, 0.0, z), start_flying=True, **settings)


def test_position_setpoints_are_followed_within_velocity_limits():
    world = hover_world(0.8)
    top_speed = 0.0
    for _ in range(int(10.0 / STEP_S)):
        position(world, 0.6, -0.4, 1.2, 90.0)
        world.advance(STEP_S)
        b = world.drone.body
        top_speed = max(top_speed, math.hypot(b.vx, b.vy), abs(b.vz))
    b = world.drone.body
    assert math.hypot(b.x - 0.6, b.y + 0.4) < 0.02
    assert abs(b.z - 1.2) < 0.03  # the z integral's slow tail
    assert abs(b.yaw_deg - 90.0) < 3.0
    # posCtlPid.xVelMax/zVelMax are 1 m/s; the position PID may ask 1.1 x that.
    assert 0.5 < top_speed <= 1.1 * 1.0 * math.sqrt(2) + 0.05
    assert state(world) == State.FLYING
    # Hover thrust for 42 g: 2.1+ propellers give 0.12 N per motor at 65535 (compensated).
    hover = 0.042 * 9.81 / 4 / 0.12 * 65535
    assert world.firmware.output.thrust == pytest.approx(hover, rel=0.02)


def test_velocity_limit_parameter_changes_the_response():
    fast, slow = hover_world(0.8), hover_world(0.8)
    idx = slow.firmware._param_by_name["posCtlPid.xVelMax"]
    slow.send_crtp(P.Port.PARAM, P.PARAM_CH_WRITE, struct.pack("<Hf", idx, 0.3))
    for w in (fast, slow):
        stream(w, 1.0, lambda w=w: position(w, 1.0, 0.0, 0.8))
    assert fast.drone.body.x > slow.drone.body.x + 0.2
    assert slow.drone.body.vx < 1.1 * 0.3 + 0.05  # xVelMax x the 1.1 overhead


def test_watchdog_levels_out_sinks_then_cuts_motors_and_locks():
    world = hover_world(1.5)
    stream(world, 2.0, lambda: position(world, 0.0, 0.0, 1.5))
    z0 = world.drone.body.z
    world.advance(0.45)
    assert state(world) == State.FLYING
    world.advance(0.12)  # 570 ms without a setpoint: the 25 Hz supervisor has seen > 500 ms
    assert state(world) == State.WARNING_LEVEL_OUT
    assert world.drone.body.thrust_cmd > 0  # z is still controlled...
    resets = world.firmware.controller.reinitialisations
    world.advance(1.35)  # 1.92 s
    assert state(world) == State.WARNING_LEVEL_OUT
    # ...but the mode change re-initialised the PIDs: thrust fell back towards thrustBase
    # (36000) and the drone sank, as the firmware's does (~20 cm, docs/simulator.md).
    assert world.firmware.controller.reinitialisations == resets
    assert 0.10 < z0 - world.drone.body.z < 0.30
    world.advance(0.16)  # 2.08 s
    assert state(world) == State.LOCKED
    assert world.drone.body.motor_pwm == [0, 0, 0, 0]
    world.advance(1.5)
    assert world.crashed  # the remaining ~1.3 m in free fall: > 4 m/s onto the floor
    # Locked means locked: setpoints are ignored until a reboot.
    stream(world, 0.5, lambda: position(world, 0.0, 0.0, 1.0))
    assert world.drone.body.motor_pwm == [0, 0, 0, 0]
    assert world.firmware.supervisor_info() & P.SUP_BIT_IS_LOCKED


def test_one_second_outage_dips_a_third_of_a_metre_and_recovers():
    world = hover_world(1.0)
    stream(world, 2.0, lambda: position(world, 0.0, 0.0, 1.0))
    z0 = world.drone.body.z
    world.advance(1.0)
    low = world.drone.body.z
    for _ in range(int(4.0 / STEP_S)):
        position(world, 0.0, 0.0, 1.0)
        world.advance(STEP_S)
        low = min(low, world.drone.body.z)
    # Level-out at 0.5 s and the return to position mode both re-initialise the PIDs.
    assert 0.2 < z0 - low < 0.45
    assert state(world) == State.FLYING and abs(world.drone.body.z - 1.0) < 0.1


def test_stop_without_notify_locks_but_stop_then_notify_does_not():
    plain, notified = make_world(), make_world()
    for w in (plain, notified):
        stream(w, 2.5, lambda w=w: position(w, 0.0, 0.0, 0.02))  # hover just above the floor
        stream(w, 0.1, lambda w=w: stop_setpoint(w))
    notify_stop(notified)
    for w in (plain, notified):
        w.advance(7.0)
    assert state(plain) == State.LOCKED
    assert state(notified) == State.READY_TO_FLY  # landed -> reset -> re-armed
    assert not notified.crashed and not plain.crashed


def test_high_level_land_is_ignored_after_streaming_until_notify_stop():
    world = hover_world(1.0)
    stream(world, 1.0, lambda: position(world, 0.0, 0.0, 1.0))
    land = struct.pack("<BBff?f", P.HL_LAND_2, 0, 0.0, 0.0, True, 3.0)
    world.send_crtp(P.Port.SETPOINT_HL, 0, land)
    stream(world, 2.5, lambda: position(world, 0.0, 0.0, 1.0))
    assert world.drone.body.z > 0.9  # the streamed setpoint outranks the HL commander
    notify_stop(world)
    world.send_crtp(P.Port.SETPOINT_HL, 0, land)
    world.advance(4.0)
    assert world.drone.body.z < 0.02
    world.advance(6.0)
    assert state(world) == State.READY_TO_FLY and not world.crashed


def test_high_level_takeoff_go_to_land():
    world = make_world()
    world.send_crtp(
        P.Port.SETPOINT_HL, 0, struct.pack("<BBff?f", P.HL_TAKEOFF_2, 0, 0.8, 0.0, False, 2.0)
    )
    peak = 0.0
    for _ in range(40):
        world.advance(0.1)
        peak = max(peak, world.drone.body.z)
    # The PID controller ignores the trajectory's velocity: it lags, then overshoots.
    assert 0.8 < peak < 0.8 * 1.25
    assert abs(world.drone.body.z - 0.8) < 0.12  # the z integral's slow tail
    go = struct.pack("<BBBBfffff", P.HL_GO_TO_2, 0, 0, 0, 0.4, -0.3, 1.0, math.radians(-60), 2.0)
    world.send_crtp(P.Port.SETPOINT_HL, 0, go)
    world.advance(8.0)
    b = world.drone.body
    assert math.hypot(b.x - 0.4, b.y + 0.3) < 0.03 and abs(b.z - 1.0) < 0.05
    assert abs(b.yaw_deg + 60.0) < 3.0


def test_emergency_stop_locks_until_reboot():
    world = make_world()
    stream(world, 2.0, lambda: position(world, 0.0, 0.0, 0.5))
    world.send_crtp(P.Port.SUPERVISOR, P.SUPERVISOR_CH_COMMAND, bytes([P.SUP_CMD_EMERGENCY_STOP]))
    world.advance(0.05)  # the next 25 Hz update: free fall, motors stopped
    assert state(world) in (State.EXCEPT_FREE_FALL, State.LOCKED)
    assert world.drone.body.motor_pwm == [0, 0, 0, 0]
    world.advance(0.05)
    assert state(world) == State.LOCKED
    stream(world, 1.0, lambda: position(world, 0.0, 0.0, 0.5))
    assert state(world) == State.LOCKED and world.drone.body.z < 0.01
    world.reboot(outage_s=0.0)
    world.advance(0.3)
    assert state(world) == State.READY_TO_FLY


def test_legacy_localization_emergency_stop_also_locks():
    world = make_world()
    world.send_crtp(P.Port.LOCALIZATION, P.LOC_CH_GENERIC, bytes([P.LOC_EMERGENCY_STOP]))
    world.advance(0.1)
    assert state(world) == State.LOCKED


def test_rpyt_thrust_is_locked_until_a_zero_thrust_setpoint():
    world = make_world()
    stream(world, 1.0, lambda: rpyt(world, 60000))
    assert world.drone.body.z == 0.0 and world.firmware.commander.thrust_locked
    rpyt(world, 0)
    stream(world, 1.5, lambda: rpyt(world, 60000))  # the RPYT cap: 1.07 x weight for 42 g
    assert world.drone.body.z > 0.2


def test_rpyt_thrust_below_hover_does_not_lift_off():
    """With battery compensation a command is a force: 45000 is 0.8 x the 42 g weight."""
    world = make_world()
    rpyt(world, 0)
    stream(world, 1.5, lambda: rpyt(world, 45000))
    assert world.drone.body.z == 0.0
    assert world.drone.body.thrust_n == pytest.approx(0.8 * world.drone.weight_n, rel=0.01)


def test_rpyt_pitch_uses_the_legacy_sign():
    """cflib sends -pitch; a positive packet pitch is nose up, so the drone flies backwards."""
    world = hover_world(1.0)
    hover = int(world.drone.airframe.hover_command)
    rpyt(world, 0)
    stream(world, 0.6, lambda: rpyt(world, hover, pitch_legacy=5.0))
    assert world.drone.body.pitch_deg < -3.0  # right-handed: nose up
    assert world.drone.body.vx < 0.0


def test_ceiling_effect_grows_near_the_surface():
    s = SimSettings()
    far, near, touching = (ceiling_effect_factor(d, s) for d in (0.5, 0.05, 0.02))
    assert far == pytest.approx(1.0, abs=0.002)
    assert 1.0 < near < touching <= s.ceiling_effect_max_factor


def test_ceiling_effect_pulls_the_drone_up_in_the_last_centimetres():
    """A thrust a little below hover sinks a drone in open air but lifts it under the ceiling."""

    def climb(start_z: float) -> float:
        world = make_world(start_position_m=(0.3, 0.0, start_z), start_flying=True)
        hover = world.drone.airframe.hover_command
        rpyt(world, 0)
        stream(world, 0.3, lambda: rpyt(world, int(0.96 * hover)))
        return world.drone.body.z - start_z

    open_air = climb(1.0)
    gear_gap_m = 0.006
    near_ceiling = climb(2.0 - 0.035 - gear_gap_m)
    assert open_air < -0.005
    assert near_ceiling > 0.0


def perch(world: SimWorld, thrust: int = 60000, seconds: float = 1.5) -> None:
    rpyt(world, 0)
    for _ in range(int(seconds / STEP_S)):
        rpyt(world, thrust)
        world.advance(STEP_S)
        if world.attached:
            break


def approach(x: float, y: float, clock: Clock | None = None, **settings) -> SimWorld:
    """Hover with the gear 8 cm under the ceiling (closer, the ceiling effect snaps it up)."""
    z = 2.0 - 0.035 - 0.08
    world = make_world(clock, start_position_m=(x, y, z), start_flying=True, **settings)
    stream(world, 1.0, lambda: position(world, x, y, z))
    return world


def gear_offset_cm(world: SimWorld) -> float:
    """The gear's horizontal distance from the target centre (cm)."""
    x, y, _ = world.drone.gear_world()
    tx, ty = world.settings.target_position_m
    return math.hypot(x - tx, y - ty) * 100.0


def test_magnet_captures_within_the_radius_and_holds_with_motors_off():
    world = approach(0.01, -0.005)
    # The estimate's noise moves the hover a few mm in a second: the push starts from the truth.
    before_cm = gear_offset_cm(world)
    assert before_cm == pytest.approx(math.hypot(1.0, 0.5), abs=0.5)
    perch(world)
    assert world.attached
    assert world.attach_error_cm == pytest.approx(before_cm, abs=0.3)
    assert world.attach_error_cm < world.settings.magnet_capture_radius_m * 100.0
    stream(world, 0.2, lambda: stop_setpoint(world))
    notify_stop(world)
    world.advance(10.0)
    assert world.attached and not world.crashed
    assert world.drone.body.thrust_cmd == 0
    truth = world.truth()
    assert truth.attached and abs(truth.error.z_cm) < 0.01
    assert state(world) != State.LOCKED


def _perch_track(start_s: float, estimator: str) -> list[tuple[float, ...]]:
    """Hover, push and perch on a world whose clock starts at ``start_s``; the flown track."""
    world = approach(0.01, -0.005, ManualClock(start_s), estimator=estimator)
    perch(world)
    assert world.attached
    return [(t - start_s, *x) for t, x in zip(world._hist_t, world._hist_x)]


@pytest.mark.parametrize("estimator", ["mocap", "flow"])
def test_a_flight_does_not_depend_on_where_the_clock_starts(estimator):
    # On a MonotonicClock the start is the machine's uptime. Schedules that fall due exactly
    # on a physics step used to be decided by rounding at that magnitude: the same test drew a
    # noise sample a step apart on two machines and attached 1.12 or 1.46 cm off.
    reference = _perch_track(0.013, estimator)
    for start_s in (0.0, 72386.2, 1.0e6):
        track = _perch_track(start_s, estimator)
        assert len(track) == len(reference)
        worst = max(abs(a - b) for ra, rb in zip(reference, track) for a, b in zip(ra, rb))
        assert worst < 1e-6, (start_s, worst)


def test_no_capture_outside_the_radius():
    world = approach(0.045, 0.0)
    perch(world)
    assert not world.attached
    gear_z = world.drone.gear_world()[2]
    assert gear_z == pytest.approx(world.settings.ceiling_height_m, abs=1e-3)  # pressed on it
    stream(world, 0.2, lambda: stop_setpoint(world))
    world.advance(3.0)
    assert world.crashed  # nothing holds it: it falls 2 m


def test_weak_magnet_catches_but_cannot_hold_the_weight():
    world = approach(0.0, 0.0, magnet_force_n=0.3)  # weight is ~0.41 N
    perch(world)
    assert world.attached  # the push holds it up against the magnet
    stream(world, 0.2, lambda: stop_setpoint(world))
    world.advance(0.1)
    assert not world.attached
    world.advance(3.0)
    assert world.crashed


def test_no_capture_without_upward_thrust():
    world = approach(0.0, 0.0)
    # Coast up with the motors off (thrown): touching is not enough without thrust.
    world.drone.body.vz = 1.0
    stream(world, 0.1, lambda: stop_setpoint(world))
    assert not world.attached


def test_hard_fall_crashes_and_tumbles():
    world = make_world(start_position_m=(0.0, 0.0, 1.0), start_flying=True)
    stream(world, 2.0, lambda: stop_setpoint(world))  # the client keeps the stream alive
    assert world.crashed and "floor" in world.crash_reason
    info = world.firmware.supervisor_info()
    assert info & P.SUP_BIT_IS_TUMBLED and info & P.SUP_BIT_IS_CRASHED
    assert state(world) == State.CRASHED
    assert world.truth().crashed
    # Recovery is refused while it lies on its side; picked up, it recovers without a reboot.
    world.send_crtp(P.Port.SUPERVISOR, P.SUPERVISOR_CH_COMMAND, bytes([P.SUP_CMD_RECOVER]))
    world.advance(0.1)
    assert state(world) == State.CRASHED
    world.place(0.0, 0.0)
    world.advance(0.1)
    world.send_crtp(P.Port.SUPERVISOR, P.SUPERVISOR_CH_COMMAND, bytes([P.SUP_CMD_RECOVER]))
    world.advance(0.3)  # crashed -> pre-flight -> passed -> arming -> ready, at 25 Hz
    assert state(world) == State.READY_TO_FLY and not world.crashed


def test_hard_fall_after_the_stream_stops_ends_locked_and_tumbled():
    world = make_world(start_position_m=(0.0, 0.0, 1.0), start_flying=True)
    stream(world, 0.3, lambda: stop_setpoint(world))
    world.advance(3.0)
    info = world.firmware.supervisor_info()
    assert world.crashed and info & P.SUP_BIT_IS_LOCKED and info & P.SUP_BIT_IS_TUMBLED


def test_gentle_landing_does_not_crash():
    world = make_world(start_position_m=(0.0, 0.0, 1.0), start_flying=True)
    world.send_crtp(
        P.Port.SETPOINT_HL, 0, struct.pack("<BBff?f", P.HL_LAND_2, 0, 0.0, 0.0, True, 3.0)
    )
    world.advance(5.0)
    assert world.drone.body.z == 0.0 and not world.crashed


def test_battery_drains_and_sags_under_thrust():
    world = make_world(start_position_m=(0.0, 0.0, 1.0), start_flying=True)
    v_hover = world.battery.voltage_v
    stream(world, 20.0, lambda: position(world, 0.0, 0.0, 1.0))
    assert world.battery.voltage_v < v_hover - 0.02
    assert world.battery.charge < 1.0
    sag_hover = world.battery.voltage_v
    stream(world, 0.3, lambda: position(world, 0.0, 0.0, 3.0))  # climbing hard
    assert world.battery.voltage_v < sag_hover - 0.02


def test_low_battery_reports_low_power():
    world = make_world(
        start_position_m=(0.0, 0.0, 1.0), start_flying=True, battery_start_fraction=0.12
    )
    stream(world, 8.0, lambda: position(world, 0.0, 0.0, 1.0))
    assert world.battery.state == 3
    assert state(world) == State.FLYING  # low power warns; it does not stop the motors


def trajectory(seed: int, gust: float) -> np.ndarray:
    world = make_world(
        start_position_m=(0.0, 0.0, 1.0), start_flying=True, seed=seed, wind_gust_std_mps=gust
    )
    out = []
    for _ in range(100):
        position(world, 0.0, 0.0, 1.0)
        world.advance(STEP_S)
        b = world.drone.body
        out.append((b.x, b.y, b.z))
    return np.array(out)


def test_wind_gusts_are_seeded_and_push_the_drone():
    a, b, c = trajectory(1, 1.5), trajectory(1, 1.5), trajectory(2, 1.5)
    calm = trajectory(1, 0.0)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.abs(a[:, :2]).max() > 3 * np.abs(calm[:, :2]).max()


def test_flow_estimate_drifts_the_real_drone_mocap_does_not():
    def drift(estimator: str) -> float:
        world = make_world(
            start_position_m=(0.0, 0.0, 1.0),
            start_flying=True,
            estimator=estimator,
            estimate_drift_m_per_sqrt_s=0.05 if estimator == "flow" else None,
        )
        stream(world, 20.0, lambda: position(world, 0.0, 0.0, 1.0))
        b = world.drone.body
        return math.hypot(b.x, b.y)

    assert drift("flow") > 0.03
    assert drift("mocap") < 0.01


def test_flow_estimate_starts_at_the_boot_pose():
    world = make_world(start_position_m=(1.0, 2.0, 0.0), start_yaw_deg=90.0, estimator="flow")
    e = world.firmware.est
    assert math.hypot(e.x, e.y) < 0.02 and abs(e.yaw_deg) < 2.0
    # Flying +1 m along the estimate's x moves the drone along the room's +y (its boot nose).
    stream(world, 4.0, lambda: position(world, 1.0, 0.0, 0.5, 0.0))
    b = world.drone.body
    assert b.y == pytest.approx(3.0, abs=0.1) and b.x == pytest.approx(1.0, abs=0.1)


def test_truth_matches_frames_true_error():
    world = make_world(start_position_m=(0.1, -0.05, 1.2), start_yaw_deg=30.0, start_flying=True)
    world.advance(0.5)
    t = world.truth()
    expected = true_error(world.drone.body.pose(), world.target_pose, world.geometry.gear_b_m)
    assert t.error.as_array() == pytest.approx(expected.as_array())
    assert t.error.z_cm == pytest.approx((2.0 - 1.2 - 0.035) * 100, abs=1.0)
    assert t.error.psi_deg == pytest.approx(-30.0, abs=1.0)
    assert t.error.horizontal_cm == pytest.approx(math.hypot(10, 5), abs=1.0)
