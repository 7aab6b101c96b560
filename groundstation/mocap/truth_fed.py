"""A motion-capture system made of known truth: a dry run's drone seen as a real system sees it.

The composition layer hands over the simulator's true pose (a function of time) and the
target's pose; frames come at the capture rate, each ``latency`` old, with white noise on
position and attitude, and a seeded generator, so a dry run is repeatable. Nothing here knows
the simulator: any "true pose at time t" function will do (a test's scripted motion too).
"""

from __future__ import annotations

import math
from collections.abc import AsyncGenerator, Callable

import numpy as np

from groundstation.clock import Clock
from groundstation.frames import Pose, matrix_to_quaternion, rvec_to_matrix
from groundstation.mocap.source import BodyPose, MocapFrame

#: The true pose of the drone at a clock time.
PoseAt = Callable[[float], Pose]


class TruthFedSource:
    def __init__(
        self,
        pose_at: PoseAt,
        clock: Clock,
        *,
        drone_body: str,
        target: Pose | None = None,
        target_body: str = "target",
        rate_hz: float = 100.0,
        latency_s: float = 0.01,
        noise_m: float = 0.0005,
        noise_deg: float = 0.2,
        seed: int = 0,
    ) -> None:
        self.pose_at = pose_at
        self.clock = clock
        self.drone_body = drone_body
        self.target = target
        self.target_body = target_body
        self.period_s = 1.0 / rate_hz
        self.latency_s = latency_s
        self.noise_m = noise_m
        self.noise_rad = math.radians(noise_deg)
        self.rng = np.random.default_rng(seed)
        self._closed = False

    @property
    def name(self) -> str:
        return "simulated motion capture"

    def _seen(self, pose: Pose) -> BodyPose:
        p = pose.position_m + self.rng.normal(0.0, self.noise_m, 3)
        r = pose.rotation @ rvec_to_matrix(self.rng.normal(0.0, self.noise_rad, 3))
        x, y, z = (float(v) for v in p)
        return BodyPose((x, y, z), matrix_to_quaternion(r))

    async def frames(self) -> AsyncGenerator[MocapFrame, None]:
        next_s = self.clock.now()
        while not self._closed:
            captured_s = next_s
            arrives_s = captured_s + self.latency_s
            await self.clock.sleep(max(0.0, arrives_s - self.clock.now()))
            bodies = {self.drone_body: self._seen(self.pose_at(captured_s))}
            if self.target is not None:
                bodies[self.target_body] = self._seen(self.target)
            yield MocapFrame(captured_s, bodies)
            next_s = max(captured_s + self.period_s, self.clock.now() - self.latency_s)

    async def aclose(self) -> None:
        self._closed = True
