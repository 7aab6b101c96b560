"""The fault matrix (issue 12; the table is docs/faults.md): one row per fault, injected into a
whole dry run (cflib, the firmware-faithful simulator, the rendered camera) when the flight
enters a phase. Each row asserts the outcome, the safe final state from the simulator's truth
(perched with the motors off, or on the floor with the motors off) and a complete flight log
(the logbook's summary.json says the same outcome).

The drone starts hovering 0.75 m below the target so that a row costs one short flight.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from sim_kit import HOVERING_UNDER_TARGET, motors_stop

from groundstation.assembly import build_pipeline
from groundstation.frames import PoseError
from groundstation.pipeline import Pipeline
from groundstation.profile import apply_overrides, load_profile
from groundstation.records import PhaseChange

pytestmark = pytest.mark.slow

SCALE = 1.5
PERCHED, LANDED, ABORTED, CRASHED = "perched", "landed", "aborted", "crashed"


def _for_s(p: Pipeline, duration_s: float, on: Callable[[], None], off: Callable[[], None]) -> Any:
    """``on()`` now, ``off()`` ``duration_s`` simulated seconds later."""

    async def window() -> None:
        on()
        try:
            await p.clock.sleep(duration_s)
        finally:
            off()

    return window()


def _frames_dropped(n: int) -> Callable[[Pipeline], Any]:
    def inject(p: Pipeline) -> Any:
        cam = p.source
        return _for_s(
            p,
            n / 30.0,
            lambda: cam.set_faults(drop_rate=1.0),
            lambda: cam.set_faults(drop_rate=0.0),
        )

    return inject


def _vision_input(
    change: Callable[[np.ndarray], np.ndarray], duration_s: float
) -> Callable[[Pipeline], Any]:
    """Frames reaching vision are ``change(frame)`` for a while (black, clipped, wrong size)."""

    def inject(p: Pipeline) -> Any:
        original = p.perception.process

        def changed(frame: Any, roll_deg: float = 0.0, pitch_deg: float = 0.0) -> Any:
            # The image changes, not the Frame record around it (before, ``change`` got the
            # record, raised, and the row passed through the exception path instead).
            return original(
                dataclasses.replace(frame, image=change(frame.image)), roll_deg, pitch_deg
            )

        def on() -> None:
            p.perception.process = changed

        def off() -> None:
            p.perception.process = original

        return _for_s(p, duration_s, on, off)

    return inject


def _frozen(duration_s: float) -> Callable[[Pipeline], Any]:
    def inject(p: Pipeline) -> Any:
        cam = p.source
        n = round(duration_s * 30)
        return _for_s(
            p, duration_s,
            lambda: cam.set_faults(freeze_rate=1.0, freeze_frames=n),
            lambda: cam.set_faults(freeze_rate=0.0),
        )  # fmt: skip

    return inject


def _outage(duration_s: float) -> Callable[[Pipeline], None]:
    return lambda p: p.world.link.start_outage(duration_s)


def _radio_loss(rate: float) -> Callable[[Pipeline], None]:
    return lambda p: p.world.link.set_loss_rate(rate)


def _latency_spike(latency_ms: float, duration_s: float) -> Callable[[Pipeline], Any]:
    def inject(p: Pipeline) -> Any:
        link = p.world.link
        return _for_s(
            p, duration_s, lambda: link.set_latency(latency_ms), lambda: link.set_latency(0.0)
        )

    return inject


def _gust(speed_mps: float, duration_s: float) -> Callable[[Pipeline], Any]:
    def inject(p: Pipeline) -> Any:
        w = p.world
        return _for_s(
            p,
            duration_s,
            lambda: w.set_wind((speed_mps, 0.0, 0.0)),
            lambda: w.set_wind((0.0, 0.0, 0.0)),
        )

    return inject


def _low_battery(p: Pipeline) -> None:
    p.world.battery.charge = 0.0


async def _tumble(p: Pipeline) -> None:
    """Held upside down for 0.5 s (caught on something): the supervisor's tumble check must
    see it (accelerometer z below -0.2 g for 0.1 s)."""
    end_s = p.clock.now() + 0.5
    while p.clock.now() < end_s:
        with p.world._lock:  # the physics thread steps the same body
            body = p.world.drone.body
            body.set_rpy(175.0, 0.0, body.yaw_deg)
        await p.clock.sleep(0.005)


def _estimates(change: Callable[[PoseError], PoseError], frames: int) -> Callable[[Pipeline], Any]:
    """The next ``frames`` frames with a detection reach the filters with every marker's error
    ``change``d (NaN, a wild outlier, the heading flipped): what a wrong decode or a corrupt
    pose would hand the estimator."""

    def inject(p: Pipeline) -> Any:
        original = p.perception.process
        left = [frames]
        done = asyncio.Event()

        def changed(frame: np.ndarray, roll_deg: float = 0.0, pitch_deg: float = 0.0) -> Any:
            out = original(frame, roll_deg, pitch_deg)
            if left[0] <= 0 or not out.measurements:
                return out
            left[0] -= 1
            if left[0] == 0:
                p.perception.process = original
                done.set()
            return dataclasses.replace(
                out,
                measurements=tuple(
                    dataclasses.replace(m, error=change(m.error)) for m in out.measurements
                ),
            )

        p.perception.process = changed
        return done.wait()

    return inject


def _shifted(**delta: float) -> Callable[[PoseError], PoseError]:
    return lambda e: PoseError(
        e.x_cm + delta.get("x_cm", 0.0),
        e.y_cm + delta.get("y_cm", 0.0),
        e.z_cm + delta.get("z_cm", 0.0),
        (e.psi_deg + delta.get("psi_deg", 0.0) + 180.0) % 360.0 - 180.0,
    )


def _not_a_number(e: PoseError) -> PoseError:
    return PoseError(math.nan, math.nan, math.nan, math.nan)


def _detach(p: Pipeline) -> None:
    """The magnet lets go as the perch is being confirmed and holds nothing from then on (a
    plate knocked off, a demagnetised pad): the ramp-down must see the drop, not report a perch."""
    with p.world._lock:
        p.world.drone.s.magnet_force_n = 0.0
        p.world.drone.detach()


def _vision_raises(p: Pipeline) -> None:
    def gone(*_a: object, **_k: object) -> Any:
        raise RuntimeError("camera device vanished")

    p.perception.process = gone


@dataclass(frozen=True)
class Row:
    id: str
    phase: str
    inject: Callable[[Pipeline], Any]
    outcomes: tuple[str, ...]
    profile: dict[str, Any] = field(default_factory=dict)
    #: Outage rows fly at 1x: cflib's own timers run on the wall, so a faster clock stretches
    #: a reconnect past the firmware's 2 s window that a real flight rides out.
    time_scale: float = SCALE


ROWS = [
    Row("camera drops 1 frame", "alignment", _frames_dropped(1), (PERCHED,)),
    Row("camera drops 8 frames", "ascend", _frames_dropped(8), (PERCHED,)),
    Row("camera drops 30 frames", "alignment", _frames_dropped(30), (PERCHED, LANDED)),
    Row("camera drops 90 frames", "ascend", _frames_dropped(90), (PERCHED, LANDED)),
    Row("camera frozen 2 s", "alignment", _frozen(2.0), (PERCHED, LANDED)),
    Row("black frames 1 s", "ascend", _vision_input(np.zeros_like, 1.0), (PERCHED, LANDED)),
    Row("saturated frames 1 s", "alignment", _vision_input(lambda f: np.full_like(f, 255), 1.0), (PERCHED, LANDED)),
    Row("wrong-size frames 1 s", "alignment", _vision_input(lambda f: np.ascontiguousarray(f[::2, ::2]), 1.0), (PERCHED, LANDED)),
    Row("truncated frames 1 s", "ascend", _vision_input(lambda f: np.ascontiguousarray(f[: f.shape[0] // 3]), 1.0), (PERCHED, LANDED)),
    Row("camera vanishes", "ascend", _vision_raises, (LANDED,)),
    Row("radio 30 % loss", "pose_estimation", _radio_loss(0.3), (PERCHED, LANDED)),
    Row("radio outage 0.3 s", "ascend", _outage(0.3), (PERCHED,), time_scale=1.0),
    Row("radio outage 1 s", "alignment", _outage(1.0), (PERCHED,), time_scale=1.0),
    Row("radio outage 1.5 s", "ascend", _outage(1.5), (PERCHED, LANDED), time_scale=1.0),
    Row("radio outage 3 s", "alignment", _outage(3.0), (ABORTED, CRASHED)),
    Row("radio latency spike 300 ms", "alignment", _latency_spike(300.0, 2.0), (PERCHED, LANDED)),
    Row("low battery", "alignment", _low_battery, (LANDED,)),
    Row("magnet never catches", "ascend", lambda p: None, (LANDED,), {"sim.magnet_force_n": 0.0}),
    Row("gust out of the gate", "ascend", _gust(0.8, 1.0), (PERCHED, LANDED)),
    Row("tumble", "alignment", _tumble, (CRASHED,)),
    Row("estimate NaN 15 frames", "alignment", _estimates(_not_a_number, 15), (PERCHED, LANDED)),
    Row("estimate wild outlier", "ascend", _estimates(_shifted(x_cm=80.0, z_cm=-60.0), 1), (PERCHED,)),
    Row("estimate heading flipped 180 deg", "alignment", _estimates(_shifted(psi_deg=180.0), 30), (PERCHED, LANDED)),
    Row("magnet lets go after the catch", "completion", _detach, (LANDED,)),
]  # fmt: skip


def _profile(tmp_path: Any, extra: dict[str, Any]) -> Any:
    overrides: dict[str, Any] = {
        **HOVERING_UNDER_TARGET,
        "sim.time_scale": SCALE,
        "logbook.directory": str(tmp_path / "logs"),
        "logbook.record_frames": False,
    }
    overrides.update(extra)
    return apply_overrides(load_profile(), overrides)


@pytest.mark.parametrize("row", ROWS, ids=lambda r: r.id)
async def test_fault(row: Row, tmp_path: Any) -> None:
    extra = {"sim.time_scale": row.time_scale, **row.profile}
    pipeline = build_pipeline(_profile(tmp_path, extra), simulate=True, seed=61)
    sub = pipeline.bus.subscribe(PhaseChange)
    phases: list[str] = []
    pending: set[asyncio.Task[Any]] = set()

    async def watch() -> None:
        async for rec in sub:
            phases.append(rec.phase)
            if rec.phase == row.phase and len(pending) == 0:
                result = row.inject(pipeline)  # a broken injection fails the test (below)
                if asyncio.iscoroutine(result):
                    pending.add(asyncio.ensure_future(result))
                else:
                    pending.add(asyncio.ensure_future(asyncio.sleep(0)))

    watcher = asyncio.create_task(watch())
    try:
        async with asyncio.timeout(240.0):  # wall: a hang fails here
            summary = await pipeline.run(autostart=True)
    finally:
        if watcher.done() and not watcher.cancelled() and watcher.exception() is not None:
            raise AssertionError("the fault could not be injected") from watcher.exception()
        watcher.cancel()
        for task in pending:
            task.cancel()
        sub.close()
    assert pending, f"never reached {row.phase}: {phases}"
    assert summary.outcome in row.outcomes, (summary.outcome, summary.reason, phases)
    world = pipeline.world
    # The safe final state, from the simulator's truth.
    assert await motors_stop(world), "motors still running"
    body = world.drone.body
    if summary.outcome == PERCHED:
        assert world.attached
    else:
        assert body.z < 0.05, f"motors off at z {body.z:.2f} m"
    # A complete log: the logbook closed the run with the same outcome.
    assert summary.log_dir is not None and summary.log_error is None, summary.log_error
    logged = json.loads(
        (tmp_path / "logs" / summary.log_dir.split("/")[-1] / "summary.json").read_text()
    )
    assert logged["outcome"] == summary.outcome
