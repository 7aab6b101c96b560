"""Headless progress: one line per phase change and one per second, then the summary."""

from __future__ import annotations

import asyncio
import sys
from typing import TextIO

from groundstation.bus import TelemetryBus
from groundstation.clock import Clock
from groundstation.frames import PoseError
from groundstation.pipeline import Pipeline
from groundstation.records import (
    BatteryState,
    EstimateRecord,
    Event,
    LinkState,
    PhaseChange,
    PlannerTick,
)
from groundstation.summary import RunSummary
from groundstation.vocabulary import EventLevel


def _fmt_error(e: PoseError | None) -> str:
    if e is None:
        return "error      --"
    return f"error x{e.x_cm:+6.1f} y{e.y_cm:+6.1f} z{e.z_cm:+6.1f} cm psi{e.psi_deg:+6.1f} deg"


class ProgressPrinter:
    """Consumes the bus; prints at most once per clock second besides phase changes."""

    def __init__(self, bus: TelemetryBus, clock: Clock, out: TextIO | None = None):
        self._sub = bus.subscribe(
            PhaseChange, PlannerTick, EstimateRecord, BatteryState, LinkState, Event
        )
        self._clock = clock
        self._out = out or sys.stdout
        self._t0 = clock.now()
        self._tick: PlannerTick | None = None
        self._stage: int | None = None
        self._battery: BatteryState | None = None
        self._link: LinkState | None = None
        self._gone = False  # the output failed once: stop printing

    def _line(self, text: str) -> None:
        if self._gone:
            return
        try:
            print(f"[{self._clock.now() - self._t0:7.2f}s] {text}", file=self._out, flush=True)
        except (OSError, ValueError):  # the terminal is gone (SIGHUP): the flight goes on
            self._gone = True

    def status_line(self) -> str:
        t = self._tick
        phase = t.phase if t else "idle"
        bat = f"{self._battery.voltage_v:.2f} V" if self._battery else "-- V"
        link = (
            f"link {self._link.link_quality_pct:3.0f}%" + ("" if self._link.connected else " LOST")
            if self._link
            else "link --"
        )
        stage = "-" if self._stage is None else str(self._stage)
        return f"{phase:<16} stage {stage}  {_fmt_error(t.error if t else None)}  bat {bat}  {link}"

    async def run(self) -> None:
        next_print = self._clock.now()
        try:
            while True:
                try:
                    async with asyncio.timeout(0.25):
                        rec = await self._sub.get()
                except TimeoutError:
                    rec = None
                if isinstance(rec, PhaseChange):
                    self._line(f"phase {rec.previous or '-'} -> {rec.phase}: {rec.reason}")
                elif isinstance(rec, PlannerTick):
                    self._tick = rec
                elif isinstance(rec, EstimateRecord):
                    self._stage = rec.stage
                elif isinstance(rec, BatteryState):
                    self._battery = rec
                elif isinstance(rec, LinkState):
                    self._link = rec
                elif isinstance(rec, Event) and rec.level in (EventLevel.WARNING, EventLevel.ERROR):
                    self._line(f"{rec.level}: {rec.text}")
                if self._clock.now() >= next_print:
                    self._line(self.status_line())
                    next_print = self._clock.now() + 1.0
        finally:
            self._sub.close()


def format_summary(summary: RunSummary) -> str:
    fe = "--" if summary.final_error_cm is None else f"{summary.final_error_cm:.2f} cm"
    ttp = "--" if summary.time_to_perch_s is None else f"{summary.time_to_perch_s:.1f} s"
    lines = [
        f"outcome          {summary.outcome}  ({summary.reason})"
        if summary.reason
        else f"outcome          {summary.outcome}",
        f"final error      {fe}",
        f"time to perch    {ttp}",
        f"attempts         {summary.attempts}",
        f"frames           {summary.frames_seen} seen, {summary.frames_processed} processed, {summary.frames_dropped} dropped",
        f"setpoint rate    {summary.setpoint_rate_hz:.1f} Hz",
        f"duration         {summary.duration_s:.1f} s (clock x{summary.time_scale:g})",
    ]
    if summary.log_dir:
        lines.append(f"log              {summary.log_dir}")
    return "\n".join(lines)


async def run_headless(pipeline: Pipeline, out: TextIO | None = None) -> RunSummary:
    """Fly ``pipeline`` (autostart) with progress lines on ``out`` (stdout), return its summary."""
    printer = ProgressPrinter(pipeline.bus, pipeline.clock, out)
    printer_task = asyncio.create_task(printer.run())
    try:
        return await pipeline.run(autostart=True)
    finally:
        printer_task.cancel()
        await asyncio.wait({printer_task})
