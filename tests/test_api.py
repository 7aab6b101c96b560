"""``GroundStation``, the flight-script API, on ``sim://``: a whole perch with its streams, the
perch that cannot be abandoned in the air (issue 12 item 3), and misuse raising typed errors.

Like the pipeline tests these fly the real rig (cflib, the simulated Crazyflie under it, the
rendered camera) on a clock three times faster than the wall, and assert outcomes and the
simulator's truth, never wall-clock speed.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import AsyncIterator
from typing import Any

import pytest
from sim_kit import HOVERING_UNDER_TARGET, motors_off

from groundstation.api import (
    AlreadyFlownError,
    GroundStation,
    NotOpenError,
    PerchInProgressError,
    UsageError,
)
from groundstation.errors import GroundStationError
from groundstation.profile import Profile, apply_overrides, load_profile
from groundstation.vocabulary import Outcome, Phase, PipelineState

SCALE = 1.5  # faster, a 2-core machine drops most frames (see test_pipeline_sim.py)
TIMEOUT_S = 240.0 / SCALE


def _profile() -> Profile:
    return apply_overrides(
        load_profile(),
        {**HOVERING_UNDER_TARGET, "sim.time_scale": SCALE, "logbook.enabled": False},
    )


def _landed(world: Any) -> bool:
    return bool(not world.crashed and world.drone.body.z < 0.05 and motors_off(world))


def _threads_started_since(before: set[threading.Thread]) -> list[str]:
    """Threads alive now that were not before, except the event loop's own executor workers
    (``asyncio.to_thread``), which end with the loop."""
    return sorted(
        t.name
        for t in threading.enumerate()
        if t not in before and t.is_alive() and not t.name.startswith("asyncio_")
    )


async def _collect(stream: AsyncIterator[Any]) -> list[Any]:
    return [record async for record in stream]


async def _until_phase(gs: GroundStation, phase: Phase) -> None:
    async for change in gs.phases():
        if change.phase == phase:
            return
    raise AssertionError(f"the run ended before {phase}")


pytestmark = pytest.mark.slow


async def test_a_whole_perch_streams_its_phases_and_estimates_and_flies_once() -> None:
    before = set(threading.enumerate())
    async with asyncio.timeout(TIMEOUT_S), GroundStation(_profile(), uri="sim://", seed=11) as gs:
        phases = asyncio.create_task(_collect(gs.phases()))  # subscribed before the perch
        estimates = asyncio.create_task(_collect(gs.estimates()))
        summary = await gs.perch()
        with pytest.raises(AlreadyFlownError):
            await gs.perch()
        world = gs.pipeline.world
    # The streams end when the block exits.
    phase_changes = await asyncio.wait_for(phases, 5.0)
    estimate_records = await asyncio.wait_for(estimates, 5.0)
    assert summary.outcome == Outcome.PERCHED, summary
    names = [p.phase for p in phase_changes]
    assert names[0] == Phase.APPROACH and names[-1] == Phase.PERCHED, names
    assert summary.phases == names  # one flight, listed once
    assert estimate_records, "no estimate reached the estimates() stream"
    assert any(e.merged is not None and e.stage in (1, 2, 3) for e in estimate_records)
    assert world.attached and motors_off(world)
    assert _threads_started_since(before) == []


def test_cancelling_the_perch_twice_lands_before_the_await_returns() -> None:
    """Issue 12 item 3: cancelled twice, the perch used to return at z = 1.35 m still
    "perching", with the setpoint thread alive after asyncio.run and no landing ever."""
    before = set(threading.enumerate())
    seen: dict[str, Any] = {}

    async def script() -> None:
        async with GroundStation(_profile(), uri="sim://", seed=15) as gs:
            reached = asyncio.create_task(_until_phase(gs, Phase.ALIGNMENT))
            perch = asyncio.create_task(gs.perch())
            async with asyncio.timeout(TIMEOUT_S):
                await reached
            seen["z_when_cancelled_m"] = gs.pipeline.world.drone.body.z
            perch.cancel()
            # Again while the first cancellation's safe exit holds and lands (it used to be
            # abandoned there), and once more.
            await gs.pipeline.clock.sleep(1.0)
            perch.cancel()
            await gs.pipeline.clock.sleep(0.5)
            perch.cancel()
            with pytest.raises(asyncio.CancelledError):
                await perch
            # Returned only now: the drone is down and the run over.
            seen["state"] = gs.pipeline.state
            seen["landed"] = _landed(gs.pipeline.world)
            seen["threads_in_block"] = _threads_started_since(before)

    asyncio.run(script())
    assert seen["z_when_cancelled_m"] > 0.5  # it was cancelled in the air
    assert seen["state"] == PipelineState.FINISHED
    assert seen["landed"]
    # No rig thread (setpoint sender, camera, physics, cflib) outlives the context or the loop.
    assert not [n for n in seen["threads_in_block"] if not n.startswith("asyncio")]
    assert _threads_started_since(before) == []


async def test_leaving_the_block_while_perching_lands_first() -> None:
    before = set(threading.enumerate())
    async with asyncio.timeout(TIMEOUT_S):
        async with GroundStation(_profile(), uri="sim://", seed=16) as gs:
            reached = asyncio.create_task(_until_phase(gs, Phase.POSE_ESTIMATION))
            perch = asyncio.create_task(gs.perch())
            await reached
            with pytest.raises(PerchInProgressError):
                await gs.perch()
            world = gs.pipeline.world
            assert world.drone.body.z > 0.5
        # __aexit__ returned only once the drone had landed.
        assert _landed(world)
        assert perch.done()
        with pytest.raises(asyncio.CancelledError):
            await perch
    assert _threads_started_since(before) == []


async def test_misuse_raises_typed_errors() -> None:
    for error in (UsageError, NotOpenError, PerchInProgressError, AlreadyFlownError):
        assert issubclass(error, GroundStationError)
    gs = GroundStation(_profile(), uri="sim://", seed=3)
    with pytest.raises(NotOpenError, match="inside `async with"):
        await gs.perch()
    with pytest.raises(NotOpenError):
        gs.phases()
    async with gs:
        pass
    with pytest.raises(NotOpenError, match="exited"):
        await gs.perch()
    with pytest.raises(NotOpenError):
        gs.estimates()
    with pytest.raises(UsageError, match="entered once"):
        async with gs:
            pass
