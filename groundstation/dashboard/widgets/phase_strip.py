"""The seven phases as a strip, the current one highlighted, and how the planner got there."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Static

from groundstation.dashboard.view import PHASE_LABELS, TelemetryView, phase_names
from groundstation.dashboard.widgets._util import set_text

#: Terminal/safety phases and the badge style they get.
BADGE_CLASSES = {
    "perched": "-good",
    "hold": "-warn",
    "landing": "-warn",
    "landed": "-warn",
    "aborted": "-error",
    "crashed": "-error",
}


class PhaseStrip(Vertical):
    DEFAULT_CSS = """
    PhaseStrip { height: auto; border: round $primary 50%; border-title-color: $text-muted; }
    PhaseStrip > Horizontal { height: 1; }
    PhaseStrip .phase { width: 1fr; content-align: center middle; color: $text-muted; }
    PhaseStrip .phase.-done { color: $success 70%; }
    PhaseStrip .phase.-current { background: $accent; color: $text; text-style: bold; }
    PhaseStrip #phase-badge { width: 12; content-align: center middle; }
    PhaseStrip #phase-badge.-good { background: $success; color: $text; text-style: bold; }
    PhaseStrip #phase-badge.-warn { background: $warning; color: $background; text-style: bold; }
    PhaseStrip #phase-badge.-error { background: $error; color: $text; text-style: bold; }
    PhaseStrip #phase-info { height: 1; color: $text; }
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.strip, self.others = phase_names()
        self.border_title = "phase"

    def compose(self) -> ComposeResult:
        with Horizontal():
            for name in self.strip:
                yield Static(PHASE_LABELS.get(name, name), id=f"phase-{name}", classes="phase")
            yield Static("", id="phase-badge")
        yield Static("waiting for the planner", id="phase-info")

    def refresh_from(self, view: TelemetryView, now_s: float) -> None:
        current = view.phase
        # In a safety/terminal phase, the strip keeps showing where the flight had got to.
        anchor = current if current in self.strip else view.previous_phase
        idx = self.strip.index(anchor) if anchor in self.strip else -1
        for i, name in enumerate(self.strip):
            w = self.query_one(f"#phase-{name}", Static)
            w.set_class(name == current, "-current")
            w.set_class(i < idx or (i == idx and name != current), "-done")
        badge = self.query_one("#phase-badge", Static)
        badge_text = current.upper() if current and current not in self.strip else ""
        set_text(badge, badge_text)
        for cls in set(BADGE_CLASSES.values()):
            badge.set_class(bool(badge_text) and BADGE_CLASSES.get(current or "") == cls, cls)
        if current is None:
            info = "waiting for the planner"
        else:
            tip = view.time_in_phase_s(now_s)
            parts = [f"{current}", f"{tip:5.1f} s in phase" if tip is not None else "", f"attempt {view.attempt}"]
            if view.reason:
                parts.append(f"last: {view.reason}")
            info = "  |  ".join(p for p in parts if p)
        set_text(self.query_one("#phase-info", Static), info)
