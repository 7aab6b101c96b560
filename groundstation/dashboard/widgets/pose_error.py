"""The merged error, the stage and tracks, a top-down plot and a short error history."""

from __future__ import annotations

from typing import Any

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.widgets import Static

from groundstation.dashboard.view import Level, TelemetryView, plot_span_cm, sparkline, topdown_grid
from groundstation.dashboard.widgets._util import LEVEL_STYLES, set_text
from groundstation.records import TrackStatus

AXES = (
    ("x_cm", "e_x", "cm"),
    ("y_cm", "e_y", "cm"),
    ("z_cm", "e_z", "cm"),
    ("psi_deg", "e_psi", "deg"),
)
#: Smallest full scale of each sparkline (cm, cm, cm, deg): noise near zero stays flat.
SPARK_FULL_SCALE = {"x_cm": 1.0, "y_cm": 1.0, "z_cm": 5.0, "psi_deg": 1.0}
ROLE_STYLES = {
    "axis": "grey37",
    "ring": "green3",
    "target": "bold bright_white",
    "gear": "bold yellow1",
    "edge": "bold red1",
}
TRACK_STYLES = {
    TrackStatus.MEASURED: "bold green3",
    TrackStatus.COASTING: "bold dark_orange",
    TrackStatus.LOST: "bold red1",
}
STAGE_TEXT = {1: "1 (large only)", 2: "2 (both merged)", 3: "3 (small only)"}
FIGURE_WIDTH = 22  # "e_psi    +12.3 deg  " before the sparkline


class TopDownPlot(Static):
    """The gear (●) against the target (+) seen from above; drone forward is up."""

    DEFAULT_CSS = "TopDownPlot { width: auto; height: auto; margin-left: 1; }"

    def __init__(self, rows: int = 9, **kwargs: Any) -> None:
        super().__init__("", **kwargs)
        self.rows = rows
        self.gear_cell: tuple[int, int] | None = None  # (row, col) of the gear, for tests

    def paint(self, view: TelemetryView) -> None:
        s = view.settings
        err = view.error()
        span = plot_span_cm(err, s.plot_span_cm)
        grid = topdown_grid(err, rows=self.rows, span_cm=span, ring_cm=s.plot_ring_cm)
        text = Text(no_wrap=True)
        self.gear_cell = None
        for r, row in enumerate(grid):
            for c, (ch, role) in enumerate(row):
                if role in ("gear", "edge"):
                    self.gear_cell = (r, c)
                text.append(ch, style=ROLE_STYLES.get(role, ""))
            text.append("\n")
        text.append(f"±{span:g} cm ↑fwd ∘{s.plot_ring_cm:g} cm", style="grey50")
        set_text(self, text, (self.gear_cell, span))


class PoseErrorPanel(Horizontal):
    DEFAULT_CSS = """
    PoseErrorPanel { height: 12; border: round $primary 50%; }
    PoseErrorPanel #err-figures { width: 1fr; height: 10; }
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.border_title = "pose error (merged estimate)"
        # Held, not queried: the app may paint before this panel's children are mounted.
        self.figures = Static("", id="err-figures")
        self.plot = TopDownPlot(id="topdown")

    def compose(self) -> ComposeResult:
        yield self.figures
        yield self.plot

    def refresh_from(self, view: TelemetryView, now_s: float) -> None:
        figures = self.figures
        width = figures.size.width or 60
        spark_w = max(0, width - FIGURE_WIDTH)
        err = view.error()
        series = view.history_series()
        text = Text(no_wrap=True, overflow="crop")
        for key, label, unit in AXES:
            value = None if err is None else getattr(err, key)
            text.append(f"{label:<7}", style="grey62")
            if value is None:
                text.append(f"{'--':>9} {unit:<4}", style=LEVEL_STYLES[Level.IDLE])
            else:
                text.append(f"{value:+9.1f} {unit:<4}", style="bold")
            text.append(" ")
            text.append(
                sparkline([abs(v) for v in series[key]], spark_w, SPARK_FULL_SCALE[key]),
                style="dodger_blue1",
            )
            text.append("\n")
        est = view.estimate
        stage = est.stage if est is not None else None
        text.append("stage  ", style="grey62")
        text.append(
            STAGE_TEXT.get(stage or 0, "-- (no valid track)") + "\n",
            style="bold" if stage else "grey50",
        )
        text.append("tracks ", style="grey62")
        tracks = view.tracks()
        for name, status, missed in tracks:
            extra = f"({missed})" if status is TrackStatus.COASTING and missed else ""
            text.append(f"{name}:")
            text.append(f"{status.value}{extra} ", style=TRACK_STYLES.get(status, ""))
        if not tracks:
            text.append("--", style="grey50")
        text.append("\nage    ", style="grey62")
        age = view.estimate_age_s(now_s)
        if age is None:
            text.append("--", style=LEVEL_STYLES[Level.IDLE])
        else:
            stale = view.camera_expected and age > view.settings.warn_frame_age_s
            text.append(
                f" {age * 1000:.0f} ms ", style=LEVEL_STYLES[Level.WARN if stale else Level.OK]
            )
        self.plot.paint(view)
        set_text(figures, text)
