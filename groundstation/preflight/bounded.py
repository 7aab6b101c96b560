"""Blocking calls with a deadline: a wedged driver (USB, V4L2) fails its row, never the check.

``asyncio.to_thread`` cannot be abandoned (``asyncio.run`` waits for its executor at exit), so
a call that may never return runs on its own daemon thread and is left behind on timeout.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


class DeadlineExceeded(TimeoutError):
    """A bounded call did not return in time (its thread is abandoned)."""


async def call_bounded(fn: Callable[[], T], timeout_s: float, what: str) -> T:
    """``fn()`` on a daemon thread; DeadlineExceeded after ``timeout_s`` wall seconds."""
    loop = asyncio.get_running_loop()
    done: asyncio.Future[T] = loop.create_future()

    def settle(result: T | None, error: BaseException | None) -> None:
        if done.done():
            return
        if error is not None:
            done.set_exception(error)
        else:
            done.set_result(result)  # type: ignore[arg-type]

    def hand_over(result: T | None, error: BaseException | None) -> None:
        try:
            loop.call_soon_threadsafe(settle, result, error)
        except RuntimeError:
            pass  # abandoned, and the loop has closed since: nobody waits for it

    def work() -> None:
        try:
            result = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting coroutine
            hand_over(None, exc)
        else:
            hand_over(result, None)

    threading.Thread(target=work, name=f"preflight {what}", daemon=True).start()
    try:
        async with asyncio.timeout(timeout_s):
            return await asyncio.shield(done)
    except TimeoutError:
        raise DeadlineExceeded(f"{what}: no answer within {timeout_s:.1f} s") from None
