"""The tasks that feed the bus and the estimator: camera frames through vision and estimation,
the drone's telemetry, and the simulator's truth in a dry run (motion capture's, when the rig
has it: ``Rig.mocap``).

Stages are joined by latest-value slots, so a slow stage drops stale frames instead of queueing
them. Every record keeps its frame's capture time; vision takes "up" from the drone's attitude
at that time (``AttitudeHistory``).
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import AsyncIterator, Callable
from typing import TypeVar

from groundstation.bus import TelemetryBus
from groundstation.pipeline.attitude import AttitudeHistory
from groundstation.pipeline.events import Events
from groundstation.pipeline.journal import RunStats
from groundstation.pipeline.rig import Rig, SimulatedWorld
from groundstation.records import BatteryState, DroneState, EstimateRecord
from groundstation.vocabulary import EventLevel

T = TypeVar("T")

#: How often the simulator's truth is published in a dry run (clock seconds).
TRUTH_PERIOD_S = 0.02


class Feeds:
    def __init__(self, rig: Rig, bus: TelemetryBus, stats: RunStats, events: Events):
        self.rig = rig
        self.bus = bus
        self.stats = stats
        self.events = events
        self.attitude = AttitudeHistory()
        self.latest_estimate: EstimateRecord | None = None

    async def vision(self) -> None:
        """Newest frame -> detection + pose in a worker thread -> filters -> merge."""
        rig, stats = self.rig, self.stats
        last_index = 0
        while True:
            try:
                frame = await rig.source.next_frame(last_index)
            except EOFError:
                self.events(EventLevel.WARNING, "camera stream ended")
                return
            stats.frames_seen += frame.index - last_index
            last_index = frame.index
            roll, pitch = self.attitude.at(frame.capture_time_s)
            if rig.mocap is not None:  # the truth at the capture, as motion capture saw it
                frame = dataclasses.replace(frame, truth=rig.mocap.error_at(frame.capture_time_s))
            self.bus.publish(frame)  # the logbook records it (replay needs the very frames)
            detections = await asyncio.to_thread(rig.perception.process, frame, roll, pitch)
            if detections.roll_deg is None:  # logged so that replay levels with the same attitude
                detections = dataclasses.replace(detections, roll_deg=roll, pitch_deg=pitch)
            stats.frames_processed += 1
            self.bus.publish(detections)
            self.latest_estimate = rig.estimator.update(detections)
            self.bus.publish(self.latest_estimate)

    async def telemetry(self) -> None:
        radio = self.rig.radio
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._forward(radio.state_estimates(), self._on_state))
            tg.create_task(self._forward(radio.battery(), self._on_battery))
            tg.create_task(self._forward(radio.supervisor()))
            tg.create_task(self._forward(radio.link()))

    async def truth(self, world: SimulatedWorld) -> None:
        while True:
            self.bus.publish(world.truth())
            await self.rig.clock.sleep(TRUTH_PERIOD_S)

    async def _forward(
        self, stream: AsyncIterator[T], on: Callable[[T], None] | None = None
    ) -> None:
        async for record in stream:
            if on is not None:
                on(record)
            self.bus.publish(record)

    def _on_state(self, s: DroneState) -> None:
        self.attitude.add(s.time_s, s.roll_deg, s.pitch_deg)

    def _on_battery(self, b: BatteryState) -> None:
        v = self.stats.min_battery_v
        self.stats.min_battery_v = b.voltage_v if v is None else min(v, b.voltage_v)
