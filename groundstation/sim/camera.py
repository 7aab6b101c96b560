"""SimCamera: the upward FPV camera of the simulated drone, behind the real FrameSource API.

Frames are captured at ``frame_rate_hz`` in clock time from the world's true pose history and
delivered ``latency_ms`` later (the FPV transmitter, receiver and grabber), rendered by
``vision.render.SyntheticCamera`` with sensor noise, optical blur and motion blur computed from
how far the target moves in the image during the exposure. Each frame carries
``frame.truth``: the true drone-to-target ``PoseError`` at its capture time.

Faults, from ``SimSettings`` or at runtime: independent drops, bursts of drops (the analog link
breaking up), and frozen frames (the grabber repeating the last image with a fresh timestamp,
so the truth of a frozen frame is the truth *now*, not of what it shows).
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any

import numpy as np

from groundstation.clock import Clock
from groundstation.frames import CameraMount, target_in_camera
from groundstation.records import Frame
from groundstation.video.source import FrameSource

if TYPE_CHECKING:
    from groundstation.sim.world import SimWorld
    from groundstation.vision.calibration import CameraCalibration
    from groundstation.vision.render import SyntheticCamera
    from groundstation.vision.target import NestedTarget

# How often a capture waiting for the physics thread looks again (wall seconds).
PHYSICS_POLL_S = 0.001


class SimCamera(FrameSource):
    name = "sim"

    def __init__(
        self,
        world: SimWorld,
        calibration: CameraCalibration,
        target: NestedTarget,
        mount: CameraMount | None = None,
        *,
        frame_rate_hz: float = 30.0,
        latency_ms: float | None = None,
        noise_sigma: float | None = None,
        blur_sigma_px: float | None = None,
        exposure_s: float | None = None,
        exposure_gain: float | None = None,
        drop_rate: float | None = None,
        drop_burst_rate: float | None = None,
        drop_burst_frames: int | None = None,
        freeze_rate: float | None = None,
        freeze_frames: int | None = None,
        clock: Clock | None = None,
        rng: np.random.Generator | None = None,
    ):
        super().__init__(clock or world.clock)
        s = world.settings

        def pick(value: Any, default: Any) -> Any:
            return default if value is None else value

        if frame_rate_hz <= 0:
            raise ValueError(f"frame_rate_hz must be > 0, got {frame_rate_hz}")
        self.world = world
        self.calibration = calibration
        self.target = target
        self.mount = mount if mount is not None else world.geometry.mount
        self.frame_rate_hz = float(frame_rate_hz)
        self.latency_s = pick(latency_ms, s.camera_latency_ms) / 1000.0
        self.noise_sigma = pick(noise_sigma, s.camera_noise_sigma)
        self.blur_sigma_px = pick(blur_sigma_px, s.camera_blur_sigma_px)
        self.exposure_s = pick(exposure_s, s.camera_exposure_s)
        self.exposure_gain = pick(exposure_gain, s.camera_exposure_gain)
        self._lock = threading.Lock()
        self.drop_rate = pick(drop_rate, s.camera_drop_rate)
        self.drop_burst_rate = pick(drop_burst_rate, s.camera_drop_burst_rate)
        self.drop_burst_frames = pick(drop_burst_frames, s.camera_drop_burst_frames)
        self.freeze_rate = pick(freeze_rate, s.camera_freeze_rate)
        self.freeze_frames = pick(freeze_frames, s.camera_freeze_frames)
        self._rng = rng if rng is not None else world.rng_camera
        self._drop_left = 0
        self._freeze_left = 0
        self._renderer: SyntheticCamera | None = None
        self._last_image: np.ndarray | None = None
        self._next_capture_s: float | None = None
        self.frames_dropped = 0
        self.frames_frozen = 0
        self.frames_skipped = 0  # capture slots lost because rendering fell behind the clock
        self.frozen_indices: list[int] = []

    @classmethod
    def from_profile(cls, world: SimWorld, profile: Any, **overrides: Any) -> SimCamera:
        """For scripts and tests (the composition layer builds its own); ``profile`` is any
        object with a profile's camera, target and calibration_path (sim never imports it)."""
        # Scripts' convenience only: the composition layer builds the camera from its parts.
        from groundstation.vision.calibration import load_calibration
        from groundstation.vision.target import NestedTarget

        kwargs: dict[str, Any] = {"frame_rate_hz": profile.camera.frame_rate_hz}
        kwargs.update(overrides)
        return cls(
            world,
            load_calibration(profile.calibration_path),
            NestedTarget.from_settings(profile.target),
            world.geometry.mount,
            **kwargs,
        )

    # ---- runtime faults ------------------------------------------------------------------

    def drop_next(self, frames: int) -> None:
        """Drop the next ``frames`` frames (a burst on demand)."""
        with self._lock:
            self._drop_left = max(self._drop_left, int(frames))

    def freeze_next(self, frames: int) -> None:
        """Repeat the last image for the next ``frames`` frames."""
        with self._lock:
            self._freeze_left = max(self._freeze_left, int(frames))

    def set_faults(
        self,
        *,
        drop_rate: float | None = None,
        drop_burst_rate: float | None = None,
        drop_burst_frames: int | None = None,
        freeze_rate: float | None = None,
        freeze_frames: int | None = None,
        latency_ms: float | None = None,
        noise_sigma: float | None = None,
    ) -> None:
        for name, value in (
            ("drop_rate", drop_rate),
            ("drop_burst_rate", drop_burst_rate),
            ("freeze_rate", freeze_rate),
        ):
            if value is not None and not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value}")
        with self._lock:
            if drop_rate is not None:
                self.drop_rate = drop_rate
            if drop_burst_rate is not None:
                self.drop_burst_rate = drop_burst_rate
            if drop_burst_frames is not None:
                self.drop_burst_frames = max(1, int(drop_burst_frames))
            if freeze_rate is not None:
                self.freeze_rate = freeze_rate
            if freeze_frames is not None:
                self.freeze_frames = max(1, int(freeze_frames))
            if latency_ms is not None:
                self.latency_s = max(0.0, latency_ms) / 1000.0
            if noise_sigma is not None:
                self.noise_sigma = max(0.0, noise_sigma)

    # ---- FrameSource ----------------------------------------------------------------------

    def _open(self) -> None:
        # The renderer's compiled kernels load when the camera opens, not when sim is imported.
        from groundstation.vision.render import SyntheticCamera

        if self._renderer is None:
            self._renderer = SyntheticCamera(
                self.calibration,
                self.target,
                self.mount,
                noise_seed=int(self._rng.integers(1 << 31)),
            )
        self._next_capture_s = self.clock.now()

    def _fate(self) -> str:
        """'drop', 'freeze' or 'render' for the next capture slot."""
        r = self._rng
        with self._lock:
            if self._drop_left > 0:
                self._drop_left -= 1
                return "drop"
            if self.drop_burst_rate > 0 and r.random() < self.drop_burst_rate:
                self._drop_left = int(r.geometric(1.0 / self.drop_burst_frames)) - 1
                return "drop"
            if self.drop_rate > 0 and r.random() < self.drop_rate:
                return "drop"
            if self._freeze_left > 0:
                self._freeze_left -= 1
                return "freeze"
            if self.freeze_rate > 0 and r.random() < self.freeze_rate:
                self._freeze_left = int(r.geometric(1.0 / self.freeze_frames)) - 1
                return "freeze"
        return "render"

    def _grab(self) -> tuple[np.ndarray, float] | None:
        period = 1.0 / self.frame_rate_hz
        while not self._stop.is_set():
            assert self._next_capture_s is not None
            # Rendering slower than the clock: jump to the newest slot already due for delivery
            # instead of lagging further behind; the slots passed over are counted.
            behind = self.clock.now() - self.latency_s - self._next_capture_s
            if behind >= period:
                skipped = int(behind / period)
                self._next_capture_s += skipped * period
                self.frames_skipped += skipped
            t_capture = self._next_capture_s
            self._next_capture_s += period
            if not self._wait_until(t_capture + self.latency_s, t_capture + self.exposure_s / 2):
                return None
            fate = self._fate()
            if fate == "drop":
                self.frames_dropped += 1
                self.frames_missed += 1
                continue
            if fate == "freeze" and self._last_image is not None:
                self.frames_frozen += 1
                self.frozen_indices.append(self._index + 1)
                return self._last_image, t_capture
            image = self.render_at(t_capture)
            self._last_image = image
            return image, t_capture
        return None

    def _wait_until(self, deliver_at_s: float, simulated_until_s: float) -> bool:
        """Block until clock time ``deliver_at_s`` and until the running world's physics has
        simulated ``simulated_until_s`` (a loaded physics thread may trail the clock: a frame
        must show, and carry the truth of, its capture time, never the last pose computed
        before it). False if the camera was stopped meanwhile."""
        scale = max(float(getattr(self.clock, "scale", 1.0)), 1e-9)
        while True:
            wait_s = (deliver_at_s - self.clock.now()) / scale
            if wait_s <= 0:
                break
            if self._stop.wait(max(wait_s, PHYSICS_POLL_S / 10)):
                return False
        world = self.world
        while world.running and world.time_s < simulated_until_s:
            if self._stop.wait(PHYSICS_POLL_S):
                return False
        return not self._stop.is_set()

    def _make_frame(self, image: np.ndarray, capture_time_s: float) -> Frame:
        return Frame(
            image=image,
            capture_time_s=capture_time_s,
            index=self._index,
            source=self.name,
            truth=self.world.true_error_at(capture_time_s),
        )

    # ---- rendering ------------------------------------------------------------------------

    def motion_blur_px(self, t_s: float) -> tuple[float, float]:
        """How far the target centre moves in the image during the exposure around ``t_s``."""
        if self.exposure_s <= 0:
            return (0.0, 0.0)
        half = self.exposure_s / 2.0
        a = self._target_centre_px(t_s - half)
        b = self._target_centre_px(t_s + half)
        d = b - a
        if not np.all(np.isfinite(d)):
            return (0.0, 0.0)
        return (float(d[0]), float(d[1]))

    def _target_centre_px(self, t_s: float) -> np.ndarray:
        _, t_ct = target_in_camera(self.world.pose_at(t_s), self.world.target_pose, self.mount)
        centre_px: np.ndarray = self.calibration.project_points(t_ct.reshape(1, 3))[0]
        return centre_px

    def render_at(self, t_s: float) -> np.ndarray:
        """The image the camera integrates around clock time ``t_s`` (also usable directly)."""
        if self._renderer is None:
            self._open()
        assert self._renderer is not None
        return self._renderer.render(
            self.world.pose_at(t_s),
            self.world.target_pose,
            rng=self._rng,
            noise_sigma=self.noise_sigma,
            blur_sigma_px=self.blur_sigma_px,
            motion_blur_px=self.motion_blur_px(t_s),
            exposure_gain=self.exposure_gain,
        )
