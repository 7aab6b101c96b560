"""Commands as jobs on the sender thread, and waits on what the telemetry shows.

The commander's two pieces of plumbing: a job (a function of the current ``Crazyflie``) runs on
the one :class:`~groundstation.radio.sender.SetpointSender` thread, so every packet leaves in
order and the event loop never blocks on the radio; a wait polls a telemetry predicate on the
clock. Both end early with LinkLost once the link is lost for good.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from groundstation.radio.connection import Connection
from groundstation.radio.context import RadioContext
from groundstation.radio.errors import CommandTimeout, NotConnected
from groundstation.radio.sender import SetpointSender

Job = Callable[[Any], object]


class CommandJobs:
    """Run jobs on the current sender and wait (clock time) for their effect."""

    def __init__(
        self,
        ctx: RadioContext,
        connection: Connection,
        sender: Callable[[], SetpointSender | None],
    ) -> None:
        self._ctx = ctx
        self._connection = connection
        self._health = connection.health
        self._sender = sender

    async def run(
        self, name: str, job: Job, *, clear_setpoint: bool = False, urgent: bool = False
    ) -> object:
        """Run ``job(crazyflie)`` on the sender thread (on the link current when it runs).

        CommandTimeout if it does not get sent in time (the sender is held while a lost link
        is being opened again), LinkLost if the link is lost for good meanwhile."""
        sender = self._sender()
        if sender is None:
            raise NotConnected(self._ctx.uri, name)
        connection = self._connection
        future = asyncio.wrap_future(
            sender.submit(
                lambda: job(connection.crazyflie), clear_setpoint=clear_setpoint, urgent=urgent
            )
        )
        gone = asyncio.ensure_future(self._health.wait_gone())
        timeout_s = self._ctx.settings.command_timeout_s
        try:
            done, _ = await asyncio.wait(
                {future, gone},
                timeout=self._ctx.wall(timeout_s),
                return_when=asyncio.FIRST_COMPLETED,
            )
        finally:
            gone.cancel()
            if not future.done():
                future.cancel()  # a command given up on must not go out later
        if future in done:
            try:
                return future.result()
            except RuntimeError as exc:  # the sender stopped before the job ran
                raise NotConnected(self._ctx.uri, name) from exc
        if gone in done:
            raise self._health.lost_error()
        raise CommandTimeout(self._ctx.uri, name, timeout_s, "the radio did not take the packet")

    async def wait_for(
        self,
        name: str,
        predicate: Callable[[], bool],
        timeout_s: float,
        detail: Callable[[], str] | None = None,
    ) -> None:
        """Wait (clock time) until ``predicate()``; LinkLost if the link goes for good."""
        clock = self._ctx.clock
        deadline_s = clock.now() + timeout_s
        step_s = min(0.02, self._ctx.settings.link_timeout_s / 5)
        while True:
            self._health.check_link(name)
            if predicate():
                return
            if clock.now() >= deadline_s:
                raise CommandTimeout(self._ctx.uri, name, timeout_s, detail() if detail else "")
            await clock.sleep(step_s)
