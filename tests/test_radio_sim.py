"""The radio against the simulated Crazyflie, through the real cflib ``Crazyflie`` object.

Each test builds a SimWorld on a ScaledClock (4 simulated seconds per wall second), registers it
as ``sim://<test>`` and drives it only through ``Radio``: connect and TOC cache, telemetry,
streaming setpoints, the firmware watchdog, stop/notify, the high-level commander, link faults
and every typed error. Durations and limits are clock seconds; nothing asserts wall speed.
"""

from __future__ import annotations

import asyncio
import re
import struct

import numpy as np
import pytest
from radio_kit import SCALE, near, rig_maker

from groundstation.clock import ScaledClock
from groundstation.radio import (
    ArmRejected,
    CommandTimeout,
    ConnectionFailed,
    FirmwareLocked,
    LinkLost,
    NotConnected,
    Radio,
)
from groundstation.radio.modes import CommanderMode
from groundstation.records import AttitudeSetpoint, PositionSetpoint


@pytest.fixture
def rig_factory(request):
    with rig_maker(request.node.name) as make:
        yield make


@pytest.fixture
def rig(rig_factory):
    return rig_factory()


@pytest.fixture
def hovering(rig_factory):
    """A drone that boots hovering at 0.6 m (as if the HL commander had taken off)."""
    return rig_factory(start_flying=True, start_position_m=(0.0, 0.0, 0.6))


# ---- connect, telemetry, TOC cache ---------------------------------------------------------


async def test_connect_through_cflib_and_stream_telemetry(rig):
    async with rig.radio() as radio:
        assert radio.connected
        assert radio.state is not None and radio.battery_state is not None
        sup = radio.supervisor_state
        assert sup.armed and sup.can_fly and not sup.flying and not sup.locked
        assert 3.0 < radio.battery_state.voltage_v < 4.3
        assert radio.battery_state.power_state == "battery"
        t0 = rig.clock.now()
        n = 0
        async for state in radio.state_estimates():
            n += 1
            if state.time_s - t0 >= 2.0:
                break
        # 50 Hz pose block: about 100 records in 2 clock seconds.
        assert 80 <= n <= 110
        await rig.until(lambda: radio.link_state.latency_ms is not None, 2.0, "latency")
        link = radio.link_state
        assert link.connected and link.last_packet_age_s < 0.1
        assert link.uplink_rssi_dbm == pytest.approx(-45.0, abs=4.0)
        assert link.link_quality_pct > 95.0
        assert link.latency_ms > 0.0
    assert not radio.connected


async def test_toc_cache_makes_the_second_connect_download_nothing(rig_factory, tmp_path):
    rig = rig_factory(toc_cache_dir=tmp_path / "toc")  # empty: the first connect downloads
    async with rig.radio() as first:
        pass
    async with rig.radio() as second:
        pass
    downloaded = first.stats.toc_item_requests_per_connect[0]
    assert downloaded > 50  # every log and param TOC item, one request each
    assert second.stats.toc_item_requests_per_connect == [0]
    assert second.stats.toc_info_requests == 2  # only the CRCs (log, param) were asked
    assert any((rig.settings.toc_cache_dir).glob("*.json"))


async def test_connect_survives_a_lost_handshake_packet(rig_factory):
    # cflib sends the platform handshake requests once; on a dropping link (no radio retries)
    # a lost one stalled the connect until connect_timeout_s. The radio starts it over.
    rig = rig_factory(radio_loss_mode="drop")
    rig.world.link.set_loss_rate(1.0)  # the first requests and answers are lost

    async def heal() -> None:
        await rig.clock.sleep(0.4)
        rig.world.link.set_loss_rate(0.0)

    healer = asyncio.create_task(heal())
    async with rig.radio() as radio:
        assert radio.connected and radio.state is not None
        assert radio.stats.connect_retries >= 1
        assert radio.stats.connects == 1
    await healer


async def test_scan_lists_registered_worlds(rig):
    # The rig installed the simulator's driver, as the composition layer does.
    assert rig.uri in await Radio.scan()
    assert not any(uri.startswith("sim://") for uri in await Radio.scan(include_sim=False))


# ---- setpoints and the simulated drone following them --------------------------------------


async def test_takeoff_stream_position_setpoints_and_land(rig):
    async with rig.radio() as radio:
        await radio.arm()
        await radio.takeoff(0.5, 1.0)
        assert radio.state.z_m > 0.4
        assert radio.supervisor_state.flying or radio.is_flying()
        radio.set_setpoint(PositionSetpoint(0.4, -0.3, 0.7, 30.0))

        def settled() -> bool:
            s = radio.state
            speed_mps = float(np.hypot(np.hypot(s.vx_mps, s.vy_mps), s.vz_mps))
            return near(s, 0.4, -0.3, 0.7, 0.05) and abs(s.yaw_deg - 30) < 3 and speed_mps < 0.05

        # Reached and settled: the firmware's z PID overshoots a step out of the take-off by
        # ~10 cm and comes back on a slow integral tail (~10 s to within 3 cm); a state that
        # merely passes the point is a moment old while the drone is beyond it.
        await rig.until(settled, 15.0, "reach the setpoint and settle")
        truth = rig.truth()
        assert np.hypot(truth.x_m - 0.4, truth.y_m + 0.3) < 0.05 and abs(truth.z_m - 0.7) < 0.06
        await rig.clock.sleep(1.0)  # one more clock second of streaming at the point
        intervals = radio.setpoint_intervals_s
        # The stream's period from its typical interval, and its gaps against the firmware's
        # level-out watchdog. How steady the rate is under load is a speed figure: it is
        # measured by benchmarks/radio.py, not asserted here (another process holding a core
        # stretches intervals at this 4x clock, and the mean with them).
        assert 40.0 <= 1.0 / float(np.median(intervals[-50:])) <= 55.0
        assert intervals.max() < 0.5  # always inside the firmware's level-out watchdog
        await radio.land(0.0, 1.5)
        assert radio.state.z_m < 0.06
        # "Landed" means the motors are off, seen by the firmware, before land() returns: the
        # close that follows may drop its last packet (a run once ended with rotors turning).
        assert rig.world.drone.body.thrust_cmd == 0
        assert radio.state.thrust_cmd == 0
    truth = rig.truth()
    assert truth.z_m < 0.06 and not truth.crashed
    assert not radio.supervisor_state.locked


async def test_attitude_setpoint_pitch_is_right_handed_end_to_end(hovering):
    rig = hovering
    async with rig.radio() as radio:
        await rig.until(lambda: radio.supervisor_state.flying, 2.0, "flying")
        x0 = radio.state.x_m
        # Positive pitch lowers the nose (docs/frames.md): the drone accelerates forward (+x).
        hover = int(rig.world.drone.airframe.hover_command)
        radio.set_setpoint(AttitudeSetpoint(0.0, 6.0, 0.0, hover))
        await rig.clock.sleep(0.6)
        state, truth = radio.state, rig.truth()
        assert truth.pitch_deg > 3.0 and state.pitch_deg > 3.0
        assert state.vx_mps > 0.1 and state.x_m > x0 + 0.02
        radio.set_setpoint(PositionSetpoint(state.x_m, 0.0, 0.6, 0.0))
        await rig.until(lambda: abs(radio.state.vx_mps) < 0.05, 4.0, "hold again")


# ---- firmware watchdog, stop/notify, locked state ------------------------------------------


async def test_watchdog_levels_out_then_cuts_motors_and_locks_when_setpoints_stop(hovering):
    rig = hovering
    async with rig.radio() as radio:
        radio.set_setpoint(PositionSetpoint(0.0, 0.0, 0.6, 0.0))
        await rig.clock.sleep(1.0)
        radio.set_setpoint(None)  # stop streaming WITHOUT notify-setpoint-stop
        t_stop = rig.clock.now()
        await rig.clock.sleep(1.0)
        # Level-out: still in the air a second later (motors running, attitude levelled).
        assert rig.truth().z_m > 0.3
        assert not radio.supervisor_state.locked
        t_locked = await rig.until(lambda: radio.supervisor_state.locked, 3.0, "locked")
        assert 1.9 <= t_locked - t_stop <= 2.6  # the 2 s cut-off (+ status log period)
        await rig.until(lambda: rig.truth().z_m < 0.05, 2.0, "motors cut: falls")
        with pytest.raises(FirmwareLocked, match="restart"):
            await radio.takeoff(0.5, 1.0)
        with pytest.raises(FirmwareLocked):
            await radio.arm()


async def _perch(rig, radio):
    ceiling_m = rig.world.settings.ceiling_height_m
    radio.set_setpoint(PositionSetpoint(0.0, 0.0, ceiling_m + 0.1, 0.0))
    await rig.until(lambda: rig.world.attached, 6.0, "magnet capture")


async def test_stop_motors_on_the_perch_keeps_the_firmware_unlocked(rig_factory):
    rig = rig_factory(start_flying=True, start_position_m=(0.0, 0.0, 1.6))
    sent: list[tuple[int, bytes]] = []
    async with rig.radio() as radio:  # default on_exit="land"
        await _perch(rig, radio)
        await radio.stop_motors()  # stop setpoint, then notify-setpoint-stop
        radio.crazyflie.packet_sent.add_callback(lambda pk: sent.append((pk.port, bytes(pk.data))))
        await rig.clock.sleep(3.0)  # far beyond the 2 s watchdog
        sup = radio.supervisor_state
        assert not sup.locked and not sup.flying
        assert rig.world.attached and not rig.truth().crashed
        assert not radio.is_flying()
    # Motors were stopped on purpose: leaving the block must not "land" it off the ceiling.
    assert not any(port == 8 for port, _ in sent), "a high-level command was sent while perched"
    assert rig.world.attached
    assert not radio.supervisor_state.locked


async def test_perched_exit_stops_the_motors_instead_of_landing(rig_factory):
    rig = rig_factory(start_flying=True, start_position_m=(0.0, 0.0, 1.6))
    async with rig.radio(command_timeout_s=2.0) as radio:
        radio.on_exit = "stop_motors"  # the caller knows it is perched
        await _perch(rig, radio)
        assert radio.is_flying()  # still pushing up into the magnet
    assert rig.world.attached and not rig.truth().crashed
    await rig.clock.sleep(2.5)
    assert rig.world.attached
    assert not rig.world.firmware.supervisor.locked


async def test_motors_that_still_run_after_a_land_are_stopped_before_it_returns(
    hovering, monkeypatch
):
    # The high-level stop does not arrive and the Land's trajectory still has > 1 s to run on
    # the floor (a slow land): land() must not return "landed" with the rotors turning.
    rig = hovering
    async with rig.radio() as radio:
        monkeypatch.setattr(radio.crazyflie.high_level_commander, "stop", lambda *_a: None)
        await radio.land(0.0, 8.0)
        assert rig.world.drone.body.thrust_cmd == 0
        assert radio.mode is CommanderMode.MOTORS_STOPPED
        assert any("still ran after the land" in e.text for e in radio.events)
    assert rig.truth().z_m < 0.06 and not rig.truth().crashed
    assert not radio.supervisor_state.locked


async def test_leaving_the_block_while_flying_lands_before_closing(hovering):
    rig = hovering
    sent: list[tuple[int, bytes, float]] = []
    async with rig.radio() as radio:
        radio.crazyflie.packet_sent.add_callback(
            lambda pk: sent.append((pk.port, bytes(pk.data), rig.truth().z_m))
        )
        radio.set_setpoint(PositionSetpoint(0.2, 0.0, 0.6, 0.0))
        await rig.clock.sleep(1.0)
    truth = rig.truth()
    assert truth.z_m < 0.06 and not truth.crashed
    assert not radio.supervisor_state.locked
    hl_land = [s for s in sent if s[0] == 8 and s[1][0] in (2, 8, 10)]
    assert hl_land, "no high-level land was sent"
    zero_thrust = [s for s in sent if s[0] == 3 and struct.unpack("<fffH", s[1])[3] == 0]
    assert all(z < 0.06 for _, _, z in zero_thrust), "zero thrust sent while airborne"


async def test_cancelled_flight_still_lands(hovering):
    rig = hovering
    radio = rig.radio()
    flying = asyncio.Event()

    async def flight():
        async with radio:
            radio.set_setpoint(PositionSetpoint(0.0, 0.0, 0.6, 0.0))
            flying.set()
            await asyncio.Event().wait()  # until cancelled

    task = asyncio.create_task(flight())
    await flying.wait()
    await rig.clock.sleep(0.5)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert rig.truth().z_m < 0.06 and not rig.truth().crashed
    assert not radio.connected


async def test_emergency_stop_cuts_the_motors_and_locks(hovering):
    rig = hovering
    async with rig.radio() as radio:
        radio.set_setpoint(PositionSetpoint(0.0, 0.0, 0.6, 0.0))
        await rig.clock.sleep(0.5)
        await radio.emergency_stop()
        assert radio.sender.setpoint is None
        await rig.until(lambda: radio.supervisor_state.locked, 1.0, "locked")
        await rig.until(lambda: rig.truth().z_m < 0.05, 2.0, "falls")
        with pytest.raises(FirmwareLocked):
            await radio.takeoff(0.5, 1.0)


# ---- link faults ---------------------------------------------------------------------------


async def test_link_outage_is_surfaced_within_a_second_and_reconnect_recovers(hovering):
    # With the ride-out off (tests/test_radio_outages.py has it on), a loss is the caller's.
    rig = hovering
    async with rig.radio(reconnect_window_s=0.0) as radio:
        hold = PositionSetpoint(0.0, 0.0, 0.6, 0.0)
        radio.set_setpoint(hold)
        await rig.clock.sleep(0.5)
        t_out = rig.clock.now()
        rig.world.link.start_outage(0.6)
        await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
        assert rig.clock.now() - t_out < 1.0
        assert not radio.link_state.connected
        with pytest.raises(LinkLost):
            await radio.land()
        await rig.clock.sleep(0.7)  # the outage is over
        await radio.reconnect(timeout_s=3.0)
        assert radio.link_state.connected and not radio.link_lost.is_set()
        assert radio.sender.setpoint == hold  # streaming resumed at once
        # The drone rode out the outage on the level-out and never reached the 2 s cut-off.
        # It sank while levelled out, for as long as the reconnect took (cflib's handshake, in
        # wall time), so it is given time to climb back to the hold.
        await rig.until(lambda: near(radio.state, 0.0, 0.0, 0.6, 0.1), 3.0, "back at the hold")
        assert not radio.supervisor_state.locked
        assert radio.stats.link_losses == 1 and radio.stats.connects == 2


async def test_permanent_loss_raises_link_lost_and_reconnect_fails_typed(hovering):
    rig = hovering
    radio = rig.radio()
    async with radio:
        radio.set_setpoint(PositionSetpoint(0.0, 0.0, 0.6, 0.0))
        await rig.clock.sleep(0.3)
        t_loss = rig.clock.now()
        rig.world.link.lose_permanently()
        await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
        assert rig.clock.now() - t_loss < 1.0
        with pytest.raises(LinkLost):
            await radio.takeoff(0.5, 1.0)
        states = radio.state_estimates()
    # Closing a lost link does not hang and says why nothing was landed.
    assert any("lost link while flying" in e.text for e in radio.events)
    # The caller's timeout bounds every attempt too: a link cflib drops during each set-up
    # is not retried for the whole connect_timeout_s.
    asked_s = rig.clock.now()
    with pytest.raises(ConnectionFailed, match=rig.uri):
        await radio.reconnect(timeout_s=1.0)
    assert rig.clock.now() - asked_s < 10.0  # was the 60 s connect_timeout_s (wall) of the rig
    await radio.close()
    with pytest.raises(StopAsyncIteration):
        await anext(states)


class StallingClock(ScaledClock):
    """A ScaledClock that can jump ahead: to every thread the process looks frozen for that
    long (as when the GIL is held by a JIT compile or the CPU is taken by others)."""

    def stall(self, duration_s: float) -> None:
        self._start_s += duration_s


async def test_a_ground_station_stall_is_not_taken_for_a_lost_link(rig_factory):
    # Dropping 5 % loss each way (no radio retries), as the dry runs fly. A stall of the ground
    # station longer than link_timeout_s stops every thread, cflib's receiver included; the
    # link itself never went quiet, so the radio must not report it lost.
    rig = rig_factory(
        StallingClock(SCALE),
        start_flying=True,
        start_position_m=(0.0, 0.0, 0.6),
        radio_loss_mode="drop",
        radio_latency_ms=30.0,
    )
    async with rig.radio() as radio:
        rig.world.link.set_loss_rate(0.05)  # after connecting: cflib does not retry every request
        radio.set_setpoint(PositionSetpoint(0.0, 0.0, 0.6, 0.0))
        await rig.clock.sleep(0.5)
        for _ in range(3):
            # Freeze the downlink (cflib's receiver and the firmware's sends wait on it) while
            # the clock jumps, and let the radio's watchdog wake once before it thaws: after a
            # real stall every thread resumes together and the watchdog may well run first.
            with rig.world.link.downlink._cond:
                rig.clock.stall(1.5 * radio.settings.link_timeout_s)
                await asyncio.sleep(0.08 / SCALE)
            await rig.clock.sleep(0.5)
            assert radio.stats.link_losses == 0, [e.text for e in radio.events]
        assert radio.link_state.connected and radio.link_state.last_packet_age_s < 0.2
        # A link that really goes quiet is still reported within a second.
        t_loss = rig.clock.now()
        rig.world.link.lose_permanently()
        await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
        assert rig.clock.now() - t_loss < 1.0


async def test_packet_loss_lowers_link_quality_but_the_drone_still_follows(hovering):
    rig = hovering
    async with rig.radio() as radio:
        rig.world.link.set_loss_rate(0.25)
        radio.set_setpoint(PositionSetpoint(0.3, 0.0, 0.6, 0.0))
        await rig.until(lambda: near(radio.state, 0.3, 0.0, 0.6, 0.05), 6.0, "follow under loss")
        await rig.clock.sleep(1.0)
        link = radio.link_state
        assert link.connected
        assert link.link_quality_pct < 90.0
        rig.world.link.set_loss_rate(0.0)


async def test_added_latency_shows_in_the_link_state(rig):
    async with rig.radio() as radio:
        rig.world.link.set_latency(40.0, 0.0)  # one way, clock milliseconds
        # 2 x 40 ms plus the radio's own ~4 ms; not over 200 (a double count, a unit slip).
        # cflib reports the 95th percentile of every ping since connect (up to 100): a few
        # scheduling stalls of the 4x clock in a short window (a 95 ms stall read 382 ms) hold
        # it high until enough pings have come after them, so the figure must settle in the
        # band within 3 wall seconds (30 pings), not hold there on every sample.
        seen_ms: list[float | None] = []

        def in_band() -> bool:
            seen_ms.append(radio.link_state.latency_ms)
            return 70.0 < (seen_ms[-1] or 0.0) < 200.0

        try:
            await rig.until(in_band, 12.0, "latency reflects 2 x 40 ms")
        except AssertionError as exc:
            raise AssertionError(f"{exc}; last figures (ms): {seen_ms[-10:]}") from None


# ---- typed errors --------------------------------------------------------------------------


async def test_connection_failures_are_typed_and_name_the_uri(rig):
    with pytest.raises(ConnectionFailed, match="sim://no-such-world"):
        async with Radio("sim://no-such-world", rig.settings, rig.clock):
            pass
    with pytest.raises(ConnectionFailed, match="nosuch://x"):
        async with Radio("nosuch://x", rig.settings, rig.clock):
            pass
    rig.world.link.lose_permanently()
    with pytest.raises(ConnectionFailed, match=rig.uri):
        async with rig.radio(connect_timeout_s=1.0):
            pass
    # No Crazyradio on a CI machine: the real driver's failure arrives typed, naming the URI.
    with pytest.raises(ConnectionFailed, match="radio://0/80/2M/E7E7E7E7E7"):
        async with Radio("radio://0/80/2M/E7E7E7E7E7", rig.settings, rig.clock):
            pass


async def test_commands_need_a_connection(rig):
    radio = rig.radio()
    with pytest.raises(NotConnected):
        radio.set_setpoint(PositionSetpoint(0, 0, 0.5, 0))
    with pytest.raises(NotConnected):
        await radio.arm()
    async with radio:
        states = radio.state_estimates()
        assert (await anext(states)) is not None
    with pytest.raises(NotConnected):
        await radio.stop_motors()
    with pytest.raises(StopAsyncIteration):
        await anext(states)  # streams end when the radio closes


async def test_explicit_arming_and_arm_rejected_after_a_crash(rig_factory):
    rig = rig_factory(start_flying=True, start_position_m=(0.0, 0.0, 1.2))
    async with rig.radio() as radio:
        await radio.stop_motors()  # from 1.2 m: hits the floor at ~4.8 m/s
        await rig.until(lambda: rig.truth().crashed, 3.0, "crash")
        await rig.until(lambda: radio.supervisor_state.crashed, 1.0, "reported crashed")
        with pytest.raises(ArmRejected, match="crash"):
            await radio.arm()

    rig2 = rig_factory()
    sup = rig2.world.firmware.supervisor
    sup.auto_arm = False
    sup.armed = False
    async with rig2.radio() as radio:
        await rig2.until(lambda: radio.supervisor_state.can_arm, 2.0, "can arm")
        assert not radio.supervisor_state.armed
        await radio.arm()
        assert radio.supervisor_state.armed


async def test_command_timeout_when_the_effect_is_not_seen(rig):
    async with rig.radio(command_timeout_s=0.3) as radio:
        await radio.arm()
        with pytest.raises(CommandTimeout, match=r"takeoff to 1\.50 m.*z="):
            await radio.takeoff(1.5, 0.2)  # 1.5 m in 0.5 s: beyond the 1 m/s climb limit
        await radio.land(0.0, 2.0, wait=False)
        await rig.until(lambda: radio.state.z_m < 0.06, 8.0, "landed")


# ---- the example -----------------------------------------------------------------------------


def test_fly_square_example_flies_and_exits_zero(capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "examples" / "fly_square.py"
    spec = importlib.util.spec_from_file_location("fly_square", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    status = module.main(
        ["--uri", "sim://fly-square-test", "--time-scale", str(SCALE), "--side-m", "0.4"]
    )
    out = capsys.readouterr().out
    assert status == 0
    assert "telemetry read back" in out
    errors_cm = [
        float(line.split()[-1]) for line in out.splitlines() if re.match(r"^\s+[1-4]\s", line)
    ]
    assert len(errors_cm) == 4 and max(errors_cm) < 5.0
    assert "locked=False crashed=False" in out


async def test_parameters_are_written_and_confirmed_or_refused_typed(rig):
    from groundstation.radio import ParamError

    async with rig.radio() as radio:
        await radio.set_param("posCtlPid.xVelMax", 0.5)
        assert rig.world.firmware.controller.x_vel_max_mps == pytest.approx(0.5)
        with pytest.raises(ParamError, match="nosuch.param.*not in the parameter TOC"):
            await radio.set_param("nosuch.param", 1)
        with pytest.raises(ParamError, match="deck.bcFlow2"):
            await radio.set_param("deck.bcFlow2", 1)  # read-only
        await radio.arm()
        await radio.takeoff(0.3, 1.0)  # enables commander.enHighLevel on old firmware first
        assert rig.world.firmware.param("commander.enHighLevel").value == 1
        await radio.land(0.0, 1.0)


async def test_parameters_are_read_from_the_drones_table(rig):
    async with rig.radio() as radio:
        assert await radio.get_param("stabilizer.estimator") == 2
        assert await radio.get_param("nosuch.param") is None
        await radio.set_param("posCtlPid.xVelMax", 0.7)
        assert await radio.get_param("posCtlPid.xVelMax") == pytest.approx(0.7)
        assert radio.protocol_version is not None and radio.protocol_version >= 6
    assert radio.protocol_version is None  # closed


async def test_a_one_off_log_block_samples_and_goes_away(rig):
    from groundstation.radio import LogConfigError

    async with rig.radio() as radio:
        samples = await radio.sample_log((("pm.vbat", "float"),), 0.5, rate_hz=20.0)
        assert len(samples) >= 4 and all(3.0 < s["pm.vbat"] < 4.3 for s in samples)
        with pytest.raises(LogConfigError, match="nosuch"):
            await radio.sample_log((("nosuch.var", "float"),), 0.2)
        await radio.sample_log((("pm.vbat", "float"),), 0.1)
        firmware = rig.world.firmware
        for _ in range(50):  # the delete is acknowledged asynchronously
            if len(firmware.log_blocks) == 3:
                break
            await asyncio.sleep(0.02)
        assert len(firmware.log_blocks) == 3  # the three standing blocks only


async def test_missing_log_variable_fails_the_connect_typed(rig, monkeypatch):
    from groundstation.radio import LogConfigError, telemetry

    patched = telemetry.POSE_VARIABLES + (telemetry.LogVariable("stateEstimate.nosuch", "float"),)
    monkeypatch.setattr(telemetry, "POSE_VARIABLES", patched)
    radio = rig.radio()
    with pytest.raises(LogConfigError, match="stateEstimate.nosuch"):
        await radio.connect()
    assert not radio.connected
    assert not rig.world.link.attached  # the half-open link was closed again


async def test_a_slow_toc_download_that_keeps_answering_is_not_a_dead_link(rig_factory, tmp_path):
    """A cold TOC cache on a slow link: cflib fetches ~880 items one round trip each, which
    outlasts connect_timeout_s. Before, "no connection" (sim_hard's 150 ms link never came
    up); now the download is waited for up to connect_max_s while it answers, with a warning."""
    rig = rig_factory(toc_cache_dir=tmp_path / "toc", radio_latency_ms=4.0)
    radio = rig.radio(connect_timeout_s=0.5, connect_max_s=120.0)
    async with radio:
        assert radio.connected
    texts = [e.text for e in radio.events]
    assert any(t.startswith("radio: slow link set-up: the TOC download is still") for t in texts)
    assert radio.stats.toc_item_requests_per_connect[0] > 500


async def test_a_toc_download_past_connect_max_fails_saying_how_far_it_got(rig_factory, tmp_path):
    rig = rig_factory(toc_cache_dir=tmp_path / "toc", radio_latency_ms=4.0)
    radio = rig.radio(connect_timeout_s=0.3, connect_max_s=0.6)
    with pytest.raises(ConnectionFailed, match=r"the TOC download had fetched \d+ items"):
        async with radio:
            pass
    assert not radio.connected


async def test_an_outage_during_the_set_up_is_retried_not_a_failed_connect(rig_factory):
    """cflib gives a link up ("Too many packets lost") when an outage hits the set-up; the
    soak lost 5 of 100 flights that way before take-off. The radio opens a new link within
    connect_timeout_s; a missing dongle or a bad URI still fails at once."""
    rig = rig_factory()
    rig.world.link.start_outage(1.5, start_in_s=0.0)
    async with rig.radio(connect_timeout_s=30.0) as radio:
        assert radio.connected
    texts = [e.text for e in radio.events]
    assert any("connect lost its link" in t and "retrying" in t for t in texts), texts
    assert radio.stats.connect_retries >= 1
