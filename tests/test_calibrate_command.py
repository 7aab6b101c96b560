"""``groundstation calibrate`` on rendered ChArUco views through a known lens: it recovers the
lens (focal lengths within 1 %, principal point within 2 px, the lens's shape within 0.2 px RMS
over the image), writes files profiles load, and says what is missing on a poor set."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

from calibration_kit import PINHOLE_LENS, board_views

from groundstation.cli import main
from groundstation.profile import load_profile
from groundstation.vision.board import BoardDetector, BoardSpec
from groundstation.vision.calibrate import CalibrationSession, lens_difference_px
from groundstation.vision.calibration import load_calibration

BOARD = BoardSpec()


def _folder(tmp: Path, images: list[np.ndarray]) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(tmp / f"view_{i:03d}.png"), img)
    return tmp


@pytest.fixture(scope="module")
def fisheye_lens():
    return load_calibration(load_profile().calibration_path)


@pytest.fixture(scope="module", params=["fisheye", "pinhole"])
def calibrated(request, tmp_path_factory, fisheye_lens):
    model = request.param
    lens = fisheye_lens if model == "fisheye" else PINHOLE_LENS
    tmp = tmp_path_factory.mktemp(model)
    folder = _folder(tmp / "views", board_views(lens, BOARD, per_cell=3))
    out, ros, report = tmp / "cam.yaml", tmp / "cam_ros.yaml", tmp / "report.json"
    status = main(
        [
            "calibrate", str(folder), "--model", model, "--out", str(out),
            "--ros-out", str(ros), "--json", str(report), "--quiet",
        ]
    )  # fmt: skip
    return model, lens, status, out, ros, json.loads(report.read_text())


def test_calibration_recovers_the_rendered_lens(calibrated):
    model, lens, status, out, _, report = calibrated
    assert status == 0, report["missing"]
    cal = load_calibration(out)
    assert cal.model == model and cal.size == lens.size
    assert abs(cal.fx / lens.fx - 1) < 0.01 and abs(cal.fy / lens.fy - 1) < 0.01
    assert abs(cal.cx - lens.cx) < 2.0 and abs(cal.cy - lens.cy) < 2.0
    shape_px = lens_difference_px(lens, cal, align=True)
    assert shape_px < 0.2, f"{model}: lens shape differs by {shape_px:.3f} px RMS"
    result = report["result"]
    assert result["rms_reprojection_error_px"] < 0.2
    # Uncertainties are reported for every parameter, small and finite.
    assert set(result["std_dev"]) >= {"fx", "fy", "cx", "cy", "k1", "k2"}
    assert all(0 < v < 2.0 for v in result["std_dev"].values())


def test_ros_file_loads_as_the_same_lens(calibrated):
    _, _, status, out, ros, _ = calibrated
    assert status == 0
    a, b = load_calibration(out), load_calibration(ros)
    assert a.model == b.model
    assert np.allclose(a.camera_matrix, b.camera_matrix)
    assert np.allclose(a.dist_coeffs, b.dist_coeffs)
    text = ros.read_text()
    assert ("equidistant" if a.is_fisheye else "plumb_bob") in text


def test_coverage_and_tilts_are_reported(calibrated):
    *_, report = calibrated
    assert report["missing"] == []
    assert all(all(n > 0 for n in row) for row in report["coverage"])
    assert all(n >= 1 for n in report["tilted"].values())


def test_too_few_views_says_what_is_missing(tmp_path, fisheye_lens, capsys):
    # Four views, all in the top-left of the image and level.
    views = board_views(fisheye_lens, BOARD, per_cell=1, cols=4, rows=3)[:2]
    folder = _folder(tmp_path / "few", views)
    assert main(["calibrate", str(folder), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "still missing" in out
    assert re.search(r"\d+ more views \(have 2, need 15\)", out)
    assert "bottom right" in out  # an image region without corners
    assert "edge turned away" in out  # tilts not seen


def test_too_blurred_views_are_rejected_and_named(tmp_path, fisheye_lens, capsys):
    views = board_views(fisheye_lens, BOARD, per_cell=1, blur_sigma_px=1.4)
    folder = _folder(tmp_path / "blurred", views)
    assert main(["calibrate", str(folder)]) == 1
    out = capsys.readouterr().out
    assert "blurred" in out and "edges blurred" in out
    assert "more views" in out


def test_duplicate_views_are_rejected(fisheye_lens):
    img = board_views(fisheye_lens, BOARD, per_cell=1)[5]
    session = CalibrationSession(BOARD, fisheye_lens.size)
    assert session.add(img)[0] == "kept"
    noisy = np.clip(img.astype(int) + 1, 0, 255).astype(np.uint8)
    assert session.add(noisy)[0] == "duplicate"
    assert session.rejected == {"duplicate": 1}


def test_blur_measure_follows_the_blur(fisheye_lens):
    detector = BoardDetector(BOARD)
    sharp, soft = (
        board_views(fisheye_lens, BOARD, per_cell=1, blur_sigma_px=s, noise_sigma=0.5)[5]
        for s in (0.5, 1.2)
    )
    b_sharp = detector.edge_blur_px(sharp, detector.detect(sharp))
    b_soft = detector.edge_blur_px(soft, detector.detect(soft))
    assert b_sharp < 0.85 < b_soft < 1.5


def test_board_pdf_and_png_at_true_size(tmp_path, capsys):
    pdf = tmp_path / "board.pdf"
    assert main(["calibrate", "--board-out", str(pdf)]) == 0
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF")
    box = re.search(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", data)
    assert box is not None
    w_mm, h_mm = (float(v) * 25.4 / 72 for v in box.groups())
    assert abs(w_mm - 297) < 0.01 and abs(h_mm - 210) < 0.01  # A4, turned to fit
    png = tmp_path / "board.png"
    assert main(["calibrate", "--board-out", str(png)]) == 0
    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    view = BoardDetector(BOARD).detect(img)
    assert view is not None and len(view) == BOARD.corner_count
    # Neighbouring corners are one square apart: 24 mm at 300 dpi.
    step = np.diff(view.image_px.reshape(BOARD.corners_y, BOARD.corners_x, 2), axis=1)
    assert np.allclose(np.hypot(*step.reshape(-1, 2).T), 24.0 / 25.4 * 300, atol=0.5)


def test_bad_board_and_simulated_source_are_clear_errors(capsys):
    assert main(["calibrate", "x", "--squares", "8by6"]) == 2
    assert "expected XxY" in capsys.readouterr().err
    assert main(["calibrate", "--marker-mm", "30"]) == 2
    assert "must be smaller than the square" in capsys.readouterr().err
    assert main(["calibrate"]) == 2  # the default profile's camera is the simulator's
    assert "simulator" in capsys.readouterr().err
    assert main(["calibrate", "/nonexistent/folder/"]) == 2
    assert "does not exist" in capsys.readouterr().err
