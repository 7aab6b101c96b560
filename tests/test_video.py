"""Real frame sources: file and folder replays, capture stamps on the clock, newest-frame only,
lock-step replay, and errors that name the device or file."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from groundstation.clock import ScaledClock
from groundstation.video.capture import (
    DeviceSource,
    FileSource,
    FolderSource,
    open_source,
)
from groundstation.video.source import FrameSourceError


def _image(i: int, w: int = 64, h: int = 48) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, :, 1] = (i * 23) % 256
    cv2.putText(img, str(i), (4, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2)
    return img


def _write_video(path: Path, n: int, fps: float) -> None:
    fourcc = cv2.VideoWriter_fourcc(*"MJPG")
    writer = cv2.VideoWriter(str(path), fourcc, fps, (64, 48))
    assert writer.isOpened()
    for i in range(n):
        writer.write(_image(i))
    writer.release()


async def _drain(source, limit: int = 1000) -> list:
    frames, last = [], 0
    async with source:
        while len(frames) < limit:
            try:
                frame = await source.next_frame(last)
            except EOFError:
                break
            frames.append(frame)
            last = frame.index
    return frames


async def test_file_lockstep_replay_delivers_every_frame_at_the_file_rate(tmp_path):
    path = tmp_path / "clip.avi"
    _write_video(path, 12, fps=20.0)
    source = FileSource(path, realtime=False, clock=ScaledClock(1.0))
    frames = await _drain(source)
    assert [f.index for f in frames] == list(range(1, 13))
    gaps = np.diff([f.capture_time_s for f in frames])
    assert np.allclose(gaps, 1 / 20.0)
    assert frames[0].image.shape == (48, 64, 3)
    assert frames[0].source == "file:clip.avi"


async def test_file_realtime_replay_is_paced_on_the_clock(tmp_path):
    path = tmp_path / "clip.avi"
    _write_video(path, 10, fps=10.0)  # 1 s of video
    clock = ScaledClock(20.0)  # ...played in 1/20 s of wall time
    start = clock.now()
    frames = await _drain(FileSource(path, realtime=True, clock=clock))
    assert frames, "no frame delivered"
    # The last frame cannot be stamped before its place in the video, and the replay waited
    # for it on the clock (capture time never in the future of when it was delivered).
    assert clock.now() - start >= 0.9 - 1e-6
    times = [f.capture_time_s for f in frames]
    assert all(b > a for a, b in itertools.pairwise(times))


async def test_slow_consumer_only_sees_the_newest_frame(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(30):
        cv2.imwrite(str(folder / f"{i:04d}.png"), _image(i))
    clock = ScaledClock(10.0)
    source = FolderSource(folder, realtime=True, clock=clock, fps_hz=30.0)
    async with source:
        await clock.sleep(0.5)  # 15 frames pass while nobody reads
        frame = await source.next_frame(0)
        assert frame.index >= 10  # stale frames were dropped, not queued
        assert source.slot.frames_put >= frame.index


async def test_folder_uses_the_csv_sidecar_times(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    recorded = [100.0, 100.05, 100.2, 100.21]
    for i in range(4):
        cv2.imwrite(str(folder / f"{i}.png"), _image(i))
    (folder / "timestamps.csv").write_text(
        "file,capture_time_s\n" + "".join(f"{i}.png,{t}\n" for i, t in enumerate(recorded))
    )
    frames = await _drain(FolderSource(folder, realtime=False, clock=ScaledClock(1.0)))
    assert len(frames) == 4
    gaps = np.diff([f.capture_time_s for f in frames])
    assert np.allclose(gaps, np.diff(recorded))
    kept = await _drain(
        FolderSource(folder, realtime=False, clock=ScaledClock(1.0), keep_recorded_times=True)
    )
    assert [f.capture_time_s for f in kept] == recorded


async def test_folder_reads_a_logbook_frames_index_from_the_parent(tmp_path):
    run = tmp_path / "run"
    (run / "frames").mkdir(parents=True)
    lines = []
    for i in (1, 2, 3):
        rel = f"frames/{i:07d}.png"
        cv2.imwrite(str(run / rel), _image(i))
        lines.append(
            json.dumps({"type": "Frame", "index": i, "capture_time_s": 5.0 + i / 10, "file": rel})
        )
    (run / "frames.jsonl").write_text("\n".join(lines) + "\n")
    for path in (run, run / "frames"):
        frames = await _drain(FolderSource(path, realtime=False, clock=ScaledClock(1.0)))
        assert len(frames) == 3
        assert np.allclose(np.diff([f.capture_time_s for f in frames]), 0.1)
        assert int(frames[2].image[0, 0, 1]) == (3 * 23) % 256


async def test_folder_without_sidecar_is_spaced_at_the_frame_rate(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for name in ("b.png", "a.png", "c.jpg"):
        cv2.imwrite(str(folder / name), _image(len(name)))
    (folder / "notes.txt").write_text("not an image")
    source = FolderSource(folder, realtime=False, clock=ScaledClock(1.0), fps_hz=25.0)
    frames = await _drain(source)
    assert [p.name for p in source.files] == ["a.png", "b.png", "c.jpg"]
    assert np.allclose(np.diff([f.capture_time_s for f in frames]), 1 / 25.0)


def test_open_source_picks_by_spec(tmp_path):
    video = tmp_path / "x.avi"
    _write_video(video, 2, 10.0)
    folder = tmp_path / "f"
    folder.mkdir()
    assert isinstance(open_source("0"), DeviceSource)
    assert open_source("0").device == 0
    assert isinstance(open_source("/dev/video0"), DeviceSource)
    assert isinstance(open_source(str(video)), FileSource)
    assert isinstance(open_source(str(folder)), FolderSource)
    assert isinstance(open_source(str(tmp_path / "later") + "/"), FolderSource)
    with pytest.raises(FrameSourceError, match="simulator"):
        open_source("sim")
    with pytest.raises(FrameSourceError, match="nothing-here"):
        open_source(str(tmp_path / "nothing-here"))


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda p: DeviceSource("/dev/video97"), "/dev/video97"),
        (lambda p: FileSource(p / "missing.mp4"), "missing.mp4"),
        (lambda p: FolderSource(p / "nofolder"), "nofolder"),
    ],
)
async def test_bad_devices_and_files_name_themselves(tmp_path, make, needle):
    with pytest.raises(FrameSourceError, match=needle):
        async with make(tmp_path):
            pass


async def test_undecodable_file_and_image_are_named(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(FrameSourceError, match="junk.mp4"):
        await _drain(FileSource(junk, realtime=False))
    folder = tmp_path / "imgs"
    folder.mkdir()
    (folder / "0.png").write_bytes(b"not a png")
    with pytest.raises(FrameSourceError, match="0.png"):
        await _drain(FolderSource(folder, realtime=False))


async def test_missing_sidecar_file_is_reported(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), _image(0))
    (folder / "timestamps.csv").write_text("file,capture_time_s\n0.png,1.0\n1.png,1.1\n")
    with pytest.raises(FrameSourceError, match="1.png"):
        async with FolderSource(folder):
            pass


async def test_device_source_reads_through_opencv_and_stamps_the_clock(tmp_path):
    """The device path's read loop, exercised on a file through OpenCV's generic backend (no
    camera on CI): frames arrive, capture times are clock times minus the stated latency."""
    path = tmp_path / "cam.avi"
    _write_video(path, 5, 30.0)
    clock = ScaledClock(1.0)
    source = DeviceSource(
        str(path), clock=clock, latency_s=0.05, backend=cv2.CAP_ANY, max_failures=2
    )
    before = clock.now()
    async with source:
        frame = await source.next_frame(0)
        after = clock.now()
    assert frame.image.shape[:2] == (48, 64)
    assert before - 0.05 <= frame.capture_time_s <= after - 0.05
    assert source.actual_width_px == 64


async def test_device_that_stops_delivering_raises_a_named_error(tmp_path):
    path = tmp_path / "short.avi"
    _write_video(path, 2, 30.0)
    source = DeviceSource(str(path), clock=ScaledClock(20.0), backend=cv2.CAP_ANY, max_failures=3)
    with pytest.raises(FrameSourceError, match="short.avi.*3 reads in a row failed"):
        await _drain(source)
    assert source.frames_missed == 3
