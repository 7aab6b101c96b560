"""SimCamera: frames rendered from the world's truth, with latency, blur, drops and freezes."""

from __future__ import annotations

import asyncio
import itertools
import threading

import cv2
import numpy as np
import pytest

from groundstation.frames import target_in_camera
from groundstation.profile import load_profile
from groundstation.records import Frame
from groundstation.sim import protocol as P
from groundstation.sim.camera import SimCamera
from groundstation.sim.settings import SimSettings
from groundstation.sim.world import SimWorld


def make(**sim) -> tuple[SimWorld, SimCamera]:
    profile = load_profile()
    sim = {"start_position_m": (0.03, -0.02, 1.2), "start_flying": True, **sim}
    settings = SimSettings(**sim)
    profile = profile.model_copy(update={"sim": settings})
    world = SimWorld.from_profile(profile)
    return world, SimCamera.from_profile(world, profile)


async def frames(cam: SimCamera, n: int, after: int = 0) -> list[Frame]:
    out, last = [], after
    for _ in range(n):
        f = await asyncio.wait_for(cam.next_frame(last), 5.0)
        out.append(f)
        last = f.index
    return out


def record_captures(cam: SimCamera) -> list[tuple[Frame, int, int]]:
    """Every frame the camera delivers (a slow consumer may miss some in the newest-frame slot),
    with the capture slots lost so far: skipped (rendering fell behind the clock on a loaded
    machine) and dropped (faults)."""
    produced: list[tuple[Frame, int, int]] = []
    put = cam.slot.put

    def spy(frame: Frame) -> None:
        produced.append((frame, cam.frames_skipped, cam.frames_dropped))
        put(frame)

    cam.slot.put = spy  # type: ignore[method-assign]
    return produced


def slots_between(produced: list[tuple[Frame, int, int]]) -> np.ndarray:
    """Capture slots from each delivered frame to the next: 1 + those skipped or dropped."""
    lost = [skipped + dropped for _, skipped, dropped in produced]
    return np.array([1 + b - a for a, b in itertools.pairwise(lost)])


async def test_frames_carry_the_truth_at_capture_time_and_arrive_late() -> None:
    world, cam = make(camera_latency_ms=60.0)
    produced = record_captures(cam)
    world.start()
    try:
        async with cam:
            got = []
            last = 0
            for _ in range(6):
                f = await asyncio.wait_for(cam.next_frame(last), 5.0)
                # The physics had simulated the capture time before the frame was rendered, so
                # the truth at that time is final (and still in the world's history now).
                got.append((f, world.clock.now(), world.true_error_at(f.capture_time_s)))
                last = f.index
    finally:
        world.stop()
    period = 1.0 / cam.frame_rate_hz
    for f, received_at, truth_then in got:
        assert f.image.shape == (480, 640) and f.image.dtype == np.uint8
        assert received_at - f.capture_time_s >= 0.06  # never earlier than the latency
        assert f.truth is not None
        assert f.truth.as_array() == pytest.approx(truth_then.as_array())
    # Captures sit on the frame-rate grid: one period apart, except where the renderer fell
    # behind the clock (a loaded machine) and skipped to the newest slot, each skip counted.
    assert [f.index for f, _, _ in produced] == list(range(1, len(produced) + 1))
    assert cam.frames_missed == 0
    stamps = [f.capture_time_s for f, _, _ in produced]
    assert np.diff(stamps) == pytest.approx(slots_between(produced) * period, abs=1e-6)
    assert [f.index for f, _, _ in got] == sorted({f.index for f, _, _ in got})
    # 1.2 m up, gear at +3.5 cm: the target is ~76.5 cm above the gear.
    last_truth = got[-1][0].truth
    assert last_truth is not None and last_truth.z_cm == pytest.approx(76.5, abs=1.0)


async def test_a_frame_waits_for_a_physics_thread_that_trails_the_clock() -> None:
    # The physics thread is descheduled (as on a loaded machine) while a capture slot falls
    # due: a frame must show, and carry the truth of, its capture time, not the last pose
    # computed before it, so the camera waits for the physics to get there.
    world, cam = make(camera_latency_ms=20.0)
    scheduled = threading.Event()
    scheduled.set()
    idle = world.link.uplink.wait_for_put

    def starved(timeout_wall_s: float) -> None:
        scheduled.wait(5.0)
        idle(timeout_wall_s)

    world.link.uplink.wait_for_put = starved  # type: ignore[method-assign]
    simulated_at_put: list[tuple[Frame, float]] = []
    put = cam.slot.put

    def spy(frame: Frame) -> None:
        simulated_at_put.append((frame, world.time_s))
        put(frame)

    cam.slot.put = spy  # type: ignore[method-assign]
    world.start()
    try:
        async with cam:
            before = await frames(cam, 2)
            scheduled.clear()
            await asyncio.sleep(0.02)  # the physics thread ends its batch and stops
            frozen_at_s = world.time_s
            # Keep it stopped until the camera holds a capture slot the physics has not reached,
            # due for delivery 50 ms ago.
            period = 1.0 / cam.frame_rate_hz
            async with asyncio.timeout(10.0):
                while True:
                    assert cam._next_capture_s is not None
                    pending_s = cam._next_capture_s - period
                    due_s = pending_s + cam.latency_s
                    if pending_s > frozen_at_s and world.clock.now() > due_s + 0.05:
                        break
                    await asyncio.sleep(0.005)
            scheduled.set()
            await frames(cam, 3, before[-1].index)
    finally:
        scheduled.set()
        world.stop()
    for f, simulated_s in simulated_at_put:
        assert simulated_s >= f.capture_time_s + cam.exposure_s / 2
        assert f.truth is not None
        assert f.truth.as_array() == pytest.approx(world.true_error_at(f.capture_time_s).as_array())
    # That slot was captured (once the physics got there).
    assert any(f.capture_time_s == pytest.approx(pending_s) for f, _ in simulated_at_put)


async def test_drop_and_freeze_on_demand() -> None:
    world, cam = make()
    produced = record_captures(cam)
    world.start()
    try:
        async with cam:
            before = (await frames(cam, 2))[-1]
            cam.drop_next(3)
            after_drop = await frames(cam, 3, before.index)
            cam.freeze_next(2)
            await frames(cam, 4, after_drop[-1].index)
    finally:
        world.stop()
    period = 1.0 / cam.frame_rate_hz
    assert [f.index for f, _, _ in produced] == list(range(1, len(produced) + 1))
    # Every capture slot is accounted for: delivered, skipped (a loaded machine) or dropped.
    stamps = [f.capture_time_s for f, _, _ in produced]
    assert np.diff(stamps) == pytest.approx(slots_between(produced) * period, abs=1e-6)
    # Three consecutive capture slots were dropped, between two delivered frames.
    assert cam.frames_dropped == 3 and cam.frames_missed == 3
    dropped = np.diff([d for _, _, d in produced])
    assert sorted(dropped.tolist())[-2:] == [0, 3]
    (gap,) = np.flatnonzero(dropped)
    assert produced[gap][0].index >= before.index
    # Two consecutive frames repeat the image before them, with fresh timestamps.
    images = [f for f, _, _ in produced]
    repeats = [
        i for i in range(1, len(images)) if np.array_equal(images[i].image, images[i - 1].image)
    ]
    assert len(repeats) == 2 and repeats[1] == repeats[0] + 1
    assert images[repeats[0]].index > after_drop[-1].index
    assert cam.frames_frozen == 2 and cam.frozen_indices == [images[i].index for i in repeats]
    assert all(images[i].capture_time_s > images[i - 1].capture_time_s for i in repeats)
    # Sensor noise makes every rendered frame differ from the one before.
    fresh = images[repeats[1] + 1]
    assert not np.array_equal(fresh.image, images[repeats[1]].image)


def test_drop_and_freeze_rates_and_bursts() -> None:
    _, cam = make(
        camera_drop_rate=0.2,
        camera_drop_burst_rate=0.02,
        camera_drop_burst_frames=6,
        camera_freeze_rate=0.05,
        camera_freeze_frames=3,
    )
    fates = [cam._fate() for _ in range(5000)]
    drops = np.array([f == "drop" for f in fates])
    # Independent 20 % plus bursts of ~6 started with 2 % per frame.
    assert 0.25 < drops.mean() < 0.40
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, drops.astype(int), 0])))[::2]
    assert runs.max() >= 8  # bursts make long runs that independent drops alone would not
    assert 0.05 < np.mean([f == "freeze" for f in fates]) < 0.2
    cam.set_faults(drop_rate=0.0, drop_burst_rate=0.0, freeze_rate=0.0)
    assert all(cam._fate() == "render" for _ in range(200))
    with pytest.raises(ValueError, match="drop_rate"):
        cam.set_faults(drop_rate=1.5)


def test_motion_blur_follows_image_motion() -> None:
    world, cam = make(start_position_m=(-1.0, -0.02, 1.2))
    world.advance(0.5)
    still = cam.motion_blur_px(world.time_s - 0.05)
    # Fly sideways at the velocity limit: 1.2 s later the tilt has settled and the drone passes
    # under the target (the blur formula below holds near the optical axis).
    for _ in range(60):
        world.send_crtp(P.Port.COMMANDER_GENERIC, 0, P.encode_position(3.0, -0.02, 1.2, 0.0))
        world.advance(0.02)
    moving = cam.motion_blur_px(world.time_s - 0.05)
    assert np.hypot(*still) < 0.3
    speed = abs(world.drone.body.vx)
    distance = world.settings.ceiling_height_m - 1.2 - 0.02
    expected = speed * cam.exposure_s * cam.calibration.fx / distance
    assert np.hypot(*moving) == pytest.approx(expected, rel=0.35)


def test_rendered_target_sits_where_the_true_pose_projects_it() -> None:
    world, cam = make(camera_noise_sigma=1.0)
    world.advance(0.5)
    t = world.time_s - 0.01
    image = cam.render_at(t)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_1000)
    corners, ids, _ = cv2.aruco.ArucoDetector(dictionary).detectMarkers(image)
    assert ids is not None and 997 in ids.ravel()
    found = corners[ids.ravel().tolist().index(997)].reshape(4, 2).mean(axis=0)
    _, t_ct = target_in_camera(world.pose_at(t), world.target_pose, cam.mount)
    expected = cam.calibration.project_points(t_ct.reshape(1, 3))[0]
    assert np.hypot(*(found - expected)) < 2.0
