"""Radio outages ridden out by the radio itself, or reported lost for good (issue 12 item 4).

A drone hovers at 0.6 m on position setpoints; the simulated link goes silent both ways for
0.3, 1.0, 1.5 or 3 s (``SimLink.start_outage``). The simulated Crazyradio driver reports "Too
many packets lost" to cflib after 0.2 s of silence, as the real one does, and cflib drops the
link. The short outages must end with the drone still flying on the same setpoint (the
firmware's watchdog never reached its 2 s cut-off: the setpoint age the simulated firmware saw
is sampled throughout), the long one with a clean, final loss report and no hang.

These run on a 1:1 clock: the margins are the firmware's (0.5 s level-out, 2 s cut-off), and a
faster clock would turn a loaded machine's scheduling stalls into simulated outage time.
"""

from __future__ import annotations

import asyncio

import pytest
from radio_kit import HOVER_M, near, rig_maker

from groundstation.clock import ScaledClock
from groundstation.radio import LinkLost, LinkStatus, NotConnected
from groundstation.radio.modes import CommanderMode
from groundstation.records import PositionSetpoint

HOLD = PositionSetpoint(*HOVER_M, 0.0)


@pytest.fixture
def hover_rig(request):
    """A hovering drone on a 1:1 clock; ``hover_rig(**sim)`` for other simulator settings."""
    with rig_maker(request.node.name) as make:

        def build(**sim):
            return make(ScaledClock(1.0), start_flying=True, start_position_m=HOVER_M, **sim)

        yield build


class FirmwareProbe:
    """Samples what the simulated firmware sees (setpoint age, height, supervisor) at ~200 Hz."""

    def __init__(self, rig):
        self.rig = rig
        self.max_setpoint_age_s = 0.0
        self.min_z_m = float("inf")
        self.locked = False
        self._task: asyncio.Task | None = None

    def __enter__(self):
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    def __exit__(self, *exc):
        self._task.cancel()

    async def _run(self):
        fw = self.rig.world.firmware
        while True:
            now = self.rig.clock.now()
            self.max_setpoint_age_s = max(self.max_setpoint_age_s, fw.commander.setpoint_age_s(now))
            self.min_z_m = min(self.min_z_m, self.rig.truth().z_m)
            self.locked = self.locked or fw.supervisor.locked
            await asyncio.sleep(0.005)


async def _hovering(rig, radio):
    radio.set_setpoint(HOLD)
    await rig.until(lambda: near(rig.truth(), *HOVER_M, 0.03), 3.0, "hover on the setpoint")
    await rig.clock.sleep(0.3)


def _texts(radio) -> list[str]:
    return [e.text for e in radio.events]


@pytest.mark.parametrize("outage_s", [0.3, 1.0, 1.5])
async def test_a_short_outage_is_ridden_out_by_reconnecting(hover_rig, outage_s):
    rig = hover_rig()
    async with rig.radio() as radio:
        await _hovering(rig, radio)
        with FirmwareProbe(rig) as probe:
            rig.world.link.start_outage(outage_s)
            await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
            assert radio.link_status in (LinkStatus.SILENT, LinkStatus.RECONNECTING)
            # Streaming again at the first answer; the telemetry is back once cflib's set-up
            # (TOC from the cache, but every persistent parameter's type) and the log
            # blocks are done: about a second on the simulated link.
            await asyncio.wait_for(radio.link_restored.wait(), timeout=outage_s + 6.0)
            await rig.clock.sleep(1.0)
        # The stream came back before the firmware's 2 s cut-off (and after the outage itself).
        assert outage_s - 0.05 <= probe.max_setpoint_age_s < 2.0, probe.max_setpoint_age_s
        assert not probe.locked and not rig.truth().crashed
        assert radio.supervisor_state.flying and not radio.supervisor_state.locked
        # Level-out holds the height: nothing sags beyond the position loop's own noise.
        # The firmware levels out after 0.5 s without setpoints and re-initialises its PIDs on
        # the mode change, so it sinks (issue 10: ~33 cm for a 1 s outage), but never lands.
        assert probe.min_z_m > HOVER_M[2] - 0.45
        assert near(rig.truth(), *HOVER_M, 0.1) and near(radio.state, *HOVER_M, 0.1)
        # Streaming the same setpoint, at the full rate, on a link cflib opened again.
        assert radio.link_status == LinkStatus.UP and radio.link_state.connected
        assert radio.sender.setpoint == HOLD and radio.mode == CommanderMode.STREAMING_POSITION
        assert radio.link_state.setpoint_rate_hz > 40.0
        assert radio.stats.link_losses == 1 and radio.stats.outages_ridden_out == 1
        assert radio.stats.connects == 2
        assert radio.stats.toc_item_requests_per_connect[-1] == 0  # the TOC came from the cache
        texts = _texts(radio)
        assert any("link lost" in t and "reconnecting" in t for t in texts), texts
        assert any(t.startswith("radio: link restored after") for t in texts), texts
        assert radio.loss is None
    assert rig.truth().z_m < 0.06 and not rig.truth().crashed  # and the close still lands


async def test_a_long_outage_is_lost_for_good_with_what_the_drone_does(hover_rig):
    rig = hover_rig()
    radio = rig.radio()
    async with radio:
        await _hovering(rig, radio)
        states = radio.state_estimates()
        with FirmwareProbe(rig) as probe:
            rig.world.link.start_outage(3.0)
            await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
            # A command given meanwhile waits for the ride-out, then fails final and typed.
            with pytest.raises(LinkLost, match="for good") as info:
                await asyncio.wait_for(radio.land(), timeout=5.0)
            loss = radio.loss
            assert radio.link_status == LinkStatus.LOST and loss is not None
            assert info.value.final and info.value.motors_off_by_s == loss.motors_off_by_s
            window_s = radio.settings.reconnect_window_s
            assert window_s <= loss.declared_s - loss.last_packet_s < window_s + 0.5
            assert loss.motors_off_by_s == pytest.approx(loss.streaming_stopped_s + 2.0)
            # The radio stopped streaming: the firmware levels out, then cuts the motors.
            assert radio.sender.setpoint is None and radio.mode == CommanderMode.LINK_LOST
            with pytest.raises(LinkLost, match="for good"):
                radio.set_setpoint(HOLD)
            with pytest.raises(LinkLost):
                await radio.takeoff(0.5, 1.0)
            await rig.until(
                lambda: probe.locked,
                loss.motors_off_by_s - rig.clock.now() + 0.5,
                "the firmware watchdog stopped the motors",
            )
            assert rig.clock.now() <= loss.motors_off_by_s + 0.5
            await rig.until(lambda: rig.truth().z_m < 0.05, 2.0, "the drone is down")
        text = next(t for t in _texts(radio) if "lost for good" in t)
        assert "levels out" in text and "watchdog stops the motors" in text
        assert radio.stats.outages_ridden_out == 0
    # Leaving the block does not hang, and says the watchdog had the drone.
    assert any("lost link while flying" in t for t in _texts(radio))
    assert not radio.connected
    with pytest.raises(StopAsyncIteration):
        await asyncio.wait_for(anext(states), timeout=1.0)
    with pytest.raises(NotConnected):
        radio.set_setpoint(HOLD)


async def test_a_land_during_an_outage_goes_out_as_soon_as_a_new_link_answers(hover_rig):
    # The pipeline's answer to a lost link is to stop streaming and land: that land must not
    # fail at once, and must reach the drone before the watchdog's cut-off although nothing
    # is streamed meanwhile (so it cannot wait for the telemetry to be back).
    rig = hover_rig()
    async with rig.radio() as radio:
        await _hovering(rig, radio)
        with FirmwareProbe(rig) as probe:
            rig.world.link.start_outage(1.5)
            await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
            radio.set_setpoint(None)
            await asyncio.wait_for(radio.land(0.0, 2.0), timeout=8.0)
        assert probe.max_setpoint_age_s < 2.0 and not probe.locked
        assert rig.truth().z_m < 0.06 and not rig.truth().crashed
        assert radio.mode == CommanderMode.IDLE


async def test_a_silent_link_that_cflib_keeps_comes_back_without_a_reconnect(hover_rig):
    # A driver that does not give up on the link (here after 10 s): the stream goes on into
    # it, and when packets return the link is restored as it is.
    rig = hover_rig(radio_link_error_after_s=10.0)
    async with rig.radio() as radio:
        await _hovering(rig, radio)
        with FirmwareProbe(rig) as probe:
            rig.world.link.start_outage(1.0)
            await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
            assert radio.link_status == LinkStatus.SILENT
            await asyncio.wait_for(radio.link_restored.wait(), timeout=3.0)
            await rig.clock.sleep(0.5)
        assert probe.max_setpoint_age_s < 2.0 and not probe.locked
        assert radio.stats.connects == 1 and radio.stats.reconnect_attempts == 0
        # The firmware sank during its level-out (~33 cm per 1 s outage, issue 10); the
        # restored setpoint stream brings it back to the hover point.
        await rig.until(lambda: near(rig.truth(), *HOVER_M, 0.1), 10.0, "back at the hover point")


async def test_a_silent_link_past_the_window_is_lost_for_good(hover_rig):
    rig = hover_rig(radio_link_error_after_s=10.0)
    async with rig.radio() as radio:
        await _hovering(rig, radio)
        rig.world.link.start_outage(3.0)
        await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
        with pytest.raises(LinkLost, match="for good"):
            await asyncio.wait_for(radio.arm(), timeout=5.0)
        assert radio.link_status == LinkStatus.LOST
        assert "stayed silent" in radio.loss.reason
        assert radio.sender.setpoint is None


async def test_with_the_ride_out_off_a_dropped_link_stays_lost(hover_rig):
    rig = hover_rig()
    async with rig.radio(reconnect_window_s=0.0) as radio:
        await _hovering(rig, radio)
        rig.world.link.start_outage(0.3)
        await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
        await rig.clock.sleep(0.6)  # the outage is long over
        assert radio.link_status == LinkStatus.LOST and radio.stats.reconnect_attempts == 0
        with pytest.raises(LinkLost):
            await radio.land()
        await radio.reconnect(timeout_s=2.0)
        assert radio.link_status == LinkStatus.UP and radio.sender.setpoint == HOLD
