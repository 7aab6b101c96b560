"""``GroundStation``: the Python API for flight scripts.

    async with GroundStation("default", uri="sim://") as gs:
        async for phase in gs.phases(): ...        # in another task
        summary = await gs.perch()

The same pipeline as ``groundstation fly``; leaving the ``async with`` block while a perch is
running cancels it, which lands the drone (or stops the motors if it is perched).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Self

from groundstation.clock import Clock
from groundstation.pipeline import Pipeline
from groundstation.profile import Profile, load_profile
from groundstation.records import EstimateRecord, PhaseChange
from groundstation.summary import RunSummary


class GroundStation:
    def __init__(
        self,
        profile: Profile | str | Path | None = None,
        *,
        uri: str | None = None,
        seed: int | None = None,
        clock: Clock | None = None,
        log_runs: bool | None = None,
    ):
        self.profile = profile if isinstance(profile, Profile) else load_profile(profile)
        self._kwargs = {"uri": uri, "seed": seed, "clock": clock, "log_runs": log_runs}
        self.pipeline: Pipeline | None = None
        self._task: asyncio.Task | None = None

    async def __aenter__(self) -> Self:
        uri = self._kwargs["uri"]
        self.pipeline = Pipeline(
            self.profile, simulate=bool(uri and uri.startswith("sim://")), **self._kwargs
        )
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None and not self._task.done():
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
        if self.pipeline is not None:
            self.pipeline.bus.close()

    async def perch(self) -> RunSummary:
        """Run one whole perch (approach to motors off) and return its summary."""
        assert self.pipeline is not None, "use 'async with GroundStation(...)'"
        self._task = asyncio.ensure_future(self.pipeline.run(autostart=True))
        return await self._task

    async def phases(self) -> AsyncIterator[PhaseChange]:
        assert self.pipeline is not None
        with self.pipeline.bus.subscribe(PhaseChange) as sub:
            async for rec in sub:
                yield rec

    async def estimates(self) -> AsyncIterator[EstimateRecord]:
        assert self.pipeline is not None
        with self.pipeline.bus.subscribe(EstimateRecord) as sub:
            async for rec in sub:
                yield rec
