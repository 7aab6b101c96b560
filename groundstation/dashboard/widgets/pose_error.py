"""The merged error, the stage and tracks, a top-down plot and a short error history."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Sparkline, Static

from groundstation.dashboard.view import TelemetryView, plot_span_cm, topdown_grid
from groundstation.dashboard.widgets._util import set_level, set_text
from groundstation.dashboard.view import Level
from groundstation.records import TrackStatus

AXES = (("x", "e_x", "cm"), ("y", "e_y", "cm"), ("z", "e_z", "cm"), ("psi", "e_psi", "deg"))
ROLE_STYLES = {
    "axis": "grey37",
    "ring": "green",
    "target": "bold bright_white",
    "gear": "bold yellow",
    "edge": "bold red",
}
TRACK_STYLES = {
    TrackStatus.MEASURED: "bold green",
    TrackStatus.COASTING: "bold yellow",
    TrackStatus.LOST: "bold red",
}
STAGE_TEXT = {1: "1 (large only)", 2: "2 (both merged)", 3: "3 (small only)"}


class TopDownPlot(Static):
    """The gear (●) against the target (+) seen from above; drone forward is up."""

    DEFAULT_CSS = "TopDownPlot { width: auto; height: auto; }"

    def __init__(self, rows: int = 11, **kwargs) -> None:
        super().__init__("", **kwargs)
        self.rows = rows
        self.gear_cell: tuple[int, int] | None = None  # (row, col) of the gear, for tests

    def paint(self, view: TelemetryView) -> None:
        s = view.settings
        err = view.error()
        span = plot_span_cm(err, s.plot_span_cm)
        grid = topdown_grid(err, rows=self.rows, span_cm=span, ring_cm=s.plot_ring_cm)
        text = Text()
        self.gear_cell = None
        for r, row in enumerate(grid):
            for c, (ch, role) in enumerate(row):
                if role in ("gear", "edge"):
                    self.gear_cell = (r, c)
                text.append(ch, style=ROLE_STYLES.get(role, ""))
            text.append("\n")
        text.append(f"±{span:g} cm  ↑fwd  ∘ {s.plot_ring_cm:g} cm", style="dim")
        set_text(self, text)


class PoseErrorPanel(Vertical):
    DEFAULT_CSS = """
    PoseErrorPanel { height: auto; border: round $primary 50%; }
    PoseErrorPanel > Horizontal { height: auto; }
    PoseErrorPanel #err-figures { width: 1fr; height: auto; }
    PoseErrorPanel .err-row { height: 1; }
    PoseErrorPanel .err-label { width: 8; color: $text-muted; }
    PoseErrorPanel .err-value { width: 12; text-style: bold; }
    PoseErrorPanel .err-value.-idle { color: $text-disabled; text-style: none; }
    PoseErrorPanel .err-value.-warn { color: $warning; }
    PoseErrorPanel Sparkline { width: 1fr; height: 1; margin-left: 1; }
    PoseErrorPanel #err-stage, PoseErrorPanel #err-tracks, PoseErrorPanel #err-age { height: 1; }
    PoseErrorPanel #err-age.-warn { color: $warning; text-style: bold; }
    PoseErrorPanel TopDownPlot { margin-left: 2; }
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.border_title = "pose error (merged estimate)"

    def compose(self) -> ComposeResult:
        with Horizontal():
            with Vertical(id="err-figures"):
                for key, label, _unit in AXES:
                    with Horizontal(classes="err-row"):
                        yield Static(label, classes="err-label")
                        yield Static("--", id=f"err-{key}", classes="err-value -idle")
                        yield Sparkline([], id=f"spark-{key}")
                yield Static("stage --", id="err-stage")
                yield Static("tracks --", id="err-tracks")
                yield Static("age --", id="err-age")
            yield TopDownPlot(id="topdown")

    def refresh_from(self, view: TelemetryView, now_s: float) -> None:
        err = view.error()
        values = None if err is None else {"x": err.x_cm, "y": err.y_cm, "z": err.z_cm, "psi": err.psi_deg}
        series = view.history_series()
        for key, _label, unit in AXES:
            w = self.query_one(f"#err-{key}", Static)
            if values is None:
                set_text(w, "--")
                set_level(w, Level.IDLE)
            else:
                set_text(w, f"{values[key]:+7.1f} {unit}")
                set_level(w, Level.OK)
            data = [abs(v) for v in series["psi_deg" if key == "psi" else f"{key}_cm"]]
            spark = self.query_one(f"#spark-{key}", Sparkline)
            if list(spark.data or []) != data:
                spark.data = data
        est = view.estimate
        stage = est.stage if est is not None else None
        set_text(self.query_one("#err-stage", Static), f"stage {STAGE_TEXT.get(stage, '-- (no valid track)')}")
        tracks = Text("tracks ")
        for name, status, missed in view.tracks():
            tracks.append(f"{name}:", style="")
            extra = f"({missed})" if status is TrackStatus.COASTING and missed else ""
            tracks.append(f"{status.value}{extra} ", style=TRACK_STYLES.get(status, ""))
        if not view.tracks():
            tracks.append("--", style="dim")
        set_text(self.query_one("#err-tracks", Static), tracks)
        age = view.estimate_age_s(now_s)
        age_w = self.query_one("#err-age", Static)
        set_text(age_w, "estimate age --" if age is None else f"estimate age {age * 1000:.0f} ms")
        set_level(
            age_w,
            Level.IDLE if age is None else Level.WARN if age > view.settings.warn_frame_age_s else Level.OK,
        )
        self.query_one(TopDownPlot).paint(view)
