"""``groundstation target``: the printed sheet has true-size markers, a 100 mm bar, exact pages."""

import re
import struct

import cv2
import numpy as np
import pytest

from groundstation.cli import main
from groundstation.vision.printable import PAGE_SIZES_MM, PT_PER_MM
from groundstation.vision.target import NestedTarget


def _png_dpi(data: bytes) -> tuple[int, int, int]:
    """(x px/m, y px/m, unit) from the PNG's pHYs chunk."""
    pos = 8
    while pos < len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if kind == b"pHYs":
            return struct.unpack(">IIB", data[pos + 8 : pos + 17])
        pos += 12 + length
    raise AssertionError("no pHYs chunk")


@pytest.fixture(scope="module")
def sheet_150dpi(tmp_path_factory):
    path = tmp_path_factory.mktemp("print") / "target.png"
    assert main(["target", "--out", str(path), "--dpi", "150"]) == 0
    return path


def test_png_markers_detect_at_true_size(sheet_150dpi):
    img = cv2.imread(str(sheet_150dpi), cv2.IMREAD_GRAYSCALE)
    px_per_mm = 150 / 25.4
    assert img.shape == (round(297 * px_per_mm), round(210 * px_per_mm))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    for m in NestedTarget.default().markers:
        corners, ids, _ = cv2.aruco.ArucoDetector(m.aruco_dictionary(), params).detectMarkers(img)
        assert ids is not None and m.id in ids.ravel(), m.name
        c = corners[list(ids.ravel()).index(m.id)].reshape(4, 2)
        sides = np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)
        # Detected corners sit on the pixel grid's half-pixel convention: allow one pixel.
        np.testing.assert_allclose(sides, m.side_length_m * 1000 * px_per_mm, atol=1.0)


def test_png_carries_its_dpi_and_the_scale_bar_is_100_mm(tmp_path, capsys):
    path = tmp_path / "target.png"
    assert main(["target", "--out", str(path)]) == 0
    out = capsys.readouterr().out
    assert "DICT_4X4_1000 id 997, 150 mm" in out and "DICT_ARUCO_ORIGINAL id 5, 25 mm" in out
    data = path.read_bytes()
    x_ppm, y_ppm, unit = _png_dpi(data)
    assert unit == 1 and x_ppm == y_ppm == round(300 / 0.0254)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(float)
    ink = 1.0 - img / 255.0
    # The scale bar: the row band below the marker whose ink spans about 100 mm and is solid.
    px_per_mm = 300 / 25.4
    marker_bottom = int(np.flatnonzero(ink.max(axis=1) > 0.5)[0] + 150 * px_per_mm)
    rows = np.arange(marker_bottom + 5, img.shape[0])
    row = rows[np.argmax(ink[rows].sum(axis=1))]  # the solid bar has the most ink per row
    assert ink[row].sum() == pytest.approx(100 * px_per_mm, abs=0.6)  # area: 100 mm of ink
    dark = np.flatnonzero(ink[row] > 0.5)
    assert dark[-1] - dark[0] + 1 == pytest.approx(100 * px_per_mm, abs=1.0)
    assert np.all(ink[row, dark[0] + 1 : dark[-1]] > 0.99)  # one solid bar, not text


def _pdf(path):
    data = path.read_bytes()
    assert data.startswith(b"%PDF-") and data.rstrip().endswith(b"%%EOF")
    # Cross-reference offsets point at their objects.
    start = int(re.search(rb"startxref\s+(\d+)", data).group(1))
    table = data[start:].split(b"trailer")[0].split(b"\n")[2:]
    for i, line in enumerate(l for l in table if l.strip()):
        off = int(line.split()[0])
        if i:
            assert data[off:].startswith(f"{i} 0 obj".encode())
    return data


@pytest.mark.parametrize("page", ["A4", "letter", "A3"])
def test_pdf_page_size_is_exact(tmp_path, page):
    path = tmp_path / "target.pdf"
    assert main(["target", "--out", str(path), "--page", page]) == 0
    data = _pdf(path)
    box = [float(v) for v in re.search(rb"/MediaBox \[([^\]]+)\]", data).group(1).split()]
    w_mm, h_mm = PAGE_SIZES_MM[page]
    assert box[:2] == [0.0, 0.0]
    assert box[2] == pytest.approx(w_mm * PT_PER_MM, abs=1e-3)
    assert box[3] == pytest.approx(h_mm * PT_PER_MM, abs=1e-3)
    assert b"/PrintScaling /None" in data
    # The large marker's black cells span exactly 150 mm.
    rects = [
        [float(v) for v in m.groups()]
        for m in re.finditer(rb"([\d.]+) ([\d.]+) ([\d.]+) ([\d.]+) re", data)
    ]
    squares = [r for r in rects if abs(r[2] - r[3]) < 1e-6 and r[2] > 100]
    assert squares and squares[0][2] == pytest.approx(150 * PT_PER_MM, abs=1e-3)
    assert b"(large: DICT_4X4_1000 id 997, 150 mm" in data


def test_landscape_and_bad_requests(tmp_path, capsys):
    path = tmp_path / "wide.pdf"
    assert main(["target", "--out", str(path), "--page", "A3", "--landscape"]) == 0
    box = [
        float(v) for v in re.search(rb"/MediaBox \[([^\]]+)\]", path.read_bytes()).group(1).split()
    ]
    assert box[2] > box[3]
    assert main(["target", "--out", str(tmp_path / "t.png"), "--page", "A5"]) == 1
    assert "does not fit on A5" in capsys.readouterr().err
    assert main(["target", "--out", str(tmp_path / "t.svg")]) == 1
    assert "use .png or .pdf" in capsys.readouterr().err
    assert main(["target", "--out", str(tmp_path / "t.png"), "--page", "B7"]) == 1
    assert "unknown page size 'B7'" in capsys.readouterr().err
    assert not (tmp_path / "t.png").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[[target.markers]]\nname = "large"\ndictionary = "DICT_4X4_1000"\nid = 0\n'
        'side_length_m = 0.15\n[[target.markers]]\nname = "small"\n'
        'dictionary = "DICT_ARUCO_ORIGINAL"\nid = 5\nside_length_m = 0.025\n'
    )
    assert main(["target", "--out", str(tmp_path / "t.png"), "--profile", str(bad)]) == 1
    assert "black cells" in capsys.readouterr().err
