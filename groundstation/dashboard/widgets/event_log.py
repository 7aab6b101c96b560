"""Phase changes, warnings and operator actions, newest at the bottom.

A fixed-size tail of the log rather than a scrolling log widget: appending to a scrolling
widget changes its virtual size, which makes Textual lay out and repaint the whole screen,
and that happened exactly at phase changes, the moments the control loop matters most. The
whole log is in the flight log (logbook) anyway.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from rich.text import Text
from textual.widgets import Static

from groundstation.dashboard.view import LogKind, LogLine
from groundstation.vocabulary import EventLevel

STYLES: dict[str, str] = {
    LogKind.PHASE: "bold cyan",
    LogKind.OPERATOR: "bold magenta",
    EventLevel.INFO: "",
    EventLevel.WARNING: "bold dark_orange",
    EventLevel.ERROR: "bold white on red3",
}


class EventLog(Static):
    DEFAULT_CSS = """
    EventLog { border: round $primary 50%; height: 1fr; }
    """

    def __init__(self, max_lines: int = 500, **kwargs: Any) -> None:
        super().__init__("", **kwargs)
        self.border_title = "events"
        self.lines: deque[tuple[str, str, str]] = deque(maxlen=max_lines)  # (time, level, text)
        self._dirty = False
        self._shown_height = 0

    @property
    def texts(self) -> list[str]:
        """The plain text of every line kept, oldest first (tests, screenshots)."""
        return [text for _, _, text in self.lines]

    def add(self, line: LogLine, t0_s: float) -> None:
        self.lines.append((f"{line.time_s - t0_s:7.2f}", line.level, line.text))
        self._dirty = True

    def paint(self) -> None:
        """Show the newest lines that fit; called once per refresh, cheap when nothing changed."""
        height = self.content_region.height or 10
        if not self._dirty and height == self._shown_height:
            return
        self._dirty, self._shown_height = False, height
        text = Text(no_wrap=True, overflow="ellipsis")
        tail = list(self.lines)[-height:]
        for i, (stamp, level, line) in enumerate(tail):
            if i:
                text.append("\n")
            text.append(stamp + "  ", style="grey50")
            text.append(line, style=STYLES.get(level, ""))
        self.update(text, layout=False)
