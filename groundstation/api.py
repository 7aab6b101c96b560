"""``GroundStation``: the Python API for flight scripts.

    async with GroundStation("default", uri="sim://") as gs:
        phases = gs.phases()                       # subscribed now; iterate in another task
        summary = await gs.perch()

The same rig and pipeline as ``groundstation fly``. One ``GroundStation`` flies one perch, inside
its ``async with`` block. However the perch is left (cancelled once or many times, the block
exited while it runs) the drone is landed, or its motors stopped when perched, before control
returns; when the block has exited, every thread the rig started has ended. While a perch
flies, SIGTERM, SIGHUP and SIGQUIT land it like a first Ctrl+C (a second: emergency stop),
unless the script installed its own handler for that signal (pipeline/signals.py). Misuse raises a
:class:`UsageError` (a ``GroundStationError``) that says what to do instead.
"""

from __future__ import annotations

import asyncio
import enum
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Self, TypeVar

from groundstation.assembly import build_pipeline
from groundstation.bus import Subscription
from groundstation.clock import Clock
from groundstation.errors import GroundStationError
from groundstation.pipeline import Pipeline
from groundstation.pipeline.signals import landing_on_signals
from groundstation.profile import Profile, load_profile
from groundstation.records import EstimateRecord, PhaseChange
from groundstation.summary import RunSummary

T = TypeVar("T")


class UsageError(GroundStationError, RuntimeError):
    """The API used out of order."""


class NotOpenError(UsageError):
    """``perch``, ``phases`` or ``estimates`` outside the ``async with GroundStation(...)``
    block (before it, or after it exited)."""


class PerchInProgressError(UsageError):
    """A second ``perch()`` while the first one is still flying."""


class AlreadyFlownError(UsageError):
    """A second ``perch()`` in one block: a GroundStation flies one perch."""


class _Stage(enum.Enum):
    NEW = "new"
    OPEN = "open"
    CLOSED = "closed"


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
        self._uri = uri
        self._seed = seed
        self._clock = clock
        self._log_runs = log_runs
        self._pipeline: Pipeline | None = None
        self._task: asyncio.Task[RunSummary] | None = None
        self._stage = _Stage.NEW

    @property
    def pipeline(self) -> Pipeline:
        """The pipeline of the open block (its state, bus, clock, and a dry run's world)."""
        return self._open()

    async def __aenter__(self) -> Self:
        if self._stage is not _Stage.NEW:
            raise UsageError("a GroundStation is entered once: make a new one for a new block")
        self._pipeline = build_pipeline(
            self.profile,
            uri=self._uri,
            seed=self._seed,
            clock=self._clock,
            log_runs=self._log_runs,
        )
        self._stage = _Stage.OPEN
        return self

    async def __aexit__(self, *exc: object) -> None:
        """Land a perch still flying, wait for its safe end (even if cancelled meanwhile),
        release the rig and end the streams."""
        self._stage = _Stage.CLOSED
        pipeline, task = self._pipeline, self._task
        cancelled = False
        try:
            if task is not None:
                task.cancel()  # no-op when done; lands (or stops the motors) when flying
                while not task.done():
                    try:
                        await asyncio.wait({task})
                    except asyncio.CancelledError:
                        cancelled = True  # passed on once the drone is safe
                if not task.cancelled():
                    task.exception()  # retrieved: the caller of perch() saw it already
            elif pipeline is not None:
                pipeline.rig.release()  # built, never flown
        finally:
            if pipeline is not None:
                pipeline.bus.close()
        if cancelled:
            raise asyncio.CancelledError

    async def perch(self) -> RunSummary:
        """Fly one whole perch (approach to motors off) and return its summary.

        Cancelling the task awaiting this lands the drone (or stops its motors when perched)
        before the cancellation propagates, however often it is cancelled.
        """
        pipeline = self._open()
        if self._task is not None:
            if not self._task.done():
                raise PerchInProgressError("a perch is already flying: await it (one at a time)")
            raise AlreadyFlownError(
                "this GroundStation has flown its perch: open a new `async with` block"
            )
        self._task = asyncio.ensure_future(pipeline.run(autostart=True))
        # SIGTERM, SIGHUP, SIGQUIT (and SIGINT, outside asyncio.run, which turns it into a
        # cancellation) land the drone while the script left them at their default.
        with landing_on_signals(pipeline.interrupt, only_defaults=True):
            # Awaiting the task itself (not a shield) passes every cancellation on to the run,
            # which lands first and only then ends, so this await returns only once it is safe.
            return await self._task

    def phases(self) -> AsyncIterator[PhaseChange]:
        """Every phase change from now on (subscribed at the call); ends when the block exits."""
        return _stream(self._open().bus.subscribe(PhaseChange))

    def estimates(self) -> AsyncIterator[EstimateRecord]:
        """The newest estimate as often as the reader keeps up (high-rate: coalesced); subscribed
        at the call, ends when the block exits."""
        return _stream(self._open().bus.subscribe(EstimateRecord))

    def _open(self) -> Pipeline:
        if self._stage is _Stage.NEW or self._pipeline is None:
            raise NotOpenError("use it inside `async with GroundStation(...) as gs:`")
        if self._stage is _Stage.CLOSED:
            raise NotOpenError("this GroundStation's `async with` block has exited")
        return self._pipeline


async def _stream(sub: Subscription) -> AsyncIterator[T]:
    with sub:
        async for record in sub:
            yield record
