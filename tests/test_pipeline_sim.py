"""Every way out of a flight ends in a defined state: the whole pipeline against the simulator.

These run the real pipeline (cflib, the simulated Crazyflie under it, the rendered camera,
perception, filters, planner) on a clock 1.5 times faster than the wall: faster, and a 2-core
machine drops most frames while rendering and processing them (at 3x, half the frames, and a
perch can time out). They assert outcomes and the simulator's truth, never wall-clock speed.
"""

from __future__ import annotations

import asyncio
import signal
import threading
import time

import pytest
from sim_kit import HOVERING_UNDER_TARGET, motors_off, motors_stop

from groundstation.assembly import build_pipeline, replay
from groundstation.logbook.reader import open_run
from groundstation.pipeline import Pipeline, PipelineError
from groundstation.planner.transition import Cause
from groundstation.profile import apply_overrides, load_profile
from groundstation.records import Event, PhaseChange

pytestmark = pytest.mark.slow

SCALE = 1.5


def _profile(**extra):
    overrides = {**HOVERING_UNDER_TARGET, "sim.time_scale": SCALE, "logbook.enabled": False}
    overrides.update(extra)
    return apply_overrides(load_profile(), overrides)


async def _fly(
    pipeline: Pipeline, *, when_phase: str | None = None, then=None, timeout_s: float = 120.0
):
    """Run a pipeline; once ``when_phase`` is entered, call ``then(pipeline)``."""
    phases: list[str] = []
    events: list[Event] = []
    sub = pipeline.bus.subscribe(PhaseChange, Event)
    fired = asyncio.Event()

    async def watch():
        async for rec in sub:
            if isinstance(rec, PhaseChange):
                phases.append(rec.phase)
                if rec.phase == when_phase and not fired.is_set():
                    fired.set()
                    result = then(pipeline)
                    if asyncio.iscoroutine(result):
                        await result
            else:
                events.append(rec)

    watcher = asyncio.create_task(watch())
    try:
        async with asyncio.timeout(timeout_s / SCALE * 4):
            summary = await pipeline.run(autostart=True)
    finally:
        watcher.cancel()
        sub.close()
    if when_phase is not None:
        assert fired.is_set(), f"never reached {when_phase}: {phases}"
    return summary, phases, events


async def test_whole_perch_ends_perched_withmotors_off(tmp_path):
    logging = {"logbook.enabled": True, "logbook.directory": str(tmp_path)}
    pipeline = build_pipeline(_profile(**logging), simulate=True, seed=11)
    summary, phases, _ = await _fly(pipeline)
    assert summary.outcome == "perched", summary
    assert summary.exit_status == 0
    assert phases[:1] == ["approach"] and phases[-1] == "perched"
    for p in ("search", "pose_estimation", "alignment", "ascend", "perch_execution", "completion"):
        assert p in phases
    world = pipeline.world
    assert world.attached and not world.crashed
    assert motors_off(world)
    assert summary.final_error_cm is not None and summary.final_error_cm < 2.0
    assert summary.frames_seen > 0 and summary.frames_processed > 0
    assert 45.0 <= summary.setpoint_rate_hz <= 55.0
    assert summary.attempts == 1 and summary.time_to_perch_s is not None
    # The log keeps one in 8 frames with a marker, yet replays bit for bit.
    (folder,) = tmp_path.iterdir()
    run = open_run(folder)
    assert run.summary["logbook"]["frames_skipped_detected"] > 0
    _, _, report = await asyncio.to_thread(replay, run)
    assert report.identical, report.format()
    assert report.frames_restored >= run.summary["logbook"]["frames_skipped_detected"]
    size_mb = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file()) / 1e6
    assert size_mb / summary.duration_s * 60.0 < 60.0  # MB per flight minute


async def test_emergency_stop_mid_climb_stops_the_motors():
    pipeline = build_pipeline(_profile(), simulate=True, seed=12)
    summary, _phases, _ = await _fly(
        pipeline, when_phase="ascend", then=lambda p: p.request("estop")
    )
    assert summary.outcome in ("aborted", "crashed")  # the drone falls once its motors stop
    assert summary.exit_status in (2, 3)
    assert await motors_stop(pipeline.world)
    assert not pipeline.world.attached


async def test_an_exception_in_a_task_lands_the_drone():
    pipeline = build_pipeline(_profile(), simulate=True, seed=13)
    state = {"calls": 0}

    def arm_fault(p: Pipeline):
        original = p.perception.process

        def failing(frame, roll_deg=0.0, pitch_deg=0.0):
            state["calls"] += 1
            if state["calls"] > 3:
                raise RuntimeError("injected vision fault")
            return original(frame, roll_deg, pitch_deg)

        p.perception.process = failing

    summary, _, _ = await _fly(pipeline, when_phase="alignment", then=arm_fault)
    assert summary.outcome == "landed"
    assert summary.error is not None and "injected vision fault" in summary.error
    assert summary.exit_status == 4
    world = pipeline.world
    assert not world.crashed
    assert world.drone.body.z < 0.05 and await motors_stop(world)


async def test_ctrl_c_lands_and_says_so():
    pipeline = build_pipeline(_profile(), simulate=True, seed=14)
    summary, phases, _ = await _fly(pipeline, when_phase="ascend", then=lambda p: p.interrupt())
    assert summary.outcome == "landed" and summary.interrupted
    assert "landing" in phases or "landed" in phases
    world = pipeline.world
    assert not world.crashed and world.drone.body.z < 0.05 and await motors_stop(world)


async def test_cancelling_the_run_lands_before_the_cancellation_propagates():
    pipeline = build_pipeline(_profile(), simulate=True, seed=15)
    task = asyncio.create_task(pipeline.run(autostart=True))
    sub = pipeline.bus.subscribe(PhaseChange)
    async with asyncio.timeout(60):
        async for rec in sub:
            if rec.phase == "alignment":
                break
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    world = pipeline.world
    assert not world.crashed and world.drone.body.z < 0.05 and await motors_stop(world)


async def test_lost_link_is_surfaced_and_the_firmware_watchdog_stops_the_motors():
    pipeline = build_pipeline(_profile(), simulate=True, seed=16)
    lost_at = {}

    def cut(p: Pipeline):
        lost_at["t"] = p.clock.now()
        p.world.link.lose_permanently()

    summary, _, events = await _fly(pipeline, when_phase="ascend", then=cut)
    surfaced = [e for e in events if "link lost" in e.text]
    assert surfaced, [e.text for e in events]
    assert surfaced[0].time_s - lost_at["t"] <= 1.0
    assert summary.outcome in ("aborted", "crashed")
    assert summary.end_observed is False
    assert await motors_stop(pipeline.world)


async def test_a_link_lost_for_good_at_the_surface_says_the_end_was_not_seen():
    """Lost during the ramp-down: the watchdog stops the motors with the gear on the surface,
    so the drone ends perched if the magnet holds. The ground station cannot see which: it
    says so (``end_observed`` false and a warning) instead of claiming an end state."""
    pipeline = build_pipeline(_profile(), simulate=True, seed=17)
    summary, _, events = await _fly(
        pipeline, when_phase="completion", then=lambda p: p.world.link.lose_permanently()
    )
    assert summary.outcome == "aborted" and not summary.end_observed, summary
    said = [e.text for e in events]
    assert any("gear at the surface (completion)" in t and "not observed" in t for t in said), said
    assert await motors_stop(pipeline.world)
    assert pipeline.world.attached  # the magnet held: the unseen end was a perch


async def test_a_landing_that_loses_the_link_for_good_is_aborted_with_its_end_unseen():
    """The link goes for good a second into a landing: the firmware flies the Land it was
    given on its own, the planner sees no state until its land deadline, and the run does not
    claim "landed" on the clock alone: aborted, end not observed, the motors stopped on the
    floor."""
    pipeline = build_pipeline(
        _profile(**{"planner.search_max_attempts": 1, "planner.search_time_s": 1.0}),
        simulate=True,
        seed=18,
    )

    watch = pipeline.bus.subscribe(PhaseChange)

    async def blind_then_cut() -> None:
        async for rec in watch:
            if rec.phase == "approach":
                pipeline.source.set_faults(drop_rate=1.0)  # the target never seen
            if rec.phase == "landing":
                await pipeline.clock.sleep(1.0)  # the Land is on board by then
                pipeline.world.link.lose_permanently()
                return

    hook = asyncio.create_task(blind_then_cut())
    try:
        summary, phases, _ = await _fly(pipeline)
    finally:
        hook.cancel()
        watch.close()
    assert phases[-2:] == ["landing", "landed"], phases
    assert pipeline.rig.planner.cause == Cause.NO_STATE_AT_THE_DEADLINE
    assert summary.outcome == "aborted" and summary.end_observed is False, summary
    world = pipeline.world
    assert not world.crashed and world.drone.body.z < 0.05
    assert await motors_stop(world)


async def test_lost_target_holds_then_searches_then_lands():
    pipeline = build_pipeline(
        _profile(**{"planner.search_max_attempts": 2, "planner.search_time_s": 1.5}),
        simulate=True,
        seed=17,
    )

    def blind(p: Pipeline):
        p.source.set_faults(drop_rate=1.0)

    summary, phases, _ = await _fly(pipeline, when_phase="ascend", then=blind)
    after = phases[phases.index("ascend") + 1 :]
    assert "search" in after and after[-1] == "landed", phases
    assert summary.outcome == "landed"
    world = pipeline.world
    assert not world.crashed and world.drone.body.z < 0.05 and await motors_stop(world)


async def test_low_battery_lands_from_the_climb():
    pipeline = build_pipeline(_profile(), simulate=True, seed=18)

    def drain(p: Pipeline):
        p.world.battery.charge = 0.0

    summary, phases, _ = await _fly(pipeline, when_phase="ascend", then=drain)
    assert summary.outcome == "landed", summary
    # Landed because of the battery: the flight's first step out of the perch says so (any
    # landed run has "landing" in its phases; only this one lands for the battery).
    assert summary.reason.startswith("landing: low battery"), summary.reason
    assert phases[-2:] == ["landing", "landed"], phases
    world = pipeline.world
    assert not world.crashed and world.drone.body.z < 0.05 and await motors_stop(world)


async def test_operator_driven_run_waits_for_the_keys_and_quits_cleanly():
    pipeline = build_pipeline(_profile(), simulate=True, seed=19)
    task = asyncio.create_task(pipeline.run(autostart=False))
    await asyncio.sleep(0.2)
    assert pipeline.available_actions() >= {"connect", "quit", "estop"}
    assert pipeline.request("arm") is False  # not before connect
    assert pipeline.request("quit") is True
    async with asyncio.timeout(30):
        summary = await task
    assert summary.outcome == "never_flew" and pipeline.state == "finished"
    assert summary.exit_status == 5 and summary.reason == "quit before flight"
    with pytest.raises(PipelineError, match="already flown"):  # a rig is flown once
        await pipeline.run(autostart=False)


async def test_an_interrupt_while_connecting_ends_the_run_at_once_without_take_off():
    """Before, the interrupt queued a quit that the autostart bring-up read only after it had
    connected, armed and started the perch: the drone took off, then landed."""
    on_floor = {"sim.start_flying": False, "sim.start_position_m": [0.0, 0.0, 0.0]}
    pipeline = build_pipeline(_profile(**on_floor), simulate=True, seed=20)
    task = asyncio.create_task(pipeline.run(autostart=True))
    async with asyncio.timeout(30):
        while pipeline.state != "disconnected" or pipeline.journal.start_time_s is None:
            await asyncio.sleep(0.01)
    pipeline.interrupt("SIGTERM received", signal.SIGTERM)
    async with asyncio.timeout(10):  # wall: at once, not after a connect timeout
        summary = await task
    assert summary.outcome == "never_flew" and summary.signal == "SIGTERM"
    assert summary.process_exit_status == 128 + signal.SIGTERM
    assert summary.phases == [] and pipeline.world.drone.body.z < 0.05
    assert motors_off(pipeline.world) and not pipeline.radio.connected


async def test_an_interrupt_while_vision_compiles_ends_the_run_at_once(tmp_path):
    """On a fresh install the vision warm-up (numba's compile) takes minutes; it ran on the
    event loop, so a signal waited until it ended. Now it runs on a thread and the run ends."""
    logging = {"logbook.enabled": True, "logbook.directory": str(tmp_path)}
    pipeline = build_pipeline(_profile(**logging), simulate=True, seed=21)
    started = threading.Event()

    def slow_compile() -> None:
        started.set()
        time.sleep(60.0)

    pipeline.rig.perception.warm_up = slow_compile  # type: ignore[method-assign]
    task = asyncio.create_task(pipeline.run(autostart=True))
    async with asyncio.timeout(10):
        while not started.is_set():
            await asyncio.sleep(0.01)
    pipeline.interrupt("SIGTERM received", signal.SIGTERM)
    async with asyncio.timeout(5):  # wall: at once, not after the compile
        summary = await task
    assert summary.outcome == "never_flew" and summary.signal == "SIGTERM"
    assert summary.phases == [] and not pipeline.radio.connected
    (folder,) = tmp_path.iterdir()  # the log was opened first, and is complete
    assert open_run(folder).summary["outcome"] == "never_flew"


async def test_an_unusable_log_folder_fails_before_vision_compiles(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    logging = {"logbook.enabled": True, "logbook.directory": str(blocker / "logs")}
    pipeline = build_pipeline(_profile(**logging), simulate=True, seed=22)
    compiled = []
    pipeline.rig.perception.warm_up = lambda: compiled.append(1)  # type: ignore[method-assign]
    summary = await pipeline.run(autostart=True)
    assert summary.outcome == "never_flew" and compiled == []
