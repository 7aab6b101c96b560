"""The one thread that talks to cflib's commander: a steady stream of the newest setpoint.

cflib's ``send_packet`` takes a lock and may block on the radio dongle, so the event loop never
calls it. Everything that sends a commander packet goes through this thread, in order: the
streamed setpoint at ``rate_hz`` (clock time, absolute schedule so the average rate is exact and
one late tick does not shift the rest), and one-off jobs (stop, notify-stop, high-level
commands, emergency stop) that run between ticks. A job that clears the setpoint does so
atomically with being queued, so no streamed setpoint can follow a stop.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from groundstation.clock import Clock
from groundstation.records import AttitudeSetpoint, PositionSetpoint

Setpoint = PositionSetpoint | AttitudeSetpoint

logger = logging.getLogger(__name__)

# How long the idle thread sleeps between checks when nothing is streamed (wall seconds).
_IDLE_WAIT_S = 0.1


class SetpointSender:
    """Streams ``send(setpoint)`` for the newest setpoint and runs queued jobs, on one thread."""

    def __init__(
        self,
        send: Callable[[Setpoint], None],
        clock: Clock,
        rate_hz: float,
        *,
        name: str = "setpoint-sender",
        history: int = 20000,
    ):
        if rate_hz <= 0:
            raise ValueError(f"setpoint rate must be > 0 Hz, got {rate_hz}")
        self._send = send
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self._name = name
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._setpoint: Setpoint | None = None
        self._jobs: deque[tuple[Callable[[], Any], Future]] = deque()
        self._thread: threading.Thread | None = None
        # Clock times of streamed sends (for the achieved rate and its jitter).
        self.sent_times_s: deque[float] = deque(maxlen=history)
        self.sent_count = 0
        self.send_errors = 0
        self.last_error: BaseException | None = None
        self.jobs_run = 0

    # ---- control (any thread) -----------------------------------------------------------

    @property
    def setpoint(self) -> Setpoint | None:
        with self._lock:
            return self._setpoint

    def set(self, setpoint: Setpoint | None) -> None:
        """Replace the streamed setpoint (None stops streaming). Never blocks on the radio."""
        with self._lock:
            starting = self._setpoint is None and setpoint is not None
            self._setpoint = setpoint
        if starting:
            self._wake.set()

    def submit(
        self, job: Callable[[], Any], *, clear_setpoint: bool = False, urgent: bool = False
    ) -> Future:
        """Queue ``job`` for the sender thread; ``urgent`` jumps the queue (emergency stop)."""
        future: Future = Future()
        with self._lock:
            if self._stop.is_set() or self._thread is None:
                future.set_exception(RuntimeError(f"{self._name} is not running"))
                return future
            if clear_setpoint:
                self._setpoint = None
            if urgent:
                self._jobs.appendleft((job, future))
            else:
                self._jobs.append((job, future))
        self._wake.set()
        return future

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop streaming and the thread; queued jobs not yet run fail."""
        with self._lock:
            self._setpoint = None
            self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            self._thread = None
        with self._lock:
            jobs, self._jobs = list(self._jobs), deque()
        for _, future in jobs:
            if not future.done():
                future.set_exception(RuntimeError(f"{self._name} stopped before the job ran"))

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # ---- statistics -----------------------------------------------------------------------

    def achieved_rate_hz(self, now_s: float | None = None, window_s: float = 1.0) -> float:
        """Streamed setpoints per clock second over the last ``window_s``."""
        now_s = self.clock.now() if now_s is None else now_s
        times = list(self.sent_times_s)
        recent = [t for t in times if now_s - window_s < t <= now_s]
        return len(recent) / window_s

    def intervals_s(self) -> np.ndarray:
        """Clock intervals between consecutive streamed sends."""
        times = np.asarray(self.sent_times_s, dtype=float)
        return np.diff(times) if times.size > 1 else np.zeros(0)

    def reset_statistics(self) -> None:
        self.sent_times_s.clear()

    # ---- the thread -----------------------------------------------------------------------

    def _run_jobs(self) -> None:
        while True:
            with self._lock:
                if not self._jobs:
                    return
                job, future = self._jobs.popleft()
            if not future.set_running_or_notify_cancel():
                continue
            try:
                result = job()
            except BaseException as exc:  # noqa: BLE001 - handed to the awaiting coroutine
                future.set_exception(exc)
            else:
                future.set_result(result)
            self.jobs_run += 1

    def _run(self) -> None:
        next_s: float | None = None
        while not self._stop.is_set():
            self._wake.clear()
            self._run_jobs()
            with self._lock:
                setpoint = self._setpoint
            now_s = self.clock.now()
            if setpoint is None:
                next_s = None
                self._wake.wait(_IDLE_WAIT_S)
                continue
            if next_s is None:
                next_s = now_s
            if now_s >= next_s:
                try:
                    self._send(setpoint)
                except Exception as exc:  # noqa: BLE001 - keep streaming; the link monitor reports the link
                    self.send_errors += 1
                    self.last_error = exc
                    logger.debug("setpoint send failed: %s", exc)
                else:
                    self.sent_times_s.append(now_s)
                    self.sent_count += 1
                next_s += self.period_s
                if next_s <= now_s:  # stalled for more than a period: resynchronise
                    next_s = now_s + self.period_s
            wait_s = (next_s - self.clock.now()) / self.clock.scale
            if wait_s > 0:
                self._wake.wait(wait_s)
        self._run_jobs()  # jobs queued during shutdown still run in order
