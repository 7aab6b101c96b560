"""The printable target sheet: markers at true size, a 100 mm scale bar and a caption.

One layout (millimetres from the page's top-left corner) is drawn two ways:

* PNG: exact area coverage per pixel at the chosen dpi (so the printed size is right to a
  fraction of a pixel, not rounded to whole pixels per cell), with a ``pHYs`` chunk carrying
  the dpi so printing software knows the physical size.
* PDF: vector rectangles (sharp at any printer resolution) on a page whose MediaBox is the
  exact paper size, with ``/PrintScaling /None`` so viewers default to actual size.

Only ASCII is used in the caption: the PNG's Hershey font and the PDF's built-in Helvetica both
have it without embedding fonts.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.vision.board import BoardSpec
from groundstation.vision.target import NestedTarget, TargetError, _coverage

MM_PER_INCH = 25.4
PT_PER_MM = 72.0 / MM_PER_INCH

#: Paper sizes (width, height) in millimetres, portrait.
PAGE_SIZES_MM: dict[str, tuple[float, float]] = {
    "A5": (148.0, 210.0),
    "A4": (210.0, 297.0),
    "A3": (297.0, 420.0),
    "A2": (420.0, 594.0),
    "letter": (215.9, 279.4),
    "legal": (215.9, 355.6),
    "tabloid": (279.4, 431.8),
}

#: Helvetica's cap height as a fraction of its font size (AFM CapHeight 718).
HELVETICA_CAP_HEIGHT = 0.718
#: Margin a typical printer cannot print, kept free of ink (the quiet zone may run into it).
PRINTER_MARGIN_MM = 6.0
SCALE_BAR_MM = 100.0


class PrintError(GroundStationError, ValueError):
    """The target cannot be printed as asked (page too small, unknown page or format)."""


def page_size_mm(name: str, landscape: bool = False) -> tuple[float, float]:
    for key, size in PAGE_SIZES_MM.items():
        if key.lower() == name.lower():
            w, h = size
            return (h, w) if landscape else (w, h)
    raise PrintError(f"unknown page size {name!r}; known: {', '.join(PAGE_SIZES_MM)}")


@dataclass(frozen=True)
class Rect:
    """An axis-aligned filled rectangle on the page (mm, y down), grey 0 = black, 1 = white."""

    x_mm: float
    y_mm: float
    w_mm: float
    h_mm: float
    grey: float = 0.0


@dataclass(frozen=True)
class Text:
    """One line of text; ``y_mm`` is its baseline, ``size_mm`` the cap height."""

    x_mm: float
    y_mm: float
    size_mm: float
    text: str


@dataclass
class Sheet:
    """Everything on the page. The target's origin (T's centre) sits at ``origin_mm``."""

    page_name: str
    page_mm: tuple[float, float]
    target: NestedTarget
    origin_mm: tuple[float, float]
    scale_bar: Rect
    rects: list[Rect] = field(default_factory=list)  # scale bar and ticks (not the markers)
    texts: list[Text] = field(default_factory=list)

    def marker_rects(self) -> list[list[Rect]]:
        """Per marker: its square in white, then its black cells (painter's order)."""
        out = []
        ox, oy = self.origin_mm
        for m in self.target.markers:
            half = m.side_length_m * 500.0
            cell = m.cell_m * 1000.0
            x0 = ox + m.offset_m[0] * 1000.0 - half
            y0 = oy - m.offset_m[1] * 1000.0 - half  # page y runs down, y_T up
            rects = [Rect(x0, y0, 2 * half, 2 * half, 1.0)]
            for r in range(m.cells):
                c = 0
                while c < m.cells:  # merge runs of black cells in a row into one rectangle
                    if m.cells_white[r, c]:
                        c += 1
                        continue
                    start = c
                    while c < m.cells and not m.cells_white[r, c]:
                        c += 1
                    rects.append(
                        Rect(x0 + start * cell, y0 + r * cell, (c - start) * cell, cell, 0.0)
                    )
            out.append(rects)
        return out


def layout_sheet(target: NestedTarget, page: str = "A4", landscape: bool = False) -> Sheet:
    """Place the target, the scale bar and the caption on the page, or say why they do not fit."""
    target.check_layout()
    page_w, page_h = page_size_mm(page, landscape)
    x0, x1, y0, y1 = (v * 1000.0 for v in target.extent_m(margin_m=0.0))
    quiet = target.quiet_zone_m * 1000.0
    ink_w, ink_h = x1 - x0, y1 - y0
    caption_h = 8.0 + 5.0 * (len(target.markers) + 4)
    need_w = max(ink_w, SCALE_BAR_MM) + 2 * PRINTER_MARGIN_MM
    need_h = ink_h + 2 * quiet + caption_h + 2 * PRINTER_MARGIN_MM
    if need_w > page_w or need_h > page_h:
        raise PrintError(
            f"the target ({ink_w:.0f} x {ink_h:.0f} mm plus a {quiet:.0f} mm white margin, scale bar "
            f"and caption: about {need_w:.0f} x {need_h:.0f} mm) does not fit on {page} "
            f"{page_w:g} x {page_h:g} mm; choose a larger --page"
        )
    # The marker's top edge sits `top` mm below the page top; spare height goes above and below.
    spare = page_h - (ink_h + 2 * quiet + caption_h)
    top = max(PRINTER_MARGIN_MM, quiet + spare / 3)
    origin = (page_w / 2 - (x0 + x1) / 2, top + y1)
    y_bar = top + ink_h + quiet + 12.0
    bar_x = page_w / 2 - SCALE_BAR_MM / 2
    bar = Rect(bar_x, y_bar, SCALE_BAR_MM, 2.0, 0.0)
    rects = [bar]
    for i in range(11):  # ticks every 10 mm above the bar, inside its ends
        tick_w = 0.3
        x = bar_x + i * 10.0 - tick_w / 2
        x = min(max(x, bar_x), bar_x + SCALE_BAR_MM - tick_w)
        rects.append(
            Rect(x, y_bar - (2.5 if i % 5 == 0 else 1.5), tick_w, 2.5 if i % 5 == 0 else 1.5, 0.0)
        )
    texts = [
        Text(bar_x - 0.8, y_bar - 3.8, 2.2, "0"),
        Text(bar_x + 50.0 - 1.8, y_bar - 3.8, 2.2, "50"),
        Text(bar_x + SCALE_BAR_MM - 2.7, y_bar - 3.8, 2.2, "100 mm"),
    ]
    y = y_bar + 9.0
    left = max(PRINTER_MARGIN_MM + 2.0, page_w / 2 - 90.0)
    lines = [
        "Perching target - print at 100 % (actual size, no fit-to-page scaling).",
        "The bar above must measure exactly 100 mm; if not, fix the printer scaling.",
    ]
    for m in target.markers:
        off = m.offset_m * 1000.0
        lines.append(
            f"{m.name}: {m.dictionary} id {m.id}, {m.side_length_m * 1000:g} mm outer black edge, "
            f"centre at ({off[0]:g}, {off[1]:g}) mm"
        )
    lines.append(
        f"Keep {quiet:g} mm of white around the marker. Mount face down, flat; x_T points to the "
        "right edge, y_T to the top edge as printed."
    )
    lines.append(f"Page {page} {page_w:g} x {page_h:g} mm.")
    for line in lines:
        texts.append(Text(left, y, 2.4, line))
        y += 5.0
    return Sheet(page, (page_w, page_h), target, origin, bar, rects, texts)


# ------------------------------------------------------------------------------- raster
def _rect_coverage(img: np.ndarray, rect: Rect, px_per_mm: float) -> None:
    """Paint ``rect`` into ``img`` (paper fraction, 1 = white) with exact area coverage."""

    h, w = img.shape
    xs = np.array([rect.x_mm, rect.x_mm + rect.w_mm]) * px_per_mm
    ys = np.array([rect.y_mm, rect.y_mm + rect.h_mm]) * px_per_mm
    c0, c1 = max(0, math.floor(xs[0])), min(w, math.ceil(xs[1]))
    r0, r1 = max(0, math.floor(ys[0])), min(h, math.ceil(ys[1]))
    if c0 >= c1 or r0 >= r1:
        return
    cov = np.outer(_coverage(ys - r0, r1 - r0)[0], _coverage(xs - c0, c1 - c0)[0])
    block = img[r0:r1, c0:c1]
    block *= 1.0 - cov
    block += rect.grey * cov


def render_png_image(sheet: Sheet, dpi: float) -> np.ndarray:
    """The sheet as a uint8 grey image at ``dpi`` (255 = paper)."""
    import cv2

    px_per_mm = dpi / MM_PER_INCH
    page_w, page_h = sheet.page_mm
    shape = (round(page_h * px_per_mm), round(page_w * px_per_mm))
    ox, oy = sheet.origin_mm
    # Page pixel (col 0, row 0) starts at T coordinates x = -ox, y = +oy (metres).
    frac = sheet.target.paper_fraction(
        px_per_mm * 1000.0, margin_m=0.0, origin_m=(-ox / 1000.0, oy / 1000.0), shape=shape
    )
    for rect in sheet.rects:
        _rect_coverage(frac, rect, px_per_mm)
    img = np.rint(frac * 255.0).astype(np.uint8)
    for t in sheet.texts:
        cap_px = t.size_mm * px_per_mm
        (_, base_h), _ = cv2.getTextSize("H", cv2.FONT_HERSHEY_SIMPLEX, 1.0, 1)
        scale = cap_px / base_h
        thickness = max(1, round(scale * 1.6))
        cv2.putText(
            img,
            t.text,
            (round(t.x_mm * px_per_mm), round(t.y_mm * px_per_mm)),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            0,
            thickness,
            cv2.LINE_AA,
        )
    return img


def png_bytes(image: np.ndarray, dpi: float) -> bytes:
    """PNG of ``image`` with a pHYs chunk saying ``dpi`` (as pixels per metre)."""
    import cv2

    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise PrintError("PNG encoding failed")
    data = encoded.tobytes()
    ppm = round(dpi / MM_PER_INCH * 1000.0)
    body = struct.pack(">IIB", ppm, ppm, 1)  # unit 1 = metre
    chunk = (
        struct.pack(">I", len(body))
        + b"pHYs"
        + body
        + struct.pack(">I", zlib.crc32(b"pHYs" + body))
    )
    ihdr_end = 8 + 4 + 4 + 13 + 4  # signature, length, type, IHDR data, crc
    return data[:ihdr_end] + chunk + data[ihdr_end:]


# ------------------------------------------------------------------------------- pdf
def _pdf_text(s: str) -> str:
    return (
        s.encode("ascii", "replace")
        .decode("ascii")
        .replace("\\", "\\\\")
        .replace("(", "\\(")
        .replace(")", "\\)")
    )


def pdf_bytes(sheet: Sheet) -> bytes:
    """A one-page PDF of the sheet, page size exact, vector marker cells, Helvetica text."""
    page_w, page_h = sheet.page_mm
    w_pt, h_pt = page_w * PT_PER_MM, page_h * PT_PER_MM

    def rect_op(r: Rect) -> str:
        x = r.x_mm * PT_PER_MM
        y = (page_h - r.y_mm - r.h_mm) * PT_PER_MM
        return f"{x:.4f} {y:.4f} {r.w_mm * PT_PER_MM:.4f} {r.h_mm * PT_PER_MM:.4f} re"

    ops: list[str] = []
    for marker in sheet.marker_rects():
        square, cells = marker[0], marker[1:]
        ops.append("1 g " + rect_op(square) + " f")
        if cells:  # one path per marker: no hairline seams between cells in viewers
            ops.append("0 g " + " ".join(rect_op(c) for c in cells) + " f")
    for r in sheet.rects:
        ops.append(f"{r.grey:g} g " + rect_op(r) + " f")
    for t in sheet.texts:
        size_pt = t.size_mm * PT_PER_MM / HELVETICA_CAP_HEIGHT
        x, y = t.x_mm * PT_PER_MM, (page_h - t.y_mm) * PT_PER_MM
        ops.append(f"0 g BT /F1 {size_pt:.3f} Tf {x:.4f} {y:.4f} Td ({_pdf_text(t.text)}) Tj ET")
    content = ("\n".join(ops) + "\n").encode("ascii")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R /ViewerPreferences << /PrintScaling /None >> >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (
            f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w_pt:.4f} {h_pt:.4f}] "
            "/Resources << /Font << /F1 4 0 R >> >> /Contents 5 0 R >>"
        ).encode("ascii"),
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
        b"<< /Length " + str(len(content)).encode() + b" >>\nstream\n" + content + b"endstream",
        b"<< /Title (Perching target) /Producer (groundstation target) >>",
    ]
    out = bytearray(b"%PDF-1.6\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode()
    for off in offsets:
        out += f"{off:010d} 00000 n \n".encode()
    out += (
        f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R /Info {len(objects)} 0 R >>\n"
        f"startxref\n{xref}\n%%EOF\n"
    ).encode()
    return bytes(out)


def write_target(
    path: Path | str,
    target: NestedTarget,
    *,
    page: str = "A4",
    dpi: float = 300.0,
    landscape: bool = False,
) -> Sheet:
    """Write the printable target to ``path`` (.png or .pdf, chosen by the extension)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".png", ".pdf"):
        raise PrintError(f"{p}: unknown output format {p.suffix!r}; use .png or .pdf")
    if not 50 <= dpi <= 2400:
        raise PrintError(f"dpi must be between 50 and 2400, got {dpi:g}")
    try:
        sheet = layout_sheet(target, page, landscape)
    except TargetError as exc:
        raise PrintError(str(exc)) from None
    data = pdf_bytes(sheet) if suffix == ".pdf" else png_bytes(render_png_image(sheet, dpi), dpi)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return sheet


# ------------------------------------------------------------------------------- boards
@dataclass
class BoardSheet:
    """A calibration board on a page: the same drawing primitives as the target's Sheet."""

    page_name: str
    page_mm: tuple[float, float]
    board_rects: list[Rect]
    scale_bar: Rect
    rects: list[Rect] = field(default_factory=list)
    texts: list[Text] = field(default_factory=list)

    def marker_rects(self) -> list[list[Rect]]:
        """One group: the board's white background, then every black square and cell."""
        return [self.board_rects]


def layout_board(board: object, page: str = "A4", landscape: bool | None = None) -> BoardSheet:
    """Place a ``vision.board.BoardSpec`` at true size, with a 100 mm scale bar and caption.

    ``landscape=None`` turns the page if the board only fits sideways.
    """

    if not isinstance(board, BoardSpec):
        raise PrintError("layout_board needs a vision.board.BoardSpec")
    bw, bh = (v * 1000.0 for v in board.size_m)
    caption_h = 8.0 + 5.0 * 5
    quiet = min(board.square_m * 1000.0 * 0.5, 10.0)
    need_w = max(bw + 2 * quiet, SCALE_BAR_MM) + 2 * PRINTER_MARGIN_MM
    need_h = bh + 2 * quiet + caption_h + 2 * PRINTER_MARGIN_MM
    options = [False, True] if landscape is None else [landscape]
    for turn in options:
        page_w, page_h = page_size_mm(page, turn)
        if need_w <= page_w and need_h <= page_h:
            break
    else:
        raise PrintError(
            f"the board ({bw:g} x {bh:g} mm plus margin, scale bar and caption: about "
            f"{need_w:.0f} x {need_h:.0f} mm) does not fit on {page}; choose a larger --page or "
            "fewer / smaller squares"
        )
    x0 = (page_w - bw) / 2
    y0 = max(PRINTER_MARGIN_MM + quiet, (page_h - bh - caption_h) / 3)
    sq = board.square_m * 1000.0
    rects = [Rect(x0 - quiet, y0 - quiet, bw + 2 * quiet, bh + 2 * quiet, 1.0)]
    for c, r in board.black_squares():
        rects.append(Rect(x0 + c * sq, y0 + r * sq, sq, sq, 0.0))
    if board.kind == "charuco":
        import cv2

        cvb = board.cv_board()
        dictionary = cvb.getDictionary()
        cells = dictionary.markerSize + 2
        for marker_id, corners in zip(np.asarray(cvb.getIds()).reshape(-1), cvb.getObjPoints()):
            pts = np.asarray(corners, float).reshape(-1, 3)
            mx, my = pts[:, 0].min() * 1000.0, pts[:, 1].min() * 1000.0
            side = (pts[:, 0].max() - pts[:, 0].min()) * 1000.0
            bits = cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells, borderBits=1)
            cell = side / cells
            for rr in range(cells):
                cc = 0
                while cc < cells:  # runs of black cells in a row: one rectangle each
                    if bits[rr, cc] > 127:
                        cc += 1
                        continue
                    start = cc
                    while cc < cells and bits[rr, cc] <= 127:
                        cc += 1
                    rects.append(
                        Rect(x0 + mx + start * cell, y0 + my + rr * cell, (cc - start) * cell, cell)
                    )
    y_bar = y0 + bh + quiet + 10.0
    bar_x = page_w / 2 - SCALE_BAR_MM / 2
    bar = Rect(bar_x, y_bar, SCALE_BAR_MM, 2.0, 0.0)
    texts = [
        Text(bar_x - 0.8, y_bar - 1.5, 2.2, "0"),
        Text(bar_x + SCALE_BAR_MM - 2.7, y_bar - 1.5, 2.2, "100 mm"),
    ]
    lines = [
        f"Calibration board: {board.describe()}.",
        "Print at 100 % (actual size), glue flat on stiff card. The bar above must be 100 mm.",
        (
            f"Measure one black square: it should be {sq:g} mm. If not, calibrate with "
            "--square-mm set to what you measured."
        ),
        f"Page {page} {page_w:g} x {page_h:g} mm.",
    ]
    y = y_bar + 9.0
    left = max(PRINTER_MARGIN_MM + 2.0, page_w / 2 - 100.0)
    for line in lines:
        texts.append(Text(left, y, 2.4, line))
        y += 5.0
    return BoardSheet(page, (page_w, page_h), rects, bar, [bar], texts)


def render_board_png_image(sheet: BoardSheet, dpi: float) -> np.ndarray:
    """The board sheet as a uint8 grey image at ``dpi`` (255 = paper), exact area coverage."""
    import cv2

    px_per_mm = dpi / MM_PER_INCH
    page_w, page_h = sheet.page_mm
    frac = np.ones((round(page_h * px_per_mm), round(page_w * px_per_mm)))
    for rect in sheet.board_rects + sheet.rects:
        _rect_coverage(frac, rect, px_per_mm)
    img = np.rint(frac * 255.0).astype(np.uint8)
    (_, base_h), _ = cv2.getTextSize("H", cv2.FONT_HERSHEY_SIMPLEX, 1.0, 1)
    for t in sheet.texts:
        scale = t.size_mm * px_per_mm / base_h
        cv2.putText(
            img,
            t.text,
            (round(t.x_mm * px_per_mm), round(t.y_mm * px_per_mm)),
            cv2.FONT_HERSHEY_SIMPLEX,
            scale,
            0,
            max(1, round(scale * 1.6)),
            cv2.LINE_AA,
        )
    return img


def write_board(
    path: Path | str, board: object, *, page: str = "A4", dpi: float = 300.0
) -> BoardSheet:
    """Write the calibration board to ``path`` (.pdf vector or .png raster, by extension)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".png", ".pdf"):
        raise PrintError(f"{p}: unknown output format {p.suffix!r}; use .png or .pdf")
    if not 50 <= dpi <= 2400:
        raise PrintError(f"dpi must be between 50 and 2400, got {dpi:g}")
    sheet = layout_board(board, page)
    data = (
        pdf_bytes(sheet)  # type: ignore[arg-type]
        if suffix == ".pdf"
        else png_bytes(render_board_png_image(sheet, dpi), dpi)
    )
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(data)
    return sheet
