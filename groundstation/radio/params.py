"""The params facet: firmware parameters written and confirmed (cflib's ``cf.param``).

A write counts only once the drone echoed the new value. cflib downloads every parameter's
value after the TOC (``fully_connected``); a write waits for that, so it is checked against
the drone's own table.
"""

from __future__ import annotations

import asyncio
from typing import Any

from groundstation.radio.connection import Connection
from groundstation.radio.context import RadioContext
from groundstation.radio.errors import ParamError
from groundstation.vocabulary import EventLevel

HIGH_LEVEL_PARAM = "commander.enHighLevel"


class Params:
    """``radio.params``: ``await radio.params.set(name, value)``."""

    def __init__(self, ctx: RadioContext, connection: Connection) -> None:
        self._ctx = ctx
        self._connection = connection
        self._high_level_checked = False

    def new_connection(self) -> None:
        """A fresh connect() (a ride-out reconnect to the same drone keeps what was checked)."""
        self._high_level_checked = False

    async def _loaded_table(self, verb: str, name: str) -> Any:
        """The link's cflib Crazyflie once its parameter values are all downloaded (ParamError
        when they never are); ``verb`` and ``name`` say what waits, for the error."""
        ctx = self._ctx
        await self._connection.health.ready(f"{verb} {name}")
        session = self._connection.session
        if session is None:
            raise self._connection.health.lost_error()
        try:
            async with asyncio.timeout(ctx.settings.connect_timeout_s):
                await asyncio.shield(session.fully_connected)
        except TimeoutError:
            raise ParamError(ctx.uri, name, "parameter values were never all received") from None
        return session.cf

    async def set(self, name: str, value: float) -> None:
        """Write a firmware parameter and wait for the drone to confirm it."""
        ctx = self._ctx
        cf = await self._loaded_table("set", name)
        if cf.param.toc.get_element_by_complete_name(name) is None:
            raise ParamError(ctx.uri, name, "not in the parameter TOC")
        group, short = name.split(".", 1)
        confirmed: asyncio.Future[str] = asyncio.get_running_loop().create_future()

        def settle(value_s: str) -> None:
            if not confirmed.done():
                confirmed.set_result(value_s)

        def on_update(_complete_name: str, value_s: str) -> None:  # cflib thread
            ctx.threadsafe(settle, value_s)

        cf.param.add_update_callback(group=group, name=short, cb=on_update)
        try:
            try:
                await asyncio.to_thread(cf.param.set_value, name, value)
            except (KeyError, AttributeError) as exc:
                raise ParamError(ctx.uri, name, str(exc)) from exc
            try:
                async with asyncio.timeout(ctx.wall(ctx.settings.command_timeout_s)):
                    await confirmed
            except TimeoutError:
                raise ParamError(
                    ctx.uri,
                    name,
                    f"write of {value!r} not confirmed within "
                    f"{ctx.settings.command_timeout_s:.1f} s",
                ) from None
        finally:
            cf.param.remove_update_callback(group=group, name=short, cb=on_update)

    async def get(self, name: str) -> float | None:
        """The drone's value of a firmware parameter (None: not in its parameter TOC).

        Read from the table cflib downloads after the TOC, so it costs no packet; waits for
        that download as ``set`` does (ParamError when it never completes).
        """
        cf = await self._loaded_table("read", name)
        if cf.param.toc.get_element_by_complete_name(name) is None:
            return None
        group, short = name.split(".", 1)
        text = cf.param.values.get(group, {}).get(short)
        if text is None:
            return None
        try:
            return float(text)
        except (TypeError, ValueError):
            raise ParamError(self._ctx.uri, name, f"value {text!r} is not a number") from None

    async def ensure_high_level(self) -> None:
        """Firmware older than 2023 ships the high-level commander off (commander.enHighLevel).

        Checked once per connection, before the first high-level command; newer firmware has no
        such parameter and nothing is sent.
        """
        session = self._connection.session
        if self._high_level_checked or session is None or not session.connected.done():
            return  # checked already, or a ride-out link still loading its TOC: not now
        self._high_level_checked = True
        cf = session.cf
        if cf.param.toc.get_element_by_complete_name(HIGH_LEVEL_PARAM) is None:
            return
        try:
            async with asyncio.timeout(self._ctx.wall(self._ctx.settings.command_timeout_s)):
                await asyncio.shield(session.fully_connected)
            current = cf.param.values.get("commander", {}).get("enHighLevel")
            if current is not None and int(float(current)) == 1:
                return
            await self.set(HIGH_LEVEL_PARAM, 1)
        except TimeoutError:
            self._ctx.event(
                EventLevel.WARNING,
                "could not enable the high-level commander: the parameter values (or the write) "
                "did not arrive within radio.command_timeout_s = "
                f"{self._ctx.settings.command_timeout_s:g} s",
            )
        except ParamError as exc:
            self._ctx.event(EventLevel.WARNING, f"could not enable the high-level commander: {exc}")
