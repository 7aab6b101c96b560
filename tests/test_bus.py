"""The telemetry bus: publishing never blocks, high-rate records coalesce, events queue."""

import asyncio

from groundstation.bus import TelemetryBus
from groundstation.frames import PoseError
from groundstation.records import EstimateRecord, Event, PhaseChange


def _estimate(i: int) -> EstimateRecord:
    return EstimateRecord(i, float(i), 1, {}, PoseError(i, 0, 0, 0))


async def test_slow_subscriber_sees_only_the_newest_estimate_but_every_event():
    bus = TelemetryBus()
    sub = bus.subscribe()
    for i in range(1000):
        bus.publish(_estimate(i))
        if i % 100 == 0:
            bus.publish(Event(float(i), "info", f"e{i}"))
    got = [sub.get_nowait() for _ in range(sub.pending())]
    estimates = [r for r in got if isinstance(r, EstimateRecord)]
    events = [r for r in got if isinstance(r, Event)]
    assert [e.frame_index for e in estimates] == [999]
    assert [e.text for e in events] == [f"e{i}" for i in range(0, 1000, 100)]
    # Order of publication is kept: all events were published before the last estimate.
    assert isinstance(got[-1], EstimateRecord)


async def test_type_filter_and_async_iteration():
    bus = TelemetryBus()
    sub = bus.subscribe(PhaseChange)
    received = []

    async def consume():
        async for rec in sub:
            received.append(rec.phase)
            if len(received) == 2:
                return

    task = asyncio.create_task(consume())
    await asyncio.sleep(0)
    bus.publish(_estimate(1))
    bus.publish(PhaseChange(0.0, "search", "approach", "hovering", 1))
    bus.publish(PhaseChange(1.0, "pose_estimation", "search", "target found", 1))
    await asyncio.wait_for(task, 1.0)
    assert received == ["search", "pose_estimation"]


async def test_event_overflow_drops_oldest_and_counts():
    bus = TelemetryBus()
    sub = bus.subscribe(max_events=3)
    for i in range(5):
        bus.publish(Event(float(i), "info", str(i)))
    assert sub.dropped == 2
    assert [sub.get_nowait().text for _ in range(3)] == ["2", "3", "4"]


async def test_closed_subscription_ends_iteration_and_stops_receiving():
    bus = TelemetryBus()
    sub = bus.subscribe()
    sub.close()
    bus.publish(Event(0.0, "info", "x"))
    assert sub.pending() == 0
    items = [r async for r in sub]
    assert items == []
