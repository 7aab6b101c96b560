"""Cancelling a connect returns at once in every stage (issue 12 item 7).

Ctrl+C while connecting used to wait for ``connect_timeout_s``. Here the connect task is
cancelled while cflib opens the link (a driver slow to open), during the platform handshake
and the TOC download (a slow link), and while the log blocks start; each time the cancellation
must come back well before the (long) connect timeout, with no link left open on the drone's
side and no cflib thread left running, and the same radio must connect afterwards.
"""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
from radio_kit import rig_maker

from groundstation.radio import Radio
from groundstation.radio.session import ConnectStage
from groundstation.sim.driver import SimDriver

CONNECT_TIMEOUT_S = 30.0  # wall: far longer than any cancellation may take
CANCEL_RETURNS_WITHIN_S = 1.5  # wall: ~0.5 s on a quiet machine; slack for a loaded one


@pytest.fixture
def rig(request):
    with rig_maker(request.node.name) as make:
        rig = make()
        rig.world.start()  # the simulator's own threads are not the radio's
        yield rig


def _threads() -> set[threading.Thread]:
    return set(threading.enumerate())


async def _new_threads_end(before: set[threading.Thread], within_s: float) -> list[str]:
    """Names of threads started since ``before`` still alive after ``within_s`` (wall)."""
    deadline = time.monotonic() + within_s
    while True:
        alive = [
            t.name
            for t in _threads() - before
            if t.is_alive() and not t.name.startswith("asyncio_")  # the loop's executor
        ]
        if not alive or time.monotonic() > deadline:
            return alive
        await asyncio.sleep(0.02)


async def _cancel_in(radio: Radio, stage: ConnectStage, rig) -> float:
    """Start a connect, cancel it once it reached ``stage``; the wall seconds cancel took."""
    before = _threads()
    task = asyncio.create_task(radio.connect())
    deadline = time.monotonic() + 20.0
    while radio.connection.stage != stage:
        assert not task.done(), f"connect ended before {stage}: {task}"
        assert time.monotonic() < deadline, f"never reached {stage}"
        await asyncio.sleep(0.005)
    t0 = time.monotonic()
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    took_s = time.monotonic() - t0
    assert not radio.connected
    assert not rig.world.link.attached, "the link is still open on the drone's side"
    assert await _new_threads_end(before, 0.5) == []
    return took_s


def _radio(rig, **settings) -> Radio:
    return rig.radio(connect_timeout_s=CONNECT_TIMEOUT_S, **settings)


async def test_cancel_while_cflib_opens_the_link(rig, monkeypatch):
    original = SimDriver.connect

    def slow_connect(self, uri, stats_cb, error_cb):
        time.sleep(0.3)  # a driver busy opening its dongle
        original(self, uri, stats_cb, error_cb)

    monkeypatch.setattr(SimDriver, "connect", slow_connect)
    radio = _radio(rig)
    assert await _cancel_in(radio, ConnectStage.OPENING, rig) < CANCEL_RETURNS_WITHIN_S
    monkeypatch.setattr(SimDriver, "connect", original)
    async with radio:
        assert radio.state is not None


async def test_cancel_during_the_platform_handshake(rig):
    rig.world.link.set_latency(400.0, 0.0)  # clock ms each way: every answer takes 0.8 s
    radio = _radio(rig)
    assert await _cancel_in(radio, ConnectStage.HANDSHAKE, rig) < CANCEL_RETURNS_WITHIN_S
    rig.world.link.set_latency(2.0, 0.0)
    async with radio:
        assert radio.state is not None


async def test_cancel_during_the_toc_download(rig, tmp_path):
    rig.world.link.set_latency(40.0, 0.0)  # no TOC cache: hundreds of items, a round trip each
    radio = _radio(rig, toc_cache_dir=tmp_path / "empty")
    assert await _cancel_in(radio, ConnectStage.TOC, rig) < CANCEL_RETURNS_WITHIN_S
    assert radio.stats.toc_info_requests > 0 and radio.stats.connects == 0


async def test_cancel_while_the_log_blocks_start(rig):
    async with _radio(rig):  # fills the TOC cache: the next connect goes straight on
        pass
    rig.world.link.set_latency(150.0, 0.0)
    radio = _radio(rig)
    assert await _cancel_in(radio, ConnectStage.LOG_BLOCKS, rig) < CANCEL_RETURNS_WITHIN_S
    rig.world.link.set_latency(2.0, 0.0)
    async with radio:
        assert radio.stats.connects == 1
