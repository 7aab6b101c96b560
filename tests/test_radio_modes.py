"""The commander's modes: the rule table itself, then the same behaviour from the real radio on
``sim://`` and from the in-memory fake (tests/fakes/radio.py), which both step that table.

Each behavioural test runs twice, against a simulated Crazyflie through cflib and against the
fake, and asserts the same modes, the same "is it flying" and the same end state of the drone:
what a pipeline test written against the fake relies on is what the real radio does.
"""

from __future__ import annotations

import asyncio
import itertools
from dataclasses import dataclass
from typing import Any

import pytest
from fakes.radio import FakeRadio
from radio_kit import HOVER_M, rig_maker

from groundstation.clock import ScaledClock
from groundstation.radio import (
    FirmwareLocked,
    LinkLost,
    LinkStatus,
    NotConnected,
    Radio,
    RadioInterface,
    RadioSettings,
)
from groundstation.radio.modes import (
    MOTORS_DRIVEN,
    RULES,
    STREAMED,
    CommanderAction,
    CommanderEvent,
    CommanderMode,
    motors_driven,
    next_mode,
)
from groundstation.records import AttitudeSetpoint, PositionSetpoint

M, E, A = CommanderMode, CommanderEvent, CommanderAction
HOLD = PositionSetpoint(*HOVER_M, 0.0)

# ---- the table ---------------------------------------------------------------------------


def test_every_mode_has_a_rule_for_every_event():
    for mode, event in itertools.product(CommanderMode, CommanderEvent):
        assert isinstance(next_mode(mode, event).mode, CommanderMode)
    assert {rule.event for rule in RULES} == set(CommanderEvent)


def test_only_streams_and_the_high_level_commander_drive_the_motors():
    assert MOTORS_DRIVEN == {
        M.STREAMING_POSITION,
        M.STREAMING_ATTITUDE,
        M.STREAM_PAUSED,
        M.HIGH_LEVEL,
    }
    for mode in (M.IDLE, M.MOTORS_STOPPED, M.EMERGENCY_STOPPED, M.LINK_LOST):
        assert not motors_driven(mode)


@pytest.mark.parametrize("event", [E.TAKEOFF, E.LAND])
def test_high_level_commands_after_streaming_notify_first(event):
    for mode in CommanderMode:
        actions = next_mode(mode, event).actions
        assert (A.NOTIFY_FIRST in actions) == (mode in STREAMED), mode
        assert A.STOP_STREAM in actions
        assert next_mode(mode, event).mode == M.HIGH_LEVEL


def test_an_attitude_stream_starts_with_the_thrust_unlock_once():
    for mode in CommanderMode:
        actions = next_mode(mode, E.STREAM_ATTITUDE).actions
        assert (A.UNLOCK_THRUST in actions) == (mode != M.STREAMING_ATTITUDE), mode
    # ...and again when it resumes after an outage (the firmware may have levelled out).
    assert A.UNLOCK_THRUST in next_mode(M.STREAMING_ATTITUDE, E.STREAM_RESUMED).actions
    assert A.UNLOCK_THRUST not in next_mode(M.STREAMING_POSITION, E.STREAM_RESUMED).actions


def test_handing_back_after_streaming_idles_the_motors_but_not_the_high_level_flight():
    assert next_mode(M.STREAMING_POSITION, E.NOTIFY_STOP).mode == M.IDLE
    assert next_mode(M.STREAM_PAUSED, E.NOTIFY_STOP).mode == M.IDLE
    assert next_mode(M.HIGH_LEVEL, E.NOTIFY_STOP).mode == M.HIGH_LEVEL
    assert next_mode(M.STREAMING_POSITION, E.PAUSE_STREAM).mode == M.STREAM_PAUSED
    assert next_mode(M.HIGH_LEVEL, E.PAUSE_STREAM).mode == M.HIGH_LEVEL


def test_losing_the_link_for_good_only_matters_while_the_motors_are_driven():
    for mode in CommanderMode:
        after = next_mode(mode, E.LINK_LOST).mode
        assert after == (M.LINK_LOST if motors_driven(mode) else mode), mode
    for mode in CommanderMode:
        assert next_mode(mode, E.CONNECTED).mode == M.IDLE


def _markdown_row(rule) -> str:
    if rule.from_modes == frozenset(CommanderMode):
        frm = "any other"
    else:
        names = ", ".join(f"`{m.value}`" for m in CommanderMode if m in rule.from_modes)
        frm = f"streamed ({names})" if rule.from_modes == STREAMED else names
    to = "(stays)" if rule.to is None else f"`{rule.to.value}`"
    sends = ", ".join(
        a.name.lower().replace("_", " ") for a in CommanderAction if a and a in rule.actions
    )
    return f"| `{rule.event.value}` | {frm} | {to} | {sends} |"


def test_the_docs_show_the_table_as_it_is():
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "docs" / "radio.md").read_text()
    lines = set(text.splitlines())
    for rule in RULES:
        assert _markdown_row(rule).replace("|  |", "| |") in {
            line.replace("|  |", "| |") for line in lines
        }, _markdown_row(rule)
    for mode in CommanderMode:
        driven = "yes" if motors_driven(mode) else "no"
        assert any(line.startswith(f"| `{mode.value}` | {driven}") for line in lines), mode


# ---- the same behaviour from the real radio and the fake ---------------------------------


@dataclass
class Drone:
    """One backend: radios for one drone, and the truth about that drone."""

    kind: str
    make_radio: Any
    truth_z: Any
    outage: Any
    clock: Any
    hover_thrust: int

    def radio(self, **settings) -> RadioInterface:
        return self.make_radio(**settings)


@pytest.fixture(params=["sim", "fake"])
def backend(request):
    """``backend(flying=False, scale=4.0)``: a drone on the floor (or hovering at 0.6 m)."""
    if request.param == "fake":

        def make_fake(flying: bool = False, scale: float = 4.0) -> Drone:
            clock = ScaledClock(scale)
            fakes: list[FakeRadio] = []
            state = {"z": HOVER_M[2] if flying else 0.0}

            def radio(**settings) -> FakeRadio:
                fake = FakeRadio(
                    settings=RadioSettings(uri="fake://drone", **settings),
                    clock=clock,
                    start_z_m=state["z"],
                    flying=flying,
                )
                fakes.append(fake)
                return fake

            return Drone(
                "fake",
                radio,
                lambda: fakes[-1].firmware.z_m,
                lambda s: fakes[-1].start_outage(s),
                clock,
                hover_thrust=40000,
            )

        yield make_fake
        return
    with rig_maker(request.node.name) as make:

        def make_sim(flying: bool = False, scale: float = 4.0) -> Drone:
            sim = {"start_flying": True, "start_position_m": HOVER_M} if flying else {}
            rig = make(ScaledClock(scale), **sim)
            return Drone(
                "sim",
                rig.radio,
                lambda: rig.truth().z_m,
                rig.world.link.start_outage,
                rig.clock,
                hover_thrust=int(rig.world.drone.airframe.hover_command),
            )

        yield make_sim


async def _until(clock, predicate, timeout_s: float, what: str) -> None:
    deadline = clock.now() + timeout_s
    while not predicate():
        assert clock.now() < deadline, f"not within {timeout_s} s: {what}"
        await clock.sleep(0.02)


async def test_both_satisfy_the_pipeline_protocol(backend):
    radio = backend().radio()
    assert isinstance(radio, RadioInterface)
    with pytest.raises(NotConnected):
        radio.set_setpoint(HOLD)
    with pytest.raises(NotConnected):
        await radio.arm()


async def test_a_fresh_connection_on_the_floor_is_idle(backend):
    drone = backend()
    async with drone.radio() as radio:
        assert radio.mode == M.IDLE and not radio.is_flying()
        assert radio.state is not None and radio.state.z_m < 0.05
        assert radio.link_status == LinkStatus.UP and radio.link_state.connected
    assert radio.mode == M.IDLE and drone.truth_z() < 0.05


async def test_takeoff_streaming_and_landing_walk_through_the_modes(backend):
    drone = backend()
    async with drone.radio() as radio:
        await radio.arm()
        await radio.takeoff(0.5, 1.0)
        assert radio.mode == M.HIGH_LEVEL and radio.is_flying()
        radio.set_setpoint(PositionSetpoint(0.0, 0.0, 0.7, 0.0))
        assert radio.mode == M.STREAMING_POSITION
        await _until(drone.clock, lambda: abs(radio.state.z_m - 0.7) < 0.05, 6.0, "at 0.7 m")
        radio.set_setpoint(None)
        assert radio.mode == M.STREAM_PAUSED and radio.is_flying()
        await radio.land(0.0, 1.5)  # notify first: a paused stream still outranks the HL
        assert radio.mode == M.IDLE and not radio.is_flying()
        assert drone.truth_z() < 0.06
    assert not radio.supervisor_state.locked


async def test_an_attitude_stream_after_a_position_stream_keeps_the_drone_up(backend):
    drone = backend(flying=True)
    async with drone.radio() as radio:
        radio.set_setpoint(HOLD)
        await drone.clock.sleep(0.5)
        radio.set_setpoint(AttitudeSetpoint(0.0, 0.0, 0.0, drone.hover_thrust))
        assert radio.mode == M.STREAMING_ATTITUDE
        radio.set_setpoint(HOLD)
        assert radio.mode == M.STREAMING_POSITION
        await drone.clock.sleep(0.5)
        assert radio.is_flying() and drone.truth_z() > 0.3


async def test_stopping_the_motors_means_not_flying_and_a_quiet_close(backend):
    drone = backend()
    async with drone.radio() as radio:
        await radio.arm()
        await radio.takeoff(0.3, 1.0)
        await radio.land(0.0, 1.0)
        await radio.stop_motors()
        assert radio.mode == M.MOTORS_STOPPED and not radio.is_flying()
        await drone.clock.sleep(2.5)  # beyond the firmware watchdog: stopped on purpose
        assert not radio.supervisor_state.locked
    assert drone.truth_z() < 0.06


async def test_an_emergency_stop_locks_the_firmware(backend):
    drone = backend(flying=True)
    async with drone.radio() as radio:
        radio.set_setpoint(HOLD)
        await drone.clock.sleep(0.3)
        await radio.emergency_stop()
        assert radio.mode == M.EMERGENCY_STOPPED and not radio.is_flying()
        await _until(drone.clock, lambda: radio.supervisor_state.locked, 1.5, "locked")
        with pytest.raises(FirmwareLocked):
            await radio.takeoff(0.5, 1.0)
    await _until(drone.clock, lambda: drone.truth_z() < 0.05, 2.0, "down")


async def test_leaving_the_block_while_streaming_lands(backend):
    drone = backend(flying=True)
    async with drone.radio() as radio:
        radio.set_setpoint(HOLD)
        await drone.clock.sleep(0.5)
        assert radio.is_flying()
    assert drone.truth_z() < 0.06
    assert radio.mode == M.IDLE  # landed and idled by the safe close
    with pytest.raises(NotConnected):
        await radio.stop_motors()


@pytest.mark.parametrize("outage_s, ridden_out", [(0.6, True), (3.0, False)])
async def test_outages_are_ridden_out_or_lost_for_good_alike(backend, outage_s, ridden_out):
    drone = backend(flying=True, scale=1.0)  # the firmware's margins are real seconds
    async with drone.radio() as radio:
        radio.set_setpoint(HOLD)
        await drone.clock.sleep(0.5)
        drone.outage(outage_s)
        await asyncio.wait_for(radio.link_lost.wait(), timeout=2.0)
        await drone.clock.sleep(outage_s + 1.0)
        if ridden_out:
            # Streaming again at once; the telemetry is back once the log blocks run again.
            await asyncio.wait_for(radio.link_restored.wait(), timeout=5.0)
            assert radio.link_status == LinkStatus.UP
            assert radio.mode == M.STREAMING_POSITION and radio.is_flying()
            # Ridden out, but the firmware sank during its level-out (PIDs re-initialised on
            # the mode change, the z integral recovers slowly: issue 10, ~33 cm per 1 s).
            assert drone.truth_z() > HOVER_M[2] - 0.35
        else:
            assert radio.link_status == LinkStatus.LOST and radio.loss is not None
            assert radio.mode == M.LINK_LOST
            with pytest.raises(LinkLost):
                radio.set_setpoint(HOLD)
            await drone.clock.sleep(max(0.0, radio.loss.motors_off_by_s - drone.clock.now()) + 0.5)
            assert drone.truth_z() < 0.05  # the watchdog stopped the motors


def test_the_real_radio_and_the_fake_are_both_radios():
    assert isinstance(Radio("sim://nowhere"), RadioInterface)
    assert isinstance(FakeRadio(), RadioInterface)
