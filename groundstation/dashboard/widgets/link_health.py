"""Link, battery, supervisor and camera figures, each in a warning style past its threshold."""

from __future__ import annotations

from typing import Any

from rich.text import Text
from textual.widgets import Static

from groundstation.dashboard.view import Level, Reading, TelemetryView
from groundstation.dashboard.widgets._util import LEVEL_STYLES, set_text

LABEL_WIDTH = 14


class LinkHealthPanel(Static):
    DEFAULT_CSS = """
    LinkHealthPanel { height: 12; border: round $primary 50%; }
    LinkHealthPanel.-alarm { border: heavy $error; }
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("", **kwargs)
        self.border_title = "link health"
        self.readings: dict[str, Reading] = {}

    def level(self, key: str) -> Level:
        return self.readings[key].level

    def style_of(self, key: str) -> str:
        """The style the figure is painted with (tests check what the operator sees)."""
        return LEVEL_STYLES[self.level(key)]

    def refresh_from(self, view: TelemetryView, now_s: float, *, figures_due: bool = True) -> None:
        """Repaint when a level changed, else only when the figures are due (slow rate)."""
        readings = view.link_health(now_s)
        levels_changed = (
            any(self.readings.get(r.key, r).level is not r.level for r in readings)
            or not self.readings
        )
        if not (figures_due or levels_changed):
            return
        self.readings = {r.key: r for r in readings}
        text = Text(no_wrap=True, overflow="ellipsis")
        for i, r in enumerate(readings):
            if i:
                text.append("\n")
            text.append(f"{r.label:<{LABEL_WIDTH}}", style="grey62")
            text.append(f" {r.value} ", style=LEVEL_STYLES[r.level])
        set_text(self, text, tuple(readings))
        alarm = any(r.level in (Level.WARN, Level.ERROR) for r in readings)
        if self.has_class("-alarm") != alarm:
            self.set_class(alarm, "-alarm")
