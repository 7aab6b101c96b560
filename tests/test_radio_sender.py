"""The setpoint sender thread: steady rate in clock time, newest setpoint wins, one-off jobs run
in order and a stop is never followed by a streamed setpoint."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from groundstation.clock import MonotonicClock, ScaledClock
from groundstation.radio.sender import SetpointSender
from groundstation.records import AttitudeSetpoint, PositionSetpoint


class Recorder:
    def __init__(self, clock):
        self.clock = clock
        self.lock = threading.Lock()
        self.log: list[tuple[str, object, float]] = []
        self.fail = False

    def send(self, sp):
        if self.fail:
            raise OSError("radio unplugged")
        with self.lock:
            self.log.append(("sp", sp, self.clock.now()))

    def job(self, name):
        def run():
            with self.lock:
                self.log.append(("job", name, self.clock.now()))
            return name

        return run

    def entries(self):
        with self.lock:
            return list(self.log)


def _wait_until(predicate, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return False


P = PositionSetpoint(0.0, 0.0, 0.5, 0.0)
Q = PositionSetpoint(1.0, 0.0, 0.5, 0.0)


def test_streams_at_the_clock_rate():
    clock = ScaledClock(4.0)
    rec = Recorder(clock)
    sender = SetpointSender(rec.send, clock, rate_hz=50.0)
    sender.start()
    try:
        sender.set(P)
        t0 = clock.now()
        clock.sleep_blocking(2.0)  # 2 clock seconds = 0.5 wall seconds
        elapsed_s = clock.now() - t0
        sent = sender.sent_count
    finally:
        sender.stop()
    expected = elapsed_s * 50.0
    # Absolute scheduling: close to the exact count unless the machine stalls the thread.
    assert 0.7 * expected <= sent <= expected + 2
    intervals = sender.intervals_s()
    assert intervals.size == sent - 1
    assert np.median(intervals) == pytest.approx(0.02, rel=0.25)


def test_idle_sends_nothing_and_rate_reports_zero():
    clock = MonotonicClock()
    rec = Recorder(clock)
    sender = SetpointSender(rec.send, clock, rate_hz=100.0)
    sender.start()
    try:
        time.sleep(0.05)
        assert rec.entries() == []
        assert sender.achieved_rate_hz() == 0.0
    finally:
        sender.stop()


def test_newest_setpoint_wins():
    clock = ScaledClock(2.0)
    rec = Recorder(clock)
    sender = SetpointSender(rec.send, clock, rate_hz=100.0)
    sender.start()
    try:
        sender.set(P)
        assert _wait_until(lambda: len(rec.entries()) >= 3)
        sender.set(Q)
        n_at_switch = len(rec.entries())
        assert _wait_until(lambda: len(rec.entries()) >= n_at_switch + 5)
    finally:
        sender.stop()
    sent = [e[1] for e in rec.entries()]
    first_q = sent.index(Q)
    assert first_q <= n_at_switch  # at most the send in flight at the switch was the old one
    assert all(sp == Q for sp in sent[first_q:])


def test_a_job_that_clears_the_setpoint_is_never_followed_by_a_streamed_setpoint():
    clock = ScaledClock(2.0)
    rec = Recorder(clock)
    sender = SetpointSender(rec.send, clock, rate_hz=200.0)
    sender.start()
    try:
        sender.set(AttitudeSetpoint(0.0, 2.0, 0.0, 30000))
        assert _wait_until(lambda: len(rec.entries()) >= 5)
        future = sender.submit(rec.job("stop"), clear_setpoint=True)
        assert future.result(timeout=2.0) == "stop"
        time.sleep(0.05)
    finally:
        sender.stop()
    kinds = [e[0] for e in rec.entries()]
    assert kinds[-1] == "job" and kinds.count("job") == 1
    assert sender.setpoint is None


def test_jobs_run_in_order_and_urgent_jumps_the_queue():
    clock = MonotonicClock()
    rec = Recorder(clock)
    gate = threading.Event()
    sender = SetpointSender(rec.send, clock, rate_hz=50.0)
    sender.start()
    try:
        blocker = sender.submit(gate.wait)  # holds the thread so the next jobs queue up
        a = sender.submit(rec.job("a"))
        b = sender.submit(rec.job("b"))
        e = sender.submit(rec.job("estop"), urgent=True)
        gate.set()
        for f in (blocker, a, b, e):
            f.result(timeout=2.0)
    finally:
        sender.stop()
    names = [e[1] for e in rec.entries() if e[0] == "job"]
    assert names == ["estop", "a", "b"]


def test_send_errors_do_not_stop_the_stream_and_job_errors_reach_the_caller():
    clock = ScaledClock(2.0)
    rec = Recorder(clock)
    sender = SetpointSender(rec.send, clock, rate_hz=100.0)
    sender.start()
    try:
        rec.fail = True
        sender.set(P)
        assert _wait_until(lambda: sender.send_errors >= 3)
        rec.fail = False
        assert _wait_until(lambda: sender.sent_count >= 3)

        def boom():
            raise ValueError("bad packet")

        with pytest.raises(ValueError, match="bad packet"):
            sender.submit(boom).result(timeout=2.0)
        assert sender.running
    finally:
        sender.stop()
    assert isinstance(sender.last_error, OSError)


def test_stopped_sender_refuses_jobs():
    clock = MonotonicClock()
    sender = SetpointSender(lambda sp: None, clock, rate_hz=50.0)
    sender.start()
    sender.stop()
    with pytest.raises(RuntimeError, match="not running"):
        sender.submit(lambda: None).result(timeout=1.0)
    with pytest.raises(ValueError):
        SetpointSender(lambda sp: None, clock, rate_hz=0.0)
