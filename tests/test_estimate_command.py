"""``groundstation estimate``: good, empty, unreadable and wrong-size images, JSON and text."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from perception_kit import STANDARD, drone_at, frame, heading_diff_deg

from groundstation.cli import main


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("estimate")
    level = frame(drone_at(2.0, 3.0, 24.0, 30.0))
    far = frame(drone_at(-5.0, 4.0, 80.0, -150.0))
    tilted = frame(drone_at(1.0, -2.0, 50.0, 100.0, roll_deg=8.0, pitch_deg=-5.0))
    paths = {
        "near": d / "near.png",
        "far": d / "far.png",
        "tilted": d / "tilted.png",
        "empty": d / "empty.png",
        "small": d / "small.png",
        "broken": d / "broken.png",
    }
    cv2.imwrite(str(paths["near"]), level.image)
    cv2.imwrite(str(paths["far"]), far.image)
    cv2.imwrite(str(paths["tilted"]), tilted.image)
    cv2.imwrite(str(paths["empty"]), np.full((480, 640), 160, np.uint8))
    cv2.imwrite(str(paths["small"]), cv2.resize(level.image, (320, 240)))
    paths["broken"].write_bytes(b"\x89PNG but not really")
    truths = {"near": level.truth, "far": far.truth, "tilted": tilted.truth}
    return paths, truths


def _run(capsys, *argv) -> tuple[int, list[dict]]:
    status = main(["estimate", *map(str, argv), "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return status, [json.loads(line) for line in out]


def _close(error: dict, truth, tol_cm=0.3, tol_deg=1.5):
    assert abs(error["x_cm"] - truth.x_cm) < tol_cm
    assert abs(error["y_cm"] - truth.y_cm) < tol_cm
    assert abs(error["z_cm"] - truth.z_cm) < tol_cm
    assert abs(heading_diff_deg(error["psi_deg"], truth.psi_deg)) < tol_deg


def test_good_images_give_the_merged_error_and_marker_poses(images, capsys):
    paths, truths = images
    status, results = _run(capsys, paths["near"], paths["far"])
    assert status == 0
    near, far = results
    assert near["stage"] == 2 and far["stage"] == 1
    _close(near["error"], truths["near"])
    _close(far["error"], truths["far"], tol_cm=0.5)
    assert {m["marker"] for m in near["markers"]} == {"large", "small"}
    for m in near["markers"]:
        assert (m["dictionary"], m["id"]) in {("DICT_4X4_1000", 997), ("DICT_ARUCO_ORIGINAL", 5)}
        assert np.shape(m["corners_px"]) == (4, 2)
        assert len(m["rvec"]) == 3 and len(m["tvec_m"]) == 3
        assert m["tvec_m"][2] > 0 and m["reprojection_error_px"] < 0.5
        assert "vision_tilt_deg" in m
    assert near["problem"] is None


def test_attitude_option_levels_the_error(images, capsys):
    paths, truths = images
    _, [right] = _run(capsys, paths["tilted"], "--attitude-deg=8,-5")
    _close(right["error"], truths["tilted"], tol_cm=0.35)
    _, [level] = _run(capsys, paths["tilted"])
    assert abs(level["error"]["y_cm"] - truths["tilted"].y_cm) > 3.0  # ~50 cm x tan(8 deg)
    assert right["attitude_deg"] == [8.0, -5.0]


def test_bad_images_are_reported_per_image_without_stopping_the_run(images, capsys):
    paths, _ = images
    missing = paths["near"].parent / "missing.png"
    status, results = _run(
        capsys, paths["empty"], paths["small"], paths["broken"], missing, paths["near"]
    )
    assert status == 0
    empty, small, broken, gone, good = results
    for r in (empty, small, broken, gone):
        assert r["error"] is None and r["stage"] is None and r["markers"] == []
    assert "target not found" in empty["problem"]
    assert "320x240" in small["problem"] and "640x480" in small["problem"]
    assert "cannot read" in broken["problem"] and "not found" in gone["problem"]
    assert good["stage"] == 2


def test_exit_status_is_1_when_no_image_could_be_processed(images, capsys):
    paths, _ = images
    status, results = _run(capsys, paths["broken"], paths["small"])
    assert status == 1 and len(results) == 2


def test_unusable_calibration_is_status_2(tmp_path, images, capsys):
    paths, _ = images
    bad = tmp_path / "cal.yaml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    assert main(["estimate", str(paths["near"]), "--calibration", str(bad)]) == 2
    assert "camera_matrix" in capsys.readouterr().err


def test_calibration_option_with_the_standard_lens_model(tmp_path, capsys):
    f = frame(drone_at(-3.0, 2.0, 30.0, -45.0), calibration_path=STANDARD)
    path = tmp_path / "standard.png"
    cv2.imwrite(str(path), f.image)
    _, [result] = _run(capsys, path, "--calibration", STANDARD)
    _close(result["error"], f.truth)


def test_text_output_is_one_readable_line_per_image(images, capsys):
    paths, _ = images
    assert main(["estimate", str(paths["near"]), str(paths["broken"])]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].startswith(str(paths["near"])) and "stage 2" in lines[0] and "z +" in lines[0]
    assert "cannot read" in lines[1]


def test_bad_attitude_argument_is_a_usage_error(images, capsys):
    paths, _ = images
    with pytest.raises(SystemExit) as exc:
        main(["estimate", str(paths["near"]), "--attitude-deg", "3"])
    assert exc.value.code == 2
    assert "ROLL,PITCH" in capsys.readouterr().err
