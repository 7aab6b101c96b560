"""The seven phases as a strip, the current one highlighted, and how the planner got there."""

from __future__ import annotations

from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text
from textual.widgets import Static

from groundstation.dashboard.view import PHASE_LABELS, TelemetryView, phase_names
from groundstation.dashboard.widgets._util import set_text

#: Terminal/safety phases and the badge style they get.
BADGE_STYLES = {
    "perched": "bold white on green4",
    "hold": "bold black on dark_orange",
    "landing": "bold black on dark_orange",
    "landed": "bold black on gold1",
    "aborted": "bold white on red3",
    "crashed": "bold white on red3",
}
CURRENT_STYLE = "bold white on dodger_blue2"
DONE_STYLE = "green3"
TODO_STYLE = "grey50"


class PhaseStrip(Static):
    DEFAULT_CSS = """
    PhaseStrip { height: 4; border: round $primary 50%; border-title-color: $text-muted; }
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("", **kwargs)
        self.strip, self.others = phase_names()
        self.border_title = "phase"
        # What is shown, for tests and the screenshot script.
        self.current: str | None = None
        self.done: set[str] = set()
        self.badge = ""
        self.info = "waiting for the planner"

    def refresh_from(self, view: TelemetryView, now_s: float, *, figures_due: bool = True) -> None:
        """Repaint on a new phase, reason or attempt; the running time only when due."""
        changed = (view.phase, view.previous_phase, view.reason, view.attempt) != getattr(
            self, "_last_phase", None
        )
        if not (figures_due or changed):
            return
        self._last_phase = (view.phase, view.previous_phase, view.reason, view.attempt)
        current = view.phase
        # In a safety/terminal phase the strip keeps showing where the flight had got to.
        anchor = current if current in self.strip else view.previous_phase
        idx = self.strip.index(anchor) if anchor in self.strip else -1
        self.current = current
        self.done = {
            name for i, name in enumerate(self.strip) if i < idx or (i == idx and name != current)
        }
        self.badge = current.upper() if current and current not in self.strip else ""
        if current is None:
            self.info = "waiting for the planner"
        else:
            tip = view.time_in_phase_s(now_s)
            parts = [
                current,
                f"{tip:5.1f} s in phase" if tip is not None else "",
                f"attempt {view.attempt}",
            ]
            if view.reason:
                parts.append(f"last: {view.reason}")
            self.info = "  |  ".join(p for p in parts if p)
        key = (current, frozenset(self.done), self.badge, self.info)
        if getattr(self, "_last_key", None) == key:
            return
        grid = Table.grid(expand=True)
        for _ in self.strip:
            grid.add_column(ratio=1, justify="center", no_wrap=True)
        grid.add_column(width=10, justify="center", no_wrap=True)
        cells = []
        for name in self.strip:
            style = (
                CURRENT_STYLE
                if name == current
                else DONE_STYLE
                if name in self.done
                else TODO_STYLE
            )
            cells.append(Text(PHASE_LABELS.get(name, name), style=style, justify="center"))
        cells.append(
            Text(self.badge, style=BADGE_STYLES.get(current or "", "bold"), justify="center")
        )
        grid.add_row(*cells)
        set_text(self, Group(grid, Text(self.info, no_wrap=True, overflow="ellipsis")), key)
