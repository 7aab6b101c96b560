"""The bridge: a motion-capture system's view of the drone, to the drone and into the log.

For every frame with the drone's rigid body it
- forwards the pose to the drone's estimator through ``radio.extpos`` (at most
  ``send_rate_hz``; the firmware wants a steady feed, not every frame of a 300 Hz system),
- keeps a short history, so the truth at a camera frame's capture time can be looked up
  (:meth:`MocapBridge.error_at`: the error the camera should have measured, ``frames.true_error``
  from the drone's and the target's poses and the gear offset), and
- publishes ground truth (``SimTruth`` with ``source = mocap``) for the log, the plots and the
  dashboard, as the simulator does in a dry run.
A drone the system stops seeing for ``stale_s`` is a warning: its estimator dead-reckons and
drifts, which the planner's own state checks then see.
"""

from __future__ import annotations

import asyncio
import bisect
import math
from collections import deque
from collections.abc import AsyncGenerator, Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from groundstation.clock import Clock
from groundstation.frames import (
    Pose,
    PoseError,
    matrix_to_rpy,
    quaternion_to_matrix,
    true_error,
)
from groundstation.mocap.settings import MocapSettings
from groundstation.mocap.source import BodyPose, MocapError, MocapFrame, MocapSource
from groundstation.records import SimTruth
from groundstation.vocabulary import EventLevel, TruthSource

#: Ground truth is published at most this often (clock seconds), like the simulator's.
TRUTH_PERIOD_S = 0.02
#: A lookup may fall this far past the newest pose (clock seconds), then it has no truth.
LOOKUP_TOLERANCE_S = 0.05


class PoseSink(Protocol):
    """Where the drone's pose goes: ``radio.extpos``."""

    def send(
        self, position_m: Sequence[float], quaternion_xyzw: Sequence[float] | None = None
    ) -> bool: ...


EventSink = Callable[..., None]  # (level, text, **data), the pipeline's Events


@dataclass
class BridgeStats:
    frames: int = 0  # frames from the system
    without_drone: int = 0  # frames that did not have the drone's body (occluded, not finite)
    sent: int = 0  # poses the radio took
    not_sent: int = 0  # poses the radio refused (link down)
    stale_spells: int = 0  # times the drone went unseen for stale_s


class MocapBridge:
    def __init__(
        self,
        source: MocapSource,
        settings: MocapSettings,
        gear_b_m: Sequence[float],
        clock: Clock,
        sink: PoseSink,
        *,
        target_body: str | None = None,
        fixed_target: Pose | None = None,
    ) -> None:
        self.source = source
        self.settings = settings
        self.gear_b_m = np.asarray(gear_b_m, float).reshape(3)
        self.clock = clock
        self.sink = sink
        self.target_body = target_body
        self.target: Pose | None = fixed_target
        self.stats = BridgeStats()
        self._times_s: deque[float] = deque()
        self._poses: deque[Pose] = deque()
        self._last_sent_s = -math.inf
        self._last_truth_s = -math.inf
        self._last_seen_s: float | None = None
        self._stale = False
        self._started_s = clock.now()
        self._streaming = asyncio.Event()  # set once a pose has reached the drone

    @property
    def has_truth(self) -> bool:
        """A target pose is known (fixed, or seen), so there is an error to compare with."""
        return self.target is not None

    # ---- the task -------------------------------------------------------------------------

    async def run(self, publish: Callable[[Any], None], event: EventSink) -> None:
        """Read the system until cancelled (or until it fails: a ``MocapError`` propagates)."""
        s = self.settings
        event(EventLevel.INFO, f"motion capture: {self.source.name}, drone body {s.drone_body!r}")
        if self.target is None and self.target_body is None:
            event(
                EventLevel.WARNING,
                "motion capture: no target pose (mocap.target_body or target_position_m): "
                "the drone's pose is streamed, no ground truth is logged",
            )
        self._started_s = self.clock.now()
        frames = self.source.frames()
        wait_s = s.stale_s / self.clock.scale  # asyncio waits in wall seconds
        # The next frame is awaited in a task that outlives each wait: a timeout must not
        # cancel the source's generator (that would end it).
        pending: asyncio.Task[MocapFrame | None] | None = None
        try:
            while True:
                if pending is None:
                    pending = asyncio.create_task(_next(frames), name="mocap-next-frame")
                done, _ = await asyncio.wait({pending}, timeout=wait_s)
                if not done:
                    self._check_stale(event)
                    continue
                finished, pending = pending, None
                frame = finished.result()  # a failed system raises here
                if frame is None:
                    event(EventLevel.WARNING, f"motion capture: {self.source.name} ended")
                    return
                self.on_frame(frame, publish, event)
        finally:
            if pending is not None:
                pending.cancel()
                await asyncio.gather(pending, return_exceptions=True)
            await frames.aclose()
            await self.source.aclose()

    async def wait_streaming(self) -> None:
        """Return once a pose of the drone has reached it (the radio took it); a
        ``MocapError`` after ``mocap.arm_wait_s`` without one. Awaited before arming."""
        wait_s = self.settings.arm_wait_s
        try:
            async with asyncio.timeout(wait_s / self.clock.scale):
                await self._streaming.wait()
        except TimeoutError:
            seen = "never seen" if self._last_seen_s is None else "seen, but the radio took none"
            raise MocapError(
                f"motion capture ({self.source.name}): no pose of drone body "
                f"{self.settings.drone_body!r} reached the drone within mocap.arm_wait_s = "
                f"{wait_s:g} s ({seen}; {self.stats.frames} frames): no take-off"
            ) from None

    def on_frame(self, frame: MocapFrame, publish: Callable[[Any], None], event: EventSink) -> None:
        s = self.settings
        self.stats.frames += 1
        if self.target_body is not None:
            seen = frame.bodies.get(self.target_body)
            if seen is not None and seen.finite:
                self.target = _pose(seen)
        drone = frame.bodies.get(s.drone_body)
        if drone is None or not drone.finite:
            self.stats.without_drone += 1
            self._check_stale(event)
            return
        pose = _pose(drone)
        self._remember(frame.time_s, pose)
        if self._stale:
            self._stale = False
            last_s = self._last_seen_s
            gap_s = frame.time_s - last_s if last_s is not None else 0.0
            event(EventLevel.INFO, f"motion capture sees the drone again after {gap_s:.2f} s")
        self._last_seen_s = frame.time_s
        if frame.time_s - self._last_sent_s >= 1.0 / s.send_rate_hz - 1e-6:  # capture times
            quat = drone.quaternion_xyzw if s.send_orientation else None
            if self.sink.send(drone.position_m, quat):
                self.stats.sent += 1
                self._last_sent_s = frame.time_s
                self._streaming.set()
            else:
                self.stats.not_sent += 1
        if self.target is not None and frame.time_s - self._last_truth_s >= TRUTH_PERIOD_S - 1e-6:
            self._last_truth_s = frame.time_s
            publish(self._truth(frame.time_s, pose, self.target))

    def _check_stale(self, event: EventSink) -> None:
        last = self._last_seen_s
        now_s = self.clock.now()
        if self._stale or (last is not None and now_s - last < self.settings.stale_s):
            return
        if last is None and now_s - self._started_s < self.settings.stale_s:
            return
        self._stale = True
        self.stats.stale_spells += 1
        unseen = "never seen" if last is None else f"unseen for {now_s - last:.2f} s"
        event(
            EventLevel.WARNING,
            f"motion capture: drone body {self.settings.drone_body!r} {unseen}: its estimator "
            "dead-reckons",
        )

    # ---- truth ----------------------------------------------------------------------------

    def _remember(self, t_s: float, pose: Pose) -> None:
        if self._times_s and t_s <= self._times_s[-1]:
            return  # out of order or repeated: the history stays sorted
        self._times_s.append(t_s)
        self._poses.append(pose)
        while self._times_s and self._times_s[0] < t_s - self.settings.history_s:
            self._times_s.popleft()
            self._poses.popleft()

    def pose_at(self, t_s: float) -> Pose | None:
        """The drone's pose at clock time ``t_s`` from the history (None: not covered)."""
        times = self._times_s
        if not times or t_s < times[0] or t_s > times[-1] + LOOKUP_TOLERANCE_S:
            return None
        i = bisect.bisect_left(times, t_s)
        if i >= len(times):
            return self._poses[-1]
        if i == 0 or times[i] == t_s:
            return self._poses[i]
        t0, t1 = times[i - 1], times[i]
        w = (t_s - t0) / (t1 - t0)
        a, b = self._poses[i - 1], self._poses[i]
        nearer = a if w < 0.5 else b  # attitude: the nearer capture (<= half a period off)
        return Pose(a.position_m + w * (b.position_m - a.position_m), nearer.rotation)

    def error_at(self, t_s: float) -> PoseError | None:
        """The true drone-to-target error at clock time ``t_s`` (None without one)."""
        pose = self.pose_at(t_s)
        if pose is None or self.target is None:
            return None
        return true_error(pose, self.target, self.gear_b_m)

    def _truth(self, t_s: float, pose: Pose, target: Pose) -> SimTruth:
        roll, pitch, yaw = matrix_to_rpy(pose.rotation)
        x, y, z = (float(v) for v in pose.position_m)
        return SimTruth(
            t_s,
            x,
            y,
            z,
            roll,
            pitch,
            yaw,
            error=true_error(pose, target, self.gear_b_m),
            attached=False,  # a motion-capture system cannot tell
            crashed=False,
            source=TruthSource.MOCAP,
        )


async def _next(frames: AsyncGenerator[MocapFrame, None]) -> MocapFrame | None:
    """The next frame, or None when the source has ended."""
    try:
        return await anext(frames)
    except StopAsyncIteration:
        return None


def _pose(body: BodyPose) -> Pose:
    return Pose(np.array(body.position_m, float), quaternion_to_matrix(*body.quaternion_xyzw))
