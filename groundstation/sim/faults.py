"""The simulated radio link: packets in flight, their latency, and the faults tests inject.

``SimLink`` sits between the CRTP driver (cflib's side) and the simulated firmware. Each
direction is a :class:`DelayLine` that releases packets at their due time on the pipeline clock,
so added latency stays correct under ``ScaledClock``. Loss is decided per packet when it is sent;
outages and permanent loss make the link silent both ways, which is what the Crazyradio sees
when the drone is out of range. Everything is settable at runtime (tests, benchmarks) and from
``SimSettings`` (profiles).
"""

from __future__ import annotations

import collections
import heapq
import itertools
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from groundstation.clock import Clock
from groundstation.sim.protocol import NULL_HEADER, NULL_RSSI_TAG
from groundstation.sim.schedule import lasted, reached
from groundstation.sim.settings import SimSettings

RawPacket = tuple[int, bytes]  # (CRTP header, payload)


class DelayLine:
    """Thread-safe FIFO whose items become available at their due time (clock seconds)."""

    def __init__(self, clock: Clock):
        self._clock = clock
        self._heap: list[tuple[float, int, float, RawPacket]] = []  # (due, seq, put at, item)
        self._cond = threading.Condition()
        self._seq = itertools.count()
        self._last_due_s = -math.inf

    def put(self, item: RawPacket, due_s: float) -> None:
        with self._cond:
            # A radio link keeps order: jitter may delay a packet but never lets one overtake.
            due_s = max(due_s, self._last_due_s)
            self._last_due_s = due_s
            heapq.heappush(self._heap, (due_s, next(self._seq), self._clock.now(), item))
            self._cond.notify_all()

    def discard_last_if_put_since(self, since_s: float) -> bool:
        """Take back the newest item if it was put at or after clock time ``since_s``."""
        with self._cond:
            if not self._heap:
                return False
            newest = max(self._heap, key=lambda entry: entry[1])
            if newest[2] < since_s:
                return False
            self._heap.remove(newest)
            heapq.heapify(self._heap)
            self._last_due_s = max((entry[0] for entry in self._heap), default=-math.inf)
            return True

    def pop_due(self, now_s: float) -> list[RawPacket]:
        """Every item due by ``now_s``, oldest first, without blocking."""
        out: list[RawPacket] = []
        with self._cond:
            while self._heap and reached(now_s, self._heap[0][0]):
                out.append(heapq.heappop(self._heap)[3])
        return out

    def get(self, timeout_wall_s: float | None) -> RawPacket | None:
        """The next due item, waiting up to ``timeout_wall_s`` wall seconds (None: forever)."""
        scale = max(float(getattr(self._clock, "scale", 1.0)), 1e-9)
        deadline = None if timeout_wall_s is None else _wall() + max(0.0, timeout_wall_s)
        with self._cond:
            while True:
                now = self._clock.now()
                if self._heap and self._heap[0][0] <= now:
                    return heapq.heappop(self._heap)[3]
                wait: float | None = None
                if self._heap:
                    wait = max((self._heap[0][0] - now) / scale, 1e-4)
                if deadline is not None:
                    remaining = deadline - _wall()
                    if remaining <= 0:
                        return None
                    wait = remaining if wait is None else min(wait, remaining)
                self._cond.wait(wait)

    def next_due_s(self) -> float | None:
        with self._cond:
            return self._heap[0][0] if self._heap else None

    def wait_for_put(self, timeout_wall_s: float) -> None:
        """Sleep up to ``timeout_wall_s`` or until something is put (or ``wake`` is called)."""
        with self._cond:
            self._cond.wait(max(timeout_wall_s, 0.0))

    def clear(self) -> None:
        with self._cond:
            self._heap.clear()
            self._last_due_s = -math.inf
            self._cond.notify_all()

    def wake(self) -> None:
        with self._cond:
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._heap)


def _wall() -> float:
    return time.monotonic()


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters since the world was built; ``quality_pct`` over the last 100 packets."""

    up_sent: int
    up_lost: int
    down_sent: int
    down_lost: int
    quality_pct: float
    up: bool
    down_since_s: float | None


class SimLink:
    """Both directions of the radio link plus the fault schedule.

    Fault API (all thread-safe, effective immediately):
    ``set_loss_rate``, ``set_latency``, ``start_outage``, ``lose_permanently``, ``restore``.
    """

    def __init__(self, clock: Clock, settings: SimSettings, rng: np.random.Generator):
        self.clock = clock
        self.settings = settings
        self._lock = threading.Lock()
        self._rng = rng
        self.loss_rate = settings.radio_loss_rate
        self.latency_ms = settings.radio_latency_ms
        self.jitter_ms = settings.radio_latency_jitter_ms
        self.rssi_dbm = settings.radio_rssi_dbm
        self._outages: list[tuple[float, float]] = []  # absolute clock windows [start, end)
        self._scheduled = False
        self.uplink = DelayLine(clock)
        self.downlink = DelayLine(clock)
        self.attached = False
        self._window: collections.deque[bool] = collections.deque(maxlen=100)
        self.up_sent = self.up_lost = self.down_sent = self.down_lost = 0
        self._last_down_s = -math.inf

    # ---- schedule and runtime faults ------------------------------------------------------

    def schedule_from_settings(self, t0_s: float) -> None:
        """Turn the profile's relative outages into clock windows (once, at world start)."""
        with self._lock:
            if self._scheduled:
                return
            self._scheduled = True
            for start_s, duration_s in self.settings.radio_outages_s:
                self._outages.append((t0_s + start_s, t0_s + start_s + duration_s))
            if self.settings.radio_permanent_loss_at_s is not None:
                self._outages.append((t0_s + self.settings.radio_permanent_loss_at_s, math.inf))

    def set_loss_rate(self, rate: float) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ValueError(f"packet loss rate must be in [0, 1], got {rate}")
        with self._lock:
            self.loss_rate = float(rate)

    def set_latency(self, latency_ms: float, jitter_ms: float | None = None) -> None:
        if latency_ms < 0 or (jitter_ms is not None and jitter_ms < 0):
            raise ValueError(f"latency must be >= 0 ms, got {latency_ms} (jitter {jitter_ms})")
        with self._lock:
            self.latency_ms = float(latency_ms)
            if jitter_ms is not None:
                self.jitter_ms = float(jitter_ms)

    def start_outage(self, duration_s: float, start_in_s: float = 0.0) -> None:
        """Silence the link both ways for ``duration_s`` clock seconds."""
        if duration_s <= 0:
            raise ValueError(f"outage duration must be > 0 s, got {duration_s}")
        start = self.clock.now() + start_in_s
        with self._lock:
            self._outages.append((start, start + duration_s))

    def lose_permanently(self) -> None:
        with self._lock:
            self._outages.append((self.clock.now(), math.inf))

    def restore(self) -> None:
        """End every outage (including permanent loss) now."""
        now = self.clock.now()
        with self._lock:
            # Keep only windows scheduled for later; anything active (or permanent) ends now.
            self._outages = [(s, e) for s, e in self._outages if s > now]

    def is_up(self, now_s: float | None = None) -> bool:
        now = self.clock.now() if now_s is None else now_s
        with self._lock:
            return not any(s <= now < e for s, e in self._outages)

    def down_since(self, now_s: float | None = None) -> float | None:
        """Start of the outage the link is in now (merging overlapping windows), else None."""
        now = self.clock.now() if now_s is None else now_s
        with self._lock:
            active = [(s, e) for s, e in self._outages if s <= now < e]
            if not active:
                return None
            start = min(s for s, _ in active)
            # Walk back through windows that touch this one.
            changed = True
            while changed:
                changed = False
                for s, e in self._outages:
                    if s < start <= e:
                        start, changed = s, True
            return start

    # ---- data path ------------------------------------------------------------------------

    def attach(self) -> None:
        """A driver connected: a fresh link with nothing in flight."""
        self.uplink.clear()
        self.downlink.clear()
        self.attached = True

    def detach(self) -> None:
        """The driver closed. Packets already on the air still arrive (cflib's parting
        zero-thrust setpoint among them); nobody listens to the downlink any more."""
        self.attached = False
        self.downlink.clear()

    def _decide(self, now: float) -> tuple[float | None, float]:
        """``(due, done)`` for a packet handed to the radio now.

        ``due`` is when it reaches the other side (None: lost); ``done`` is when the radio is
        free again, later than ``now`` only while it retries (safelink "retry" mode).
        """
        with self._lock:
            latency = self.latency_ms / 1000.0
            if self.jitter_ms > 0:
                latency += self._rng.random() * self.jitter_ms / 1000.0
            outage_end = max((e for s, e in self._outages if s <= now < e), default=None)
            if self.settings.radio_loss_mode == "drop":
                if outage_end is not None or (
                    self.loss_rate > 0.0 and self._rng.random() < self.loss_rate
                ):
                    self._window.append(False)
                    return None, now
                self._window.append(True)
                return now + latency, now
            # retry: the radio re-sends until acked; the packet only dies with the link.
            give_up = self.settings.radio_link_error_after_s
            done = now
            if outage_end is not None:
                self._window.append(False)
                if outage_end - now >= give_up:
                    return None, now + give_up
                done = outage_end
            attempts = 0
            while self.loss_rate > 0.0 and attempts < 100 and self._rng.random() < self.loss_rate:
                attempts += 1
                self._window.append(False)
            self._window.append(True)
            done += attempts * self.settings.radio_retry_interval_ms / 1000.0
            return done + latency, done

    def send_up(self, header: int, data: bytes) -> tuple[bool, float]:
        """cflib -> firmware: ``(delivered, radio_free_at_s)``."""
        now = self.clock.now()
        if not self.attached:
            return False, now
        due, done = self._decide(now)
        self.up_sent += 1
        if due is None:
            self.up_lost += 1
            return False, done
        self.uplink.put((header, bytes(data)), due)
        return True, done

    def take_back_last_up(self, since_s: float) -> bool:
        """The newest packet handed to the radio, if at or after ``since_s`` and not yet
        sent, never leaves (a driver closing with it still in its out-queue)."""
        dropped = self.uplink.discard_last_if_put_since(since_s)
        self.up_sent -= int(dropped)
        return dropped

    def send_down(self, header: int, data: bytes) -> bool:
        """Firmware -> cflib. Returns False when the packet was lost (or nobody listens)."""
        if not self.attached:
            return False
        now = self.clock.now()
        self._last_down_s = now
        due, _ = self._decide(now)
        self.down_sent += 1
        if due is None:
            self.down_lost += 1
            return False
        self.downlink.put((header, bytes(data)), due)
        return True

    def pop_up(self, now_s: float) -> list[RawPacket]:
        return self.uplink.pop_due(now_s)

    def recv_down(self, timeout_wall_s: float | None) -> RawPacket | None:
        return self.downlink.get(timeout_wall_s)

    def tick(self, now_s: float) -> None:
        """Empty ack payloads (with the RSSI byte) when nothing else went down for a while."""
        hz = self.settings.radio_null_packet_hz
        if not self.attached or hz <= 0 or not lasted(now_s, self._last_down_s, 1.0 / hz):
            return
        with self._lock:
            rssi = abs(self.rssi_dbm) + self._rng.normal(0.0, 1.0)
        self.send_down(NULL_HEADER, bytes([NULL_RSSI_TAG, int(min(255, max(0, round(rssi))))]))

    def stats(self) -> LinkStats:
        now = self.clock.now()
        with self._lock:
            window = list(self._window)
        quality = 100.0 * sum(window) / len(window) if window else 100.0
        return LinkStats(
            up_sent=self.up_sent,
            up_lost=self.up_lost,
            down_sent=self.down_sent,
            down_lost=self.down_lost,
            quality_pct=quality,
            up=self.is_up(now),
            down_since_s=self.down_since(now),
        )
