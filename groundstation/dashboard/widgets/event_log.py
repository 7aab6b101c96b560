"""Phase changes, warnings and operator actions, newest at the bottom."""

from __future__ import annotations

from rich.text import Text
from textual.widgets import RichLog

from groundstation.dashboard.view import LogLine

STYLES = {
    "phase": "bold cyan",
    "operator": "bold magenta",
    "info": "",
    "warning": "bold yellow",
    "error": "bold white on red",
}


class EventLog(RichLog):
    DEFAULT_CSS = """
    EventLog { border: round $primary 50%; height: 1fr; scrollbar-size-vertical: 1; }
    """

    def __init__(self, max_lines: int = 500, **kwargs) -> None:
        super().__init__(max_lines=max_lines, wrap=True, markup=False, highlight=False, **kwargs)
        self.border_title = "events"
        self.texts: list[str] = []  # plain text of what was written (tests, screenshots)
        self._max = max_lines

    def add(self, line: LogLine, t0_s: float) -> None:
        text = Text(f"{line.time_s - t0_s:7.2f}  ", style="dim")
        text.append(line.text, style=STYLES.get(line.level, ""))
        self.write(text, expand=True)
        self.texts.append(line.text)
        del self.texts[: -self._max]
