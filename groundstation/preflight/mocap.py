"""The motion-capture row: the bridge runs while the drone rows measure, as it would in flight.

Run beside the drone rows, it feeds the drone's estimator (so the positioning and drift rows see
the external pose a flight would have) and then says what it saw: whether the system answered,
whether the drone's rigid body was in every frame, at what rate, and how many poses the radio
took.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable
from typing import Any, TypeVar

from groundstation.mocap.bridge import MocapBridge
from groundstation.preflight.report import CheckRow
from groundstation.vocabulary import CheckStatus, EventLevel

NAME = "motion capture"
#: A feed slower than this share of ``send_rate_hz`` (or of the frames, if fewer) is a warning.
MIN_RATE_SHARE = 0.5

T = TypeVar("T")


async def beside_mocap(
    bridge: MocapBridge | None, work: Awaitable[T], row_timeout_s: float
) -> tuple[T, CheckRow | None]:
    """``work``'s result with the bridge running beside it, and the bridge's row (None: no
    motion capture configured)."""
    if bridge is None:
        return await work, None
    problems: list[str] = []

    def event(level: EventLevel, text: str, **_data: Any) -> None:
        if level is not EventLevel.INFO:
            problems.append(text)

    started = time.monotonic()
    started_s = bridge.clock.now()
    task = asyncio.create_task(bridge.run(lambda _record: None, event), name="preflight-mocap")
    try:
        result = await work
    finally:
        task.cancel()
        try:
            async with asyncio.timeout(row_timeout_s):
                await task
        except asyncio.CancelledError:
            if not task.cancelled():  # the caller was cancelled, not our task
                raise
        except Exception as exc:  # noqa: BLE001 - a failed system is this row's verdict
            problems.insert(0, f"{type(exc).__name__}: {exc}")
    return result, _row(bridge, problems, bridge.clock.now() - started_s, started)


def _row(bridge: MocapBridge, problems: list[str], window_s: float, started: float) -> CheckRow:
    s, stats = bridge.settings, bridge.stats
    elapsed_s = time.monotonic() - started
    seen = stats.frames - stats.without_drone
    rate_hz = seen / window_s if window_s > 0 else 0.0
    value = (
        f"{bridge.source.name}: drone body {s.drone_body!r} in {seen} of {stats.frames} frames "
        f"({rate_hz:.0f} Hz), {stats.sent} poses sent"
    )
    if seen == 0:
        why = problems[0] if problems else "no frame had the drone's rigid body"
        detail = f"{why}; check mocap.system, mocap.hostname and mocap.drone_body"
        return CheckRow(NAME, CheckStatus.FAIL, value, detail, elapsed_s)
    if not bridge.has_truth:
        detail = "no target pose: set mocap.target_body or mocap.target_position_m for truth"
        return CheckRow(NAME, CheckStatus.WARN, value, detail, elapsed_s)
    if problems or rate_hz < MIN_RATE_SHARE * s.send_rate_hz:
        detail = "; ".join(problems) or (
            f"slower than {MIN_RATE_SHARE:.0%} of mocap.send_rate_hz = {s.send_rate_hz:g}"
        )
        return CheckRow(NAME, CheckStatus.WARN, value, detail, elapsed_s)
    return CheckRow(NAME, CheckStatus.PASS, value, "", elapsed_s)
