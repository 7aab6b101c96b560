"""Link, battery, supervisor and camera figures, each in a warning style past its threshold."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Static

from groundstation.dashboard.view import Level, TelemetryView
from groundstation.dashboard.widgets._util import set_level, set_text

ROWS = (
    ("link", "link"),
    ("rssi", "uplink RSSI"),
    ("latency", "latency"),
    ("packet_age", "last packet"),
    ("setpoint_rate", "setpoint rate"),
    ("battery", "battery"),
    ("supervisor", "supervisor"),
    ("camera_rate", "camera"),
    ("detection_rate", "detections"),
    ("frame_age", "frame age"),
)


class LinkHealthPanel(Vertical):
    DEFAULT_CSS = """
    LinkHealthPanel { height: auto; border: round $primary 50%; }
    LinkHealthPanel.-alarm { border: heavy $error; }
    LinkHealthPanel > Horizontal { height: 1; }
    LinkHealthPanel .label { width: 14; color: $text-muted; }
    LinkHealthPanel .value { width: 1fr; }
    LinkHealthPanel .value.-idle { color: $text-disabled; }
    LinkHealthPanel .value.-ok { color: $success; }
    LinkHealthPanel .value.-warn { background: $warning 40%; color: $text; text-style: bold; }
    LinkHealthPanel .value.-error { background: $error; color: $text; text-style: bold reverse; }
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.border_title = "link health"

    def compose(self) -> ComposeResult:
        for key, label in ROWS:
            with Horizontal():
                yield Static(label, classes="label")
                yield Static("--", id=f"link-{key}", classes="value -idle")

    def refresh_from(self, view: TelemetryView, now_s: float) -> None:
        alarm = False
        for reading in view.link_health(now_s):
            w = self.query_one(f"#link-{reading.key}", Static)
            set_text(w, reading.value)
            set_level(w, reading.level)
            alarm = alarm or reading.level in (Level.WARN, Level.ERROR)
        self.set_class(alarm, "-alarm")
