"""Replay: a recorded-frames run, processed live the way the pipeline does, replays to the very
same estimates with its own profile, and reports the differences with another profile."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tomli_w

pytest.importorskip("groundstation.vision.perception")

from groundstation.assembly import build_perception, profile_copy, replay
from groundstation.cli import main
from groundstation.estimation.estimator import Estimator
from groundstation.frames import CameraMount, Pose, ceiling_target_pose, true_error
from groundstation.logbook.reader import open_run
from groundstation.logbook.writer import RunWriter
from groundstation.profile import load_profile
from groundstation.records import Frame
from groundstation.vision.calibration import load_calibration
from groundstation.vision.render import SyntheticCamera
from groundstation.vision.target import NestedTarget

N_FRAMES = 48
SKIPPED_LIVE = {5, 12, 19}  # frames the live pipeline had no time for
NOT_RECORDED = 30  # a processed frame the logger dropped


def _frames(profile):
    """An ascent from 0.75 m to 0.25 m below the target, drifting, with a view lost mid-way."""
    cal = load_calibration(profile.calibration_path)
    mount = CameraMount.from_tilt(
        profile.camera.mount.tilt_rpy_deg, profile.camera.mount.position_m
    )
    camera = SyntheticCamera(cal, NestedTarget.from_settings(profile.target), mount, seed=4)
    target = ceiling_target_pose(0.0, 0.0, 2.0, 10.0)
    gear = np.asarray(profile.gear.position_m)
    rng = np.random.default_rng(11)
    out = []
    for i in range(1, N_FRAMES + 1):
        k = (i - 1) / (N_FRAMES - 1)
        roll, pitch = float(rng.normal(0, 3)), float(rng.normal(0, 3))
        off_m = 0.9 if 22 <= i <= 25 else 0.0  # target out of view: tracks coast
        drone = Pose.from_xyz_rpy(
            0.08 * (1 - k) + off_m, -0.05 * (1 - k), 1.25 + 0.5 * k, roll, pitch, 30.0 * (1 - k)
        )
        image = camera.render(drone, target, rng=rng)
        t = 100.0 + i / 30.0
        out.append(
            (
                Frame(
                    image=image,
                    capture_time_s=t,
                    index=i,
                    source="test",
                    truth=true_error(drone, target, gear),
                ),
                roll,
                pitch,
            )
        )
    return out


def _record(
    directory: Path, not_recorded: int | None, *, keep_empty: int = 5, keep_detected: int = 1
) -> Path:
    """A run written exactly as the pipeline writes one (detections carry the attitude)."""
    profile = load_profile()
    profile.logbook.frame_queue_max_frames = 10_000
    profile.logbook.keep_empty_frames_every = keep_empty
    profile.logbook.keep_detected_frames_every = keep_detected
    names = tuple(m.name for m in profile.target.markers)
    perception, estimator = (
        build_perception(profile),
        Estimator(profile.estimation, marker_names=names),
    )
    writer = RunWriter(
        directory,
        profile_copy(profile),
        meta={"simulated": True},
        record_frames=True,
        run_name="dry",
    )
    writer.open()
    for frame, roll, pitch in _frames(profile):
        if frame.index != not_recorded:
            writer.write(frame)
        if frame.index in SKIPPED_LIVE:
            continue
        detections = perception.process(frame, roll, pitch)
        if detections.roll_deg is None:  # the pipeline stamps the attitude it used
            detections = replace(detections, roll_deg=roll, pitch_deg=pitch)
        writer.write(detections)
        writer.write(estimator.update(detections))
    writer.close({"outcome": "perched"})
    return writer.path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    return _record(tmp_path_factory.mktemp("logs"), None)


def test_the_recorded_run_exercises_every_stage_and_coasting(recorded):
    est = list(open_run(recorded).records("estimates"))
    assert len(est) == N_FRAMES - len(SKIPPED_LIVE)
    assert {1, 2} <= {e.stage for e in est}
    assert any(t.status.value == "coasting" for e in est for t in e.tracks.values())


def test_replay_with_its_own_profile_reproduces_the_estimates_exactly(recorded):
    run = open_run(recorded)
    _, estimates, report = replay(run)
    assert report.identical, report.format()
    # The frames without a marker (target out of view) were partly left out of the log.
    assert report.frames_blank > 0 and report.blank_mismatches == 0
    assert report.frames_replayed + report.frames_blank == N_FRAMES - len(SKIPPED_LIVE)
    assert report.frames_compared == N_FRAMES - len(SKIPPED_LIVE)
    assert report.frames_stood_in == 0 and report.frames_not_in_log == 0
    assert dict(report.attitude) == {"recorded": report.frames_compared}
    recorded_est = list(run.records("estimates"))
    assert [e.frame_index for e in estimates] == [e.frame_index for e in recorded_est]
    assert [e.merged for e in estimates] == [e.merged for e in recorded_est]
    assert [e.stage for e in estimates] == [e.stage for e in recorded_est]


def test_a_frame_the_logger_never_got_is_restored_and_the_replay_stays_exact(tmp_path):
    """The writer logs vision's state with a measured frame whose image is not in the log;
    replay stands in the recorded detections there and carries on from that state."""
    path = _record(tmp_path, NOT_RECORDED, keep_empty=1)
    run = open_run(path)
    with_state = [d.frame_index for d in run.records("detections") if d.vision_state is not None]
    assert with_state == [NOT_RECORDED]  # written only where the image is missing
    _, _, report = replay(run)
    assert report.frames_stood_in == 1 and report.frames_restored == 1
    assert report.frames_blank == 0
    assert report.identical, report.format()
    assert report.frames_replayed == N_FRAMES - len(SKIPPED_LIVE) - 1
    assert report.frames_compared == N_FRAMES - len(SKIPPED_LIVE)


def _strip_vision_state(path: Path) -> None:
    """The run as an older writer wrote it: no vision state in its detections."""
    lines = (path / "detections.jsonl").read_text().splitlines()
    out = []
    for line in lines:
        record = json.loads(line)
        record.pop("vision_state", None)
        out.append(json.dumps(record))
    (path / "detections.jsonl").write_text("\n".join(out) + "\n")


def test_a_missing_frame_without_vision_state_is_stood_in_and_the_rest_stays_close(tmp_path):
    """Vision tracks corners from frame to frame, so after a frame missing from a log that
    has no vision state the replay is no longer bit-exact; the filters stay in step and the
    report says so."""
    path = _record(tmp_path, NOT_RECORDED, keep_empty=1)
    _strip_vision_state(path)
    run = open_run(path)
    _, estimates, report = replay(run)
    assert report.frames_stood_in == 1 and report.frames_restored == 0
    assert not report.identical  # a missing frame fails --check
    assert report.frames_replayed == N_FRAMES - len(SKIPPED_LIVE) - 1
    assert report.frames_compared == N_FRAMES - len(SKIPPED_LIVE)
    recorded_est = list(run.records("estimates"))
    before = [i for i, e in enumerate(recorded_est) if e.frame_index <= NOT_RECORDED]
    assert all(estimates[i].merged == recorded_est[i].merged for i in before)
    assert report.stage_agreement == 1.0 and report.validity_mismatches == 0
    assert max(s.max_abs for s in report.merged.values()) < 0.05  # cm / deg


def test_replay_with_another_profile_reports_the_differences(recorded, tmp_path, capsys):
    data = tomllib.loads((recorded / "profile.toml").read_text())
    data["camera"]["calibration"] = str((recorded / "calibration.yaml").resolve())
    # Trust measurements much less (R is each measurement's own covariance plus this floor).
    data["estimation"]["min_measurement_std_cm"] = 2.0
    other = tmp_path / "other.toml"
    other.write_text(tomli_w.dumps(data))

    _, _, report = replay(open_run(recorded), load_profile(other))
    assert not report.identical
    # Same images, same vision settings: the raw measurements agree exactly ...
    for name, kinds in report.markers.items():
        assert all(s.max_abs == 0.0 for s in kinds["raw"].values()), name
    # ... the filtered and merged errors move.
    assert max(s.rms for s in report.merged.values()) > 0.0
    assert all(math.isfinite(s.max_abs) for s in report.merged.values())

    assert main(["replay", str(recorded), "--check"]) == 0
    assert "IDENTICAL" in capsys.readouterr().out
    assert (
        main(
            [
                "replay",
                str(recorded),
                "--profile",
                str(other),
                "--check",
                "--out",
                str(tmp_path / "replayed.jsonl"),
            ]
        )
        == 1
    )
    out = capsys.readouterr().out
    assert "estimates differ" in out and "merged (n=" in out
    assert len((tmp_path / "replayed.jsonl").read_text().splitlines()) == N_FRAMES - len(
        SKIPPED_LIVE
    )


def test_keeping_every_frame_also_replays_exactly(tmp_path):
    run = open_run(_record(tmp_path, None, keep_empty=1))
    _, _, report = replay(run)
    assert report.identical, report.format()
    assert report.frames_blank == 0
    assert run.summary["logbook"]["frames_skipped_empty"] == 0


def test_empty_frames_left_out_are_counted_and_the_run_replays_exactly(tmp_path):
    run = open_run(_record(tmp_path, None, keep_empty=1000))
    logbook = run.summary["logbook"]
    est = list(run.records("estimates"))
    kept = {e.index for e in run.frame_entries()}
    empty = [d.frame_index for d in run.records("detections") if not d.measurements]
    assert len(empty) >= 4
    # The first empty frame is kept (1 in 1000), the others are not, every detected one is.
    assert logbook["frames_skipped_empty"] == len(empty) - 1
    assert empty[0] in kept and not (set(empty[1:]) & kept)
    assert len(est) == N_FRAMES - len(SKIPPED_LIVE)
    _, _, report = replay(run)
    assert report.identical, report.format()
    assert report.frames_blank == len(empty) - 1


def test_keeping_one_in_n_detected_frames_still_replays_exactly(tmp_path, capsys):
    path = _record(tmp_path, None, keep_detected=3)
    run = open_run(path)
    skipped = run.summary["logbook"]["frames_skipped_detected"]
    assert skipped > 0
    _, _, report = replay(run)
    assert report.frames_stood_in == skipped and report.frames_restored == skipped
    assert report.identical, report.format()
    assert main(["replay", str(path), "--check"]) == 0
    assert f"vision state restored at {skipped}" in capsys.readouterr().out


def test_a_thinned_log_without_vision_state_makes_check_fail(tmp_path, capsys):
    path = _record(tmp_path, None, keep_detected=3)
    _strip_vision_state(path)
    _, _, report = replay(open_run(path))
    assert report.frames_stood_in > 0 and report.frames_restored == 0
    assert not report.identical
    assert main(["replay", str(path), "--check"]) == 1
    assert "frames missing: not exact" in capsys.readouterr().out
