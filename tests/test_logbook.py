"""The logbook's writer, reader and codec: a run written through RunWriter reads back equal,
a log cut off (or a process killed) mid-record loads up to its last whole record, and the
estimates.jsonl line shape that fit-weights reads stays as documented."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from groundstation.assembly import profile_copy, run_profile
from groundstation.bus import TelemetryBus
from groundstation.frames import PoseError
from groundstation.logbook import layout
from groundstation.logbook.codec import CodecError, decode, encode
from groundstation.logbook.reader import RunNotFoundError, list_runs, open_run, resolve_run
from groundstation.logbook.synthetic import synthetic_run
from groundstation.logbook.writer import RunWriter
from groundstation.profile import load_profile
from groundstation.records import (
    AttitudeSetpoint,
    CornerTrack,
    EstimateRecord,
    Event,
    Frame,
    FrameDetections,
    Land,
    PlannerTick,
    PositionSetpoint,
    PredictedQuad,
    StopMotors,
    VisionState,
)


def same(a, b) -> bool:
    """Structural equality that understands numpy arrays inside dataclasses and containers."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(
            same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)
        )
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(map(same, a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture
def profile():
    p = load_profile()
    p.logbook.frame_queue_max_frames = 100_000  # a test writes far faster than a camera
    p.logbook.keep_empty_frames_every = 1  # round trips compare every frame
    p.logbook.keep_detected_frames_every = 1
    return p


def write_run(directory: Path, profile, records, *, close=True, record_frames=True, **meta):
    writer = RunWriter(
        directory,
        profile_copy(profile),
        meta={"uri": "sim://", "simulated": True, "seed": 7, **meta},
        record_frames=record_frames,
    )
    writer.open()
    for record in records:
        writer.write(record)
    if close:
        writer.close({"outcome": "perched", "final_error_cm": 0.8})
    return writer


# ---- round trip --------------------------------------------------------------------------


def test_synthetic_run_reads_back_equal(tmp_path, profile):
    records = synthetic_run(with_frames=True, duration_s=4.0)
    writer = write_run(tmp_path, profile, records)
    run = open_run(writer.path)

    for cls in (FrameDetections, EstimateRecord, PlannerTick):
        expected = [r for r in records if type(r) is cls]
        got = list(run.records(cls))
        assert len(got) == len(expected) > 0
        assert all(same(a, b) for a, b in zip(got, expected)), cls.__name__
    for stream in ("phases", "telemetry", "events", "truth"):
        expected = [r for r in records if layout.STREAM_OF.get(type(r)) == stream]
        got = list(run.records(stream))
        assert len(got) == len(expected) > 0, stream
        assert all(same(a, b) for a, b in zip(got, expected)), stream

    frames = [r for r in records if type(r) is Frame]
    got_frames = list(run.frames())
    assert len(got_frames) == len(frames)
    for a, b in zip(got_frames, frames):
        assert (a.index, a.capture_time_s, a.source, a.truth) == (
            b.index,
            b.capture_time_s,
            b.source,
            b.truth,
        )
        assert a.image.dtype == b.image.dtype and np.array_equal(a.image, b.image)
    assert run.truncated == {} and run.problems == []


def test_folder_meta_profile_calibration_and_summary(tmp_path, profile):
    writer = write_run(tmp_path, profile, synthetic_run(duration_s=1.0))
    assert re.fullmatch(r"\d{4}-\d\d-\d\d_\d{6}_default", writer.path.name)
    run = open_run(writer.path)
    assert run.meta["uri"] == "sim://" and run.meta["simulated"] is True and run.meta["seed"] == 7
    assert run.meta["versions"]["numpy"] == np.__version__
    assert run.meta["start_time"].startswith(writer.path.name[:10])
    # The copied profile loads on its own and points at the copied calibration.
    copied = run_profile(run)
    assert copied.calibration_path == (writer.path / "calibration.yaml").resolve()
    assert (writer.path / "calibration.yaml").read_bytes() == profile.calibration_path.read_bytes()
    copy = copied.model_dump(exclude={"camera"})
    assert copy == profile.model_dump(exclude={"camera"})
    assert run.summary["outcome"] == "perched" and run.summary["final_error_cm"] == 0.8
    counts = run.summary["logbook"]["records"]
    assert counts["estimates"] == run.count("estimates") == 30
    assert (writer.path / "truth.jsonl").is_file()


def test_two_runs_in_the_same_second_get_distinct_folders(tmp_path, profile):
    a = RunWriter(tmp_path, profile_copy(profile), meta={}, record_frames=False, run_name="same")
    b = RunWriter(tmp_path, profile_copy(profile), meta={}, record_frames=False, run_name="same")
    assert a.open() != b.open()
    a.close({})
    b.close({})
    assert [r.name for r in list_runs(tmp_path)] == ["same", "same-2"]


def test_real_run_has_no_truth_stream(tmp_path, profile):
    writer = RunWriter(
        tmp_path, profile_copy(profile), meta={"simulated": False}, record_frames=False
    )
    writer.open()
    writer.close({})
    assert not (writer.path / "truth.jsonl").exists()
    assert not (writer.path / "frames").exists()


# ---- killed and truncated logs --------------------------------------------------------------


@pytest.mark.parametrize("keep_fraction", [0.02, 0.5, 0.98])
def test_log_cut_mid_record_loads_up_to_the_last_whole_record(tmp_path, profile, keep_fraction):
    records = synthetic_run(duration_s=2.0)
    writer = write_run(tmp_path, profile, records, close=False)
    writer._streams["estimates"].flush()
    path = writer.path / "estimates.jsonl"
    data = path.read_bytes()
    last_start = data.rstrip(b"\n").rfind(b"\n") + 1
    cut = last_start + max(1, int((len(data) - 1 - last_start) * keep_fraction))
    path.write_bytes(data[:cut])
    whole = data[:last_start].count(b"\n")

    run = open_run(writer.path)
    got = list(run.records("estimates"))
    expected = [r for r in records if type(r) is EstimateRecord][:whole]
    assert len(got) == whole and all(same(a, b) for a, b in zip(got, expected))
    assert run.truncated["estimates"].line == whole + 1
    assert run.truncated["estimates"].size_bytes == cut - last_start
    assert run.summary is None and not run.complete
    assert run.count("estimates") == whole
    # Other streams are untouched.
    assert "planner" not in run.truncated
    assert len(list(run.records("planner"))) == sum(type(r) is PlannerTick for r in records)


def test_a_last_line_that_only_lacks_its_newline_is_a_whole_record(tmp_path, profile):
    writer = write_run(tmp_path, profile, synthetic_run(duration_s=1.0), close=False)
    writer._streams["estimates"].flush()
    path = writer.path / "estimates.jsonl"
    path.write_bytes(path.read_bytes().rstrip(b"\n"))
    run = open_run(writer.path)
    assert "estimates" not in run.truncated
    assert len(list(run.records("estimates"))) == run.count("estimates") == 30


def test_corrupt_line_in_the_middle_is_skipped_and_reported(tmp_path, profile):
    writer = write_run(tmp_path, profile, synthetic_run(duration_s=1.0))
    path = writer.path / "planner.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    lines[3] = b'{"type": "PlannerTick", "time_s": oops}\n'
    lines[5] = b'{"type": "PlannerTick"}\n'  # valid JSON, missing required fields
    path.write_bytes(b"".join(lines))
    run = open_run(writer.path)
    got = list(run.records("planner"))
    assert len(got) == len(lines) - 2
    assert [(p.stream, p.line) for p in run.problems] == [("planner", 4), ("planner", 6)]
    assert "missing" in run.problems[1].reason


def test_missing_frame_file_is_skipped_not_fatal(tmp_path, profile):
    writer = write_run(tmp_path, profile, synthetic_run(duration_s=0.5, with_frames=True))
    first = json.loads((writer.path / "frames.jsonl").read_text().splitlines()[0])
    (writer.path / first["file"]).unlink()
    run = open_run(writer.path)
    assert len(list(run.frames())) == 14
    assert run.problems[0].stream == "frames" and "missing" in run.problems[0].reason


KILLED_WRITER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from groundstation.logbook.synthetic import synthetic_run
    from groundstation.assembly import profile_copy
    from groundstation.logbook.writer import RunWriter
    from groundstation.profile import load_profile

    records = synthetic_run(duration_s=60.0)
    writer = RunWriter(Path(sys.argv[1]), profile_copy(load_profile()), meta={"simulated": True},
                       record_frames=False, run_name="killed")
    writer.open()
    for n, record in enumerate(records, start=1):
        writer.write(record)
        if n == 2000:
            print("written", flush=True)
    print("done", flush=True)
    sys.stdin.readline()  # wait to be killed
    """
)


def test_a_killed_process_leaves_a_readable_log(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_WRITER, str(tmp_path)],
        stdout=subprocess.PIPE,
        stdin=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "written"
        os.kill(proc.pid, signal.SIGKILL)  # no close(), no summary, no flush at exit
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    run = open_run(tmp_path / "killed")
    assert run.summary is None
    total = sum(run.count(s) for s in run.streams())
    assert total >= 2000
    for stream in run.streams():  # every line that is there decodes
        assert len(list(run.records(stream))) == run.count(stream)
    assert [p for p in run.problems if p.stream not in run.truncated] == []
    assert [r.outcome for r in list_runs(tmp_path)] == ["incomplete"]


# ---- bus subscription and async run --------------------------------------------------------


async def test_non_coalescing_subscription_keeps_every_record_in_order():
    bus = TelemetryBus()
    everything = bus.subscribe(coalesce=False, max_events=10_000)
    newest = bus.subscribe()
    records = synthetic_run(duration_s=1.0)
    for r in records:
        bus.publish(r)
    got = [everything.get_nowait() for _ in range(everything.pending())]
    assert got == records and everything.dropped == 0
    assert newest.pending() < len(records) / 10  # the default still coalesces


async def test_non_coalescing_subscription_is_bounded_and_counts_drops():
    bus = TelemetryBus()
    sub = bus.subscribe(coalesce=False, max_events=50)
    records = synthetic_run(duration_s=1.0)
    for r in records:
        bus.publish(r)
    assert sub.pending() == 50 and sub.dropped == len(records) - 50
    assert [sub.get_nowait() for _ in range(50)] == records[-50:]


async def test_writer_run_logs_every_published_record_until_the_bus_closes(tmp_path, profile):
    bus = TelemetryBus()
    writer = RunWriter(
        tmp_path, profile_copy(profile), meta={"simulated": True}, record_frames=True
    )
    writer.open()
    sub = writer.subscribe(bus)
    records = synthetic_run(duration_s=2.0, with_frames=True)

    async def publish():
        for i, r in enumerate(records):
            bus.publish(r)
            if i % 50 == 0:
                await asyncio.sleep(0)
        bus.close()

    async with asyncio.TaskGroup() as tg:
        tg.create_task(writer.run(sub))
        tg.create_task(publish())
    writer.close({"outcome": "landed"})
    run = open_run(writer.path)
    written = sum(run.count(s) for s in run.streams() if s != "frames")
    assert written == sum(type(r) is not Frame for r in records)
    assert run.count("frames") == sum(type(r) is Frame for r in records)
    assert run.summary["logbook"]["bus_dropped"] == 0


async def test_cancelled_writer_task_still_writes_what_was_queued(tmp_path, profile):
    bus = TelemetryBus()
    writer = RunWriter(tmp_path, profile_copy(profile), meta={}, record_frames=False)
    writer.open()
    sub = writer.subscribe(bus)
    task = asyncio.create_task(writer.run(sub))
    await asyncio.sleep(0)
    for i in range(100):
        bus.publish(Event(float(i), "info", f"e{i}"))
    task.cancel()  # before it had a chance to run
    with pytest.raises(asyncio.CancelledError):
        await task
    bus.publish(Event(100.0, "warning", "run ended"))  # the safe exit publishes after the task
    writer.close({})
    texts = [e.text for e in open_run(writer.path).records("events")]
    assert texts == [f"e{i}" for i in range(100)] + ["run ended"]
    assert sub.closed


def test_write_never_raises_on_io_trouble(tmp_path, profile):
    writer = RunWriter(tmp_path, profile_copy(profile), meta={}, record_frames=False)
    writer.open()
    writer._streams["events"].close()  # the disk went away under the writer
    writer.write(Event(0.0, "info", "lost"))
    writer.write(Event(1.0, "info", "lost too"))
    writer.close({})
    stats = json.loads((writer.path / "summary.json").read_text())["logbook"]
    assert stats["write_errors"] >= 2 and "Event" in stats["first_error"]


# ---- codec and line shapes ---------------------------------------------------------------


@pytest.mark.parametrize(
    "command",
    [
        PositionSetpoint(1.0, 2.0, 3.0, 45.0),
        AttitudeSetpoint(0.0, 1.0, 2.0, 52000),
        StopMotors(),
        Land(0.0, 3.0),
        None,
    ],
    ids=lambda c: type(c).__name__,
)
def test_every_command_round_trips_with_its_type(command):
    tick = PlannerTick(1.0, "ascend", 0.5, 2, command, PoseError(1.0, -2.0, 30.0, 5.0), 0.02)
    data = json.loads(json.dumps(encode(tick)))
    assert same(decode(data), tick)
    if command is not None:
        assert data["command"]["type"] == type(command).__name__


def test_non_finite_numbers_and_forward_compatible_lines():
    est = EstimateRecord(3, 1.5, None, {}, PoseError(math.nan, 0.0, math.inf, 0.0))
    assert same(decode(json.loads(json.dumps(encode(est)))), est)
    data = encode(Event(1.0, "info", "x", {"arr": np.arange(3), "when": Path("/tmp")}))
    assert data["data"] == {"arr": [0, 1, 2], "when": "/tmp"}
    newer = {**encode(Event(1.0, "info", "x")), "added_later": 1}
    assert decode(newer) == Event(1.0, "info", "x")
    older = {"type": "FrameDetections", "frame_index": 1, "capture_time_s": 0.5, "measurements": []}
    assert decode(older).roll_deg is None
    with pytest.raises(CodecError, match="unknown record type"):
        decode({"type": "Nope"})


def test_estimates_line_shape_is_the_documented_one(tmp_path, profile):
    """fit-weights and scripts read estimates.jsonl directly: this shape is a contract."""
    writer = write_run(tmp_path, profile, synthetic_run(duration_s=7.0))
    lines = [
        json.loads(line) for line in (writer.path / "estimates.jsonl").read_text().splitlines()
    ]
    error_keys = {"x_cm", "y_cm", "z_cm", "psi_deg"}
    line = next(d for d in lines if d["stage"] == 2)
    assert set(line) == {
        "type",
        "frame_index",
        "capture_time_s",
        "stage",
        "tracks",
        "merged",
        "predicted_to_s",
        "truth",
    }
    assert line["type"] == "EstimateRecord"
    assert set(line["merged"]) == error_keys and set(line["truth"]) == error_keys
    assert set(line["tracks"]) == {"large", "small"}
    for track in line["tracks"].values():
        assert set(track) == {"marker", "status", "raw", "filtered", "missed_frames", "rejected"}
        assert track["status"] in ("measured", "coasting", "lost")
        for key in ("raw", "filtered"):
            assert track[key] is None or set(track[key]) == error_keys


def test_fit_weights_reads_a_logged_run(tmp_path, profile):
    fit = pytest.importorskip("groundstation.estimation.fit")
    records = synthetic_run(duration_s=6.0)
    writer = write_run(tmp_path, profile, records)
    samples, counts = fit.read_inputs([writer.path.parent])
    both = sum(
        1
        for r in records
        if type(r) is EstimateRecord
        and all(t.raw is not None for t in r.tracks.values())
        and r.truth is not None
    )
    assert len(samples) == both > 0 and counts == [(writer.path, both)]


# ---- finding runs -------------------------------------------------------------------------


def test_resolve_run_by_path_name_prefix_and_latest(tmp_path, profile):
    for name in ("2026-01-01_000000_a", "2026-01-02_000000_b", "2026-01-02_010000_c"):
        RunWriter(
            tmp_path, profile_copy(profile), meta={}, record_frames=False, run_name=name
        ).open()
    assert resolve_run("latest", tmp_path).name == "2026-01-02_010000_c"
    assert resolve_run("2026-01-01", tmp_path).name == "2026-01-01_000000_a"
    assert resolve_run(tmp_path / "2026-01-02_000000_b", "elsewhere").name == "2026-01-02_000000_b"
    with pytest.raises(RunNotFoundError, match="matches several"):
        resolve_run("2026-01-02", tmp_path)
    with pytest.raises(RunNotFoundError, match="latest: 2026-01-02_010000_c"):
        resolve_run("nope", tmp_path)


def test_preview_video_draws_each_processed_frame(tmp_path, profile):
    import cv2

    records = synthetic_run(duration_s=1.0, with_frames=True, image_shape=(120, 160, 3))
    writer = RunWriter(
        tmp_path, profile_copy(profile), meta={}, record_frames=False, record_video=True
    )
    writer.open()
    for r in records:
        writer.write(r)
    writer.close({})
    cap = cv2.VideoCapture(str(writer.path / "preview.mp4"))
    n = 0
    while True:
        ok, image = cap.read()
        if not ok:
            break
        n += 1
        assert image.shape == (120, 160, 3)
    cap.release()
    assert n == sum(type(r) is FrameDetections for r in records) == 30
    assert not (writer.path / "frames").exists()


def _frame(index: int) -> Frame:
    return Frame(np.full((4, 6), index, np.uint8), 10.0 + index / 30, index, "test")


def _dets(index: int, found: bool) -> FrameDetections:
    from groundstation.frames import PoseError
    from groundstation.records import MarkerMeasurement

    m = MarkerMeasurement(
        "large",
        "DICT_4X4_1000",
        997,
        np.zeros((4, 2)),
        np.zeros(3),
        np.array([0, 0, 0.5]),
        0.1,
        PoseError(1.0, 2.0, 30.0, 0.0),
        0.5,
        10.0 + index / 30,
    )
    return FrameDetections(index, 10.0 + index / 30, (m,) if found else ())


def test_frame_selector_keeps_detected_frames_and_one_in_n_empty_ones():
    from groundstation.logbook.writer import FrameSelector

    sel = FrameSelector(keep_empty_every=3, keep_detected_every=1)
    kept = []
    found = {1, 2, 6, 7, 8}
    for i in range(1, 13):
        kept += [f.index for f in sel.frame(_frame(i))]
        kept += [f.index for f in sel.detections(_dets(i, i in found))]
    # empty frames 3,4,5,9,10,11,12: the 1st, 4th and 7th of them are kept
    assert kept == [1, 2, 3, 6, 7, 8, 9, 12]
    assert sel.skipped_empty == 4 and sel.skipped_detected == 0


def test_frame_selector_keeps_frames_whose_detections_never_come():
    from groundstation.logbook.writer import FrameSelector

    sel = FrameSelector(keep_empty_every=100)
    assert sel.frame(_frame(1)) == [] and sel.frame(_frame(2)) == []
    # frame 1 was never processed (the pipeline skipped it): kept when frame 2 is judged
    assert [f.index for f in sel.detections(_dets(2, False))] == [1, 2]
    sel.frame(_frame(3))
    assert [f.index for f in sel.flush()] == [3]
    for i in range(4, 4 + FrameSelector.MAX_HELD + 2):
        out = sel.frame(_frame(i))
    assert [f.index for f in out] == [4 + 1]  # never more than MAX_HELD wait


def _state(index: int) -> VisionState:
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) * 100 + index / 3
    return VisionState(
        tracks=(CornerTrack("large", corners, corners * 0.01, 0),),
        predicted=(PredictedQuad("small", corners / 7),),
        search_credit_ms=index / 7,
        read_sigma_px={"small": 0.1 + index / 11},
    )


def test_vision_state_is_logged_only_where_a_measured_frame_is_not(tmp_path, profile):
    """Frames with a marker thinned to one in 3: the left-out ones carry vision's state, bit
    for bit; the kept ones and the empty ones carry none."""
    profile.logbook.keep_detected_frames_every = 3
    writer = RunWriter(tmp_path, profile_copy(profile), meta={}, record_frames=True, run_name="r")
    writer.open()
    for i in range(1, 13):
        if i != 11:  # frame 11 never reaches the writer: its image is not in the log either
            writer.write(_frame(i))
        writer.write(dataclasses.replace(_dets(i, i <= 11), vision_state=_state(i)))
    writer.close({})
    run = open_run(writer.path)
    assert [f.index for f in run.frames()] == [1, 4, 7, 10, 12]
    logged = {d.frame_index: d.vision_state for d in run.records(FrameDetections)}
    with_state = sorted(i for i, state in logged.items() if state is not None)
    assert with_state == [2, 3, 5, 6, 8, 9, 11]
    for i in with_state:
        got, want = logged[i], _state(i)
        assert got.search_credit_ms == want.search_credit_ms
        assert got.read_sigma_px == want.read_sigma_px
        assert np.array_equal(got.tracks[0].corners_px, want.tracks[0].corners_px)
        assert np.array_equal(got.tracks[0].velocity_px, want.tracks[0].velocity_px)
        assert np.array_equal(got.predicted[0].corners_px, want.predicted[0].corners_px)
    assert run.summary["logbook"]["frames_skipped_detected"] == 6


def test_writer_leaves_out_empty_frames_and_counts_them(tmp_path, profile):
    profile.logbook.keep_empty_frames_every = 4
    writer = RunWriter(tmp_path, profile_copy(profile), meta={}, record_frames=True, run_name="r")
    writer.open()
    for i in range(1, 21):
        writer.write(_frame(i))
        writer.write(_dets(i, i <= 5))
    writer.close({})
    run = open_run(writer.path)
    kept = [f.index for f in run.frames()]
    assert kept == [1, 2, 3, 4, 5, 6, 10, 14, 18]
    assert all(np.array_equal(f.image, _frame(f.index).image) for f in run.frames())
    lb = run.summary["logbook"]
    assert lb["frames_recorded"] == 9 and lb["frames_skipped_empty"] == 11
    assert lb["frames_dropped"] == 0


@pytest.mark.parametrize("color", ["grey", "as_captured"])
def test_a_colour_camera_is_stored_as_the_grey_image_vision_takes_unless_asked(
    tmp_path, profile, color
):
    from groundstation.assembly import build_writer
    from groundstation.vision.image import to_gray

    profile.logbook.directory = tmp_path
    profile.logbook.frame_color = color
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
    writer = build_writer(profile, {"simulated": False})
    writer.open()
    for i, image in enumerate(images, start=1):
        writer.write(Frame(image, 10.0 + i / 30, i, "usb"))
        writer.write(_dets(i, True))
    writer.close({})
    run = open_run(writer.path)
    assert run.meta["frame_color"] == color
    stored = [f.image for f in run.frames()]
    assert len(stored) == len(images)
    for got, image in zip(stored, images, strict=True):
        want = to_gray(image) if color == "grey" else image
        assert got.shape == want.shape and np.array_equal(got, want)
