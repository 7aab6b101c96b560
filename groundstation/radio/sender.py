"""The one thread that talks to cflib's commander: a steady stream of the newest setpoint.

cflib's ``send_packet`` takes a lock and may block on the radio dongle, so the event loop never
calls it. Everything that sends a commander packet goes through this thread, in order: the
streamed setpoint at ``rate_hz`` (clock time, absolute schedule so the average rate is exact and
one late tick does not shift the rest), and one-off jobs (stop, notify-stop, high-level
commands, emergency stop) that run between ticks. A job that clears the setpoint does so
atomically with being queued, so no streamed setpoint can follow a stop.

While the link is being opened again after an outage the sender is *held*: it keeps the newest
setpoint and the queued jobs and sends nothing until released (a new link answered), then runs
the jobs and streams at once. A setpoint may carry a *lead-in*, a packet sent back to back
before its first send (the legacy commander's thrust unlock).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np
from numpy.typing import NDArray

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
        self._lead_in: Callable[[], None] | None = None
        self._held = False
        self._jobs: deque[tuple[Callable[[], Any], Future[Any]]] = deque()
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

    def set(self, setpoint: Setpoint | None, lead_in: Callable[[], None] | None = None) -> None:
        """Replace the streamed setpoint (None stops streaming). Never blocks on the radio.

        ``lead_in`` runs on the sender thread right before the next send; a pending lead-in
        stays pending across later setpoints until it has run or the stream stops."""
        with self._lock:
            starting = self._setpoint is None and setpoint is not None
            self._setpoint = setpoint
            if lead_in is not None:
                self._lead_in = lead_in
            elif setpoint is None:
                self._lead_in = None
        if starting or lead_in is not None:
            self._wake.set()

    def hold(self) -> None:
        """Send nothing (keep the setpoint and queued jobs) until :meth:`release`."""
        with self._lock:
            self._held = True

    def release(self) -> None:
        with self._lock:
            self._held = False
        self._wake.set()

    @property
    def held(self) -> bool:
        with self._lock:
            return self._held

    def submit(
        self, job: Callable[[], Any], *, clear_setpoint: bool = False, urgent: bool = False
    ) -> Future[Any]:
        """Queue ``job`` for the sender thread; ``urgent`` jumps the queue (emergency stop)."""
        future: Future[Any] = Future()
        with self._lock:
            if self._stop.is_set() or self._thread is None:
                future.set_exception(RuntimeError(f"{self._name} is not running"))
                return future
            if clear_setpoint:
                self._setpoint = None
                self._lead_in = None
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
            self._lead_in = None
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

    def intervals_s(self) -> NDArray[np.float64]:
        """Clock intervals between consecutive streamed sends."""
        times = np.asarray(self.sent_times_s, dtype=float)
        return np.diff(times) if times.size > 1 else np.zeros(0)

    def reset_statistics(self) -> None:
        self.sent_times_s.clear()

    # ---- the thread -----------------------------------------------------------------------

    def _run_jobs(self) -> None:
        while True:
            with self._lock:
                if not self._jobs or (self._held and not self._stop.is_set()):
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
                setpoint = None if self._held else self._setpoint
            now_s = self.clock.now()
            if setpoint is None:
                next_s = None
                self._wake.wait(_IDLE_WAIT_S)
                continue
            if next_s is None:
                next_s = now_s
            if now_s >= next_s:
                with self._lock:
                    lead_in, self._lead_in = self._lead_in, None
                try:
                    if lead_in is not None:
                        lead_in()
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
