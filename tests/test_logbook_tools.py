"""The tools on top of a run folder: ``logs list/show``, ``plot``, ``export --mcap/--mp4``."""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from groundstation.assembly import profile_copy
from groundstation.cli import main
from groundstation.logbook.export_mcap import ANNOTATION_TOPIC, IMAGE_TOPIC, export_mcap
from groundstation.logbook.plots import plot_run
from groundstation.logbook.reader import open_run
from groundstation.logbook.synthetic import synthetic_run
from groundstation.logbook.writer import RunWriter
from groundstation.profile import load_profile
from groundstation.records import DroneState, EstimateRecord, FrameDetections, PhaseChange


def _write(directory: Path, records, name: str, *, close: bool = True, simulated: bool = True):
    profile = load_profile()
    profile.logbook.frame_queue_max_frames = 100_000
    profile.logbook.keep_empty_frames_every = 1  # these tests count every frame
    profile.logbook.keep_detected_frames_every = 1
    writer = RunWriter(
        directory,
        profile_copy(profile),
        meta={"simulated": simulated, "uri": "sim://", "seed": 3},
        record_frames=True,
        run_name=name,
    )
    writer.open()
    for r in records:
        writer.write(r)
    if close:
        writer.close({"outcome": "perched", "duration_s": 10.0})
    return writer.path


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("logs")
    _write(
        directory,
        synthetic_run(with_frames=True, image_shape=(60, 80, 3)),
        "2026-01-01_120000_full",
    )
    _write(directory, synthetic_run(duration_s=2.0), "2026-01-02_120000_killed", close=False)
    return directory


# ---- logs list / show --------------------------------------------------------------------


def test_logs_list_shows_every_run_with_its_outcome(logs, capsys):
    assert main(["logs", "list", "--logs-dir", str(logs)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["RUN", "START", "PROFILE", "MODE", "OUTCOME", "DURATION", "FRAMES"]
    full = next(line for line in out if "_full" in line).split()
    killed = next(line for line in out if "_killed" in line).split()
    assert full[-5:] == ["sim", "perched", "10.0", "s", "300"]
    assert "incomplete" in killed
    assert out[-1] == f"2 run(s) in {logs}"


def test_logs_show_summarises_streams_phases_and_events(logs, capsys):
    assert main(["logs", "show", "2026-01-01", "--logs-dir", str(logs)]) == 0
    out = capsys.readouterr().out
    assert "summary  outcome=perched" in out
    assert "estimates.jsonl 300" in out and "frames.jsonl 300" in out
    assert "  9.60 s  completion" in out
    assert "warning frame burst dropped" in out
    assert "merged vs truth RMS" in out


def test_logs_show_reports_a_truncated_stream(logs, capsys):
    path = logs / "2026-01-02_120000_killed" / "planner.jsonl"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 20])
    assert main(["logs", "show", "latest", "--logs-dir", str(logs)]) == 0
    out = capsys.readouterr().out
    assert "summary  none: the run did not close" in out
    assert "TRUNCATED planner.jsonl line 100" in out and "planner.jsonl 99" in out


def test_logs_show_unknown_run_is_a_clear_error(logs, capsys):
    assert main(["logs", "show", "nope", "--logs-dir", str(logs)]) == 2
    assert "no run 'nope'" in capsys.readouterr().err


# ---- plots ------------------------------------------------------------------------------


def _assert_real_figure(path: Path) -> None:
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 400 and image.shape[1] > 700
    ink = (image < 200).any(axis=2).mean()  # fraction of pixels that are not background
    assert 0.01 < ink < 0.6, f"{path.name} looks empty or solid ({ink:.3f})"


def test_plot_writes_every_figure_with_content(logs, tmp_path, capsys):
    out = tmp_path / "plots"
    assert main(["plot", "2026-01-01_120000_full", "--logs-dir", str(logs), "--out", str(out)]) == 0
    written = sorted(p.name for p in out.glob("*.png"))
    assert written == sorted(
        [
            "errors_large.png",
            "errors_small.png",
            "merged.png",
            "stage.png",
            "trajectory.png",
            "phases.png",
        ]
    )
    assert capsys.readouterr().out.count(".png") == 6
    for path in out.glob("*.png"):
        _assert_real_figure(path)


def test_plot_of_a_run_without_estimates_draws_only_the_timeline(tmp_path):
    records = [
        r
        for r in synthetic_run(duration_s=3.0, simulated=False)
        if isinstance(r, (PhaseChange, DroneState))
    ]
    run = open_run(_write(tmp_path, records, "bare", simulated=False))
    written = plot_run(run, tmp_path / "plots")
    assert [p.name for p in written] == ["phases.png"]
    _assert_real_figure(written[0])


def test_plot_with_one_marker_profile_data(tmp_path):
    """A log whose estimates carry one track only gives one errors_ figure."""
    from dataclasses import replace

    records = []
    for r in synthetic_run(duration_s=4.0):
        if isinstance(r, EstimateRecord):
            r = replace(r, tracks={"large": r.tracks["large"]})
        records.append(r)
    written = plot_run(open_run(_write(tmp_path, records, "one")), tmp_path / "plots")
    assert [p.name for p in written] == [
        "errors_large.png",
        "merged.png",
        "stage.png",
        "trajectory.png",
        "phases.png",
    ]


# ---- MCAP and MP4 export ----------------------------------------------------------------


def test_mcap_export_has_the_expected_channels_and_counts(logs, tmp_path):
    from mcap.reader import make_reader

    run = open_run(logs / "2026-01-01_120000_full")
    target = tmp_path / "run.mcap"
    counts = export_mcap(run, target)
    expected = {
        "/detections": run.count("detections"),
        "/estimates": run.count("estimates"),
        "/planner": run.count("planner"),
        "/phases": run.count("phases"),
        "/events": run.count("events"),
        "/truth": run.count("truth"),
        IMAGE_TOPIC: run.count("frames"),
        ANNOTATION_TOPIC: run.count("detections"),
        "/telemetry/drone_state": 200,
        "/telemetry/battery_state": 200,
        "/telemetry/supervisor_state": 200,
        "/telemetry/link_state": 200,
        # The 3-D panel: drone frames and target poses (foxglove_schemas).
        "/tf/drone": 200,
        "/tf/drone_truth": run.count("truth"),
        "/target/truth": run.count("truth"),
    }
    merged = [e for e in run.records("estimates") if e.merged is not None]
    first_state = next(
        r.time_s for r in run.records("telemetry") if type(r).__name__ == "DroneState"
    )
    expected["/target/estimate"] = sum(e.capture_time_s >= first_state for e in merged)
    assert counts == expected
    with open(target, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        by_topic = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
        assert by_topic == expected
        schemas = {
            summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id]
            for c in summary.channels
        }
        assert schemas[IMAGE_TOPIC].name == "foxglove.CompressedImage"
        assert schemas[ANNOTATION_TOPIC].name == "foxglove.ImageAnnotations"
        assert schemas["/tf/drone"].name == "foxglove.FrameTransform"
        assert schemas["/target/estimate"].name == "foxglove.PoseInFrame"
        assert all(s.encoding == "jsonschema" for s in schemas.values())
        for _, channel, message in reader.iter_messages(topics=["/tf/drone", "/target/truth"]):
            msg = json.loads(message.data)
            q = msg["rotation"] if channel.topic == "/tf/drone" else msg["pose"]["orientation"]
            assert abs(math.hypot(*q.values()) - 1.0) < 1e-9
            if channel.topic == "/tf/drone":
                assert (msg["parent_frame_id"], msg["child_frame_id"]) == ("world", "drone")
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        first_frame = next(run.frame_entries())
        times = []
        for schema, channel, message in reader.iter_messages(topics=[IMAGE_TOPIC, "/estimates"]):
            msg = json.loads(message.data)  # strict JSON (NaN would not parse in Foxglove)
            times.append(message.log_time)
            if channel.topic == IMAGE_TOPIC and len(times) == 1:
                png = base64.b64decode(msg["data"])
                assert png == (run.path / first_frame["file"]).read_bytes()
                assert msg["format"] == "png" and msg["frame_id"] == "camera"
            if channel.topic == "/estimates":
                assert set(msg) >= {"frame_index", "stage", "tracks", "merged", "truth"}
        assert times == sorted(times)
        assert {a.name for a in reader.iter_attachments()} == {"profile.toml", "calibration.yaml"}
        assert {m.name for m in reader.iter_metadata()} == {"meta", "summary"}


def test_mcap_annotations_carry_the_marker_corners(logs, tmp_path):
    from mcap.reader import make_reader

    run = open_run(logs / "2026-01-01_120000_full")
    export_mcap(run, tmp_path / "a.mcap", images=False)
    dets = {d.capture_time_s: d for d in run.records(FrameDetections)}
    with open(tmp_path / "a.mcap", "rb") as fh:
        reader = make_reader(fh)
        assert IMAGE_TOPIC not in {c.topic for c in reader.get_summary().channels.values()}
        for _, _, message in reader.iter_messages(topics=[ANNOTATION_TOPIC]):
            msg = json.loads(message.data)
            if msg["points"]:
                break
    corners = [[p["x"], p["y"]] for p in msg["points"][0]["points"]]
    assert msg["points"][0]["type"] == 2  # LINE_LOOP
    assert any(np.allclose(corners, m.corners_px) for d in dets.values() for m in d.measurements)


def test_export_command_writes_mcap_and_mp4(logs, tmp_path, capsys):
    mcap_path, mp4_path = tmp_path / "x.mcap", tmp_path / "x.mp4"
    assert (
        main(
            [
                "export",
                "2026-01-01",
                "--logs-dir",
                str(logs),
                "--mcap",
                str(mcap_path),
                "--mp4",
                str(mp4_path),
            ]
        )
        == 0
    )
    assert "16 topics" in capsys.readouterr().out
    cap = cv2.VideoCapture(str(mp4_path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == 300
    assert main(["export", "2026-01-01", "--logs-dir", str(logs)]) == 2


@pytest.mark.parametrize(
    "target_yaw_deg, drone_yaw_deg", [(0.0, 0.0), (40.0, -70.0), (-120.0, 175.0)]
)
def test_trajectory_uses_the_target_axes(target_yaw_deg, drone_yaw_deg):
    """The trajectory figure's gear position equals the gear in the target frame T (height up)."""
    from groundstation.frames import Pose, ceiling_target_pose, true_error
    from groundstation.logbook.plots import _gear_in_target

    target = ceiling_target_pose(0.3, -0.2, 2.0, target_yaw_deg)
    drone = Pose.from_xyz_rpy(0.5, 0.1, 1.5, 0.0, 0.0, drone_yaw_deg)
    gear_b = np.array([0.0, 0.0, 0.035])
    error = true_error(drone, target, gear_b)
    got = _gear_in_target(error.as_array()[None])[0]
    gear_w = drone.position_m + drone.rotation @ gear_b
    in_t = target.rotation.T @ (gear_w - target.position_m) * 100.0
    assert np.allclose(got, [in_t[0], in_t[1], -in_t[2]])
